"""The file-system layer against a real S3 server on loopback (moto): remote inputs, companions under the byte
budget, errors that may pass (``error.storage``) against those that are final, and the sink's folder on a bucket."""

import json

import numpy as np
import pyarrow as pa
import pytest
import trimesh
from PIL import Image

from curation.config import load_config
from curation.engine.sink import check_complete, read_ledger, reconcile, write_block
from curation.engine.stages import LoadStage, Record
from curation.io import storage
from curation.io.inputs import discover_inputs
from curation.io.load import LoadConfig, load_mesh
from tests import meshes
from tests.s3server import FaultProxy, S3Server

pytest.importorskip("moto")
BUCKET = "unit"


@pytest.fixture(scope="module")
def s3():
    srv = S3Server().start()
    proxy = FaultProxy(srv.endpoint).start()
    srv.client().create_bucket(Bucket=BUCKET)
    yield srv, proxy
    proxy.stop()
    srv.stop()


@pytest.fixture()
def via_proxy(s3, monkeypatch):
    """This process's S3 clients talk to the fault proxy (and retry quickly)."""
    srv, proxy = s3
    for k, v in srv.env(proxy.endpoint).items():
        monkeypatch.setenv(k, v)
    monkeypatch.setattr(storage, "RETRY", storage.RetryPolicy(attempts=2, backoff_s=0.01))
    storage._filesystem.cache_clear()
    proxy.fail_keys = set()
    yield proxy
    proxy.fail_keys = set()
    storage._filesystem.cache_clear()


def _put(srv, key: str, data: bytes) -> str:
    srv.client().put_object(Bucket=BUCKET, Key=key, Body=data)
    return f"s3://{BUCKET}/{key}"


def _load(uri: str, **over) -> Record:
    cfg = load_config(None, [f"load.{k}={v}" for k, v in over.items()])
    return LoadStage(cfg)(Record(source_uri=uri))


def test_a_gltf_and_an_obj_load_from_a_bucket_with_their_companions(s3, via_proxy, tmp_path):
    srv, _ = s3
    box = trimesh.Trimesh(*meshes.box(), process=False)
    files = box.export(file_type="gltf")                      # model.gltf + its .bin buffer
    for name, data in files.items():
        _put(srv, f"assets/gltf/{name}", data)
    rec = _load(f"s3://{BUCKET}/assets/gltf/model.gltf")
    assert rec.is_pending and len(rec.faces) == 12, (rec.reason, rec.message)
    assert rec.sha256 == __import__("hashlib").sha256(files["model.gltf"]).hexdigest()
    rec = _load(f"s3://{BUCKET}/assets/gltf/model.gltf", max_bytes=len(files["model.gltf"]) + 10)
    assert rec.reason == "load.too_large"                     # the buffer's size was asked, not downloaded

    tm = trimesh.Trimesh(*meshes.box(), process=False)
    tm.visual = trimesh.visual.TextureVisuals(uv=np.random.default_rng(0).random((8, 2)),
                                              image=Image.new("RGB", (64, 64), (200, 40, 40)))
    d = tmp_path / "tex"
    d.mkdir()
    tm.export(d / "box.obj")
    for p in d.iterdir():
        _put(srv, f"assets/obj/{p.name}", p.read_bytes())
    fetched = storage.read_object(f"s3://{BUCKET}/assets/obj/box.obj", 1 << 30, {".obj"})
    asset, _ = load_mesh("unused", LoadConfig(), fetched)
    assert any(m.texture is not None for m in asset.materials) and "dropped" not in asset.info
    mtl = sum(p.stat().st_size for p in d.iterdir() if p.suffix == ".mtl")
    small = storage.read_object(f"s3://{BUCKET}/assets/obj/box.obj", fetched.size + mtl + 10, {".obj"})
    asset, _ = load_mesh("unused", LoadConfig(max_bytes=fetched.size + mtl + 10), small)
    assert any("over load.max_bytes" in x for x in asset.info["dropped"])   # the texture was not fetched


def test_missing_objects_and_escaping_uris_are_final_a_failing_get_is_retried_then_failed(s3, via_proxy):
    srv, proxy = s3
    assert _load(f"s3://{BUCKET}/nothing/here.obj").reason == "load.not_found"
    gltf = json.loads(trimesh.Trimesh(*meshes.box()).export(file_type="gltf")["model.gltf"])
    gltf["buffers"][0]["uri"] = "../../elsewhere/buffer.bin"
    assert _load(_put(srv, "assets/esc/a.gltf", json.dumps(gltf).encode())).reason == "load.external_uri"

    uri = _put(srv, "assets/flaky/box.stl", trimesh.Trimesh(*meshes.box()).export(file_type="stl"))
    proxy.fail_keys = {f"{BUCKET}/assets/flaky/box.stl"}
    before = proxy.faults
    rec = _load(uri)
    assert (rec.status, rec.reason) == ("failed", "error.storage"), rec.message
    assert proxy.faults - before >= 2 and "after 2 tries" in rec.message   # the SDK's retries, then ours
    proxy.fail_keys = set()
    assert _load(uri).is_pending


def test_a_companion_that_cannot_be_read_fails_the_object_it_does_not_reject_it(s3, via_proxy):
    srv, proxy = s3
    files = trimesh.Trimesh(*meshes.box(), process=False).export(file_type="gltf")
    for name, data in files.items():
        _put(srv, f"assets/flakybin/{name}", data)
    buffer = next(n for n in files if n.endswith(".bin"))
    proxy.fail_keys = {f"{BUCKET}/assets/flakybin/{buffer}"}
    rec = _load(f"s3://{BUCKET}/assets/flakybin/model.gltf")
    assert (rec.status, rec.reason) == ("failed", "error.storage"), (rec.reason, rec.message)


def test_inputs_of_a_bucket_folder_and_of_a_bucket_manifest(s3, via_proxy):
    srv, _ = s3
    stl = trimesh.Trimesh(*meshes.box()).export(file_type="stl")
    for key in ("in/a.stl", "in/sub/b.stl", "in/.hidden/c.stl", "in/notes.txt", "in/out/d.stl"):
        _put(srv, key, stl)
    notes = []
    items = discover_inputs(f"s3://{BUCKET}/in", exclude=f"s3://{BUCKET}/in/out", notes=notes)
    assert [i["uri"] for i in items] == [f"s3://{BUCKET}/in/a.stl", f"s3://{BUCKET}/in/sub/b.stl"]
    assert len(notes) == 3
    lines = [{"uri": "a.stl", "uid": "a"}, {"uri": "sub/../sub/b.stl"}, {"uri": "http://example.com/x.stl"},
             {"uri": "s3://other-bucket/y.stl"}]
    url = _put(srv, "in/manifest.jsonl", "\n".join(json.dumps(r) for r in lines).encode() + b"\n{oops")
    items = {i["uri"]: i for i in discover_inputs(url)}
    assert items[f"s3://{BUCKET}/in/a.stl"]["uid"] == "a" and f"s3://{BUCKET}/in/sub/b.stl" in items
    assert items["http://example.com/x.stl"]["reject"][0] == "load.unsupported_scheme"
    assert "reject" not in items["s3://other-bucket/y.stl"]
    assert items[f"{url}#L5"]["reject"][0] == "input.bad_manifest_row"


def test_the_sink_commits_to_a_bucket_and_reconcile_moves_an_orphan_shard(s3, via_proxy):
    srv, _ = s3
    out = f"s3://{BUCKET}/runs/sink"
    recs = []
    for i in range(3):
        r = Record(source_uri=f"s3://{BUCKET}/in/x{i}.stl", uid=f"x{i}", sha256="0" * 64)
        r.decide("load.corrupt", "test")
        recs.append(r)
    write_block(recs[:2], out, "f" * 16, keep_meshes=False)
    write_block(recs[2:], out, "f" * 16, keep_meshes=False)
    folder = storage.Folder(out)
    orphan = folder / "samples" / "part-orphan.parquet"       # a shard whose ledger part never got written
    folder.write_parquet(pa.table({"source_uri": ["s3://x"]}), orphan, "samples", "f" * 16)
    reconcile(out, "f" * 16)
    assert [p.name for p in folder.glob("samples")] == []
    assert [p.name for p in folder.glob("history/orphans")] == ["part-orphan.parquet"]
    assert len(folder.glob("ledger")) == 1 and folder.glob("ledger")[0].name.startswith("compact-")
    inputs = [{"uri": r.source_uri} for r in recs]
    check = check_complete(out, inputs)
    assert not (check["missing"] or check["duplicated"] or check["extra"]), check
    assert read_ledger(out).num_rows == 3


def test_curate_one_reads_an_object_from_a_bucket(s3, via_proxy):
    from curation.engine.driver import run_one

    srv, _ = s3
    uri = _put(srv, "assets/one/box.stl", trimesh.Trimesh(*meshes.box()).export(file_type="stl"))
    cheap = ["repair.enabled=false", "engine.stages=load,normalize,repair,sample", "sample.n_surface_uniform=100",
             "sample.n_surface_curvature=100", "sample.n_near_uniform=100", "sample.n_near_curvature=60",
             "sample.n_space=100", "sample.sdf_grid_resolution=16", "sample.check_sign=false"]
    rec = run_one(load_config(None, cheap), uri, isolate=False)
    assert rec.source_uri == uri and rec.status == "accepted" and rec.metrics["load.n_faces"] == 12, rec.message
