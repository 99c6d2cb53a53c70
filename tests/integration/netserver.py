"""A real HTTP server on 127.0.0.1 serving recorded real data, with injectable faults and request counts."""

from __future__ import annotations

import collections
import threading
import time
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer


class DataServer:
    """``routes`` maps a path (GET or POST) to the bytes it serves; ``faults[path]`` is a list of
    one-shot misbehaviours consumed in order: "429:<seconds>", "500", "sleep:<seconds>",
    "truncate", "corrupt", or "body:<text>" (a different, complete body)."""

    def __init__(self, routes: dict[str, bytes]):
        self.routes = routes
        self.faults: dict[str, list[str]] = collections.defaultdict(list)
        self.requests: collections.Counter = collections.Counter()
        self.lock = threading.Lock()
        server = self

        class Handler(BaseHTTPRequestHandler):
            def log_message(self, *args):  # keep the test output clean
                pass

            def do_GET(self):
                server.handle(self)

            def do_POST(self):
                length = int(self.headers.get("Content-Length") or 0)
                self.rfile.read(length)
                server.handle(self)

        self.httpd = ThreadingHTTPServer(("127.0.0.1", 0), Handler)
        self.httpd.daemon_threads = True
        self.thread = threading.Thread(target=self.httpd.serve_forever, daemon=True)
        self.thread.start()

    @property
    def url(self) -> str:
        return f"http://127.0.0.1:{self.httpd.server_address[1]}"

    @property
    def total(self) -> int:
        return sum(self.requests.values())

    def handle(self, request: BaseHTTPRequestHandler) -> None:
        path = request.path.split("?")[0]
        with self.lock:
            self.requests[path] += 1
            fault = self.faults[path].pop(0) if self.faults[path] else None
        body = self.routes.get(path)
        if body is None:
            request.send_error(404)
            return
        if fault and fault.startswith("429"):
            request.send_response(429)
            request.send_header("Retry-After", fault.split(":")[1])
            request.send_header("Content-Length", "0")
            request.end_headers()
            return
        if fault == "500":
            request.send_error(500)
            return
        if fault and fault.startswith("sleep"):
            time.sleep(float(fault.split(":")[1]))
        if fault == "corrupt":
            body = b"\x89PNG\r\n\x1a\n" + bytes(range(256)) * 4
        if fault and fault.startswith("body:"):
            body = fault[5:].encode()
        request.send_response(200)
        request.send_header("Content-Length", str(len(body)))
        request.end_headers()
        try:
            request.wfile.write(body[: len(body) // 2] if fault == "truncate" else body)
            if fault == "truncate":
                request.close_connection = True
        except (BrokenPipeError, ConnectionResetError):
            pass

    def stop(self) -> None:
        self.httpd.shutdown()
        self.httpd.server_close()
