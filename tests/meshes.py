"""Small mesh builders for tests across the project: closed shapes and broken variants.

Every builder returns ``(vertices, faces)``: vertices (n, 3) float64 in arbitrary
units (about unit size, centred at the origin unless a centre is given), faces
(m, 3) int64, wound counter-clockwise seen from outside (outward normals,
positive signed volume) unless the builder is a broken variant that says otherwise.
Pure numpy, deterministic; nothing here touches the file system.
"""

import numpy as np

Mesh = tuple[np.ndarray, np.ndarray]


def _mesh(v, f) -> Mesh:
    return np.ascontiguousarray(v, dtype=np.float64), np.ascontiguousarray(f, dtype=np.int64)


def signed_volume(vertices: np.ndarray, faces: np.ndarray) -> float:
    """Signed volume (units^3) of a triangle mesh: positive when closed and wound outward."""
    a, b, c = (vertices[faces[:, i]] for i in range(3))
    return float(np.einsum("ij,ij->i", a, np.cross(b, c)).sum() / 6.0)


def box(extents=(1.0, 1.0, 1.0), center=(0.0, 0.0, 0.0)) -> Mesh:
    """Closed axis-aligned box: 8 vertices, 12 faces; extents (3,) full side lengths."""
    corners = np.array([[x, y, z] for x in (-0.5, 0.5) for y in (-0.5, 0.5) for z in (-0.5, 0.5)])
    v = corners * np.asarray(extents, float) + np.asarray(center, float)
    # vertex index = 4*x + 2*y + z with x, y, z in {0, 1}
    f = [[0, 1, 3], [0, 3, 2],  # -x
         [4, 6, 7], [4, 7, 5],  # +x
         [0, 4, 5], [0, 5, 1],  # -y
         [2, 3, 7], [2, 7, 6],  # +y
         [0, 2, 6], [0, 6, 4],  # -z
         [1, 5, 7], [1, 7, 3]]  # +z
    return _mesh(v, f)


def _icosahedron() -> Mesh:
    t = (1.0 + 5 ** 0.5) / 2.0
    v = np.array([[-1, t, 0], [1, t, 0], [-1, -t, 0], [1, -t, 0], [0, -1, t], [0, 1, t],
                  [0, -1, -t], [0, 1, -t], [t, 0, -1], [t, 0, 1], [-t, 0, -1], [-t, 0, 1]], float)
    f = np.array([[0, 11, 5], [0, 5, 1], [0, 1, 7], [0, 7, 10], [0, 10, 11], [1, 5, 9], [5, 11, 4],
                  [11, 10, 2], [10, 7, 6], [7, 1, 8], [3, 9, 4], [3, 4, 2], [3, 2, 6], [3, 6, 8],
                  [3, 8, 9], [4, 9, 5], [2, 4, 11], [6, 2, 10], [8, 6, 7], [9, 8, 1]])
    return v / np.linalg.norm(v, axis=1, keepdims=True), f


def _subdivide(v: np.ndarray, f: np.ndarray) -> Mesh:
    """Split every triangle into 4 at edge midpoints (midpoints shared between faces)."""
    edges = np.sort(np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]]), axis=1)
    uniq, inverse = np.unique(edges, axis=0, return_inverse=True)
    mid = len(v) + inverse.reshape(3, -1).T  # (m, 3): midpoint of edges 01, 12, 20
    v = np.concatenate([v, v[uniq].mean(axis=1)])
    a, b, c = f.T
    ab, bc, ca = mid.T
    f = np.concatenate([np.stack(s, axis=1) for s in
                        ([a, ab, ca], [ab, b, bc], [ca, bc, c], [ab, bc, ca])])
    return v, f


def subdivide(vertices: np.ndarray, faces: np.ndarray) -> Mesh:
    """Split every triangle into 4 at its edge midpoints (shared between faces); shape unchanged."""
    return _mesh(*_subdivide(np.asarray(vertices, float), np.asarray(faces, np.int64)))


def icosphere(subdiv: int = 2, radius: float = 1.0, center=(0.0, 0.0, 0.0)) -> Mesh:
    """Closed sphere from a subdivided icosahedron: 20 * 4**subdiv faces."""
    v, f = _icosahedron()
    for _ in range(subdiv):
        v, f = _subdivide(v, f)
        v = v / np.linalg.norm(v, axis=1, keepdims=True)
    return _mesh(v * radius + np.asarray(center, float), f)


def _grid_faces(n_rows: int, n_cols: int, wrap_cols: bool, wrap_rows: bool) -> np.ndarray:
    """Two triangles per grid cell of an (n_rows, n_cols) vertex grid indexed r * n_cols + c."""
    rows = n_rows if wrap_rows else n_rows - 1
    cols = n_cols if wrap_cols else n_cols - 1
    r, c = np.meshgrid(np.arange(rows), np.arange(cols), indexing="ij")
    r, c = r.ravel(), c.ravel()
    r1, c1 = (r + 1) % n_rows, (c + 1) % n_cols
    i00, i01, i10, i11 = r * n_cols + c, r * n_cols + c1, r1 * n_cols + c, r1 * n_cols + c1
    return np.concatenate([np.stack([i00, i10, i11], 1), np.stack([i00, i11, i01], 1)])


def torus(major: float = 1.0, minor: float = 0.3, n_major: int = 32, n_minor: int = 16) -> Mesh:
    """Closed torus around the +Z axis: n_major * n_minor * 2 faces, genus 1."""
    u = np.linspace(0, 2 * np.pi, n_major, endpoint=False)[:, None]
    w = np.linspace(0, 2 * np.pi, n_minor, endpoint=False)[None, :]
    ring = major + minor * np.cos(w)
    v = np.stack([ring * np.cos(u), ring * np.sin(u), minor * np.sin(w) + 0 * u], -1).reshape(-1, 3)
    return _mesh(v, _grid_faces(n_major, n_minor, wrap_cols=True, wrap_rows=True))


def uv_sphere(n_lat: int = 16, n_lon: int = 32, radius: float = 1.0) -> Mesh:
    """Closed latitude-longitude sphere; poles on +-Z; ring i (1..n_lat-1) holds n_lon vertices.

    Vertex 0 is the north pole, 1 + (i - 1) * n_lon + j is ring i longitude j, the last is the south pole.
    """
    theta = np.linspace(0, np.pi, n_lat + 1)[1:-1, None]
    phi = np.linspace(0, 2 * np.pi, n_lon, endpoint=False)[None, :]
    ring = np.stack([np.sin(theta) * np.cos(phi), np.sin(theta) * np.sin(phi),
                     np.cos(theta) + 0 * phi], -1).reshape(-1, 3)
    v = np.concatenate([[[0, 0, 1]], ring, [[0, 0, -1]]]) * radius
    body = _grid_faces(n_lat - 1, n_lon, wrap_cols=True, wrap_rows=False) + 1
    j = np.arange(n_lon)
    south = len(v) - 1
    last = 1 + (n_lat - 2) * n_lon
    top = np.stack([np.zeros(n_lon, int), 1 + j, 1 + (j + 1) % n_lon], 1)
    bottom = np.stack([np.full(n_lon, south), last + (j + 1) % n_lon, last + j], 1)
    return _mesh(v, np.concatenate([top, body, bottom]))


def flipped(mesh: Mesh | None = None) -> Mesh:
    """Every face's winding reversed (inverted normals, negative volume); default an icosphere."""
    v, f = mesh if mesh is not None else icosphere(2)
    return _mesh(v, f[:, ::-1])


def soup(mesh: Mesh | None = None) -> Mesh:
    """Unshared vertices: every face gets its own 3 vertex copies (a triangle soup); default a box."""
    v, f = mesh if mesh is not None else box()
    return _mesh(v[f].reshape(-1, 3), np.arange(f.size).reshape(-1, 3))


def with_holes(mesh: Mesh | None = None, n_holes: int = 3, seed: int = 0) -> Mesh:
    """Remove the fan of faces around ``n_holes`` well-spread vertices; default icosphere(3).

    Each hole is a polygonal opening (one boundary loop per hole); vertices are kept.
    """
    v, f = mesh if mesh is not None else icosphere(3)
    rng = np.random.default_rng(seed)
    centres = [int(rng.integers(len(v)))]
    dist = np.linalg.norm(v - v[centres[0]], axis=1)
    for _ in range(n_holes - 1):  # farthest-point picks keep holes apart
        centres.append(int(np.argmax(dist)))
        dist = np.minimum(dist, np.linalg.norm(v - v[centres[-1]], axis=1))
    keep = ~np.isin(f, centres).any(axis=1)
    return _mesh(v, f[keep])


def open_plane(n: int = 8, size: float = 2.0) -> Mesh:
    """Open flat square sheet in the XZ plane (y = 0), normals +Y: (n+1)^2 vertices, 2 n^2 faces."""
    s = np.linspace(-size / 2, size / 2, n + 1)
    x, z = np.meshgrid(s, s, indexing="ij")  # row = x, col = z
    v = np.stack([x.ravel(), np.zeros(x.size), z.ravel()], 1)
    return _mesh(v, _grid_faces(n + 1, n + 1, wrap_cols=False, wrap_rows=False)[:, ::-1])


def two_spheres(separation: float = 3.0, subdiv: int = 2) -> Mesh:
    """Two disjoint unit icospheres whose centres lie ``separation`` apart on X."""
    v, f = icosphere(subdiv, center=(-separation / 2, 0, 0))
    v2, _ = icosphere(subdiv, center=(separation / 2, 0, 0))
    return _mesh(np.concatenate([v, v2]), np.concatenate([f, f + len(v)]))


def nested_spheres(r_outer: float = 1.0, r_inner: float = 0.5, subdiv: int = 2,
                   inner_inward: bool = False) -> Mesh:
    """A sphere inside a sphere (concentric). ``inner_inward`` winds the inner one inward,
    making a consistent hollow shell; by default both face outward (a broken double surface)."""
    v, f = icosphere(subdiv, r_outer)
    v2, f2 = icosphere(subdiv, r_inner)
    f2 = f2[:, ::-1] if inner_inward else f2
    return _mesh(np.concatenate([v, v2]), np.concatenate([f, f2 + len(v)]))


def thin_plate(thickness: float = 0.01, size: float = 1.0) -> Mesh:
    """Closed box ``size`` x ``thickness`` x ``size`` (thin along Y): a plate, closed but nearly flat."""
    return box((size, thickness, size))


def cube_missing_face() -> Mesh:
    """Unit box with its +Y side (2 triangles) removed: one square hole, 4 boundary edges."""
    v, f = box()
    return _mesh(v, np.delete(f, [6, 7], axis=0))


def sphere_with_crack(width: float = 0.05, n_lat: int = 24, n_lon: int = 48) -> Mesh:
    """Unit UV sphere slit open along part of the meridian at longitude 0 (the +X side).

    The slit runs over the middle half of the rings; along it the vertices are split in two
    and the two lips pushed apart by ``width`` (units) along the tangent, so the mesh has one
    eye-shaped hole of maximum width ``width`` whose tips stay shared. width 0 gives a slit
    with coincident lips (closed geometrically, open topologically).
    """
    v, f = uv_sphere(n_lat, n_lon)
    rings = np.arange(n_lat // 4 + 1, 3 * n_lat // 4)          # interior slit rings (tips excluded)
    split = 1 + (rings - 1) * n_lon                            # j = 0 vertex of each ring
    dup = len(v) + np.arange(len(split))
    remap = np.arange(len(v) + len(split))
    # faces of the last longitude cell (touching j = n_lon - 1 and j = 0) use the duplicates
    last_col = np.isin(f, 1 + (np.arange(1, n_lat) - 1) * n_lon + n_lon - 1).any(axis=1)
    f = f.copy()
    sub = f[last_col]
    remap[split] = dup
    f[last_col] = remap[sub]
    tangent = np.array([0.0, 1.0, 0.0])                        # +Y is the longitude direction at j = 0
    shift = 0.5 * width * np.sin(np.pi * (rings - rings[0] + 1) / (len(rings) + 1))[:, None] * tangent
    lips = v[split]
    v = np.concatenate([v, lips - shift])
    v[split] = lips + shift
    return _mesh(v, f)
