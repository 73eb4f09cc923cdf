"""A drone's registration with the base station's registry, renewed every heartbeat interval.

Each renewal is the drone's heartbeat to the base station: it carries the drone's live
health (:mod:`companion.deploy.health`), and its reply carries the registry's peer list.
A drone whose file says ``peers = "registry"`` follows that list (``on_peers``): an SD
takes its coordinators from it, a CD its fleet (:mod:`companion.deploy.joining`).
An entry is asked to live ``MISSES`` intervals, so three missed renewals drop it.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import grpc

from missions.proto import aeroresq_pb2 as pb
from missions.proto import aeroresq_pb2_grpc as pbg
from missions.proto.rpc import FleetTLS, make_channel

log = logging.getLogger(__name__)

MISSES = 3  # renewals missed before the registry drops the entry (as for heartbeats)
# A floor under the entry's life: a sped-up emulation renews every second or so, and a busy
# host stalls a renewal longer than that without the drone being gone.
MIN_TTL_S = 10.0


@dataclass(frozen=True)
class Peer:
    """One live registry entry as a drone uses it."""

    drone_id: str
    role: str
    address: str
    position: tuple[float, float] | None = None
    health_ok: bool | None = None  # None: no health reported

    @classmethod
    def from_pb(cls, e: pb.PeerEntry) -> Peer:
        return cls(
            drone_id=e.drone_id,
            role=e.role,
            address=e.address,
            position=(e.position.lat_deg, e.position.lon_deg) if e.HasField("position") else None,
            health_ok=e.health.ok if e.HasField("health") else None,
        )


class Registration:
    """Register ``drone_id`` at ``target`` now and every ``interval_wall_s``; keep the peers.

    Parameters
    ----------
    target : the base station's ``host:port``.
    address : where this drone serves (``0.0.0.0:PORT``: the base station fills in the IP).
    interval_wall_s : seconds between renewals (wall time: gRPC and the registry run on it).
    health_fn, position_fn : read at each renewal; errors there are logged, not raised.
    on_peers : called with the peer list after every renewal (it must be idempotent).
    min_ttl_s : the entry lives ``MISSES`` intervals, but at least this long (wall seconds).
    """

    def __init__(
        self,
        *,
        target: str,
        drone_id: str,
        role: str,
        address: str,
        interval_wall_s: float,
        tls: FleetTLS | None = None,
        health_fn: Callable[[], pb.DroneHealth] | None = None,
        position_fn: Callable[[], tuple[float, float] | None] | None = None,
        on_peers: Callable[[list[Peer]], None] | None = None,
        timeout_s: float = 5.0,
        min_ttl_s: float = MIN_TTL_S,
    ) -> None:
        self.target, self.drone_id, self.role, self.address = target, drone_id, role, address
        self.interval_wall_s = interval_wall_s
        self.health_fn, self.position_fn, self.on_peers = health_fn, position_fn, on_peers
        self.timeout_s = timeout_s
        self.ttl_s = max(MISSES * interval_wall_s, min_ttl_s)
        self.peers: list[Peer] = []
        self.version: int | None = None
        self.registered = threading.Event()
        self.renewals = 0
        self.last_error: str | None = None
        self._seq = 0
        self._channel = make_channel(target, tls=tls)
        self._stub = pbg.BaseStationStub(self._channel)
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    def _request(self) -> pb.RegisterRequest:
        self._seq += 1
        req = pb.RegisterRequest(
            drone_id=self.drone_id,
            role=self.role,
            address=self.address,
            ttl_s=self.ttl_s,
            seq=self._seq,
            t_wall_s=time.time(),
        )
        for name, fn in (("position", self.position_fn), ("health", self.health_fn)):
            if fn is None:
                continue
            try:
                value: Any = fn()
            except Exception as exc:  # a broken check must not stop the heartbeat
                log.warning("%s: %s for the registry failed: %s", self.drone_id, name, exc)
                continue
            if value is None:
                continue
            if name == "position":
                req.position.lat_deg, req.position.lon_deg = value
            else:
                req.health.CopyFrom(value)
        return req

    def register_once(self) -> bool:
        """One registration (or renewal); False when the base station did not take it."""
        try:
            reply = self._stub.Register(self._request(), timeout=self.timeout_s)
        except grpc.RpcError as exc:
            err = f"{exc.code().name}: {exc.details()}"
            if err != self.last_error:
                log.warning("%s: registering with %s failed: %s", self.drone_id, self.target, err)
            self.last_error = err
            return False
        self.last_error = None
        self.renewals += 1
        self.registered.set()
        self.version = reply.peers.version
        self.peers = [Peer.from_pb(e) for e in reply.peers.peers]
        if self.on_peers is not None:
            try:  # every renewal: the followers are idempotent and catch up on a missed one
                self.on_peers(list(self.peers))
            except Exception as exc:  # keep renewing; the next renewal tries again
                log.warning("%s: applying the registry's peers failed: %s", self.drone_id, exc)
        return True

    def _loop(self) -> None:
        while not self._stop.is_set():
            self.register_once()
            self._stop.wait(self.interval_wall_s)

    def start(self) -> Registration:
        if self._thread is None:
            self._thread = threading.Thread(
                target=self._loop, name=f"{self.drone_id}-registry", daemon=True
            )
            self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=self.timeout_s + 1.0)
        self._channel.close()
