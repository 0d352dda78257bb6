"""The geometric method's fitted weights: data shipped beside the model, read once on first use."""

import json
import subprocess
import sys

import numpy as np
import pytest

from curation.canon import canonicalize as cc
from curation.canon import features as cf
from curation.canon.training import fit_geometric


def test_shipped_weights_load_once_read_only():
    w_up, w_front = cc.geometric_weights()
    assert w_up.shape == (cf.UP_FEATURES,) and w_front.shape == (cf.FRONT_FEATURES,)
    assert w_up.dtype == np.float64 and not w_up.flags.writeable and not w_front.flags.writeable
    assert cc.geometric_weights()[0] is w_up                     # cached: one read per process
    meta = json.loads(cc.GEOMETRIC_WEIGHTS.read_text())
    assert meta["format"] == cc.GEOMETRIC_FORMAT and meta["fit"]["command"].startswith(
        "python -m curation.canon.training.fit_geometric")


def test_importing_the_canonicalizer_reads_no_weights():
    code = ("import curation, curation.config, curation.canon.canonicalize as cc; "
            "assert cc.geometric_weights.cache_info().currsize == 0; "
            "cc.make_canonicalizer(cc.CanonicalizeConfig(enabled=True, method='geometric')).setup(); "
            "assert cc.geometric_weights.cache_info().currsize == 1")
    subprocess.run([sys.executable, "-c", code], check=True)


def test_the_fitting_script_writes_what_the_canonicalizer_reads(tmp_path):
    w_up, w_fr = np.linspace(-1, 1, cf.UP_FEATURES) + 1e-4, np.linspace(2, -2, cf.FRONT_FEATURES)
    meta = fit_geometric.weights_record(w_up, w_fr, "python -m curation.canon.training.fit_geometric --seed 1",
                                        10, 4, {"up_val": 0.5})
    path = tmp_path / "w.json"
    path.write_text(json.dumps(meta))
    got_up, got_fr = cc.geometric_weights(path)
    assert np.array_equal(got_up, np.round(w_up, 3)) and np.array_equal(got_fr, np.round(w_fr, 3))


@pytest.mark.parametrize("edit, match", [
    ({"format": "other"}, "is not a canon-geometric-linear-v1"),
    ({"up_weights": [1.0, 2.0]}, "up_weights must be 12 finite numbers"),
    ({"front_weights": [float("nan")] * 8}, "front_weights must be 8 finite numbers"),
])
def test_a_broken_weights_file_is_an_error(tmp_path, edit, match):
    meta = {**json.loads(cc.GEOMETRIC_WEIGHTS.read_text()), **edit}
    path = tmp_path / "w.json"
    path.write_text(json.dumps(meta))
    with pytest.raises(ValueError, match=match):
        cc.geometric_weights(path)
    with pytest.raises(ValueError, match="cannot read"):
        cc.geometric_weights(tmp_path / "missing.json")
