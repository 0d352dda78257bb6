"""The dataloader reads shards written through ``schemas/``."""

import dataclasses

import numpy as np
import torch

from pipelines import voxel
from pipelines.config import DataConfig
from pipelines.data import ShardDataset, _consumer, sdf_target

CFG = DataConfig(n_surface=256, n_queries=300, n_tokens_max=64, image_size=32, shuffle_buffer=2)


def test_sample_shapes_and_target_sign(sphere_shards):
    s = next(iter(ShardDataset(sphere_shards, CFG, seed=0)))
    assert s["surface"].shape == (256, 7) and s["tokens"].shape == (64, 3) and s["token_idx"].dtype == torch.int64
    assert s["token_points"].shape == (64, 7) and s["token_points"][:, 6].sum() == 0
    assert len(np.unique(s["token_idx"].numpy(), axis=0)) == 64           # one token per occupied voxel
    assert s["queries"].shape == (300, 3) and s["target"].shape == (300,)
    assert s["image"].shape == (4, 32, 32) and float(s["has_image"]) == 1.0
    # half uniform (flag 0), half curvature (flag 1); normals unit
    assert s["surface"][:128, 6].sum() == 0 and s["surface"][128:, 6].min() == 1
    assert torch.allclose(s["surface"][:, 3:6].norm(dim=1), torch.ones(256), atol=1e-2)
    # target: positive inside, clipped to [-1, 1]
    r = s["surface"][:, :3].norm(dim=1).mean()
    inside = s["queries"].norm(dim=1) < r - 0.02
    outside = s["queries"].norm(dim=1) > r + 0.02
    assert torch.all(s["target"][inside] == 1.0) and torch.all(s["target"][outside] == -1.0)
    # tokens are voxel centres of the surface, the voxels of the token rows
    assert torch.allclose(s["tokens"], torch.from_numpy(voxel.voxel_centres(s["token_idx"].numpy())))
    assert torch.equal(voxel.snap_to_centres(s["token_points"][:, :3]), s["tokens"])
    assert torch.all((s["tokens"].norm(dim=1) - r).abs() < voxel.VOXEL)


def test_sdf_target_mapping():
    t = sdf_target(np.array([-0.5, -0.005, 0.0, 0.005, 0.5]), 0.01)
    np.testing.assert_allclose(t, [1.0, 0.5, 0.0, -0.5, -1.0])


def test_epoch_covers_every_row_once(sphere_shards):
    ds = ShardDataset(sphere_shards, dataclasses.replace(CFG, image_size=0), seed=3, epochs=1)
    radii = sorted(round(float(s["surface"][:, :3].norm(dim=1).mean()), 2) for s in ds)
    assert radii == [round(0.3 + 0.08 * i, 2) for i in range(8)]


def test_workers_split_rows_without_overlap(sphere_shards):
    ds = ShardDataset(sphere_shards, dataclasses.replace(CFG, image_size=0), seed=1, epochs=1)
    loader = torch.utils.data.DataLoader(ds, batch_size=None, num_workers=2)
    radii = sorted(round(float(s["surface"][:, :3].norm(dim=1).mean()), 2) for s in loader)
    assert len(radii) == 8 and len(set(radii)) == 8
    assert _consumer() == (0, 1)


def test_no_renders_gives_empty_image(tmp_path):
    from schemas import io as schemas_io

    from tests.pipelines.conftest import sphere_row

    schemas_io.write_table(schemas_io.to_table([sphere_row(0, 0.5)], "samples"), tmp_path / "a.parquet", "samples", "t")
    s = next(iter(ShardDataset(tmp_path, CFG)))
    assert float(s["has_image"]) == 0.0 and s["image"].abs().sum() == 0
