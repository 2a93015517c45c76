"""`animz view`: a local HTTP server (stdlib) and one WebGL page to play, scrub and inspect an
.animz file. The answers come from pipeline.viewer_data; the page is pipeline/viewer_static/."""
from __future__ import annotations

import os
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from urllib.parse import parse_qs, urlsplit

from pipeline.viewer_data import BINARY, ArchiveView, HTTPError, json_answer
from stages.errors import AnimzError, FrameNotFoundError, InputError

__all__ = ["ArchiveView", "ViewerServer"]

STATIC = os.path.join(os.path.dirname(os.path.abspath(__file__)), "viewer_static")
CONTENT_TYPES = {".html": "text/html; charset=utf-8", ".js": "text/javascript; charset=utf-8",
                 ".css": "text/css; charset=utf-8", ".png": "image/png"}

ROUTES = {
    "/api/info": lambda view, q: json_answer(view.info),
    "/api/frame": lambda view, q: view.frame(q, play=q.get("play") == ["1"]),
    "/api/topology": ArchiveView.topology,
    "/api/segments": ArchiveView.segments,
    "/api/error": ArchiveView.error,
    "/api/stats": ArchiveView.stats,
    "/api/static-mesh": ArchiveView.static_mesh,
    "/api/transform": ArchiveView.transform,
}


class Handler(BaseHTTPRequestHandler):
    protocol_version = "HTTP/1.1"  # keep-alive: playback makes many small requests

    def log_message(self, *args):  # a request log would drown the URL line
        pass

    def do_GET(self):
        url = urlsplit(self.path)
        try:
            route = ROUTES.get(url.path)
            if route is not None:
                body, ctype, headers = route(self.server.view, parse_qs(url.query, keep_blank_values=True))
            else:
                body, ctype, headers = self._static(url.path)
            self._send(200, body, ctype, headers)
        except HTTPError as exc:
            self._send(exc.status, json_answer({"error": str(exc)})[0], "application/json", {})
        except FrameNotFoundError as exc:
            self._send(404, json_answer({"error": str(exc)})[0], "application/json", {})
        except AnimzError as exc:  # e.g. a damaged chunk: say so, keep serving the others
            self._send(500, json_answer({"error": str(exc)})[0], "application/json", {})
        except (BrokenPipeError, ConnectionResetError):
            pass
        except Exception as exc:  # a bug: one line to the page, the server keeps serving
            self._send(500, json_answer({"error": f"internal error: {type(exc).__name__}: {exc}"})[0],
                       "application/json", {})

    def _static(self, path: str) -> tuple:
        name = "index.html" if path == "/" else path[len("/static/"):] if path.startswith("/static/") else None
        full = os.path.normpath(os.path.join(STATIC, name)) if name else None
        if full is None or not full.startswith(STATIC + os.sep) or not os.path.isfile(full):
            raise HTTPError(404, f"no such page: {path}")
        with open(full, "rb") as fh:
            return fh.read(), CONTENT_TYPES.get(os.path.splitext(full)[1], BINARY), {}

    def _send(self, status: int, body, ctype: str, headers: dict):
        self.send_response(status)
        self.send_header("Content-Type", ctype)
        self.send_header("Content-Length", str(len(body) if isinstance(body, bytes) else body.nbytes))
        self.send_header("Cache-Control", "no-store")
        for key, value in headers.items():
            self.send_header(key, value)
        self.end_headers()
        self.wfile.write(body)


class ViewerServer(ThreadingHTTPServer):
    daemon_threads = True

    def __init__(self, view: ArchiveView, host: str = "127.0.0.1", port: int = 0):
        self.view = view
        try:
            super().__init__((host, port), Handler)
        except OSError as exc:
            raise InputError(f"cannot listen on {host}:{port} ({exc.strerror or exc})") from None

    @property
    def url(self) -> str:
        host, port = self.server_address[:2]
        return f"http://{host}:{port}/"
