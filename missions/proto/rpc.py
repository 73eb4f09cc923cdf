"""Channels and servers of the fleet protocol: keepalives, mTLS, and input checks.

Every AeroResQ gRPC channel and server is made here, so keepalives (a dead
peer is noticed in seconds, not after a 2-hour TCP timeout) and mutual TLS
with the fleet CA are set in one place. Every server runs every call through
:class:`FleetInterceptor` first: the role table (:mod:`missions.proto.roles`,
under mTLS), the field bounds (:mod:`missions.proto.limits`), and load
shedding (``RESOURCE_EXHAUSTED`` with a retry hint instead of a queue that
outlives the callers' deadlines).

Fleet certificates (``aeroresq gs certs init``) are laid out as::

    DIR/ca.pem              the fleet CA certificate
    DIR/<name>.pem          a drone's (or the base station's) certificate
    DIR/<name>.key          its private key
"""

from __future__ import annotations

import logging
import math
import os
import threading
import time
from collections.abc import Callable, Iterable, Mapping, Sequence
from concurrent import futures
from dataclasses import dataclass
from pathlib import Path
from typing import Any, NoReturn

import grpc

from missions.errors import AeroResQError, MissingDataError
from missions.proto import aeroresq_pb2 as pb
from missions.proto.limits import check_message
from missions.proto.roles import Caller, caller_from_pem, check_call

log = logging.getLogger(__name__)

# Keepalive: ping every 10 s, give up 5 s after an unanswered ping. Servers
# must allow pings that often or they answer GOAWAY "too_many_pings".
KEEPALIVE_TIME_MS = 10_000
KEEPALIVE_TIMEOUT_MS = 5_000

CHANNEL_OPTIONS: list[tuple[str, Any]] = [
    ("grpc.keepalive_time_ms", KEEPALIVE_TIME_MS),
    ("grpc.keepalive_timeout_ms", KEEPALIVE_TIMEOUT_MS),
    ("grpc.keepalive_permit_without_calls", 1),
    ("grpc.http2.max_pings_without_data", 0),
    ("grpc.max_reconnect_backoff_ms", 2_000),
]
SERVER_OPTIONS: list[tuple[str, Any]] = [
    ("grpc.keepalive_time_ms", KEEPALIVE_TIME_MS),
    ("grpc.keepalive_timeout_ms", KEEPALIVE_TIMEOUT_MS),
    ("grpc.keepalive_permit_without_calls", 1),
    ("grpc.http2.min_ping_interval_without_data_ms", 5_000),
    ("grpc.http2.max_ping_strikes", 0),
    ("grpc.so_reuseport", 0),
]


def write_atomic_text(path: str | Path, text: str) -> None:
    """Replace ``path`` with ``text`` in one step (port and status files a launcher polls)."""
    tmp = f"{path}.tmp{os.getpid()}"
    with open(tmp, "w") as fh:
        fh.write(text)
    os.replace(tmp, path)


class RpcError(AeroResQError):
    """A fleet RPC could not be set up (bad address, certificates, port in use)."""


@dataclass(frozen=True)
class FleetTLS:
    """One party's mTLS material: the fleet CA plus its own certificate and key (PEM bytes)."""

    name: str
    ca_pem: bytes
    cert_pem: bytes
    key_pem: bytes

    @classmethod
    def load(cls, certs_dir: str | Path, name: str) -> FleetTLS:
        """Read ``DIR/ca.pem``, ``DIR/<name>.pem`` and ``DIR/<name>.key``."""
        d = Path(certs_dir)
        paths = {"ca": d / "ca.pem", "cert": d / f"{name}.pem", "key": d / f"{name}.key"}
        missing = [str(p) for p in paths.values() if not p.is_file()]
        if missing:
            raise MissingDataError(
                f"fleet certificate files missing for {name!r}: {', '.join(missing)} "
                f"(create them with `aeroresq gs certs init --out {d} --drones {name},...`)"
            )
        return cls(
            name=name,
            ca_pem=paths["ca"].read_bytes(),
            cert_pem=paths["cert"].read_bytes(),
            key_pem=paths["key"].read_bytes(),
        )

    def server_credentials(self) -> grpc.ServerCredentials:
        # require_client_auth: a peer without a certificate signed by the fleet CA is refused.
        return grpc.ssl_server_credentials(
            [(self.key_pem, self.cert_pem)], root_certificates=self.ca_pem, require_client_auth=True
        )

    def channel_credentials(self) -> grpc.ChannelCredentials:
        return grpc.ssl_channel_credentials(
            root_certificates=self.ca_pem, private_key=self.key_pem, certificate_chain=self.cert_pem
        )


def make_channel(target: str, *, tls: FleetTLS | None = None) -> grpc.Channel:
    """A channel to ``host:port`` with the fleet's keepalives, over mTLS when ``tls`` is given."""
    if ":" not in target:
        raise RpcError(f"gRPC target {target!r} must be host:port")
    if tls is None:
        return grpc.insecure_channel(target, options=CHANNEL_OPTIONS)
    return grpc.secure_channel(target, tls.channel_credentials(), options=CHANNEL_OPTIONS)


# Calls admitted but not finished, per worker thread, before new ones are shed.
IN_FLIGHT_PER_WORKER = 8
# The header gRPC clients' retry policies honour (and our own clients read): wait this long.
RETRY_PUSHBACK_KEY = "grpc-retry-pushback-ms"
# An admitted call that never ran (its client gave up while it queued) stops counting once a
# later call starts (the pool is FIFO), or once it has waited this long without starting.
ADMIT_FORGET_S = 2.0
HARD_CAP_MIN = 1024


# A shed call without a hint (the core's hard cap answered it) is retried after this long.
DEFAULT_RETRY_S = 0.5


def pushback_s(exc: grpc.RpcError) -> float | None:
    """The server's explicit retry hint (``grpc-retry-pushback-ms``) of a failed call, in seconds."""
    for key, value in getattr(exc, "trailing_metadata", lambda: None)() or ():
        if key == RETRY_PUSHBACK_KEY:
            try:
                return max(0.0, float(value) / 1e3)
            except ValueError:
                return None
    return None


def retry_after_s(exc: grpc.RpcError) -> float | None:
    """How long to wait before retrying a shed call (``RESOURCE_EXHAUSTED``); None: not shed.

    A client (the SD's outbox) retries a shed call after this rather than at once, and
    treats every other failure as before.
    """
    code = getattr(exc, "code", None)
    if code is None or code() is not grpc.StatusCode.RESOURCE_EXHAUSTED:
        return None
    hint = pushback_s(exc)
    return DEFAULT_RETRY_S if hint is None else hint


# Trailing metadata of a refusal whose handler stored nothing (the CD said "not taken").
NOT_TAKEN_KEY = "aeroresq-not-taken"


def abort_not_taken(context: grpc.ServicerContext, message: str) -> NoReturn:
    """Refuse a call with UNAVAILABLE, telling the client that nothing of it was kept."""
    context.set_trailing_metadata(((NOT_TAKEN_KEY, "1"),))
    abort_status(context, grpc.StatusCode.UNAVAILABLE, message)


def certainly_not_taken(exc: grpc.RpcError) -> bool:
    """True when a failed call surely left nothing at the server, so a resend elsewhere need
    not be checked against it: the server said so (:func:`abort_not_taken`), shed the call
    before it ran (``RESOURCE_EXHAUSTED``), or no connection was ever made. A timeout or a
    connection lost mid-call is not certain: the server may have acted on it."""
    code = getattr(exc, "code", lambda: None)()
    if code is grpc.StatusCode.RESOURCE_EXHAUSTED:
        return True
    for key, _ in getattr(exc, "trailing_metadata", lambda: None)() or ():
        if key == NOT_TAKEN_KEY:
            return True
    details = getattr(exc, "details", lambda: None)() or ""
    return code is grpc.StatusCode.UNAVAILABLE and "failed to connect" in details.lower()


def peer_caller(context: grpc.ServicerContext) -> Caller | None:
    """The caller named by its verified client certificate; None on a plaintext connection."""
    auth = context.auth_context()
    if auth.get("transport_security_type") != [b"ssl"]:
        return None
    pems = auth.get("x509_pem_cert")
    if not pems:
        return Caller(role="", id="")
    return caller_from_pem(pems[0])


class FleetInterceptor(grpc.ServerInterceptor):  # type: ignore[misc]
    """Role table, field bounds and load shedding in front of every unary handler.

    Refusals: ``PERMISSION_DENIED`` (role table; logged), ``INVALID_ARGUMENT``
    (a bound; the message names the field), ``RESOURCE_EXHAUSTED`` with a
    ``grpc-retry-pushback-ms`` trailer (more than ``max_in_flight`` calls admitted).
    """

    def __init__(self, *, max_in_flight: int, workers: int) -> None:
        self.max_in_flight = max_in_flight
        self.workers = max(1, workers)
        self._lock = threading.Lock()
        self._admitted: dict[int, float] = {}  # in admission order
        self._started: set[int] = set()
        self._next = 0
        self._service_s = 0.005  # running mean of a call's handler time
        self.shed = 0
        self.denied = 0

    def _admit(self) -> int | None:
        now = time.monotonic()
        with self._lock:
            if len(self._admitted) >= self.max_in_flight:
                stale = [
                    t
                    for t, t0 in self._admitted.items()
                    if t not in self._started and now - t0 > ADMIT_FORGET_S
                ]
                for tok in stale:
                    del self._admitted[tok]
            if len(self._admitted) >= self.max_in_flight:
                self.shed += 1
                return None
            self._next += 1
            self._admitted[self._next] = now
            return self._next

    def _start(self, token: int) -> None:
        """``token``'s handler runs: every call admitted before it left the (FIFO) pool queue
        too, so those that never started were dropped by gRPC (their caller gave up)."""
        with self._lock:
            for tok in list(self._admitted):
                if tok >= token:
                    break
                if tok not in self._started:
                    del self._admitted[tok]
            self._started.add(token)

    def _done(self, token: int, service_s: float) -> None:
        with self._lock:
            self._admitted.pop(token, None)
            self._started.discard(token)
            self._service_s += 0.05 * (service_s - self._service_s)

    def in_flight(self) -> int:
        """Calls admitted and not yet finished (or dropped by gRPC)."""
        with self._lock:
            return len(self._admitted)

    def retry_after_ms(self) -> int:
        """About how long the admitted calls take to drain (at least 50 ms, at most 5 s)."""
        with self._lock:
            drain_s = len(self._admitted) * self._service_s / self.workers
        return int(min(5000.0, max(50.0, 1e3 * drain_s)))

    def intercept_service(
        self, continuation: Callable[[Any], Any], handler_call_details: Any
    ) -> Any:
        handler = continuation(handler_call_details)
        if handler is None or handler.unary_unary is None:
            return handler
        method: str = handler_call_details.method
        inner = handler.unary_unary
        token = self._admit()

        def shed(request: Any, context: grpc.ServicerContext) -> Any:
            wait_ms = self.retry_after_ms()
            context.set_trailing_metadata(((RETRY_PUSHBACK_KEY, str(wait_ms)),))
            context.abort(
                grpc.StatusCode.RESOURCE_EXHAUSTED,
                f"overloaded: {self.max_in_flight} calls in progress; retry in {wait_ms} ms",
            )

        def guarded(request: Any, context: grpc.ServicerContext) -> Any:
            assert token is not None
            t0 = time.monotonic()
            self._start(token)
            try:
                caller = peer_caller(context)
                if caller is not None:
                    why = check_call(method, caller, request)
                    if why is not None:
                        with self._lock:
                            self.denied += 1
                        log.warning("refused %s from %s: %s", method, context.peer(), why)
                        abort_status(context, grpc.StatusCode.PERMISSION_DENIED, why)
                bad = check_message(request)
                if bad is not None:
                    abort_status(context, grpc.StatusCode.INVALID_ARGUMENT, bad)
                return inner(request, context)
            finally:
                self._done(token, time.monotonic() - t0)

        return grpc.unary_unary_rpc_method_handler(
            guarded if token is not None else shed,
            request_deserializer=handler.request_deserializer,
            response_serializer=handler.response_serializer,
        )


def make_server(*, max_workers: int = 8, max_in_flight: int | None = None) -> grpc.Server:
    """A thread-pool server with the fleet's keepalives and :class:`FleetInterceptor`.

    ``max_in_flight`` (default ``IN_FLIGHT_PER_WORKER * max_workers``) calls are admitted
    at once; more are answered ``RESOURCE_EXHAUSTED`` with a retry hint at once, rather
    than queued until their deadlines pass. Add ports with :func:`bind`.
    """
    limit = max_in_flight or IN_FLIGHT_PER_WORKER * max_workers
    interceptor = FleetInterceptor(max_in_flight=limit, workers=max_workers)
    server = grpc.server(
        futures.ThreadPoolExecutor(max_workers=max_workers),
        options=SERVER_OPTIONS,
        interceptors=[interceptor],
        # A hard cap the core enforces without a worker thread, far above the shedding point
        # (shed answers wait for a worker too): RESOURCE_EXHAUSTED without a hint.
        maximum_concurrent_rpcs=max(HARD_CAP_MIN, 16 * limit),
    )
    server.fleet_interceptor = interceptor
    return server


def bind(server: grpc.Server, address: str, *, tls: FleetTLS | None = None) -> int:
    """Add a listening port; returns the port actually bound (``host:0`` picks a free one)."""
    try:
        port = (
            server.add_secure_port(address, tls.server_credentials())
            if tls is not None
            else server.add_insecure_port(address)
        )
    except RuntimeError as exc:
        raise RpcError(f"cannot listen on {address}: {exc}") from exc
    if port == 0:
        raise RpcError(f"cannot listen on {address} (in use or not a local address)")
    return int(port)


# --------------------------------------------------------------------------------------------
# Input checks for servicers: bad input is INVALID_ARGUMENT with a message naming the field.


def abort_status(context: grpc.ServicerContext, code: grpc.StatusCode, message: str) -> NoReturn:
    context.abort(code, message)
    raise AssertionError("unreachable: context.abort raises")  # for type checkers


def abort_invalid(context: grpc.ServicerContext, field: str, problem: str) -> NoReturn:
    abort_status(context, grpc.StatusCode.INVALID_ARGUMENT, f"{field}: {problem}")


def require_text(context: grpc.ServicerContext, field: str, value: str) -> str:
    if not value.strip():
        abort_invalid(context, field, "must not be empty")
    return value


def require_latlon(
    context: grpc.ServicerContext,
    field: str,
    lat_deg: float,
    lon_deg: float,
    *,
    present: bool = True,
) -> tuple[float, float]:
    if not present:
        abort_invalid(context, field, "is required")
    if not (math.isfinite(lat_deg) and -90.0 <= lat_deg <= 90.0):
        abort_invalid(context, f"{field}.lat_deg", f"{lat_deg} is outside [-90, 90]")
    if not (math.isfinite(lon_deg) and -180.0 <= lon_deg <= 180.0):
        abort_invalid(context, f"{field}.lon_deg", f"{lon_deg} is outside [-180, 180]")
    if lat_deg == 0.0 and lon_deg == 0.0:
        abort_invalid(context, field, "is (0, 0): an unset position")
    return lat_deg, lon_deg


def require_time(context: grpc.ServicerContext, field: str, t_s: float) -> float:
    if not math.isfinite(t_s) or t_s <= 0.0:
        abort_invalid(context, field, f"{t_s} is not a positive epoch time")
    return t_s


def require_all(context: grpc.ServicerContext, field: str, values: Sequence[str]) -> list[str]:
    out = list(values)
    for i, v in enumerate(out):
        if not v.strip():
            abort_invalid(context, f"{field}[{i}]", "must not be empty")
    return out


def merged_loads(last: Mapping[str, pb.CdLoad], loads: Iterable[pb.CdLoad]) -> dict[str, pb.CdLoad]:
    """The load list after a beat: its members, each omitted entry kept as heard before."""
    return {ld.c_id: last.get(ld.c_id, ld) if ld.omitted else ld for ld in loads}
