"""Toy samples shards from analytic shapes, written through ``schemas.io``.

Spheres, boxes, tori and capsules of random sizes and orientations, normalized like the
funnel does (bounding-box centre at the origin, longest side 2 * (1 - margin)). Surface
points are area-uniform samples of a trimesh tessellation projected onto the analytic
surface; normals and SDF values are exact (analytic, negative inside). Curvature rows are
drawn with weights from the local normal variation. Optional condition renders are
sphere-traced from the analytic SDF (RGBA PNG, OpenCV camera axes).

    python -m pipelines.make_toy_shards --out runs/toy --n 64 --per-file 16
"""

import argparse
import hashlib
import io
import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from schemas import io as schemas_io

KINDS = ("sphere", "box", "torus", "capsule")


@dataclass(frozen=True)
class ToyConfig:
    n_surface_uniform: int = 8192
    n_surface_curvature: int = 8192
    n_near_uniform: int = 16384
    n_near_curvature: int = 8192
    n_space: int = 32768
    margin: float = 0.05
    n_views: int = 2
    render_resolution: int = 64
    fov_deg: float = 40.0


# ----------------------------------------------------------------------------- analytic shapes
def local_sdf(kind: str, params: dict, p: np.ndarray) -> np.ndarray:
    """Exact SDF (n,) of a shape in its local frame (axis z), p: (n, 3), negative inside."""
    if kind == "sphere":
        return np.linalg.norm(p, axis=1) - params["r"]
    if kind == "box":
        q = np.abs(p) - np.asarray(params["half"])
        return np.linalg.norm(np.maximum(q, 0), axis=1) + np.minimum(q.max(axis=1), 0)
    if kind == "torus":
        q = np.stack([np.linalg.norm(p[:, :2], axis=1) - params["R"], p[:, 2]], axis=1)
        return np.linalg.norm(q, axis=1) - params["r"]
    if kind == "capsule":
        z = np.clip(p[:, 2], -params["h"] / 2, params["h"] / 2)
        return np.linalg.norm(p - np.stack([0 * z, 0 * z, z], axis=1), axis=1) - params["r"]
    raise ValueError(f"unknown toy shape {kind!r}; choose from {KINDS}")


def local_mesh(kind: str, params: dict):
    import trimesh

    if kind == "sphere":
        return trimesh.creation.icosphere(subdivisions=4, radius=params["r"])
    if kind == "box":
        return trimesh.creation.box(extents=2 * np.asarray(params["half"]))
    if kind == "torus":
        return trimesh.creation.torus(params["R"], params["r"], major_sections=64, minor_sections=32)
    return trimesh.creation.capsule(height=params["h"], radius=params["r"], count=[32, 32])


def random_params(kind: str, rng: np.random.Generator) -> dict:
    if kind == "sphere":
        return {"r": float(rng.uniform(0.3, 1.0))}
    if kind == "box":
        return {"half": rng.uniform(0.15, 1.0, size=3).tolist()}
    if kind == "torus":
        R = float(rng.uniform(0.4, 0.8))
        return {"R": R, "r": float(rng.uniform(0.08, 0.6) * R)}
    return {"h": float(rng.uniform(0.2, 1.2)), "r": float(rng.uniform(0.1, 0.5))}


def random_rotation(rng: np.random.Generator) -> np.ndarray:
    q, r = np.linalg.qr(rng.normal(size=(3, 3)))
    q = q * np.sign(np.diag(r))
    return q if np.linalg.det(q) > 0 else -q


class ToyShape:
    """A shape in the normalized frame: ``sdf(x) = s * f(R^T (x / s + c))``."""

    def __init__(self, kind: str, params: dict, rot: np.ndarray, margin: float):
        self.kind, self.params, self.rot = kind, params, rot
        verts = local_mesh(kind, params).vertices @ rot.T
        lo, hi = verts.min(0), verts.max(0)
        self.centre = (lo + hi) / 2
        self.scale = 2 * (1 - margin) / float((hi - lo).max())

    def sdf(self, x: np.ndarray) -> np.ndarray:
        """(n, 3) normalized-frame points -> (n,) float64 signed distance, negative inside."""
        local = (np.asarray(x, np.float64) / self.scale + self.centre) @ self.rot
        return self.scale * local_sdf(self.kind, self.params, local)

    def normal(self, x: np.ndarray, eps: float = 1e-5) -> np.ndarray:
        g = np.stack([self.sdf(x + e) - self.sdf(x - e) for e in np.eye(3) * eps], axis=1)
        return g / np.maximum(np.linalg.norm(g, axis=1, keepdims=True), 1e-12)

    def project(self, x: np.ndarray, iters: int = 4) -> np.ndarray:
        for _ in range(iters):
            x = x - self.sdf(x)[:, None] * self.normal(x)
        return x

    def mesh(self):
        m = local_mesh(self.kind, self.params)
        m.vertices = (m.vertices @ self.rot.T - self.centre) * self.scale
        return m


# ----------------------------------------------------------------------------- sampling
def surface_samples(shape: ToyShape, cfg: ToyConfig, rng: np.random.Generator):
    """-> (uniform (nu, 3), curvature (nc, 3)) points on the analytic surface."""
    import trimesh
    from scipy.spatial import cKDTree

    mesh = shape.mesh()
    n_cand = cfg.n_surface_uniform + 4 * cfg.n_surface_curvature
    cand, _ = trimesh.sample.sample_surface(mesh, n_cand, seed=int(rng.integers(2**31)))
    cand = shape.project(np.asarray(cand))
    uni, pool = cand[: cfg.n_surface_uniform], cand[cfg.n_surface_uniform:]
    nrm = shape.normal(pool)
    _, nb = cKDTree(pool).query(pool, k=8)
    curv = 1.0 - np.einsum("nkd,nd->nk", nrm[nb], nrm).mean(1) + 1e-3
    pick = rng.choice(len(pool), size=cfg.n_surface_curvature, p=curv / curv.sum())
    return uni, pool[pick]


def near_samples(shape, base: np.ndarray, n: int, sigmas, rng, clip: float | None = None):
    groups = np.array_split(np.arange(n), len(sigmas))
    pts = []
    for g, s in zip(groups, sigmas):
        off = rng.normal(scale=s, size=(len(g), 3))
        pts.append(base[rng.integers(len(base), size=len(g))] + (np.clip(off, -clip, clip) if clip else off))
    pts = np.concatenate(pts)
    return pts.astype(np.float32), shape.sdf(pts).astype(np.float16)


# ----------------------------------------------------------------------------- renders
def look_at(eye: np.ndarray) -> np.ndarray:
    """(4, 4) camera-to-world, OpenCV axes (x right, y down, z forward), looking at the origin, +Y up."""
    z = -eye / np.linalg.norm(eye)
    x = np.cross(z, [0.0, 1.0, 0.0])
    x /= np.linalg.norm(x)
    m = np.eye(4)
    m[:3, :3] = np.stack([x, np.cross(z, x), z], axis=1)
    m[:3, 3] = eye
    return m


def render(shape: ToyShape, cam2world: np.ndarray, res: int, fov_deg: float) -> bytes:
    """Sphere-traced RGBA PNG of the shape (Lambert shading, transparent background)."""
    from PIL import Image

    f = 0.5 * res / np.tan(np.radians(fov_deg) / 2)
    v, u = np.mgrid[0:res, 0:res] + 0.5
    d = np.stack([(u - res / 2) / f, (v - res / 2) / f, np.ones_like(u)], -1).reshape(-1, 3)
    d = d @ cam2world[:3, :3].T
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    o, t = cam2world[:3, 3], np.zeros(len(d))
    for _ in range(64):
        t += np.clip(shape.sdf(o + t[:, None] * d), 0.0, 4.0)
    p = o + t[:, None] * d
    hit = np.abs(shape.sdf(p)) < 2e-3
    shade = np.clip(-(shape.normal(p) * d).sum(1), 0, 1) * 0.8 + 0.2
    rgba = np.zeros((len(d), 4))
    rgba[:, :3] = shade[:, None] * np.array([0.85, 0.8, 0.75])
    rgba[:, 3] = 1.0
    rgba[~hit] = 0.0
    buf = io.BytesIO()
    Image.fromarray((rgba.reshape(res, res, 4) * 255).astype(np.uint8), "RGBA").save(buf, format="PNG")
    return buf.getvalue()


def render_views(shape, cfg: ToyConfig, rng) -> tuple[list, np.ndarray]:
    cams, pngs = [], []
    for k in range(cfg.n_views):
        az, el = rng.uniform(0, 2 * np.pi), np.radians(rng.uniform(10, 35))
        eye = 3.2 * np.array([np.cos(el) * np.sin(az), np.sin(el), np.cos(el) * np.cos(az)])
        cams.append(look_at(eye))
        pngs.append(render(shape, cams[-1], cfg.render_resolution, cfg.fov_deg))
    return pngs, np.asarray(cams, np.float32)


# ----------------------------------------------------------------------------- rows and shards
def toy_row(kind: str, seed: int, cfg: ToyConfig) -> dict:
    """One samples-table row (a dict for :func:`schemas.io.to_table`) of a random toy shape."""
    rng = np.random.default_rng(seed)
    params = random_params(kind, rng)
    shape = ToyShape(kind, params, random_rotation(rng), cfg.margin)
    uni, cur = surface_samples(shape, cfg, rng)
    surf = np.concatenate([uni, cur])
    mesh = shape.mesh()
    spec = json.dumps({"kind": kind, "seed": seed, "params": params}, sort_keys=True)
    row = {"uid": f"toy-{kind}-{seed}", "sha256": hashlib.sha256(spec.encode()).hexdigest(),
           "source_uri": f"toy://{spec}", "license": "CC0-1.0", "config_fingerprint": "toy",
           "center": [0.0, 0.0, 0.0], "scale": 1.0, "rotation": np.eye(3).reshape(-1).tolist(),
           "canonical_method": "none", "n_vertices": len(mesh.vertices), "n_faces": len(mesh.faces),
           "n_components": 1, "area": float(mesh.area), "volume": float(mesh.volume), "was_watertight": True,
           "n_surface_uniform": len(uni), "surface_points": surf.astype(np.float32),
           "surface_normals": shape.normal(surf).astype(np.float16),
           "n_occupied_voxels_128": int(len(np.unique(np.clip(np.floor((surf + 1) * 64), 0, 127), axis=0)))}
    sets = {"near_uniform": (uni, cfg.n_near_uniform, (0.005, 0.05), 0.25),
            "near_curvature": (cur, cfg.n_near_curvature, (0.001, 0.003, 0.006, 0.01, 0.02, 0.04), None)}
    for name, (base, n, sig, clip) in sets.items():
        row[f"sdf_{name}_points"], row[f"sdf_{name}_values"] = near_samples(shape, base, n, sig, rng, clip)
    space = rng.uniform(-1.05, 1.05, size=(cfg.n_space, 3))
    row["sdf_space_points"], row["sdf_space_values"] = space.astype(np.float32), shape.sdf(space).astype(np.float16)
    if cfg.n_views:
        row["render_png"], row["render_cam2world"] = render_views(shape, cfg, rng)
        row["render_fov_deg"], row["render_resolution"] = cfg.fov_deg, cfg.render_resolution
    return row


def write_toy_shards(out: str | Path, n: int, per_file: int, seed: int = 0, cfg: ToyConfig = ToyConfig(),
                     kinds: tuple[str, ...] = KINDS) -> list[Path]:
    """Write ``n`` toy rows (kinds in turn) to ``out/toy-XXXXX.parquet``, ``per_file`` rows each."""
    paths = []
    for start in range(0, n, per_file):
        rows = [toy_row(kinds[i % len(kinds)], seed * 1_000_003 + i, cfg) for i in range(start, min(n, start + per_file))]
        tbl = schemas_io.to_table(rows, "samples")
        paths.append(schemas_io.write_table(tbl, Path(out) / f"toy-{start // per_file:05d}.parquet", "samples", "toy"))
    return paths


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", required=True)
    ap.add_argument("--n", type=int, default=64)
    ap.add_argument("--per-file", type=int, default=16)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--kinds", default=",".join(KINDS))
    ap.add_argument("--views", type=int, default=2)
    ap.add_argument("--render-res", type=int, default=64)
    a = ap.parse_args(argv)
    cfg = ToyConfig(n_views=a.views, render_resolution=a.render_res)
    paths = write_toy_shards(a.out, a.n, a.per_file, a.seed, cfg, tuple(a.kinds.split(",")))
    print(json.dumps({"shards": [str(p) for p in paths], "rows": a.n}))


if __name__ == "__main__":
    main()
