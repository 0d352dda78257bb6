"""VLM judge against the loopback fake endpoint: protocol, validation, retries, cache, concurrency."""

import dataclasses
import json
import time

import numpy as np
import pytest

from curation.errors import ConfigError, Reject
from curation.filters.vlm import PROMPT_VERSION, VlmConfig, VlmJudge, is_configured, parse_answer
from curation.render import encode_png, grid_image, orbit_cameras, render_views
from tests import meshes as M
from tests.vlm_server import MODEL, FakeVlmServer

GOOD = {"quality": 4, "primitive": False, "ground_plane": False, "noisy_scan": False, "fragmented": False,
        "object_class": "duck"}


@pytest.fixture(scope="module")
def server():
    with FakeVlmServer() as srv:
        yield srv


@pytest.fixture(autouse=True)
def _reset(server):
    server.mode, server.fail_first, server.answer, server.latency_s = "ok", 0, None, 0.0
    server.requests.clear()
    server.peak_in_flight = 0


@pytest.fixture(scope="module")
def grids():
    torus = M.torus(0.6, 0.25)
    img = render_views(torus[0], torus[1], orbit_cameras(4, distance=3.0), 40.0, 64)
    blank = np.full((128, 128, 3), 255, np.uint8)
    return grid_image(img, ["front", "right", "back", "left"]), encode_png(blank)


def _judge(server, **kw):
    kw = {"backoff_s": 0.01, "timeout_s": 2.0, "max_retries": 2, **kw}
    cfg = VlmConfig(base_url=server.url, **{"model": MODEL, **kw})
    judge = VlmJudge(cfg)
    judge.setup()
    return judge


def test_is_configured():
    assert not is_configured(VlmConfig())
    assert is_configured(VlmConfig(base_url="http://127.0.0.1:1/v1"))
    assert not is_configured(VlmConfig(base_url="http://127.0.0.1:1/v1", enabled=False))


def test_protocol_and_scores(server, grids):
    judge = _judge(server, api_key="sekret")
    s = judge.score(grids[0], "a" * 64)
    assert s["vlm_quality"] >= 3 and s["vlm_object_class"] == "thing" and s["vlm_cached"] is False
    assert s["vlm_model"] == MODEL and s["vlm_prompt_version"] == PROMPT_VERSION
    assert judge.decide(s) is None
    req = server.requests[-1]
    body = req["body"]
    assert body["model"] == MODEL and body["response_format"]["type"] == "json_schema"
    user = body["messages"][-1]["content"]
    assert user[1]["image_url"]["url"].startswith("data:image/png;base64,")
    assert req["headers"]["Authorization"] == "Bearer sekret"


def test_model_discovered_from_models_endpoint(server):
    judge = VlmJudge(VlmConfig(base_url=server.url))
    judge.setup()
    assert judge.model == MODEL


def test_empty_render_is_rejected_by_rules(server, grids):
    judge = _judge(server)
    s = judge.score(grids[1], "b" * 64)
    assert s["vlm_quality"] == 1
    assert judge.decide(s).code == "filter.vlm.fragmented"
    assert _judge(server, reject_fragmented=False).decide(s).code == "filter.vlm.low_quality"
    assert _judge(server, score_only=True).decide(s).code == "filter.vlm.fragmented"  # the stage keeps it (would_reject)


@pytest.mark.parametrize("flag", ["primitive", "ground_plane", "noisy_scan", "fragmented"])
def test_each_flag_has_its_code(server, grids, flag):
    server.answer = {**GOOD, flag: True}
    judge = _judge(server)
    assert judge.decide(judge.score(grids[0], flag * 8)).code == f"filter.vlm.{flag}"


def test_retries_then_success(server, grids):
    server.fail_first = 2
    s = _judge(server).score(grids[0], "c" * 64)
    assert s["vlm_attempts"] == 3 and len(server.requests) == 3


@pytest.mark.parametrize("mode", ["500", "malformed", "invalid", "timeout", "400"])
def test_endpoint_failures_raise_error_code(server, grids, mode):
    server.mode, server.delay_s = mode, 1.0
    judge = _judge(server, timeout_s=0.5, max_retries=1)
    with pytest.raises(Reject) as exc:
        judge.score(grids[0], "d" * 64)
    assert exc.value.code == "error.vlm_endpoint"
    assert len(server.requests) == (1 if mode == "400" else 2)


def test_unreachable_endpoint():
    judge = VlmJudge(VlmConfig(base_url="http://127.0.0.1:9/v1", model="m", backoff_s=0.01, max_retries=1,
                               timeout_s=1.0))
    judge.setup()
    with pytest.raises(Reject, match="error.vlm_endpoint"):
        judge.score(b"png", "e" * 64)


def test_cache_by_sha_prompt_and_model(server, grids, tmp_path):
    judge = _judge(server, cache_dir=str(tmp_path))
    first = judge.score(grids[0], "f" * 64)
    again = judge.score(grids[1], "f" * 64)            # same object id: the answer comes from the cache
    assert again["vlm_cached"] and again["vlm_quality"] == first["vlm_quality"] and len(server.requests) == 1
    files = list(tmp_path.glob("*.json"))
    assert len(files) == 1 and json.loads(files[0].read_text())["sha256"] == "f" * 64
    other = VlmJudge(dataclasses.replace(judge.cfg, model="other-model"))
    other.setup()
    assert other.score(grids[0], "f" * 64)["vlm_cached"] is False
    assert len(server.requests) == 2


def test_score_many_bounded_concurrency(server, grids):
    deadline = time.monotonic() + 5.0
    while server.in_flight and time.monotonic() < deadline:      # requests abandoned by earlier tests
        time.sleep(0.05)
    server.peak_in_flight = 0
    server.latency_s = 0.1
    # only this judge's requests count (its own model name): on a loaded machine a request abandoned by an earlier
    # test can still be in the server, or reach it late, and would be counted as a 4th in flight (seen in CI)
    server.count_model = "concurrency-probe"
    # a long timeout: on a loaded machine a 2 s timeout lets the client retry while the server still works on
    # the abandoned request, which would be a 4th in flight of its own
    try:
        judge = _judge(server, concurrency=3, timeout_s=30.0, model="concurrency-probe")
        out = judge.score_many([(grids[0], f"{i:064d}") for i in range(9)])
    finally:
        server.count_model = None
    assert all(isinstance(s, dict) for s in out)
    assert 2 <= server.peak_in_flight <= 3
    server.mode = "500"
    out = _judge(server, concurrency=2, max_retries=0).score_many([(grids[0], "1" * 64), (grids[0], "2" * 64)])
    assert all(isinstance(r, Reject) and r.code == "error.vlm_endpoint" for r in out)


def test_parse_answer_validation():
    assert parse_answer("```json\n" + json.dumps(GOOD) + "\n```")["object_class"] == "duck"
    for bad in ["[]", json.dumps({**GOOD, "quality": True}), json.dumps({**GOOD, "primitive": "no"}),
                json.dumps({k: v for k, v in GOOD.items() if k != "object_class"}), "not json"]:
        with pytest.raises(ValueError):
            parse_answer(bad)


def test_config_errors():
    with pytest.raises(ConfigError, match="base_url"):
        VlmJudge(VlmConfig(base_url="localhost:8000")).setup()
    with pytest.raises(ConfigError, match="prompt_version"):
        VlmJudge(VlmConfig(base_url="http://127.0.0.1:9/v1", model="m", prompt_version="v0")).setup()
    with pytest.raises(ConfigError, match="vlm.model"):
        VlmJudge(VlmConfig(base_url="http://127.0.0.1:9/v1", timeout_s=0.5)).setup()
