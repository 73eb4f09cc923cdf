"""The CD→SD heartbeat: which CD beats which service drone, and the silent ones it reports.

:func:`assign_sds` splits the SDs over the view's CDs, the same on every CD;
:class:`SdMonitor` is one CD's beats to its share.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable
from dataclasses import dataclass, field

from companion.fleet.heartbeat import (
    ConfigError,
    HeartbeatConfig,
    LatLon,
    LivenessTracker,
    PeerUnreachable,
    SdBeat,
    SdHeartbeatTransport,
)
from missions.clock import Clock


@dataclass(frozen=True)
class SdLoss:
    """A service drone that stopped answering its CD's heartbeats."""

    sd_id: str
    reported_by: str
    detected_at_s: float
    last_seen_s: float
    last_position: LatLon | None
    mission_seq: int | None


def assign_sds(*, sd_ids: Iterable[str], cd_ids: Iterable[str]) -> dict[str, list[str]]:
    """Which CD beats which SD: round robin over sorted ids, the same on every CD.

    >>> assign_sds(sd_ids=["s1", "s2", "s3"], cd_ids=["c2", "c1"])
    {'c1': ['s1', 's3'], 'c2': ['s2']}
    """
    cds = sorted(set(cd_ids))
    if not cds:
        raise ConfigError("no CD left to beat the service drones")
    out: dict[str, list[str]] = {c: [] for c in cds}
    for i, sd in enumerate(sorted(set(sd_ids))):
        out[cds[i % len(cds)]].append(sd)
    return out


@dataclass
class SdMonitor:
    """One CD's heartbeats to its service drones; silent ones are reported once.

    Call :meth:`set_watched` when the CD view changes (from :func:`assign_sds`), and
    :meth:`tick` every interval.

    ``contact_s`` (e.g. :meth:`CoordinatorNode.last_contact_s`) says when this CD last heard
    the fleet: an SD is declared lost only if its silence window ran out while this CD was
    still in contact. A CD cut off the network hears no SD either; without this rule it
    reported every SD it beats as lost, and the report reached the base station when the
    cut healed.
    """

    cd_id: str
    clock: Clock
    transport: SdHeartbeatTransport
    config: HeartbeatConfig = field(default_factory=HeartbeatConfig)
    on_lost: Callable[[SdLoss], None] | None = None
    watched: set[str] = field(default_factory=set)
    reported: set[str] = field(default_factory=set)
    positions: dict[str, LatLon] = field(default_factory=dict)
    mission_seq: dict[str, int] = field(default_factory=dict)
    contact_s: Callable[[], float] | None = None

    def __post_init__(self) -> None:
        self.liveness = LivenessTracker(clock=self.clock, timeout_s=self.config.timeout_s)

    def set_watched(self, sd_ids: Iterable[str]) -> None:
        new = set(sd_ids) - self.reported
        for sd in new - self.watched:
            # A newly handed-over SD gets a full window from now.
            self.liveness.since_s[sd] = self.clock.monotonic()
            self.liveness.last_seen_s.pop(sd, None)
        self.watched = new

    def observe(self, sd_id: str, *, position: LatLon | None = None) -> None:
        self.liveness.observe(sd_id)
        if position is not None:
            self.positions[sd_id] = position

    def link_lost(self, sd_id: str) -> None:
        self.liveness.link_lost(sd_id)

    def link_restored(self, sd_id: str) -> None:
        self.liveness.link_restored(sd_id)

    def tick(self) -> list[SdLoss]:
        beat = SdBeat(sender_id=self.cd_id, t_wall_s=self.clock.wall())
        for sd in sorted(self.watched):
            if sd in self.liveness.link_lost_at_s:
                continue
            try:
                r = self.transport.send_sd_beat(sd, beat, timeout_s=self.config.beat_timeout_s)
            except PeerUnreachable:
                continue
            self.observe(sd, position=r.position)
            if r.mission_seq is not None:
                self.mission_seq[sd] = r.mission_seq
        for sd in self.liveness.silent(self.watched):
            if sd in self.liveness.link_lost_at_s:
                continue
            # As for CDs: a last probe with a full interval's deadline before any verdict.
            try:
                r = self.transport.send_sd_beat(sd, beat, timeout_s=self.config.interval_s)
            except PeerUnreachable:
                continue
            self.observe(sd, position=r.position)
        now = self.clock.monotonic()
        contact = self.contact_s() if self.contact_s is not None else now
        out = []
        for sd in self.liveness.silent(self.watched):
            lost_at = self.liveness.link_lost_at_s.get(
                sd, self.liveness.last_s(sd) + self.liveness.timeout_s
            )
            if contact < lost_at:
                continue  # silent only since this CD lost the fleet: no verdict from here
            out.append(
                SdLoss(
                    sd_id=sd,
                    reported_by=self.cd_id,
                    detected_at_s=now,
                    last_seen_s=self.liveness.last_s(sd),
                    last_position=self.positions.get(sd),
                    mission_seq=self.mission_seq.get(sd),
                )
            )
            self.reported.add(sd)
            self.watched.discard(sd)
        if self.on_lost is not None:
            for loss in out:
                self.on_lost(loss)
        return out
