"""The console's HTTP server (stdlib): the page, status, live rows by Server-Sent Events, run logs, and the guarded commands."""
from __future__ import annotations

import hmac
import ipaddress
import json
import socket
import time
from http import HTTPStatus
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from importlib import resources
from pathlib import Path
from urllib.parse import parse_qs, urlsplit

from controller.console_view import PlatformDrawing, build_status, clean, rows_json

STREAM_HZ = 20.0  # batches per second to each page
STATUS_EVERY_S = 0.5
MAX_ROWS_PER_BATCH = 25  # more waiting than this (a slow page) -> evenly decimated, so the page never falls behind
MAX_LOG_ROWS = 30000
MAX_BODY_BYTES = 4096
PAGE_TYPES = {".html": "text/html; charset=utf-8", ".js": "text/javascript; charset=utf-8",
              ".css": "text/css; charset=utf-8", ".svg": "image/svg+xml"}
COMMANDS = {"/api/stop": "stop", "/api/stop-now": "stop_now"}


def is_loopback(address: str) -> bool:
    try:
        return ipaddress.ip_address(address).is_loopback
    except ValueError:
        return address == "localhost"


def is_wildcard(address: str) -> bool:
    try:
        return ipaddress.ip_address(address).is_unspecified
    except ValueError:
        return False


class ConsoleServer(ThreadingHTTPServer):
    """One console: its token, its own origin, the live feed, the job runner and the config's geometry."""

    daemon_threads = True

    def __init__(self, address: tuple[str, int], *, token: str, feed, runner, geometry, config_path: str, log_dir: Path):
        if ":" in address[0]:
            self.address_family = socket.AF_INET6
        super().__init__(address, ConsoleHandler)
        self.token = token
        self.feed, self.runner, self.geometry = feed, runner, geometry
        self.config_path, self.log_dir = config_path, log_dir
        self.listen = address[0]
        self.port = self.server_address[1]
        self.loopback = is_loopback(self.listen)
        self.wildcard = is_wildcard(self.listen)
        host = f"[{self.listen}]" if ":" in self.listen else self.listen
        self.own_hosts = {f"{host}:{self.port}"} | ({f"localhost:{self.port}"} if self.loopback else set())
        self.url = f"http://{host}:{self.port}/?token={token}"
        self.closing = False

    def server_close(self) -> None:
        self.closing = True
        super().server_close()


class ConsoleHandler(BaseHTTPRequestHandler):
    server: ConsoleServer
    protocol_version = "HTTP/1.1"

    def log_message(self, format, *args) -> None:  # noqa: A002 - the base class's name
        pass  # an access log line per poll would bury the console's own output

    # --- the checks --------------------------------------------------------------------------------

    def _host_ok(self) -> bool:
        """On a loopback address only the console's own Host names are served (a DNS-rebinding page is refused)."""
        if not self.server.loopback:
            return True
        return self.headers.get("Host", "") in self.server.own_hosts

    def _origin_ok(self) -> bool:
        """No Origin (a non-browser client) or exactly the console's own origin."""
        origin = self.headers.get("Origin")
        if origin is None:
            return True
        hosts = {self.headers.get("Host", "")} if self.server.wildcard else self.server.own_hosts
        return origin in {f"http://{h}" for h in hosts}

    def _token_ok(self, allow_query: bool) -> bool:
        given = ""
        auth = self.headers.get("Authorization", "")
        if auth.startswith("Bearer "):
            given = auth[len("Bearer "):].strip()
        elif allow_query:
            given = self.query.get("token", [""])[0]
        return bool(given) and hmac.compare_digest(given.encode(), self.server.token.encode())

    def _guard(self, *, write: bool, token_always: bool = False) -> bool:
        """403 for a foreign Host or Origin, 401 without the token where one is needed; True when the request may go on."""
        if not self._host_ok():
            self._send_json({"error": "unexpected Host header (open the URL the console printed)"}, HTTPStatus.FORBIDDEN)
            return False
        if write and not self._origin_ok():
            self._send_json({"error": "cross-origin request refused"}, HTTPStatus.FORBIDDEN)
            return False
        needs_token = write or token_always or not self.server.loopback
        if needs_token and not self._token_ok(allow_query=not write):
            self._send_json({"error": "missing or wrong token (Authorization: Bearer TOKEN)"}, HTTPStatus.UNAUTHORIZED)
            return False
        return True

    # --- responses ---------------------------------------------------------------------------------

    def _send(self, body: bytes, content_type: str, status: HTTPStatus = HTTPStatus.OK) -> None:
        self.send_response(status)
        self.send_header("Content-Type", content_type)
        self.send_header("Content-Length", str(len(body)))
        self.send_header("Cache-Control", "no-store")
        self.send_header("X-Content-Type-Options", "nosniff")
        self.send_header("X-Frame-Options", "DENY")
        self.send_header("Content-Security-Policy", "default-src 'self'; img-src 'self' data:; frame-ancestors 'none'")
        self.send_header("Referrer-Policy", "no-referrer")
        self.end_headers()
        self.wfile.write(body)

    def _send_json(self, obj, status: HTTPStatus = HTTPStatus.OK) -> None:
        self._send(json.dumps(obj).encode(), "application/json", status)

    # --- routes ------------------------------------------------------------------------------------

    def do_GET(self) -> None:  # noqa: N802 - http.server's name
        parts = urlsplit(self.path)
        self.query = parse_qs(parts.query)
        route = parts.path
        if route in ("/", "/index.html") or route.startswith("/static/"):
            if self._host_ok():
                self._page(route)
            else:
                self._guard(write=False)
            return
        readers = {"/api/status": self._status, "/api/meta": self._meta, "/api/rows": self._rows,
                   "/api/stream": self._stream, "/api/logs": self._logs}
        if route == "/api/log":
            if self._guard(write=False, token_always=True):
                self._log()
        elif route in readers:
            if self._guard(write=False):
                readers[route]()
        else:
            self._send_json({"error": f"no such path {route}"}, HTTPStatus.NOT_FOUND)

    def do_POST(self) -> None:  # noqa: N802
        parts = urlsplit(self.path)
        self.query = {}
        body = self._body()
        if body is None:
            return
        if parts.path not in COMMANDS and parts.path != "/api/start":
            self._send_json({"error": f"no such path {parts.path}"}, HTTPStatus.NOT_FOUND)
            return
        if not self._guard(write=True):
            return
        if parts.path == "/api/start":
            self._start(body)
        else:
            self._command(COMMANDS[parts.path])

    def do_OPTIONS(self) -> None:  # noqa: N802 - a CORS preflight: never granted
        self._send_json({"error": "cross-origin requests are not served"}, HTTPStatus.FORBIDDEN)

    def _body(self) -> dict | None:
        try:
            length = int(self.headers.get("Content-Length") or 0)
        except ValueError:
            length = -1
        if not 0 <= length <= MAX_BODY_BYTES:
            self._send_json({"error": f"Content-Length must be 0..{MAX_BODY_BYTES}"}, HTTPStatus.REQUEST_ENTITY_TOO_LARGE)
            return None
        raw = self.rfile.read(length) if length else b""
        try:
            body = json.loads(raw) if raw.strip() else {}
        except ValueError:
            body = None
        if not isinstance(body, dict):
            self._send_json({"error": "body must be a JSON object"}, HTTPStatus.BAD_REQUEST)
            return None
        return body

    def _page(self, route: str) -> None:
        name = "index.html" if route in ("/", "/index.html") else route[len("/static/"):]
        page = resources.files("controller") / "console_page"
        suffix = Path(name).suffix
        if "/" in name or name.startswith(".") or suffix not in PAGE_TYPES or not (page / name).is_file():
            self._send_json({"error": f"no such file {name}"}, HTTPStatus.NOT_FOUND)
            return
        self._send((page / name).read_bytes(), PAGE_TYPES[suffix])

    def _status(self) -> None:
        self._send_json(build_status(self.server.feed, self.server.runner, self.server.config_path))

    def _meta(self) -> None:
        self._send_json(meta(self.server))

    def _rows(self) -> None:
        """Polling: rows after ?since=N of job generation ?gen=G (a new job restarts the cursor at 0)."""
        try:
            since, gen = int(self.query.get("since", ["0"])[0]), int(self.query.get("gen", ["-1"])[0])
        except ValueError:
            self._send_json({"error": "since and gen must be whole numbers"}, HTTPStatus.BAD_REQUEST)
            return
        view, ring, generation = self.server.feed.snapshot()
        if gen != generation:
            since = 0
        self._send_json(batch(rows_owner(self.server.feed, view), ring, generation, since,
                              PlatformDrawing(self.server.geometry)))

    def _stream(self) -> None:
        """Server-Sent Events: 'meta' at each new job, 'rows' batches at STREAM_HZ, 'status' twice a second."""
        self.send_response(HTTPStatus.OK)
        self.send_header("Content-Type", "text/event-stream")
        self.send_header("Cache-Control", "no-store")
        self.send_header("Connection", "close")
        self.end_headers()
        self.close_connection = True
        drawing = PlatformDrawing(self.server.geometry)
        generation, cursor, next_status = None, 0, 0.0
        try:
            while not self.server.closing:
                view, ring, gen = self.server.feed.snapshot()
                if gen != generation:
                    generation, cursor = gen, 0
                    self._event("meta", meta(self.server))
                owner = rows_owner(self.server.feed, view)
                if owner is not None:
                    out = batch(owner, ring, gen, cursor, drawing)
                    cursor = out["seq"]
                    if out["rows"]:
                        self._event("rows", out)
                now = time.monotonic()
                if now >= next_status:
                    next_status = now + STATUS_EVERY_S
                    self._event("status", build_status(self.server.feed, self.server.runner, self.server.config_path))
                time.sleep(1.0 / STREAM_HZ)
        except (BrokenPipeError, ConnectionResetError, TimeoutError):
            pass

    def _event(self, name: str, data) -> None:
        self.wfile.write(f"event: {name}\ndata: {json.dumps(data)}\n\n".encode())
        self.wfile.flush()

    def _logs(self) -> None:
        self._send_json({"dir": str(self.server.log_dir.absolute()), "logs": recent_logs(self.server.log_dir)})

    def _log(self) -> None:
        from runlog.reader import LogError, read_log

        path = self.query.get("path", [""])[0]
        if not path:
            self._send_json({"error": "give ?path=LOG (a .arrows run log or a CSV export)"}, HTTPStatus.BAD_REQUEST)
            return
        try:
            self._send_json(log_payload(read_log(path), PlatformDrawing(self.server.geometry)))
        except (LogError, OSError) as exc:
            self._send_json({"error": str(exc)}, HTTPStatus.BAD_REQUEST)

    def _command(self, command: str) -> None:
        try:
            sent = self.server.feed.send(command)
        except OSError as exc:
            self._send_json({"error": f"the job did not take the command: {exc}"}, HTTPStatus.SERVICE_UNAVAILABLE)
            return
        if not sent:
            self._send_json({"error": "no job is running", "state": "NO_JOB"}, HTTPStatus.CONFLICT)
            return
        self._send_json({"sent": command}, HTTPStatus.ACCEPTED)

    def _start(self, body: dict) -> None:
        if body.get("confirm") != "start":
            self._send_json({"error": 'starting motion needs {"confirm": "start"} in the body'}, HTTPStatus.BAD_REQUEST)
            return
        view, _, _ = self.server.feed.snapshot()
        if view is not None or self.server.runner.running():
            self._send_json({"error": "a job of this config is already running"}, HTTPStatus.CONFLICT)
            return
        try:
            pid = self.server.runner.start()
        except (OSError, RuntimeError) as exc:
            self._send_json({"error": f"could not start the job: {exc}"}, HTTPStatus.INTERNAL_SERVER_ERROR)
            return
        self._send_json({"started": True, "pid": pid}, HTTPStatus.ACCEPTED)


def meta(server: ConsoleServer) -> dict:
    """The page's fixed facts: config, columns and value tables of the attached job, the geometry to draw."""
    view, _, generation = server.feed.snapshot()
    job = view.job if view is not None else {}
    return clean({"config": server.config_path, "generation": generation, "columns": job.get("columns", []),
                  "value_tables": job.get("value_tables", {}), "boards": job.get("boards", []),
                  "dt_s": job.get("dt_s"), "attached": view is not None, "geometry": PlatformDrawing(server.geometry).describe()})


def rows_owner(feed, view):
    """The job whose rows the ring holds: the attached one, else the one that ended last. Its final rows (a FAULT
    the scope triggers on) reach the ring just before the feed detaches it, often after the stream's last batch."""
    return view if view is not None else feed.last_view


def batch(view, ring, generation: int, since: int, drawing: PlatformDrawing) -> dict:
    """Rows after `since` (decimated to MAX_ROWS_PER_BATCH) and the drawing of the newest one."""
    if view is None or ring is None:
        return {"gen": generation, "seq": 0, "stride": 1, "rows": [], "drawing": None}
    rows, seq, stride = ring.since(since, MAX_ROWS_PER_BATCH)
    picture = drawing.of_row(rows[-1], view.index) if len(rows) else None
    return {"gen": generation, "seq": seq, "stride": stride, "rows": rows_json(rows), "drawing": picture}


def recent_logs(directory: Path, limit: int = 20) -> list[dict]:
    try:
        found = [p for p in directory.iterdir() if p.is_file() and p.suffix in (".arrows", ".csv")]
    except OSError:
        return []
    found.sort(key=lambda p: p.stat().st_mtime, reverse=True)
    return [{"path": str(p.absolute()), "name": p.name, "bytes": p.stat().st_size, "mtime": p.stat().st_mtime}
            for p in found[:limit]]


def log_payload(run_log, drawing: PlatformDrawing) -> dict:
    """A finished run log for the page's scrubber: its columns as rows (at most MAX_LOG_ROWS, evenly picked)."""
    import numpy as np

    from runlog.codes import value_tables  # a log older than its value tables has this software's codes

    columns = run_log.columns
    n = run_log.n_ticks
    stride = max(1, -(-n // MAX_LOG_ROWS))
    table = np.column_stack([run_log.data[c][::stride] for c in columns]) if n else np.zeros((0, len(columns)))
    index = {c: i for i, c in enumerate(columns)}
    poses = [drawing.of_row(row, index) for row in table[:: max(1, len(table) // 400)]] if len(table) else []
    return clean({"path": str(run_log.path), "columns": columns, "rows": rows_json(table), "stride": stride,
                  "n_ticks": n, "truncated": run_log.truncated, "rate_hz": run_log.metadata.get("rate_hz"),
                  "value_tables": run_log.metadata.get("value_tables") or value_tables(), "drawings": poses,
                  "drawing_stride": stride * max(1, len(table) // 400) if len(table) else 1})
