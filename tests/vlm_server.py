"""A loopback OpenAI-compatible chat-completions server with a deterministic fake judge, for tests.

``FakeVlmServer`` listens on 127.0.0.1 (port 0: the OS picks a free one) in a thread and
speaks the subset of the protocol ``curation.filters.vlm`` uses: ``GET /v1/models`` and
``POST /v1/chat/completions`` with an ``image_url`` PNG data URL. The fake judge looks at
the image: the fraction of non-white pixels (coverage) and how colourful they are.

- coverage < 2%: quality 1, fragmented (nothing to see)
- otherwise quality 2 + round(3 * min(1, 4 * coverage * colourfulness')), capped at 5,
  primitive when the covered pixels are almost all one grey level, object_class "thing".

``mode`` switches failure behaviour: ``"ok"``, ``"500"`` (every request fails with HTTP 500),
``"timeout"`` (sleeps ``delay_s`` before answering), ``"malformed"`` (content that is not
JSON), ``"invalid"`` (JSON with quality 9), ``"400"``. ``fail_first`` makes the first N chat
requests fail with 500 before ``mode`` applies. ``answer`` overrides the judge's answer.
The server records each request body and the peak number of requests in flight (with ``count_model``, of
the requests for that model only, so that a test's own requests are not mixed with ones abandoned earlier).

Run it by hand: ``python tests/vlm_server.py --port 8000`` then point ``vlm.base_url`` at
``http://127.0.0.1:8000/v1``.
"""

import argparse
import base64
import io
import json
import threading
import time
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer

import numpy as np
from PIL import Image

MODEL = "fake-judge-1"


def fake_judge(png: bytes) -> dict:
    """Deterministic answer from image statistics (see the module docstring)."""
    img = np.asarray(Image.open(io.BytesIO(png)).convert("RGB")).astype(np.float32)
    covered = (img < 250).any(-1)
    coverage = float(covered.mean())
    if coverage < 0.02:
        return {"quality": 1, "primitive": False, "ground_plane": False, "noisy_scan": False,
                "fragmented": True, "object_class": "nothing"}
    px = img[covered]
    chroma = float((px.max(1) - px.min(1)).mean() / 255.0)
    spread = float(px.mean(1).std() / 255.0)
    richness = min(1.0, 4.0 * coverage * (0.5 + 4.0 * chroma + 2.0 * spread))
    return {"quality": int(min(5, 2 + round(3 * richness))), "primitive": bool(chroma < 0.02 and spread < 0.06),
            "ground_plane": False, "noisy_scan": False, "fragmented": False, "object_class": "thing"}


class _Handler(BaseHTTPRequestHandler):
    server_version = "FakeVLM/1"
    _land = None            # POST: takes the request out of the in-flight count (once)

    def log_message(self, *args):  # keep test output quiet
        pass

    def _send(self, code: int, obj) -> None:
        data = (obj if isinstance(obj, str) else json.dumps(obj)).encode()
        # a request stops being in flight before its answer goes out: once the client has read it, it may send
        # the next one at once, and a handler thread descheduled between the write and the count would see 4
        if self._land is not None:
            self._land()
        self.send_response(code)
        self.send_header("Content-Type", "application/json")
        self.send_header("Content-Length", str(len(data)))
        self.end_headers()
        self.wfile.write(data)

    def do_GET(self):
        if self.path.rstrip("/").endswith("/models"):
            self._send(200, {"object": "list", "data": [{"id": MODEL, "object": "model"}]})
        else:
            self._send(404, {"error": "not found"})

    def do_POST(self):
        srv = self.server.fake
        body = json.loads(self.rfile.read(int(self.headers.get("Content-Length", 0))) or b"{}")
        if not self.path.rstrip("/").endswith("/chat/completions"):
            return self._send(404, {"error": "not found"})
        model = body.get("model")
        with srv.lock:
            srv.requests.append({"body": body, "headers": dict(self.headers)})
            srv.in_flight += 1
            srv.by_model[model] = srv.by_model.get(model, 0) + 1
            counted = srv.by_model[model] if srv.count_model is None or model == srv.count_model else 0
            srv.peak_in_flight = max(srv.peak_in_flight, srv.in_flight if srv.count_model is None else counted)
            n = len(srv.requests)
        landed = []

        def land():
            with srv.lock:
                if not landed:
                    landed.append(True)
                    srv.in_flight -= 1
                    srv.by_model[model] -= 1
        self._land = land
        try:
            self._answer(srv, body, n)
        finally:
            land()

    def _answer(self, srv, body, n):
        time.sleep(srv.latency_s)
        if n <= srv.fail_first or srv.mode == "500":
            return self._send(500, {"error": "internal error (fake)"})
        if srv.mode == "400":
            return self._send(400, {"error": "bad request (fake)"})
        if srv.mode == "timeout":
            time.sleep(srv.delay_s)
        png = _image_of(body)
        if png is None:
            return self._send(400, {"error": "no image_url in the user message"})
        answer = srv.answer or fake_judge(png)
        content = {"malformed": "Sure! The object looks like a duck.",
                   "invalid": json.dumps({**answer, "quality": 9})}.get(srv.mode, json.dumps(answer))
        self._send(200, {"id": f"chatcmpl-{n}", "object": "chat.completion", "model": body.get("model", MODEL),
                         "choices": [{"index": 0, "finish_reason": "stop",
                                      "message": {"role": "assistant", "content": content}}]})


def _image_of(body: dict) -> bytes | None:
    for msg in body.get("messages", []):
        content = msg.get("content")
        if isinstance(content, list):
            for part in content:
                if part.get("type") == "image_url":
                    url = part["image_url"]["url"]
                    return base64.b64decode(url.split(",", 1)[1])
    return None


class FakeVlmServer:
    """Context manager: a running fake endpoint; ``url`` is the ``base_url`` (ends in /v1)."""

    def __init__(self, port: int = 0, mode: str = "ok", latency_s: float = 0.0, delay_s: float = 2.0):
        self.mode, self.latency_s, self.delay_s = mode, latency_s, delay_s
        self.fail_first = 0
        self.answer = None
        self.requests = []
        self.in_flight = self.peak_in_flight = 0
        self.by_model = {}            # requests in flight per model name
        self.count_model = None       # set: peak_in_flight counts only the requests for this model (a test's own)
        self.lock = threading.Lock()
        self._httpd = ThreadingHTTPServer(("127.0.0.1", port), _Handler)
        self._httpd.daemon_threads = True
        self._httpd.fake = self
        self._thread = threading.Thread(target=self._httpd.serve_forever, kwargs={"poll_interval": 0.05}, daemon=True)

    @property
    def url(self) -> str:
        return f"http://127.0.0.1:{self._httpd.server_address[1]}/v1"

    def __enter__(self):
        self._thread.start()
        return self

    def __exit__(self, *exc):
        self._httpd.shutdown()
        self._httpd.server_close()
        self._thread.join(timeout=5)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--port", type=int, default=8000)
    ap.add_argument("--mode", default="ok")
    args = ap.parse_args()
    with FakeVlmServer(port=args.port, mode=args.mode) as srv:
        print(f"fake VLM endpoint at {srv.url} (Ctrl-C to stop)")
        try:
            while True:
                time.sleep(3600)
        except KeyboardInterrupt:
            pass


if __name__ == "__main__":
    main()
