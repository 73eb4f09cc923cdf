"""Heartbeat messages, the transport seam and liveness on a monotonic clock (§5 of the paper).

One coordinator (CD) is the heartbeat *client*: every ``interval_s`` it beats the
other CDs (the *servers*) with the load list, and each server answers with its own
load, so the list travels both ways on every beat. CDs also beat the service
drones (SDs). A peer that has sent nothing for ``miss_count`` intervals is lost.

Any message from a peer counts as a sign of life (a beat, a reply, a request, a
MAVLink HEARTBEAT), and a MAVLink link loss reported by the link layer counts as
a loss at once (until the link is restored): see :meth:`LivenessTracker.observe` and
:meth:`LivenessTracker.link_lost`.

The transport is a seam: :class:`HeartbeatTransport` and :class:`SdHeartbeatTransport`
are met by the in-process :mod:`companion.fleet.local` network (tests, benchmarks)
and by :mod:`companion.fleet.grpc_adapter` (the fleet's gRPC services).
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from typing import Protocol, runtime_checkable

from missions.clock import Clock
from missions.errors import AeroResQError

LatLon = tuple[float, float]

PAPER_INTERVAL_S = 30.0  # §7: "heartbeats are sent at an interval of 30 seconds"
PAPER_MISS_COUNT = 3  # §5.1: "fails to respond to multiple consecutive heartbeat requests"


class FleetError(AeroResQError):
    """Base of the fleet-resilience errors."""


class PeerUnreachable(FleetError):
    """A heartbeat could not be delivered or was not answered in time."""

    def __init__(self, peer_id: str, reason: str = "") -> None:
        self.peer_id = peer_id
        self.reason = reason
        super().__init__(f"peer {peer_id!r} unreachable" + (f": {reason}" if reason else ""))


class ConfigError(FleetError, ValueError):
    """A heartbeat or election setting is out of range; the message names it."""


@dataclass(frozen=True)
class HeartbeatConfig:
    """Detection rule: a peer is lost after ``miss_count`` silent intervals.

    Parameters
    ----------
    interval_s : seconds between beats (the paper: 30 s; emulation: faster).
    miss_count : consecutive missed beats before a peer is declared lost.
    rpc_timeout_s : how long one beat waits for its answer; defaults to half an interval.

    All three are in seconds of the node's clock (fleet time, sped up in an emulation);
    a transport on real sockets converts its deadlines (``grpc_adapter.wall_timeout_s``).
    """

    interval_s: float = PAPER_INTERVAL_S
    miss_count: int = PAPER_MISS_COUNT
    rpc_timeout_s: float | None = None

    def __post_init__(self) -> None:
        if not self.interval_s > 0:
            raise ConfigError(f"heartbeat interval_s must be > 0, got {self.interval_s}")
        if self.miss_count < 1:
            raise ConfigError(f"heartbeat miss_count must be >= 1, got {self.miss_count}")
        if self.rpc_timeout_s is not None and not 0 < self.rpc_timeout_s <= self.interval_s:
            raise ConfigError(f"rpc_timeout_s must be in (0, interval_s], got {self.rpc_timeout_s}")

    @property
    def timeout_s(self) -> float:
        """Silence after which a peer is lost."""
        return self.interval_s * self.miss_count

    @property
    def beat_timeout_s(self) -> float:
        return self.rpc_timeout_s if self.rpc_timeout_s is not None else self.interval_s / 2

    @property
    def lease_s(self) -> float:
        """How long a client's majority of acknowledgements stays valid.

        One interval shorter than ``timeout_s``, so an old client's lease has run out
        before the servers that granted a new client stopped counting it alive
        (the margin covers the delivery delay of a beat's answer).
        """
        return max(self.timeout_s - self.interval_s, self.interval_s / 2)


@dataclass(frozen=True)
class Beat:
    """What the heartbeat client (or a candidate) sends to each CD server.

    ``term`` is the fencing epoch of the election; ``members`` is the client's
    committed view of the live CDs; ``loads_m`` is the load list (sum of ACTIVE route
    lengths per CD, metres). A beat with empty ``members`` leaves the receiver's view as it
    is (a group leader sends the view only when it changed, :mod:`companion.fleet.hierarchy`).
    """

    sender_id: str
    term: int
    members: tuple[str, ...]
    loads_m: Mapping[str, float]
    t_wall_s: float
    evicted: tuple[str, ...] = ()
    group_size: int = 0  # > 0: hierarchical; a group leader forwards it (fleet.hierarchy)


@dataclass(frozen=True)
class BeatReply:
    """A CD server's answer: its own load and whether it accepts the sender as client.

    ``relayed`` holds a group leader's members' own answers to the beat it forwarded.
    """

    sender_id: str
    term: int
    accepted: bool
    load_m: float
    evicted: bool = False
    reason: str = ""
    relayed: tuple[BeatReply, ...] = ()
    leaving: bool = False  # its autopilot took over: drop it from the view now


@dataclass(frozen=True)
class SdBeat:
    """A CD's heartbeat to a service drone."""

    sender_id: str
    t_wall_s: float


@dataclass(frozen=True)
class SdBeatReply:
    """A service drone's answer, with what the base station needs to re-plan."""

    sender_id: str
    position: LatLon | None = None
    mission_seq: int | None = None


@runtime_checkable
class HeartbeatTransport(Protocol):
    """Delivers one CD–CD beat and returns the answer, or raises :class:`PeerUnreachable`."""

    def send_beat(self, peer_id: str, beat: Beat, *, timeout_s: float) -> BeatReply: ...


@runtime_checkable
class SdHeartbeatTransport(Protocol):
    """Delivers one CD→SD beat and returns the answer, or raises :class:`PeerUnreachable`."""

    def send_sd_beat(self, sd_id: str, beat: SdBeat, *, timeout_s: float) -> SdBeatReply: ...


@dataclass
class LivenessTracker:
    """Last sign of life per peer, on the injected monotonic clock.

    >>> from missions.clock import VirtualClock
    >>> c = VirtualClock()
    >>> lt = LivenessTracker(clock=c, timeout_s=3.0)
    >>> lt.observe("cd1")
    >>> c.advance(3.5)
    >>> lt.silent(["cd1", "cd2"])
    ['cd1', 'cd2']
    """

    clock: Clock
    timeout_s: float
    last_seen_s: dict[str, float] = field(default_factory=dict)
    since_s: dict[str, float] = field(default_factory=dict)
    link_lost_at_s: dict[str, float] = field(default_factory=dict)

    def watch(self, peers: Iterable[str]) -> None:
        """Start the silence window of peers never heard from (now)."""
        now = self.clock.monotonic()
        for p in peers:
            self.since_s.setdefault(p, now)

    def observe(self, peer_id: str) -> None:
        """Any message from ``peer_id`` counts as a sign of life."""
        self.last_seen_s[peer_id] = self.clock.monotonic()

    def link_lost(self, peer_id: str) -> None:
        """The peer's MAVLink link was lost: it counts as lost until :meth:`link_restored`.

        A drone whose vehicle link is gone is lost even if its companion computer
        still answers heartbeats, so other messages do not clear this.
        """
        self.link_lost_at_s[peer_id] = self.clock.monotonic()

    def link_restored(self, peer_id: str) -> None:
        self.link_lost_at_s.pop(peer_id, None)
        self.observe(peer_id)

    def last_s(self, peer_id: str) -> float:
        """Last sign of life, or when watching started if never heard from."""
        if peer_id in self.last_seen_s:
            return self.last_seen_s[peer_id]
        return self.since_s.get(peer_id, self.clock.monotonic())

    def is_silent(self, peer_id: str) -> bool:
        if peer_id in self.link_lost_at_s:
            return True
        return self.clock.monotonic() - self.last_s(peer_id) > self.timeout_s

    def silent(self, peers: Iterable[str]) -> list[str]:
        """The peers among ``peers`` that count as lost now, sorted."""
        return sorted(p for p in peers if self.is_silent(p))

    def forget(self, peer_id: str) -> None:
        self.last_seen_s.pop(peer_id, None)
        self.since_s.pop(peer_id, None)
        self.link_lost_at_s.pop(peer_id, None)
