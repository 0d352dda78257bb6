"""A real S3 server on loopback for the object-storage tests, and a faulty reverse proxy in front of it.

``S3Server`` is moto's server (``moto.server.ThreadedMotoServer``) on 127.0.0.1 and a free port: real
HTTP, real S3 protocol, the same client code (pyarrow's AWS SDK) as against AWS. ``FaultProxy`` is a
small threaded HTTP/1.1 reverse proxy on another loopback port that forwards every request to it,
counts the bytes of request and response bodies (what a run wrote and read), and answers chosen GETs
with a 500 or 503 S3 error instead of forwarding them.
"""

import http.client
import http.server
import itertools
import os
import socketserver
import threading
import urllib.parse

HOP = {"connection", "keep-alive", "proxy-connection", "transfer-encoding", "te", "trailer", "upgrade"}
CREDENTIALS = {"AWS_ACCESS_KEY_ID": "testing", "AWS_SECRET_ACCESS_KEY": "testing", "AWS_DEFAULT_REGION": "us-east-1",
               "AWS_EC2_METADATA_DISABLED": "true"}


class S3Server:
    """moto's S3 on loopback; ``env(endpoint)`` is what a client process needs to reach it."""

    def __init__(self):
        from moto.server import ThreadedMotoServer

        self._srv = ThreadedMotoServer(ip_address="127.0.0.1", port=0, verbose=False)

    def start(self) -> "S3Server":
        self._srv.start()
        host, port = self._srv.get_host_and_port()
        self.endpoint = f"http://{host}:{port}"
        return self

    def stop(self) -> None:
        self._srv.stop()

    def env(self, endpoint: str | None = None) -> dict:
        return {**CREDENTIALS, "AWS_ENDPOINT_URL": endpoint or self.endpoint}

    def client(self):
        import boto3

        return boto3.client("s3", endpoint_url=self.endpoint, aws_access_key_id="testing",
                            aws_secret_access_key="testing", region_name="us-east-1")


class FaultProxy:
    """Reverse proxy to ``upstream`` (``http://host:port``) on a free loopback port.

    ``fail_keys``: object paths (``bucket/key``) whose GETs get a 500 or 503 (alternating) while set;
    ``faults`` counts those answers. ``bytes_in`` / ``bytes_out``: request / response body bytes
    forwarded (PUT bodies are what a client wrote, GET bodies what it read), by method in ``by_method``.
    """

    def __init__(self, upstream: str):
        self.upstream = urllib.parse.urlsplit(upstream)
        self.fail_keys: set[str] = set()
        self.faults = 0
        self.fault_log: list[tuple[str, str | None]] = []
        self.bytes_in = self.bytes_out = 0
        self.by_method: dict[str, list[int]] = {}
        self._codes = itertools.cycle([500, 503])
        self._lock = threading.Lock()
        proxy = self

        class Handler(http.server.BaseHTTPRequestHandler):
            protocol_version = "HTTP/1.1"

            def log_message(self, *a):
                pass

            def _body(self) -> bytes:
                if self.headers.get("Transfer-Encoding", "").lower() == "chunked":
                    out = b""
                    while True:
                        size = int(self.rfile.readline().split(b";")[0].strip(), 16)
                        if size == 0:
                            while self.rfile.readline() not in (b"\r\n", b"\n", b""):
                                pass
                            return out
                        out += self.rfile.read(size)
                        self.rfile.readline()
                n = int(self.headers.get("Content-Length") or 0)
                return self.rfile.read(n) if n else b""

            def _handle(self):
                body = self._body()
                path = urllib.parse.unquote(urllib.parse.urlsplit(self.path).path).lstrip("/")
                if self.command == "GET" and path in proxy.fail_keys:
                    with proxy._lock:
                        proxy.faults += 1
                        proxy.fault_log.append((path, self.headers.get("Range")))
                        code = next(proxy._codes)
                    name = "InternalError" if code == 500 else "ServiceUnavailable"
                    msg = (f"<?xml version='1.0' encoding='UTF-8'?><Error><Code>{name}</Code><Message>injected "
                           f"fault</Message><Resource>/{path}</Resource></Error>").encode()
                    self.send_response(code)
                    self.send_header("Content-Type", "application/xml")
                    self.send_header("Content-Length", str(len(msg)))
                    self.end_headers()
                    self.wfile.write(msg)
                    return
                conn = http.client.HTTPConnection(proxy.upstream.hostname, proxy.upstream.port, timeout=60)
                headers = {k: v for k, v in self.headers.items() if k.lower() not in HOP}
                if body or self.command in ("PUT", "POST"):
                    headers["Content-Length"] = str(len(body))
                conn.request(self.command, self.path, body=body or None, headers=headers)
                resp = conn.getresponse()
                data = resp.read()
                conn.close()
                with proxy._lock:
                    proxy.bytes_in += len(body)
                    proxy.bytes_out += len(data)
                    m = proxy.by_method.setdefault(self.command, [0, 0, 0])
                    m[0] += 1
                    m[1] += len(body)
                    m[2] += len(data)
                self.send_response(resp.status, resp.reason)
                for k, v in resp.getheaders():
                    if k.lower() not in HOP and (k.lower() != "content-length" or self.command == "HEAD"):
                        self.send_header(k, v)
                if self.command != "HEAD":
                    self.send_header("Content-Length", str(len(data)))
                self.end_headers()
                if self.command != "HEAD":
                    self.wfile.write(data)

            do_GET = do_PUT = do_POST = do_DELETE = do_HEAD = _handle

        class Server(socketserver.ThreadingMixIn, http.server.HTTPServer):
            daemon_threads = True
            allow_reuse_address = True

        self._server = Server(("127.0.0.1", 0), Handler)
        self.endpoint = f"http://127.0.0.1:{self._server.server_address[1]}"
        self._thread = threading.Thread(target=self._server.serve_forever, daemon=True, name="s3-fault-proxy")

    def start(self) -> "FaultProxy":
        self._thread.start()
        return self

    def stop(self) -> None:
        self._server.shutdown()
        self._server.server_close()

    def reset_counts(self) -> None:
        with self._lock:
            self.bytes_in = self.bytes_out = self.faults = 0
            self.by_method, self.fault_log = {}, []


def upload_synth_corpus(s3, bucket: str, prefix: str, folder: str) -> list[str]:
    """Put a ``curate synth`` corpus into ``bucket/prefix`` with a manifest whose uris are relative names;
    returns the input URLs."""
    import json

    lines, urls = [], []
    with open(os.path.join(folder, "manifest.jsonl")) as fh:
        for line in fh:
            row = json.loads(line)
            name = os.path.basename(row["uri"])
            s3.upload_file(os.path.join(folder, name), bucket, f"{prefix}/{name}")
            lines.append(json.dumps({**row, "uri": name}))
            urls.append(f"s3://{bucket}/{prefix}/{name}")
    s3.put_object(Bucket=bucket, Key=f"{prefix}/manifest.jsonl", Body=("\n".join(lines) + "\n").encode())
    return urls
