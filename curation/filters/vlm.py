"""VLM judge: a labeled multi-view grid sent to an OpenAI-compatible chat-completions endpoint.

Protocol: ``POST {base_url}/chat/completions`` (``base_url`` ends in ``/v1`` as vLLM, SGLang
and LMDeploy serve it) with ``model``, a system and a user message whose content holds the
versioned prompt text and the grid as an ``image_url`` PNG data URL, ``temperature`` 0 and,
by default, ``response_format`` ``json_schema`` (all three servers constrain decoding with
it; ``json_object`` and ``none`` are there for servers that lack it). The answer must be
one JSON object: ``quality`` 1-5, ``primitive``, ``ground_plane``, ``noisy_scan``,
``fragmented`` (booleans) and ``object_class`` (a short noun). A malformed answer is
retried like a 5xx, a timeout or a refused connection, with exponential backoff; when
the retries run out, ``score`` raises ``Reject("error.vlm_endpoint")``, so the object is
``failed`` and retried on the next run, never rejected for an endpoint failure.

Answers are cached as one JSON file per (object sha256, prompt version, model) in
``cache_dir``. Requests through one ``VlmJudge`` are bounded by a semaphore of
``concurrency``; ``score_many`` fans a batch out over a thread pool of that size.
Only the standard library is used for HTTP. With no ``base_url`` the stage is skipped
(``is_configured``).
"""

import base64
import concurrent.futures
import dataclasses
import hashlib
import json
import os
import threading
import time
import urllib.error
import urllib.request

from curation import constants as C
from curation.errors import ConfigError, Reject

PROMPT_VERSION = "v1"

PROMPTS = {
    "v1": (
        "The image is a grid of renders of ONE 3D asset seen from several labeled viewpoints "
        "(shaded, textured where the asset has textures, on a white background). Judge it as training "
        "data for a 3D shape generator. Answer with one JSON object and nothing else, with keys:\n"
        '"quality": integer 1-5 (1 = broken or unrecognizable, 3 = usable, 5 = clean, detailed, well-formed object);\n'
        '"primitive": true if it is only a basic primitive (cube, sphere, cylinder, plane, simple box);\n'
        '"ground_plane": true if the object stands on a ground plane, floor or base slab that is not part of it;\n'
        '"noisy_scan": true if it looks like a raw 3D scan (noisy, bumpy surface, holes, scan artifacts);\n'
        '"fragmented": true if it is broken into floating fragments, or is a scene of many separate objects;\n'
        '"object_class": a short English noun for what the object is (for example "chair", "duck", "unknown").'
    ),
}

SYSTEM_PROMPT = "You are a strict quality inspector for 3D assets. You answer only with JSON."

ANSWER_SCHEMA = {
    "type": "object",
    "properties": {
        "quality": {"type": "integer", "minimum": 1, "maximum": 5},
        "primitive": {"type": "boolean"}, "ground_plane": {"type": "boolean"},
        "noisy_scan": {"type": "boolean"}, "fragmented": {"type": "boolean"},
        "object_class": {"type": "string"},
    },
    "required": ["quality", "primitive", "ground_plane", "noisy_scan", "fragmented", "object_class"],
}

_FLAGS = ("primitive", "ground_plane", "noisy_scan", "fragmented")


@dataclasses.dataclass(frozen=True)
class VlmConfig:
    base_url: str = ""                # e.g. http://vlm-host:8000/v1 ; "" = the stage is skipped
    model: str = ""                   # served model name; "" = the first id of GET {base_url}/models
    api_key: str = ""                 # sent as "Authorization: Bearer ..." when set
    enabled: bool = True
    score_only: bool = False          # record the answers, never reject (calibration)
    concurrency: int = 8              # requests in flight per judge (one per stage actor)
    timeout_s: float = 60.0           # per request
    max_retries: int = 3              # extra attempts after the first, on 5xx/429/timeouts/malformed answers
    backoff_s: float = C.VLM_BACKOFF_BASE_S   # retry k waits backoff_s * 2**k seconds (capped at VLM_BACKOFF_MAX_S)
    prompt_version: str = PROMPT_VERSION
    cache_dir: str = ""               # "" = no cache
    response_format: str = "json_schema"   # "json_schema" | "json_object" | "none"
    max_tokens: int = 256
    min_quality: int = 3              # quality below this -> filter.vlm.low_quality
    reject_primitive: bool = True
    reject_ground_plane: bool = True
    reject_noisy_scan: bool = True
    reject_fragmented: bool = True


def is_configured(cfg: VlmConfig) -> bool:
    """True when the judge has an endpoint to talk to (else the funnel skips the stage)."""
    return bool(cfg.enabled and cfg.base_url)


class _Retryable(Exception):
    """A failure worth another attempt (5xx, 429, timeout, connection, malformed answer)."""


def parse_answer(content: str) -> dict:
    """Validate the model's reply text into the answer dict; raises ValueError when malformed."""
    text = content.strip()
    if text.startswith("```"):
        text = text.strip("`").removeprefix("json").strip()
    obj = json.loads(text)
    if not isinstance(obj, dict):
        raise ValueError("the answer is not a JSON object")
    q = obj.get("quality")
    if isinstance(q, bool) or not isinstance(q, int) or not 1 <= q <= 5:
        raise ValueError(f"quality must be an integer 1-5, got {q!r}")
    out = {"quality": q}
    for k in _FLAGS:
        if not isinstance(obj.get(k), bool):
            raise ValueError(f"{k} must be a boolean, got {obj.get(k)!r}")
        out[k] = obj[k]
    cls = obj.get("object_class")
    if not isinstance(cls, str) or not cls.strip():
        raise ValueError(f"object_class must be a non-empty string, got {cls!r}")
    out["object_class"] = cls.strip()[:64]
    return out


class VlmJudge:
    """Score renders with a VLM endpoint: ``setup()`` once, then ``score``/``score_many`` and ``decide``."""

    def __init__(self, cfg: VlmConfig):
        self.cfg = cfg
        self.model = cfg.model
        self._sem = None

    def setup(self) -> None:
        """Check the config, resolve the model name, open the semaphore. Raises ConfigError."""
        cfg = self.cfg
        if not cfg.base_url.startswith(("http://", "https://")):
            raise ConfigError(f"vlm.base_url must be an http(s) URL such as http://host:8000/v1, got {cfg.base_url!r}")
        if cfg.prompt_version not in PROMPTS:
            raise ConfigError(f"vlm.prompt_version {cfg.prompt_version!r} is unknown; known: {sorted(PROMPTS)}")
        if cfg.response_format not in ("json_schema", "json_object", "none"):
            raise ConfigError(f"vlm.response_format must be json_schema, json_object or none, got {cfg.response_format!r}")
        if cfg.concurrency < 1:
            raise ConfigError(f"vlm.concurrency must be at least 1, got {cfg.concurrency}")
        self._sem = threading.BoundedSemaphore(cfg.concurrency)
        if not self.model:
            self.model = self._first_model()

    def _first_model(self) -> str:
        try:
            data = json.loads(self._request("GET", "/models", None))
            return str(data["data"][0]["id"])
        except (OSError, ValueError, KeyError, IndexError, TypeError, _Retryable, Reject) as exc:
            raise ConfigError(f"vlm.model is empty and GET {self.cfg.base_url}/models gave no model ({exc}); "
                              f"set vlm.model to the served model name") from None

    # --- HTTP ------------------------------------------------------------------

    def _request(self, method: str, path: str, body: dict | None) -> str:
        headers = {"Content-Type": "application/json"}
        if self.cfg.api_key:
            headers["Authorization"] = f"Bearer {self.cfg.api_key}"
        data = json.dumps(body).encode() if body is not None else None
        req = urllib.request.Request(self.cfg.base_url.rstrip("/") + path, data=data, headers=headers, method=method)
        try:
            with urllib.request.urlopen(req, timeout=self.cfg.timeout_s) as resp:
                return resp.read().decode("utf-8")
        except urllib.error.HTTPError as exc:
            detail = exc.read()[:300].decode("utf-8", "replace")
            if exc.code == 429 or exc.code >= 500:
                raise _Retryable(f"HTTP {exc.code}: {detail}") from None
            raise Reject("error.vlm_endpoint", f"HTTP {exc.code}: {detail}") from None
        except (urllib.error.URLError, TimeoutError, ConnectionError, OSError) as exc:
            raise _Retryable(f"{type(exc).__name__}: {exc}") from None

    def request_body(self, grid_png: bytes) -> dict:
        """The chat-completions request for one grid image."""
        url = "data:image/png;base64," + base64.b64encode(grid_png).decode("ascii")
        body = {
            "model": self.model, "temperature": 0.0, "max_tokens": self.cfg.max_tokens,
            "messages": [
                {"role": "system", "content": SYSTEM_PROMPT},
                {"role": "user", "content": [{"type": "text", "text": PROMPTS[self.cfg.prompt_version]},
                                             {"type": "image_url", "image_url": {"url": url}}]},
            ],
        }
        if self.cfg.response_format == "json_schema":
            body["response_format"] = {"type": "json_schema",
                                       "json_schema": {"name": "asset_judgement", "schema": ANSWER_SCHEMA}}
        elif self.cfg.response_format == "json_object":
            body["response_format"] = {"type": "json_object"}
        return body

    def _ask_once(self, body: dict) -> dict:
        with self._sem:
            raw = self._request("POST", "/chat/completions", body)
        try:
            content = json.loads(raw)["choices"][0]["message"]["content"]
            return parse_answer(content or "")
        except (ValueError, KeyError, IndexError, TypeError) as exc:
            raise _Retryable(f"malformed answer: {exc}") from None

    def _ask(self, grid_png: bytes) -> tuple[dict, int]:
        body = self.request_body(grid_png)
        last = ""
        for attempt in range(self.cfg.max_retries + 1):
            if attempt:
                time.sleep(min(self.cfg.backoff_s * 2 ** (attempt - 1), C.VLM_BACKOFF_MAX_S))
            try:
                return self._ask_once(body), attempt + 1
            except _Retryable as exc:
                last = str(exc)
        raise Reject("error.vlm_endpoint", f"{self.cfg.max_retries + 1} attempts failed; last: {last}")

    # --- cache -------------------------------------------------------------------

    def _cache_path(self, sha256: str) -> str | None:
        if not self.cfg.cache_dir:
            return None
        key = hashlib.sha256(f"{sha256}|{self.cfg.prompt_version}|{self.model}".encode()).hexdigest()
        return os.path.join(self.cfg.cache_dir, f"{key}.json")

    def _cache_get(self, path: str | None) -> dict | None:
        if path is None or not os.path.isfile(path):
            return None
        try:
            with open(path) as fh:
                return parse_answer(json.dumps(json.load(fh)["answer"]))
        except (OSError, ValueError, KeyError, TypeError):
            return None                                        # a damaged entry is asked again

    def _cache_put(self, path: str | None, sha256: str, answer: dict) -> None:
        if path is None:
            return
        os.makedirs(self.cfg.cache_dir, exist_ok=True)
        tmp = f"{path}.{os.getpid()}.{threading.get_ident()}.tmp"
        with open(tmp, "w") as fh:
            json.dump({"sha256": sha256, "prompt_version": self.cfg.prompt_version, "model": self.model,
                       "answer": answer}, fh)
        os.replace(tmp, path)

    # --- score / decide ------------------------------------------------------------

    def score(self, grid_png: bytes, sha256: str) -> dict:
        """Judge one object's grid (PNG bytes). Returns vlm_* scores; raises Reject("error.vlm_endpoint")."""
        if self._sem is None:
            self.setup()
        path = self._cache_path(sha256)
        t0 = time.perf_counter()
        answer, attempts, cached = self._cache_get(path), 0, True
        if answer is None:
            answer, attempts = self._ask(grid_png)
            cached = False
            self._cache_put(path, sha256, answer)
        out = {f"vlm_{k}": v for k, v in answer.items()}
        out.update(vlm_model=self.model, vlm_prompt_version=self.cfg.prompt_version, vlm_cached=cached,
                   vlm_attempts=attempts, vlm_seconds=time.perf_counter() - t0)
        return out

    def score_many(self, items: list[tuple[bytes, str]]) -> list:
        """Score (grid_png, sha256) pairs on a thread pool; each entry is a scores dict or the Reject raised."""
        if self._sem is None:
            self.setup()

        def one(item):
            try:
                return self.score(*item)
            except Reject as exc:
                return exc
        with concurrent.futures.ThreadPoolExecutor(max_workers=self.cfg.concurrency) as pool:
            return list(pool.map(one, items))

    def decide(self, scores: dict) -> Reject | None:
        """The first failing rule (flags first, then quality) as a Reject; None if all pass.

        Score-only mode is the stage's business: it records the verdict as ``vlm.would_reject``.
        """
        cfg = self.cfg
        for flag, on in (("primitive", cfg.reject_primitive), ("ground_plane", cfg.reject_ground_plane),
                         ("noisy_scan", cfg.reject_noisy_scan), ("fragmented", cfg.reject_fragmented)):
            if on and scores.get(f"vlm_{flag}"):
                return Reject(f"filter.vlm.{flag}", f"the VLM answered {flag}=true "
                              f"(class {scores.get('vlm_object_class')!r})", metrics=scores)
        if scores["vlm_quality"] < cfg.min_quality:
            return Reject("filter.vlm.low_quality", f"quality {scores['vlm_quality']} < {cfg.min_quality}",
                          metrics=scores)
        return None
