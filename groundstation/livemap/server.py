"""The live map's HTTP server: the page, the state API and the push stream (standard library).

Routes
------
``GET /``                        the page (needs the built map library, see :data:`BUILD_HINT`)
``GET /api/state``               the whole picture (:meth:`LiveState.snapshot`)
``GET /api/events?since=N``      the event log after sequence number N
``GET /api/evacuee/<r_id>``      one request's tuple and history
``GET /api/basemap``             the ground map's roads (GeoJSON)
``GET /api/stream``              Server-Sent Events: a delta every ``tick_s`` (drones every
                                 tick, evacuees and events when they change)
``POST /api/safe_zones/<id>/close|open``, ``POST /api/safe_zones``   operator actions
``POST /api/replay``             play / pause / speed / seek (a replay)

Secure by default: it binds to loopback; any other address needs a token (``--token``, or
one is generated) or mutual TLS with the fleet CA (``--mtls DIR``). With a token every API
call needs ``Authorization: Bearer TOKEN``, or the cookie the page gets when opened with
``?token=TOKEN``.
"""

from __future__ import annotations

import contextlib
import hmac
import ipaddress
import json
import logging
import mimetypes
import secrets
import ssl
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from http import HTTPStatus
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path
from typing import Any
from urllib.parse import parse_qs, unquote, urlsplit

from groundstation.livemap.state import LiveState
from missions.errors import AeroResQError, InputError

log = logging.getLogger(__name__)

STATIC_DIR = Path(__file__).with_name("static")
VENDOR_DIR = STATIC_DIR / "vendor"
WEB_DIR = Path(__file__).with_name("web")
BUILD_HINT = f"npm --prefix {WEB_DIR} ci && npm --prefix {WEB_DIR} run build"
COOKIE = "aeroresq_map_token"


class LiveMapError(AeroResQError):
    """The live map cannot be served (missing bundle, insecure bind, bad address)."""


def bundle_missing() -> str | None:
    """Why the page cannot load (the map library was not built into the package), or None."""
    need = [VENDOR_DIR / "leaflet.js", VENDOR_DIR / "leaflet.css"]
    missing = [str(p) for p in need if not p.is_file()]
    if missing:
        return f"the map library is not built ({', '.join(missing)} missing): run `{BUILD_HINT}`"
    return None


def parse_hostport(text: str) -> tuple[str, int]:
    """``HOST:PORT`` or ``PORT`` (loopback) -> (host, port)."""
    host, sep, port = text.rpartition(":")
    if not sep:
        host, port = "127.0.0.1", text
    try:
        p = int(port)
    except ValueError:
        raise InputError(f"--map {text!r}: expected HOST:PORT or PORT") from None
    if not 0 <= p <= 65535:
        raise InputError(f"--map {text!r}: port {p} out of range")
    return host.strip("[]") or "127.0.0.1", p


def is_loopback(host: str) -> bool:
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


@dataclass
class MapConfig:
    """How the map is served."""

    listen: str = "127.0.0.1:8080"
    token: str | None = None
    certs_dir: str | None = None  # mTLS with the fleet CA
    cert_name: str = "bs"
    tiles: str | None = None  # an online tile URL template, optional
    groundmap: str | None = None  # the artifact whose roads are the base map
    tick_s: float = 0.5  # push period (drones at 2 Hz)
    port_file: str | None = None


Action = Callable[[str, dict[str, Any], str], dict[str, Any]]


class LiveMapServer:
    """Serve ``state`` over HTTP on a daemon thread; :meth:`stop` ends it.

    ``actions`` maps ``close``/``open``/``add`` (safe zones) and ``replay`` to callables
    ``(target, body, who) -> reply``; missing ones answer 501.
    """

    def __init__(
        self,
        state: LiveState,
        cfg: MapConfig,
        *,
        actions: dict[str, Action] | None = None,
        basemap: Callable[[], dict[str, Any]] | None = None,
    ) -> None:
        self.state = state
        self.cfg = cfg
        self.actions = dict(actions or {})
        host, port = parse_hostport(cfg.listen)
        if not is_loopback(host) and not cfg.token and not cfg.certs_dir:
            # Off loopback a token is required: make one and say it.
            cfg.token = secrets.token_urlsafe(18)
        self.token = cfg.token
        self._basemap_fn = basemap
        self._basemap: bytes | None = None
        self._stop = threading.Event()
        handler = _make_handler(self)
        try:
            self.httpd = ThreadingHTTPServer((host, port), handler)
        except OSError as exc:
            raise LiveMapError(f"cannot listen on {host}:{port}: {exc}") from exc
        self.httpd.daemon_threads = True
        self.scheme = "http"
        if cfg.certs_dir:
            d = Path(cfg.certs_dir)
            ctx = ssl.SSLContext(ssl.PROTOCOL_TLS_SERVER)
            try:
                ctx.load_cert_chain(d / f"{cfg.cert_name}.pem", d / f"{cfg.cert_name}.key")
                ctx.load_verify_locations(d / "ca.pem")
            except (OSError, ssl.SSLError) as exc:
                raise LiveMapError(
                    f"mTLS certificates in {d} unusable ({exc}); create them with "
                    f"`aeroresq gs certs init --out {d} --drones {cfg.cert_name},operator`"
                ) from exc
            ctx.verify_mode = ssl.CERT_REQUIRED  # only holders of a fleet-CA certificate
            self.httpd.socket = ctx.wrap_socket(self.httpd.socket, server_side=True)
            self.scheme = "https"
        self.host, self.port = host, int(self.httpd.server_address[1])
        self._thread: threading.Thread | None = None

    @property
    def url(self) -> str:
        h = "127.0.0.1" if self.host in ("0.0.0.0", "") else self.host
        q = f"/?token={self.token}" if self.token else "/"
        return f"{self.scheme}://{h}:{self.port}{q}"

    def start(self) -> LiveMapServer:
        self._thread = threading.Thread(
            target=self.httpd.serve_forever, name="livemap-http", daemon=True
        )
        self._thread.start()
        if self.cfg.port_file:
            Path(self.cfg.port_file).write_text(f"{self.port}\n")
        why = bundle_missing()
        if why:
            log.warning("live map: %s", why)
        return self

    def stop(self) -> None:
        self._stop.set()
        self.httpd.shutdown()
        self.httpd.server_close()

    def basemap(self) -> bytes:
        if self._basemap is None:
            data = (
                self._basemap_fn()
                if self._basemap_fn
                else {"type": "FeatureCollection", "features": []}
            )
            self._basemap = json.dumps(data, separators=(",", ":")).encode()
        return self._basemap

    def authorized(self, headers: Any, query: dict[str, list[str]]) -> bool:
        if not self.token:
            return True
        given = ""
        auth = headers.get("Authorization", "")
        if auth.startswith("Bearer "):
            given = auth[7:]
        for part in headers.get("Cookie", "").split(";"):
            k, _, v = part.strip().partition("=")
            if k == COOKIE:
                given = given or v
        given = given or (query.get("token") or [""])[0]
        return hmac.compare_digest(given.encode(), self.token.encode())


def _make_handler(srv: LiveMapServer) -> type[BaseHTTPRequestHandler]:
    class Handler(BaseHTTPRequestHandler):
        server_version = "AeroResQ-LiveMap/1"
        protocol_version = "HTTP/1.1"

        def log_message(self, format: str, *args: Any) -> None:
            log.debug("%s " + format, self.address_string(), *args)

        # ---- helpers ------------------------------------------------------------------
        def _send(
            self,
            code: int,
            body: bytes,
            ctype: str = "application/json",
            extra: dict[str, str] | None = None,
        ) -> None:
            self.send_response(code)
            self.send_header("Content-Type", ctype)
            self.send_header("Content-Length", str(len(body)))
            self.send_header("Cache-Control", "no-store")
            self.send_header("X-Content-Type-Options", "nosniff")
            for k, v in (extra or {}).items():
                self.send_header(k, v)
            self.end_headers()
            self.wfile.write(body)

        def _json(self, code: int, obj: Any) -> None:
            self._send(code, json.dumps(obj, separators=(",", ":")).encode())

        def _error(self, code: int, message: str) -> None:
            self._json(code, {"error": message})

        def _split(self) -> tuple[str, dict[str, list[str]]]:
            u = urlsplit(self.path)
            return unquote(u.path), parse_qs(u.query)

        # ---- GET ----------------------------------------------------------------------
        def do_GET(self) -> None:
            path, q = self._split()
            if not srv.authorized(self.headers, q):
                self._error(HTTPStatus.UNAUTHORIZED, "this map needs its token (?token=...)")
                return
            with contextlib.suppress(BrokenPipeError, ConnectionResetError):
                self._get(path, q)

        def _get(self, path: str, q: dict[str, list[str]]) -> None:
            st = srv.state
            if path in ("/", "/index.html"):
                why = bundle_missing()
                if why:
                    self._send(
                        HTTPStatus.SERVICE_UNAVAILABLE,
                        f"AeroResQ live map: {why}\n".encode(),
                        "text/plain; charset=utf-8",
                    )
                    return
                extra = {}
                if srv.token:
                    extra["Set-Cookie"] = f"{COOKIE}={srv.token}; HttpOnly; SameSite=Strict; Path=/"
                self._send(
                    HTTPStatus.OK,
                    (STATIC_DIR / "index.html").read_bytes(),
                    "text/html; charset=utf-8",
                    extra,
                )
            elif path.startswith("/static/"):
                self._static(path[len("/static/") :])
            elif path == "/api/state":
                self._json(HTTPStatus.OK, st.snapshot())
            elif path == "/api/events":
                try:
                    since = int((q.get("since") or ["0"])[0])
                except ValueError:
                    self._error(HTTPStatus.BAD_REQUEST, "since must be an integer sequence number")
                    return
                self._json(HTTPStatus.OK, {"events": st.events_since(since)})
            elif path.startswith("/api/evacuee/"):
                d = st.evacuee_detail(path.rsplit("/", 1)[1])
                if d is None:
                    self._error(HTTPStatus.NOT_FOUND, "no such request")
                else:
                    self._json(HTTPStatus.OK, d)
            elif path == "/api/perimeter":
                f = st.perimeter_version((q.get("id") or [""])[0])
                if f is None:
                    self._error(HTTPStatus.NOT_FOUND, "no such perimeter version")
                else:
                    self._json(HTTPStatus.OK, f)
            elif path == "/api/basemap":
                self._send(HTTPStatus.OK, srv.basemap())
            elif path == "/api/config":
                self._json(
                    HTTPStatus.OK,
                    {
                        "tiles": srv.cfg.tiles,
                        "tick_s": srv.cfg.tick_s,
                        "actions": sorted(srv.actions),
                        "segments": st.segments(),
                    },
                )
            elif path == "/api/stream":
                self._stream(q)
            else:
                self._error(HTTPStatus.NOT_FOUND, f"no route {path}")

        def _static(self, rel: str) -> None:
            p = (STATIC_DIR / rel).resolve()
            if STATIC_DIR.resolve() not in p.parents or not p.is_file():
                self._error(HTTPStatus.NOT_FOUND, f"no file {rel}")
                return
            ctype = mimetypes.guess_type(p.name)[0] or "application/octet-stream"
            self._send(HTTPStatus.OK, p.read_bytes(), ctype)

        def _stream(self, q: dict[str, list[str]]) -> None:
            def qi(k: str) -> int:
                try:
                    return int((q.get(k) or ["0"])[0])
                except ValueError:
                    return 0

            rev, seq, meta, epoch = qi("rev"), qi("seq"), qi("meta"), qi("epoch")
            self.send_response(HTTPStatus.OK)
            self.send_header("Content-Type", "text/event-stream")
            self.send_header("Cache-Control", "no-store")
            self.send_header("Connection", "close")
            self.end_headers()
            self.close_connection = True
            try:
                while not srv._stop.is_set():
                    if srv.state.epoch != epoch:  # the picture restarted: send it all again
                        epoch, rev, seq, meta = srv.state.epoch, 0, 0, -1
                    msg = srv.state.delta(since_rev=rev, since_seq=seq, since_meta=meta)
                    rev, seq = msg["rev"], seq + len(msg["events"])
                    if "meta" in msg:
                        meta = msg["rev"]
                    msg["t_wall_ms"] = round(time.time() * 1e3, 1)  # the page's update latency
                    self.wfile.write(
                        b"data: " + json.dumps(msg, separators=(",", ":")).encode() + b"\n\n"
                    )
                    self.wfile.flush()
                    time.sleep(srv.cfg.tick_s)
            except (BrokenPipeError, ConnectionResetError, ssl.SSLError, OSError):
                return

        # ---- POST ---------------------------------------------------------------------
        def do_POST(self) -> None:
            path, q = self._split()
            if not srv.authorized(self.headers, q):
                self._error(HTTPStatus.UNAUTHORIZED, "this map needs its token")
                return
            try:
                n = int(self.headers.get("Content-Length") or 0)
                body = json.loads(self.rfile.read(n) or b"{}") if n else {}
                if not isinstance(body, dict):
                    raise ValueError("not a JSON object")
            except ValueError as exc:
                self._error(HTTPStatus.BAD_REQUEST, f"body must be a JSON object: {exc}")
                return
            who = str(body.get("who") or self.headers.get("X-Operator") or self.client_address[0])
            parts = [p for p in path.split("/") if p]
            if (
                parts[:2] == ["api", "safe_zones"]
                and len(parts) == 4
                and parts[3] in ("close", "open")
            ):
                name, target = parts[3], parts[2]
            elif parts == ["api", "safe_zones"]:
                name, target = "add", ""
            elif parts == ["api", "replay"]:
                name, target = "replay", ""
            else:
                self._error(HTTPStatus.NOT_FOUND, f"no action {path}")
                return
            fn = srv.actions.get(name)
            if fn is None:
                self._error(HTTPStatus.NOT_IMPLEMENTED, f"this map does not offer {name!r}")
                return
            try:
                reply = fn(target, body, who)
            except InputError as exc:
                self._error(HTTPStatus.BAD_REQUEST, str(exc))
                return
            except AeroResQError as exc:
                self._error(HTTPStatus.BAD_GATEWAY, str(exc))
                return
            self._json(HTTPStatus.OK, reply)

    return Handler
