"""``curate card OUT``: the dataset card agrees with the ledger, the files on disk and the stored config."""

import re
import shlex

import pytest
import trimesh
import yaml

from curation.cli import main
from curation.engine.sink import read_ledger
from schemas.io import PACKAGE_VERSION
from schemas.version import SCHEMA_VERSION
from tests import meshes

SETS = ["sample.n_surface_uniform=1000", "sample.n_surface_curvature=1000", "sample.n_near_uniform=1000",
        "sample.n_near_curvature=1200", "sample.n_space=1000", "repair.resolution=64",
        "engine.stages=load,normalize,repair,sample"]


@pytest.fixture(scope="module")
def card(tmp_path_factory):
    d = tmp_path_factory.mktemp("card")
    src = d / "in"
    src.mkdir()
    trimesh.Trimesh(*meshes.icosphere(2), process=False).export(src / "sphere.obj")
    trimesh.Trimesh(*meshes.torus(), process=False).export(src / "torus.ply")
    (src / "junk.off").write_text("OFF\n3 1 0\n0 0 0\n")
    (src / "manifest.csv").write_text("uri,uid,license\nsphere.obj,sphere-1,CC0-1.0\ntorus.ply,torus-1,CC-BY-4.0\n"
                                      "junk.off,junk-1,\n")
    out = d / "out"
    args = ["run", "--input", str(src / "manifest.csv"), "--output", str(out), "--in-process"]
    for s in SETS:
        args += ["--set", s]
    assert main(args) == 0
    path = d / "CARD.md"
    assert main(["card", str(out), "--to", str(path)]) == 0
    return out, src, path.read_text()


def _section(text: str, title: str) -> str:
    return text.split(f"## {title}\n", 1)[1].split("\n## ", 1)[0]


def _table_rows(section: str) -> list[list[str]]:
    lines = [ln for ln in section.splitlines() if ln.startswith("| ")][2:]
    return [[c.strip() for c in ln.strip("|").split(" | ")] for ln in lines]


def test_counts_and_licenses_match_the_ledger(card):
    out, _, text = card
    rows = read_ledger(out).to_pylist()
    assert f"**{len(rows)} input objects**" in text
    assert f"**{sum(r['status'] == 'accepted' for r in rows)} accepted**" in text
    lic = {r[0]: (int(r[1]), int(r[2])) for r in _table_rows(_section(text, "Licenses"))}
    expect = {}
    for r in rows:
        k = r["license"] or "(unknown)"
        expect[k] = (expect.get(k, (0, 0))[0] + 1, expect.get(k, (0, 0))[1] + (r["status"] == "accepted"))
    assert lic == expect and lic["(unknown)"] == (1, 0)
    reasons = {r[1].strip("`"): int(r[2]) for r in _table_rows(_section(text, "Reasons"))}
    expect_reasons = {}
    for r in rows:
        expect_reasons[r["reason"] or "-"] = expect_reasons.get(r["reason"] or "-", 0) + 1
    assert reasons == expect_reasons and sum(reasons.values()) == len(rows)


def test_bytes_are_the_files_on_disk(card):
    out, _, text = card
    sizes = {r[0]: int(r[1]) for r in _table_rows(_section(text, "What came out"))}
    assert sizes["samples shards (`samples/`)"] == sum(p.stat().st_size for p in (out / "samples").glob("*"))
    assert sizes["the whole folder"] == sum(p.stat().st_size for p in out.rglob("*") if p.is_file())


def test_the_config_block_and_run_command_reproduce_the_fingerprint(card, capsys):
    out, src, text = card
    fp = (out / "fingerprint.txt").read_text().strip()
    assert f"config fingerprint: `{fp}`" in text
    block = re.search(r"```yaml\n(.*?)```", text, re.S).group(1)
    assert yaml.safe_load(block) == yaml.safe_load((out / "config.yaml").read_text())
    line = re.search(r"^curate run (.*)$", text, re.M).group(1)
    cmd = ["run", *shlex.split(line)]
    assert cmd[cmd.index("--input") + 1] == str(src / "manifest.csv") and cmd[cmd.index("--output") + 1] == str(out)
    capsys.readouterr()
    assert main(cmd) == 0, "the recorded command replays: a resume with nothing to do"
    assert "to run: 0" in capsys.readouterr().out
    assert main(["config", "--config", str(out / "config.yaml")]) == 0
    assert capsys.readouterr().out.startswith(f"# fingerprint: {fp}\n"), "the stored config resolves to the run's"
    assert "git `" in text and f"schema {SCHEMA_VERSION}, package {PACKAGE_VERSION}" in text


def test_a_folder_run_gets_its_folder_as_input(tmp_path):
    from curation.outputs.card import _run_command

    rows = [{"source_uri": str(tmp_path / "a" / "x.obj"), "uid": "f" * 64, "sha256": "f" * 64, "license": None},
            {"source_uri": str(tmp_path / "a" / "b" / "y.obj"), "uid": "e" * 64, "sha256": "e" * 64, "license": None}]
    assert _run_command(rows, tmp_path / "out") == [      # a folder without commands.log: rebuilt
        f"curate run --input {tmp_path / 'a'} --output {tmp_path / 'out'} --config {tmp_path / 'out' / 'config.yaml'}"]
