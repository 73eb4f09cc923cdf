"""The base station's drone registry: who is in the fleet now, where it serves, how it is.

Every drone registers with the base station on start (``BaseStation.Register``: its id,
role, address, position and health) and renews its entry every heartbeat interval; an
entry not renewed within the ``ttl_s`` the drone asked for expires. Drones whose file says
``peers = "registry"`` take their peer list from the reply, so a drone that joins later is
found without editing any file; ``aeroresq gs drones --base-station`` lists the entries
with their health (the base station's view of the fleet).

Who may register: under mutual TLS the role table lets only CDs and SDs call ``Register``
and only under their certificate's id (``drone_id``); the role must be the certificate's
too, and with a roster (the certificate folder, :func:`groundstation.certs.fleet_roster`)
the id must be a drone of the fleet. A stranger (another CA, another id, no fleet role)
is refused. In plaintext there is no identity: anyone who can reach the port may register.
"""

from __future__ import annotations

import threading
from collections.abc import Callable, Mapping
from dataclasses import dataclass

import grpc

from missions.clock import Clock, SystemClock
from missions.errors import InputError
from missions.proto import aeroresq_pb2 as pb
from missions.proto.limits import MAX_FLEET
from missions.proto.rpc import abort_invalid, abort_status, peer_caller, require_text

MIN_TTL_S = 0.5
MAX_TTL_S = 3600.0
_ANY_HOSTS = ("", "0.0.0.0", "::", "[::]")


class RegistryRefused(InputError):
    """A registration the registry does not take; the message says why."""

    def __init__(self, message: str, *, code: grpc.StatusCode) -> None:
        super().__init__(message)
        self.code = code


@dataclass
class Entry:
    """One registered drone."""

    drone_id: str
    role: str
    address: str
    position: tuple[float, float] | None
    cert_identity: str
    ttl_s: float
    last_seen_mono_s: float
    last_seen_wall_s: float
    health: pb.DroneHealth | None = None


def resolve_address(address: str, caller_peer: str) -> str:
    """``address`` with an empty or any-address host replaced by the caller's IP.

    >>> resolve_address("0.0.0.0:50051", "ipv4:10.42.0.10:40112")
    '10.42.0.10:50051'
    >>> resolve_address("cd0.local:50051", "ipv4:10.42.0.10:40112")
    'cd0.local:50051'
    >>> resolve_address(":50061", "ipv6:[::1]:40112")
    '[::1]:50061'
    """
    host, sep, port = address.rpartition(":")
    if not sep or not port.isdigit() or not 0 < int(port) < 65536:
        raise RegistryRefused(
            f"address: {address!r} is not HOST:PORT with a port in 1..65535",
            code=grpc.StatusCode.INVALID_ARGUMENT,
        )
    if host not in _ANY_HOSTS:
        return address
    kind, _, rest = caller_peer.partition(":")
    ip = rest.rpartition(":")[0] if kind in ("ipv4", "ipv6") else ""
    if not ip:
        raise RegistryRefused(
            f"address: {address!r} names no host and the caller's address is unknown "
            f"({caller_peer!r}): register with HOST:PORT",
            code=grpc.StatusCode.INVALID_ARGUMENT,
        )
    return f"{ip}:{port}"


class PeerRegistry:
    """The live entries, on the base station's monotonic clock (thread-safe).

    Parameters
    ----------
    clock : the base station's clock (expiry runs on its monotonic time).
    known_drones : drone id -> role of the fleet (the certificate roster); None: any id.
    on_change : called with ``(event, drone_id)`` for ``"joined"``, ``"moved"``, ``"expired"``.
    """

    def __init__(
        self,
        *,
        clock: Clock | None = None,
        known_drones: Mapping[str, str] | None = None,
        on_change: Callable[[str, str], None] | None = None,
    ) -> None:
        self.clock = clock or SystemClock()
        self.known_drones = dict(known_drones) if known_drones is not None else None
        self.on_change = on_change
        self.version = 0
        self._entries: dict[str, Entry] = {}
        self._lock = threading.Lock()

    def register(
        self,
        *,
        drone_id: str,
        role: str,
        address: str,
        ttl_s: float,
        position: tuple[float, float] | None = None,
        cert_identity: str = "",
        health: pb.DroneHealth | None = None,
    ) -> Entry:
        """Add or renew ``drone_id``; :class:`RegistryRefused` names what is wrong."""
        if role not in ("cd", "sd"):
            raise RegistryRefused(
                f"role: {role!r} is not 'cd' or 'sd'", code=grpc.StatusCode.INVALID_ARGUMENT
            )
        if not MIN_TTL_S <= ttl_s <= MAX_TTL_S:
            raise RegistryRefused(
                f"ttl_s: {ttl_s} is not in [{MIN_TTL_S}, {MAX_TTL_S}] seconds",
                code=grpc.StatusCode.INVALID_ARGUMENT,
            )
        if self.known_drones is not None and self.known_drones.get(drone_id) != role:
            known = self.known_drones.get(drone_id)
            raise RegistryRefused(
                f"drone_id: {drone_id!r} is not a {role} of this fleet"
                + (f" (it is a {known})" if known else ""),
                code=grpc.StatusCode.PERMISSION_DENIED,
            )
        now_m, now_w = self.clock.monotonic(), self.clock.wall()
        events: list[str] = []
        with self._lock:
            self._expire_locked(now_m, events)
            old = self._entries.get(drone_id)
            if old is None and len(self._entries) >= MAX_FLEET:
                raise RegistryRefused(
                    f"the registry holds {MAX_FLEET} drones, the most a fleet has",
                    code=grpc.StatusCode.RESOURCE_EXHAUSTED,
                )
            if old is not None and old.role != role:
                raise RegistryRefused(
                    f"role: {drone_id!r} is registered as a {old.role}, not a {role}",
                    code=grpc.StatusCode.PERMISSION_DENIED,
                )
            entry = Entry(
                drone_id=drone_id,
                role=role,
                address=address,
                position=position,
                cert_identity=cert_identity,
                ttl_s=ttl_s,
                last_seen_mono_s=now_m,
                last_seen_wall_s=now_w,
                health=health,
            )
            self._entries[drone_id] = entry
            if old is None or (old.address, old.position) != (address, position):
                self.version += 1
                events.append(f"{'joined' if old is None else 'moved'} {drone_id}")
        self._notify(events)
        return entry

    def _expire_locked(self, now_m: float, events: list[str]) -> None:
        gone = [e.drone_id for e in self._entries.values() if now_m - e.last_seen_mono_s > e.ttl_s]
        for d in gone:
            del self._entries[d]
            events.append(f"expired {d}")
        if gone:
            self.version += 1

    def _notify(self, events: list[str]) -> None:
        if self.on_change is not None:
            for ev in events:
                kind, _, drone_id = ev.partition(" ")
                self.on_change(kind, drone_id)

    def entries(self, *, role: str = "") -> list[Entry]:
        """The live entries (expired ones dropped), sorted by role then id."""
        events: list[str] = []
        with self._lock:
            self._expire_locked(self.clock.monotonic(), events)
            out = sorted(
                (e for e in self._entries.values() if not role or e.role == role),
                key=lambda e: (e.role, e.drone_id),
            )
        self._notify(events)
        return out

    def to_pb(self, *, role: str = "") -> pb.PeerList:
        entries = self.entries(role=role)
        now_m = self.clock.monotonic()
        out = pb.PeerList(t_wall_s=self.clock.wall(), version=self.version)
        for e in entries:
            p = out.peers.add(
                drone_id=e.drone_id,
                role=e.role,
                address=e.address,
                cert_identity=e.cert_identity,
                last_seen_wall_s=e.last_seen_wall_s,
                expires_in_s=max(0.0, e.ttl_s - (now_m - e.last_seen_mono_s)),
            )
            if e.position is not None:
                p.position.lat_deg, p.position.lon_deg = e.position
            if e.health is not None:
                p.health.CopyFrom(e.health)
        return out


# ---------------------------------------------------------------------- the RPCs
def handle_register(
    registry: PeerRegistry, request: pb.RegisterRequest, context: grpc.ServicerContext
) -> pb.RegisterReply:
    """``BaseStation.Register``: bad fields INVALID_ARGUMENT, strangers PERMISSION_DENIED."""
    require_text(context, "drone_id", request.drone_id)
    caller = peer_caller(context)
    if caller is not None and caller.role != request.role:
        # The role table tied drone_id to the certificate; the role must be its too.
        abort_status(
            context,
            grpc.StatusCode.PERMISSION_DENIED,
            f"role: {request.role!r} is not the role of {caller.id!r}'s certificate "
            f"({caller.role!r})",
        )
    position = None
    if request.HasField("position"):
        lat, lon = request.position.lat_deg, request.position.lon_deg
        if not (-90.0 <= lat <= 90.0 and -180.0 <= lon <= 180.0):
            abort_invalid(context, "position", f"({lat}, {lon}) is not a latitude/longitude")
        position = (lat, lon)
    try:
        address = resolve_address(request.address, context.peer())
        entry = registry.register(
            drone_id=request.drone_id,
            role=request.role,
            address=address,
            ttl_s=request.ttl_s,
            position=position,
            cert_identity="" if caller is None else f"OU={caller.role},CN={caller.id}",
            health=request.health if request.HasField("health") else None,
        )
    except RegistryRefused as exc:
        abort_status(context, exc.code, str(exc))
    return pb.RegisterReply(
        accepted=True,
        detail=f"{entry.role} {entry.drone_id} at {entry.address} for {entry.ttl_s:g} s",
        peers=registry.to_pb(),
    )


def handle_list_peers(
    registry: PeerRegistry, request: pb.ListPeersRequest, context: grpc.ServicerContext
) -> pb.PeerList:
    """``BaseStation.ListPeers``: the live entries (of one role, or all)."""
    if request.role not in ("", "cd", "sd"):
        abort_invalid(context, "role", f"{request.role!r} is not 'cd', 'sd' or empty")
    return registry.to_pb(role=request.role)
