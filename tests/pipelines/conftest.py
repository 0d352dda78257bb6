"""Fixtures: a tiny samples shard of analytic spheres written through ``schemas.io``."""

import numpy as np
import pytest

from schemas import io as schemas_io


def sphere_row(i: int, r: float, n_surf: int = 512, n_sdf: int = 1024, seed: int = 0, png: bytes | None = None) -> dict:
    """A samples row of a sphere of radius ``r`` at the origin: exact points, normals and SDF."""
    rng = np.random.default_rng(seed + i)
    d = rng.normal(size=(n_surf, 3))
    n = d / np.linalg.norm(d, axis=1, keepdims=True)
    row = {"uid": f"sphere-{i}", "sha256": f"{i:064x}", "source_uri": f"test://sphere/{i}", "config_fingerprint": "test",
           "center": [0.0, 0.0, 0.0], "scale": 1.0, "rotation": np.eye(3).reshape(-1).tolist(),
           "n_surface_uniform": n_surf // 2, "surface_points": (r * n).astype(np.float32),
           "surface_normals": n.astype(np.float16), "n_occupied_voxels_128": 0}
    for name, bound in (("near_uniform", r + 0.1), ("near_curvature", r + 0.05), ("space", 1.05)):
        p = rng.uniform(-bound, bound, size=(n_sdf, 3))
        row[f"sdf_{name}_points"] = p.astype(np.float32)
        row[f"sdf_{name}_values"] = (np.linalg.norm(p, axis=1) - r).astype(np.float16)
    if png is not None:
        row["render_png"], row["render_cam2world"] = [png], np.eye(4, dtype=np.float32)[None]
    return row


def disc_png(size: int = 32) -> bytes:
    import io

    from PIL import Image

    yy, xx = np.mgrid[0:size, 0:size]
    a = ((xx - size / 2) ** 2 + (yy - size / 2) ** 2 < (size / 3) ** 2).astype(np.uint8) * 255
    img = np.stack([a, a, a, a], axis=-1)
    buf = io.BytesIO()
    Image.fromarray(img, "RGBA").save(buf, format="PNG")
    return buf.getvalue()


@pytest.fixture(scope="session")
def sphere_shards(tmp_path_factory):
    """Two shard files, 4 spheres each (radii 0.3..0.9), row groups of 2, one PNG render per row."""
    out = tmp_path_factory.mktemp("shards")
    png = disc_png()
    for f in range(2):
        rows = [sphere_row(4 * f + i, 0.3 + 0.08 * (4 * f + i), png=png) for i in range(4)]
        schemas_io.write_table(schemas_io.to_table(rows, "samples"), out / f"part-{f}.parquet", "samples", "test",
                               row_group_size=2)
    return out
