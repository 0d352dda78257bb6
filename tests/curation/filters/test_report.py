"""The calibration report runs end to end on a small generated folder."""

import trimesh

from curation.filters.report import main
from tests import meshes as M


def test_report_writes_a_table_and_renders(tmp_path):
    corpus = tmp_path / "corpus"
    corpus.mkdir()
    trimesh.Trimesh(*M.box(), process=False).export(corpus / "cube.stl")
    trimesh.Trimesh(*M.torus(), process=False).export(corpus / "torus.ply")
    (corpus / "broken.obj").write_text("l 1 2\n")
    out = tmp_path / "report.md"
    assert main(["--corpus", str(corpus), "--out", str(out), "--render-dir", str(tmp_path / "r"),
                 "--render", "torus.ply"]) == 0
    text = out.read_text()
    assert "| cube.stl | 12 | filter.geometry.primitive |" in text
    assert "| torus.ply |" in text and "| keep |" in text
    assert "broken.obj" in text and "| geometry |" in text
    assert (tmp_path / "r" / "torus.png").read_bytes()[:4] == b"\x89PNG"
