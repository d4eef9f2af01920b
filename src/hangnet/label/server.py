"""A small local web server (standard library only) for the labelling page and the viewer.

It binds to 127.0.0.1 and serves only requests that carry the session's
random token (in the URL's `token=` or an `X-Hangnet-Token` header), the way
Jupyter does, so other users of the machine can neither read the images nor
submit labels. A failing request answers with an HTTP error; it never stops
the server.
"""

from __future__ import annotations

import errno
import hmac
import json
import os
import secrets
import sys
import threading
import traceback
import webbrowser
from dataclasses import dataclass
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from importlib import resources
from urllib.parse import parse_qs, urlsplit

from hangnet.errors import HangnetError

STATIC = resources.files("hangnet.label") / "static"
TYPES = {".html": "text/html", ".css": "text/css", ".js": "text/javascript", ".png": "image/png"}
MAX_BODY = 64 * 1024


class HttpError(Exception):
    """A request the app refuses: the status code and a one-line reason."""

    def __init__(self, status: int, message: str):
        super().__init__(message)
        self.status = status


@dataclass(frozen=True)
class Request:
    method: str
    path: str
    query: dict[str, str]
    body: dict | None


@dataclass(frozen=True)
class Response:
    status: int
    content_type: str
    data: bytes

    @staticmethod
    def json(value, status: int = 200) -> Response:
        return Response(status, "application/json", json.dumps(value).encode())

    @staticmethod
    def png(data: bytes) -> Response:
        return Response(200, "image/png", data)


class App:
    """One page and its API. Subclasses set `page` and answer `api(request)`."""

    page = ""

    def handle(self, request: Request, token: str) -> Response:
        if request.path in ("/", "/index.html"):
            html = (STATIC / self.page).read_text(encoding="utf-8")
            return Response(200, "text/html", html.replace("__TOKEN__", token).encode())
        if request.path.startswith("/static/"):
            return self.static(request.path.removeprefix("/static/"))
        return self.api(request)

    def static(self, name: str) -> Response:
        suffix = os.path.splitext(name)[1]
        target = STATIC / name
        if "/" in name or suffix not in TYPES or not target.is_file():
            raise HttpError(404, f"no such file {name!r}")
        return Response(200, TYPES[suffix], target.read_bytes())

    def api(self, request: Request) -> Response:
        raise HttpError(404, f"no such page {request.path!r}")


def int_arg(value, name: str) -> int:
    """An integer from the query or body, or a 400 naming it."""
    try:
        return int(value)
    except (TypeError, ValueError):
        raise HttpError(400, f"{name} must be an integer") from None


class _Handler(BaseHTTPRequestHandler):
    app: App
    token: str
    server_version = "hangnet"
    protocol_version = "HTTP/1.1"

    def do_GET(self) -> None:  # noqa: N802 - the name http.server calls
        self._dispatch("GET")

    def do_POST(self) -> None:  # noqa: N802
        self._dispatch("POST")

    def log_message(self, format: str, *args) -> None:  # noqa: A002
        pass  # one line per image would bury the URL; errors are reported below

    def _dispatch(self, method: str) -> None:
        url = urlsplit(self.path)
        query = {name: values[-1] for name, values in parse_qs(url.query).items()}
        given = self.headers.get("X-Hangnet-Token") or query.get("token", "")
        if not hmac.compare_digest(given.encode(), self.token.encode()):
            message = "forbidden: open the URL (with its token) that hangnet printed\n"
            self._send(Response(403, "text/plain", message.encode()))
            return
        try:
            body = self._read_body() if method == "POST" else None
            response = self.app.handle(Request(method, url.path, query, body), self.token)
        except HttpError as exc:
            response = Response.json({"error": str(exc)}, exc.status)
        except Exception:  # noqa: BLE001 - a bug in one request must not end the session
            traceback.print_exc(file=sys.stderr)
            response = Response.json({"error": "internal error (see the server's output)"}, 500)
        self._send(response)

    def _read_body(self) -> dict:
        length = int_arg(self.headers.get("Content-Length", "0"), "Content-Length")
        if not 0 <= length <= MAX_BODY:
            raise HttpError(413, "request body too large")
        try:
            body = json.loads(self.rfile.read(length) or b"{}")
        except (ValueError, UnicodeDecodeError):
            raise HttpError(400, "the request body is not JSON") from None
        if not isinstance(body, dict):
            raise HttpError(400, "the request body must be a JSON object")
        return body

    def _send(self, response: Response) -> None:
        self.send_response(response.status)
        self.send_header("Content-Type", response.content_type)
        self.send_header("Content-Length", str(len(response.data)))
        self.send_header("Cache-Control", "no-store")
        self.send_header("X-Content-Type-Options", "nosniff")
        if response.status >= 400:
            # A refused request's body may be unread: never parse it as the next request.
            self.send_header("Connection", "close")
            self.close_connection = True
        self.end_headers()
        if self.command != "HEAD":
            self.wfile.write(response.data)


class Server:
    """`app` on 127.0.0.1:`port` (0 = a free port) behind a fresh session token."""

    def __init__(self, app: App | None, port: int = 0, host: str = "127.0.0.1"):
        if not 0 <= port <= 65535:
            raise HangnetError(f"--port must lie in 0-65535 (got {port}; 0 picks a free one)")
        self.token = secrets.token_urlsafe(18)
        handler = type("Handler", (_Handler,), {"app": app, "token": self.token})
        try:
            self.httpd = ThreadingHTTPServer((host, port), handler)
        except OSError as exc:
            if exc.errno == errno.EADDRINUSE:
                raise HangnetError(
                    f"port {port} is already in use: choose another --port, or leave it out "
                    "for a free one"
                ) from None
            raise HangnetError(f"cannot listen on {host}:{port}: {exc.strerror}") from None
        self.httpd.daemon_threads = True
        self.host, self.port = self.httpd.server_address[:2]

    def mount(self, app: App) -> None:
        """Serve `app` (a port can be claimed first, before the app opens any file)."""
        self.httpd.RequestHandlerClass.app = app

    @property
    def url(self) -> str:
        return f"http://{self.host}:{self.port}/?token={self.token}"

    def serve_forever(self) -> None:
        self.httpd.serve_forever(poll_interval=0.2)

    def run(self, echo, browser: bool) -> bool:
        """Print the URL, open a browser if asked, serve until Ctrl-C.

        Returns True when stopped by Ctrl-C; the socket is closed either way.
        """
        echo(f"open {self.url}")
        if browser:
            open_browser(self.url)
        try:
            self.serve_forever()
        except KeyboardInterrupt:
            return True
        finally:
            self.httpd.server_close()
        return False

    def start_in_thread(self) -> threading.Thread:
        thread = threading.Thread(target=self.serve_forever, daemon=True)
        thread.start()
        return thread

    def close(self) -> None:
        self.httpd.shutdown()
        self.httpd.server_close()


def open_browser(url: str) -> bool:
    """Open `url` in the desktop's browser; skipped on a headless machine."""
    headless = sys.platform.startswith("linux") and not (
        os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")
    )
    if headless:
        return False
    try:
        return webbrowser.open(url, new=2)
    except webbrowser.Error:
        return False
