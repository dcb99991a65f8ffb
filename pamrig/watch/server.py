"""The watcher's web server: the standard library's ThreadingHTTPServer on 127.0.0.1.

One page (shipped in ``static/``, no CDN: it works offline) and a few JSON endpoints
(docs/cli.md): ``/api/state`` (what the page shows), ``/api/plot`` (the min/max
envelopes), ``/api/files`` (the run files of the watched folder) and
``/api/file?path=NAME`` (the summary of one of them; a path outside the folder is
refused). The server has no access control, so it binds the loopback address only
and answers only requests addressed to it (a ``Host`` header of another name is
refused: no DNS rebinding).
"""

from __future__ import annotations

import json
import sys
import threading
import webbrowser
from http import HTTPStatus
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from importlib import resources
from pathlib import Path
from urllib.parse import parse_qs, urlsplit

from ..runfile import RunFile, RunFileError, to_json
from .live import FILE_LOCK, Follower

LOOPBACK = "127.0.0.1"
LOOPBACK_NAMES = ("127.0.0.1", "localhost")
#: the page's files: URL path -> (file in static/, content type)
STATIC = {
    "/": ("index.html", "text/html; charset=utf-8"),
    "/index.html": ("index.html", "text/html; charset=utf-8"),
    "/watch.js": ("watch.js", "text/javascript; charset=utf-8"),
    "/watch.css": ("watch.css", "text/css; charset=utf-8"),
}


class BindRefused(ValueError):
    """The watcher serves the loopback address only."""


def loopback(host: str) -> str:
    """The address to bind for ``host``: 127.0.0.1 for 127.0.0.1 or localhost; anything else is refused."""
    if host in LOOPBACK_NAMES:
        return LOOPBACK
    raise BindRefused(f"--host {host}: the watcher serves 127.0.0.1 only (it has no access control); "
                      f"allowed: {', '.join(LOOPBACK_NAMES)}")


def inside(folder: Path, rel: str) -> Path | None:
    """``folder / rel`` if it stays inside ``folder`` (links resolved), else None."""
    if not rel or "\x00" in rel:
        return None
    base = folder.resolve()
    try:
        p = (base / rel).resolve()
    except (OSError, RuntimeError, ValueError):
        return None
    return p if p == base or base in p.parents else None


def _static_files() -> dict[str, bytes]:
    root = resources.files("pamrig.watch") / "static"
    return {name: (root / name).read_bytes() for name, _ in set(STATIC.values())}


class WatchServer(ThreadingHTTPServer):
    daemon_threads = True
    allow_reuse_address = False
    request_queue_size = 64     # a browser opens several connections at once

    def __init__(self, follower: Follower, port: int = 0, host: str = LOOPBACK):
        self.follower = follower
        self.static = _static_files()
        super().__init__((loopback(host), port), Handler)

    @property
    def url(self) -> str:
        return f"http://{LOOPBACK}:{self.server_port}/"


class Handler(BaseHTTPRequestHandler):
    server: WatchServer
    server_version = "pamrig-watch"
    protocol_version = "HTTP/1.1"

    def log_message(self, format, *args) -> None:  # quiet: stdout carries the URL only
        pass

    def _send(self, code: int, body: bytes, ctype: str = "application/json") -> None:
        self.send_response(code)
        self.send_header("Content-Type", ctype)
        self.send_header("Content-Length", str(len(body)))
        self.send_header("Cache-Control", "no-store")
        self.send_header("X-Content-Type-Options", "nosniff")
        self.end_headers()
        if self.command != "HEAD":
            self.wfile.write(body)

    def _error(self, code: int, message: str) -> None:
        self._send(code, json.dumps({"error": message}).encode())

    def _host_ok(self) -> bool:
        host = (self.headers.get("Host") or "").strip()
        name = host.rsplit(":", 1)[0] if not host.startswith("[") else host
        return name in LOOPBACK_NAMES

    def do_HEAD(self) -> None:
        self.do_GET()

    def do_GET(self) -> None:
        if not self._host_ok():
            return self._error(HTTPStatus.FORBIDDEN, "the watcher answers requests to 127.0.0.1 only")
        url = urlsplit(self.path)
        follower = self.server.follower
        if url.path in STATIC:
            name, ctype = STATIC[url.path]
            return self._send(HTTPStatus.OK, self.server.static[name], ctype)
        if url.path == "/api/state":
            return self._send(HTTPStatus.OK, follower.state_json())
        if url.path == "/api/plot":
            return self._send(HTTPStatus.OK, follower.plot_json())
        if url.path == "/api/files":
            return self._send(HTTPStatus.OK, to_json({"folder": str(follower.folder),
                                                      "files": follower.files()}).encode())
        if url.path == "/api/file":
            return self._file(parse_qs(url.query).get("path", [""])[0])
        return self._error(HTTPStatus.NOT_FOUND, f"no such page: {url.path}; the API: /api/state, /api/plot, "
                                                 f"/api/files, /api/file?path=NAME")

    def _file(self, rel: str) -> None:
        folder = self.server.follower.folder
        path = inside(folder, rel)
        if path is None:
            return self._error(HTTPStatus.FORBIDDEN, f"path {rel!r}: only files inside the watched folder "
                                                     f"{folder} are served")
        if not path.is_file():
            return self._error(HTTPStatus.NOT_FOUND, f"no file {rel!r} in {folder}")
        try:
            with FILE_LOCK, RunFile(path) as rf:
                summary = {"path": rel, "name": rf.name, "protocol": rf.protocol, "rig": rf.rig,
                           "backend": rf.backend, "status": rf.status, "started_utc": rf.started_utc,
                           "finished_utc": rf.finished_utc, "parameters": rf.parameters,
                           "samples": {n: rf.n_samples(n) for n in rf.signal_names},
                           "events": [{"t_s": e.t_s, "kind": e.kind, "detail": e.detail}
                                      for e in rf.events if e.kind != "valve"]}
        except (RunFileError, OSError) as exc:
            return self._error(HTTPStatus.UNPROCESSABLE_ENTITY, str(exc).splitlines()[0])
        self._send(HTTPStatus.OK, to_json(summary).encode())


def _exit_with_parent(server: WatchServer, follower: Follower, linger_s: float) -> None:
    """Stdin is a pipe from the process that started the watcher: at its end, linger, then stop."""
    try:
        while sys.stdin.buffer.read(4096):
            pass
    except (OSError, ValueError):
        pass
    if follower.ever_followed:
        threading.Event().wait(linger_s)
    server.shutdown()


def serve(target: Path, port: int = 0, *, host: str = LOOPBACK, open_browser: bool = True,
          since: float | None = None, exit_with_parent: float | None = None, poll_s: float = 0.5) -> None:
    """Serve the page of ``target`` (a run file or a folder) until Ctrl-C.

    The URL is the first line on stdout. ``since``: follow only runs started after this
    epoch time (the browser opens when the first appears). ``exit_with_parent``: stop that
    many seconds after stdin closes (the run that started the watcher has ended).
    """
    follower = Follower(target, since=since, poll_s=poll_s)
    server = WatchServer(follower, port, host)
    stop = threading.Event()
    print(server.url, flush=True)
    if exit_with_parent is not None:
        # started by a run, which reads the URL and then closes the pipe: the rest of stdout
        # (the browser's messages, say) goes nowhere rather than into a closed pipe
        import os
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        os.close(devnull)

    def browse() -> None:
        threading.Thread(target=webbrowser.open, args=(server.url,), daemon=True).start()

    if open_browser:
        if since is None:
            browse()
        else:
            follower.on_first_file = browse
    threading.Thread(target=follower.run, args=(stop,), name="follower", daemon=True).start()
    if exit_with_parent is not None:
        threading.Thread(target=_exit_with_parent, args=(server, follower, exit_with_parent),
                         name="parent", daemon=True).start()
    try:
        server.serve_forever(poll_interval=0.25)
    except KeyboardInterrupt:
        pass
    finally:
        stop.set()
        server.server_close()
