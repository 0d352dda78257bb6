"""Training data from samples shards: a PyTorch IterableDataset over Parquet row groups.

Reads shards only through ``schemas/`` (column names, version check, row decoding). Each
sample is a dict of tensors:

- ``surface``  (Ns, 7) float32: xyz (normalized frame), unit outward normal, flag
  (0 = area-uniform row, 1 = curvature-weighted row); half of each.
- ``token_points`` (T, 7) float32: one area-uniform surface row per occupied 128^3 voxel, a
  random order (any prefix is a uniform subsample of the occupied voxels); ``tokens`` (T, 3)
  float32 their voxel centres (the anchors); ``token_idx`` (T, 3) int64 the voxel indices.
- ``queries``  (M, 3) float32 and ``target`` (M,) float32: the training target
  ``clip(-sdf, -t, t) / t`` in [-1, 1], POSITIVE INSIDE (the shards store negative inside).
- ``image``    (4, S, S) float32 RGBA in [0, 1] and ``has_image`` () float32, when
  ``DataConfig.image_size > 0`` (zeros and 0 when the row has no renders).
"""

import io
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import torch
from torch.utils.data import IterableDataset, get_worker_info

from schemas import io as schemas_io
from schemas import samples as S
from schemas.version import SCHEMA_VERSION

from pipelines import voxel
from pipelines.config import DataConfig

_SDF_COLS = [c for name in S.SDF_SETS for c in S.sdf_columns(name)]
GEOMETRY_COLUMNS = ["uid", "center", "rotation", "n_surface_uniform", *S.SURFACE, *_SDF_COLS]
RENDER_COLUMNS = ["render_png", "render_cam2world"]


# ----------------------------------------------------------------------------- shard discovery
def list_shards(path: str | Path) -> list[Path]:
    """``*.parquet`` files of a shard folder or of a run output folder's ``samples/``."""
    path = Path(path)
    if path.is_file():
        return [path]
    for folder in (path, path / "samples"):
        files = sorted(folder.glob("*.parquet"))
        if files:
            return files
    raise FileNotFoundError(f"no samples shards (*.parquet) in {path} or {path / 'samples'}; "
                            "point --data at a `curate run` output folder or a folder of shards")


def check_version(path: Path) -> None:
    """Raise ValueError when a shard's schema major version differs from this package's."""
    found = schemas_io.read_metadata(path).get("schema_version", "0")
    if found.split(".")[0] != SCHEMA_VERSION.split(".")[0]:
        raise ValueError(f"{path}: schema version {found} is incompatible with {SCHEMA_VERSION}")


def iter_rows(path: str | Path, columns: list[str] | None = None):
    """Every row of every shard of ``path``, in order, as :func:`schemas.io.table_row` dicts."""
    for f in list_shards(path):
        check_version(f)
        pf = pq.ParquetFile(f)
        for g in range(pf.num_row_groups):
            tbl = pf.read_row_group(g, columns=columns)
            for i in range(tbl.num_rows):
                yield schemas_io.table_row(tbl, i)


# ----------------------------------------------------------------------------- per-row sampling
def sdf_target(sdf: np.ndarray, truncation: float) -> np.ndarray:
    """Shard SDF (negative inside, normalized units) -> target in [-1, 1], positive inside."""
    return (np.clip(-np.asarray(sdf, dtype=np.float32), -truncation, truncation) / truncation).astype(np.float32)


def _pick(n_avail: int, k: int, rng: np.random.Generator) -> np.ndarray:
    return rng.choice(n_avail, size=k, replace=n_avail < k)


def sample_surface(points: np.ndarray, normals: np.ndarray, n_uniform: int, n: int,
                   rng: np.random.Generator) -> np.ndarray:
    """(P, 3) points and normals, rows [0, n_uniform) uniform -> (n, 7) xyz, normal, flag."""
    n_uniform = min(int(n_uniform), len(points))
    n_curv_rows = len(points) - n_uniform
    k_curv = n // 2 if n_curv_rows > 0 else 0
    iu = _pick(n_uniform, n - k_curv, rng) if n_uniform else _pick(len(points), n - k_curv, rng)
    ic = n_uniform + _pick(n_curv_rows, k_curv, rng) if k_curv else np.zeros(0, np.int64)
    idx = np.concatenate([iu, ic])
    flag = np.concatenate([np.zeros(len(iu), np.float32), np.ones(len(ic), np.float32)])
    return np.concatenate([points[idx], normals[idx], flag[:, None]], axis=1).astype(np.float32)


def sample_token_points(points: np.ndarray, normals: np.ndarray, n_uniform: int, k: int,
                        rng: np.random.Generator) -> np.ndarray:
    """Token rows: one area-uniform surface row per occupied 128^3 voxel, random order -> (k, 7).

    Rows are xyz, normal, flag (0) like ``surface``; their voxels are distinct unless the
    shape occupies fewer than ``k`` voxels (then rows repeat). Any prefix is a uniform
    subsample of the occupied voxels, which the progressive token schedule relies on.
    """
    n_uniform = min(int(n_uniform), len(points)) or len(points)
    order = rng.permutation(n_uniform)
    idx = voxel.voxel_index(points[order])
    flat = (idx[:, 0] * voxel.RES + idx[:, 1]) * voxel.RES + idx[:, 2]
    _, first = np.unique(flat, return_index=True)               # one row per occupied voxel
    rows = order[first[rng.permutation(len(first))]]
    if len(rows) < k:
        rows = np.concatenate([rows, rows[rng.integers(0, len(rows), size=k - len(rows))]])
    rows = rows[:k]
    return np.concatenate([points[rows], normals[rows], np.zeros((k, 1), np.float32)], axis=1).astype(np.float32)


def sample_queries(arrs: dict, n: int, mix: tuple[float, ...], rng: np.random.Generator):
    """Draw ``n`` SDF samples mixed over the three sets -> ((n, 3) points, (n,) sdf, shard sign)."""
    counts = np.floor(np.asarray(mix, dtype=np.float64) / sum(mix) * n).astype(int)
    counts[-1] = n - counts[:-1].sum()
    pts, vals = [], []
    sets = [S.sdf_columns(name) for name in S.SDF_SETS]
    avail = [(p, v) for p, v in sets if len(arrs.get(v, ())) > 0]
    if not avail:
        raise ValueError("row has no SDF samples")
    for (p, v), k in zip(sets, counts):
        if k == 0:
            continue
        if len(arrs.get(v, ())) == 0:
            p, v = avail[-1]
        i = _pick(len(arrs[v]), int(k), rng)
        pts.append(arrs[p][i])
        vals.append(arrs[v][i])
    return np.concatenate(pts).astype(np.float32), np.concatenate(vals).astype(np.float32)


def decode_render(pngs: list | None, size: int, rng: np.random.Generator) -> tuple[np.ndarray, float]:
    """One random view of a row's PNG renders -> ((4, size, size) float32 RGBA in [0, 1], has_image)."""
    if not pngs:
        return np.zeros((4, size, size), np.float32), 0.0
    from PIL import Image

    img = Image.open(io.BytesIO(pngs[int(rng.integers(len(pngs)))])).convert("RGBA")
    if img.size != (size, size):
        img = img.resize((size, size), Image.BILINEAR)
    return (np.asarray(img, dtype=np.float32) / 255.0).transpose(2, 0, 1).copy(), 1.0


def make_sample(row: dict, cfg: DataConfig, rng: np.random.Generator) -> dict:
    """One training sample from a decoded row (see the module docstring for the keys)."""
    arrs = schemas_io.row_arrays(row)
    pts, nrm = arrs["surface_points"], arrs["surface_normals"]
    surface = sample_surface(pts, nrm, row["n_surface_uniform"], cfg.n_surface, rng)
    tok = sample_token_points(pts, nrm, row["n_surface_uniform"], cfg.n_tokens_max, rng)
    tok_idx = voxel.voxel_index(tok[:, :3])
    q, sdf = sample_queries(arrs, cfg.n_queries, cfg.query_mix, rng)
    out = {"surface": torch.from_numpy(surface),
           "token_points": torch.from_numpy(tok),
           "tokens": torch.from_numpy(voxel.voxel_centres(tok_idx)),
           "token_idx": torch.from_numpy(tok_idx),
           "queries": torch.from_numpy(q),
           "target": torch.from_numpy(sdf_target(sdf, cfg.truncation))}
    if cfg.image_size > 0:
        img, has = decode_render(row.get("render_png"), cfg.image_size, rng)
        out["image"], out["has_image"] = torch.from_numpy(img), torch.tensor(has)
    return out


# ----------------------------------------------------------------------------- dataset
def _consumer() -> tuple[int, int]:
    """(index, count) of this reader over distributed ranks x DataLoader workers."""
    rank, world = 0, 1
    if torch.distributed.is_available() and torch.distributed.is_initialized():
        rank, world = torch.distributed.get_rank(), torch.distributed.get_world_size()
    info = get_worker_info()
    wid, nw = (info.id, info.num_workers) if info is not None else (0, 1)
    return rank * nw + wid, world * nw


class ShardDataset(IterableDataset):
    """Endless (or ``epochs``-long) stream of samples over the row groups of ``path``'s shards.

    Every epoch shuffles the (file, row group) units with ``seed + epoch``; reader ``c`` of
    ``n`` (ranks x workers) takes units ``c::n``, or, with fewer units than readers, rows
    ``c::n`` of every unit. Samples pass through a shuffle buffer of ``cfg.shuffle_buffer``.
    """

    def __init__(self, path: str | Path, cfg: DataConfig, seed: int = 0, epochs: int | None = None):
        self.files = list_shards(path)
        for f in self.files:
            check_version(f)
        self.cfg, self.seed, self.epochs = cfg, seed, epochs
        self.units = [(f, g) for f in self.files for g in range(pq.ParquetFile(f).num_row_groups)]
        self.columns = GEOMETRY_COLUMNS + (RENDER_COLUMNS if cfg.image_size > 0 else [])

    def __iter__(self):
        c, n = _consumer()
        epoch = 0
        while self.epochs is None or epoch < self.epochs:
            rng = np.random.default_rng([self.seed, epoch, c])
            yield from self._shuffled(self._rows(epoch, c, n), rng)
            epoch += 1

    def _rows(self, epoch: int, c: int, n: int):
        order = np.random.default_rng([self.seed, epoch]).permutation(len(self.units))
        units = [self.units[i] for i in order]
        split_units = len(units) >= n
        counter = 0
        for k, (f, g) in enumerate(units):
            if split_units and k % n != c:
                continue
            tbl = pq.ParquetFile(f).read_row_group(g, columns=self.columns)
            for i in range(tbl.num_rows):
                counter += 1
                if split_units or (counter - 1) % n == c:
                    yield schemas_io.table_row(tbl, i)

    def _shuffled(self, rows, rng: np.random.Generator):
        """Buffer the (small) subsampled samples, not the (large) rows."""
        buf = []
        for row in rows:
            buf.append(make_sample(row, self.cfg, rng))
            if len(buf) >= self.cfg.shuffle_buffer:
                yield buf.pop(int(rng.integers(len(buf))))
        while buf:
            yield buf.pop(int(rng.integers(len(buf))))
