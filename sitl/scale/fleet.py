"""How the fleet's costs grow with its size: 48 → 480 drones on the fleet logic and a real store.

:func:`run_size` runs ``n_cd`` membership engines (``CoordinatorNode``) beating over the
in-process network with the paper's timing (30 s, 3 misses) on virtual time, and the SDs'
detections as requests into a real store at the paper's rate (one frame every 2 s per SD,
person probability 0.8 → 0.2). Each second's requests go through their CD's grouped put of
the routed requests (the store path of intake: one write a request), CD by CD. At ``kill_at_s`` the
heartbeat client dies (the paper's scenario A); the new client detects it and moves the dead
CD's requests onto the survivors (``recover_lost_cd``). Measured per size:

* **CPU per drone**: the process CPU time of the whole run (membership, packing, store
  client, request making) per drone per fleet minute;
* **store path** p50/p99 (wall ms per request, the part of end-to-end latency that grows);
* **heartbeat traffic**: messages and bytes per fleet second of the CD beats and replies as
  encoded on the wire (``HeartbeatRequest`` / ``HeartbeatReply`` protobufs), in all and
  through the busiest CD (the client), flat (the client beats every CD, with the thinned load
  list of ``companion.fleet.loadlist``; also priced with the whole list on every beat) or
  hierarchical (``group_size``: :mod:`companion.fleet.hierarchy`), and of the CD → SD beats;
* **failover**: detection after the kill (fleet s), and rebalance work (query + pack + write
  ms) with the packing alone.

The multi-process emulation of the same sizes is ``aeroresq emulate --cd M --sd N``.
"""

from __future__ import annotations

import random
import time
from dataclasses import asdict, dataclass, field, replace
from typing import Any

import numpy as np

from companion.fleet.bench import new_requests, person_probability
from companion.fleet.grpc_adapter import beat_to_pb, reply_to_pb
from companion.fleet.heartbeat import (
    Beat,
    BeatReply,
    HeartbeatConfig,
    HeartbeatTransport,
    PeerUnreachable,
)
from companion.fleet.hierarchy import auto_group_size
from companion.fleet.loadlist import LoadListThinner
from companion.fleet.local import LocalFleet
from companion.fleet.membership import CdLoss
from companion.fleet.recovery import OPEN_STATUSES, RecoveryService
from companion.store.base import RequestStore
from missions.clock import VirtualClock
from missions.proto import aeroresq_pb2 as pb

PAPER_CONFIG = HeartbeatConfig(interval_s=30.0, miss_count=3)
SIZES = ((8, 40), (20, 100), (40, 200), (80, 400))  # 48, 120, 240, 480 drones


@dataclass
class ScaleRow:
    """One fleet size's measurements (see the module docstring)."""

    n_cd: int
    n_sd: int
    requests: int
    lost: int
    duplicated: int
    cpu_ms_per_drone_min: float
    store_p50_ms: float
    store_p99_ms: float
    cd_beat_bytes_per_interval: float
    cd_beat_full_bytes_per_interval: float
    sd_beat_bytes_per_interval: float
    detected_after_s: float | None
    reassigned: int
    rebalance_ms: float | None
    pack_ms: float | None
    wall_s: float
    query_ms: float | None = None
    write_ms: float | None = None
    group_size: int = 0  # 0: flat heartbeats
    cd_beat_msgs_per_s: float = 0.0
    cd_beat_bytes_per_s: float = 0.0
    busiest_cd_bytes_per_s: float = 0.0
    busiest_cd_msgs_per_s: float = 0.0

    @property
    def mode(self) -> str:
        return "hierarchical" if self.group_size else "flat"

    @property
    def failover_s(self) -> float | None:
        """Detection after the kill plus the rebalance (fleet s + wall s)."""
        if self.detected_after_s is None:
            return None
        return self.detected_after_s + (self.rebalance_ms or 0.0) / 1e3

    @property
    def drones(self) -> int:
        return self.n_cd + self.n_sd

    def as_dict(self) -> dict[str, Any]:
        return {**asdict(self), "drones": self.drones, "mode": self.mode}


@dataclass
class BeatTally:
    """CD beats and replies as encoded, in all and per CD (sent or received)."""

    messages: int = 0
    bytes: int = 0
    whole_list_bytes: int = 0  # the same beats with the whole load list (the paper's beat)
    per_cd_bytes: dict[str, int] = field(default_factory=dict)
    per_cd_msgs: dict[str, int] = field(default_factory=dict)

    def add(self, a: str, b: str, *, n: int, nbytes: int) -> None:
        self.messages += n
        self.bytes += nbytes
        for cd in (a, b):
            self.per_cd_bytes[cd] = self.per_cd_bytes.get(cd, 0) + nbytes
            self.per_cd_msgs[cd] = self.per_cd_msgs.get(cd, 0) + n


class CountingEndpoint:
    """A node's transport that thins the load list as the gRPC transport does (``thinner``;
    None sends the whole list) and tallies the wire size of every beat and reply."""

    def __init__(
        self,
        *,
        node_id: str,
        inner: HeartbeatTransport,
        tally: BeatTally,
        thinner: LoadListThinner | None,
    ) -> None:
        self.node_id = node_id
        self.inner = inner
        self.tally = tally
        self.thinner = thinner

    def send_beat(self, peer_id: str, beat: Beat, *, timeout_s: float) -> BeatReply:
        whole = beat_to_pb(beat, seq=1).ByteSize()
        if self.thinner is not None and beat.loads_m:
            beat = replace(beat, loads_m=self.thinner.outgoing(peer_id, beat.loads_m))
        size = beat_to_pb(beat, seq=1).ByteSize()
        try:
            reply = self.inner.send_beat(peer_id, beat, timeout_s=timeout_s)
        except PeerUnreachable:
            if self.thinner is not None:
                self.thinner.forget(peer_id)
            self.tally.add(self.node_id, peer_id, n=1, nbytes=size)
            self.tally.whole_list_bytes += whole
            raise
        if self.thinner is not None:
            self.thinner.acked(peer_id)
        reply_b = reply_to_pb(
            reply, seq=1, t_wall_s=beat.t_wall_s, client_id=beat.sender_id
        ).ByteSize()
        self.tally.add(self.node_id, peer_id, n=2, nbytes=size + reply_b)
        self.tally.whole_list_bytes += whole + reply_b
        return reply


def _sd_beat_bytes(cd_id: str, sd_id: str) -> int:
    """One CD -> SD beat and its reply (position and mission item), as encoded."""
    beat = pb.SdHeartbeatRequest(sender_id=cd_id, seq=1, t_wall_s=1.7e9)
    reply = pb.SdHeartbeatReply(sd_id=sd_id, mission_seq=120)
    reply.position.lat_deg, reply.position.lon_deg = 39.76, -121.62
    return beat.ByteSize() + reply.ByteSize()


def run_size(
    *,
    n_cd: int,
    n_sd: int,
    store: RequestStore,
    duration_s: float = 600.0,
    kill_at_s: float = 240.0,
    config: HeartbeatConfig = PAPER_CONFIG,
    seed: int = 0,
    thin_loads: bool = True,
    hierarchical: bool = False,
) -> ScaleRow:
    """One fleet size on ``store`` (empty); the client is killed at ``kill_at_s`` (fleet s).

    ``thin_loads``: beats carry the thinned load list (``companion.fleet.loadlist``, as the
    gRPC transport sends it); False: the whole list on every beat (the paper's beat).
    ``hierarchical``: groups of :func:`~companion.fleet.hierarchy.auto_group_size` CDs.
    """
    group_size = auto_group_size(n_cd) if hierarchical else 0
    cds = [f"cd{i}" for i in range(n_cd)]
    clock = VirtualClock()
    rng = random.Random(seed)
    loads = dict.fromkeys(cds, 0.0)
    losses: list[CdLoss] = []
    fleet = LocalFleet(
        cd_ids=cds,
        clock=clock,
        config=config,
        load_fns={cd: (lambda cd=cd: loads.get(cd, 0.0)) for cd in cds},
        on_lost=losses.append,
        group_size=group_size or None,
    )
    tally = BeatTally()
    for cd, node in fleet.nodes.items():
        node.transport = CountingEndpoint(
            node_id=cd,
            inner=node.transport,
            tally=tally,
            thinner=LoadListThinner() if thin_loads else None,
        )
    recovery = {
        cd: RecoveryService(node=n, store=store, clock=clock) for cd, n in fleet.nodes.items()
    }
    dead: set[str] = set()
    store_ms: list[float] = []
    total = 0
    t_cpu, t_wall = time.process_time(), time.perf_counter()
    next_beat = config.interval_s
    killed_at: float | None = None
    detected_after: float | None = None
    rec = None
    for _ in range(int(duration_s)):
        clock.advance(1.0)
        t = clock.monotonic()
        if killed_at is None and t >= kill_at_s:
            victim = next(n.cd_id for n in fleet.alive() if n.role.value == "client")
            dead.add(victim)
            fleet.kill(victim)
            killed_at = t
        live = [c for c in cds if c not in dead]
        fresh = new_requests(
            rng,
            expected=n_sd / 2.0 * person_probability(t, duration_s),
            owners=live,
            t_wall_s=clock.wall(),
            loads=loads,
        )
        total += len(fresh)
        # Each CD's group commit (companion.cd.writer): its routed requests, one put_many.
        by_cd: dict[str, list[Any]] = {}
        for r in fresh:
            by_cd.setdefault(r.c_id_p, []).append(r)
        for group in by_cd.values():
            t_w = time.perf_counter()
            store.put_many(group)
            store_ms.extend([(time.perf_counter() - t_w) * 1e3] * len(group))
        if t >= next_beat:
            next_beat += config.interval_s
            for node in fleet.alive():
                node.tick()
            while losses:
                loss = losses.pop(0)
                rs = recovery[loss.detected_by]
                rs.handle(loss)
                rec = rs.records[-1].reassignment
                if killed_at is not None and detected_after is None:
                    detected_after = loss.detected_at_s - killed_at
                if rec is not None and rec.packing is not None:
                    loads.update(rec.packing.loads_m)
                loads.pop(loss.cd_id, None)
    cpu_s = time.process_time() - t_cpu
    wall_s = time.perf_counter() - t_wall
    seen: dict[str, int] = {}
    for cd in cds:
        for o in store.owned(c_id_p=cd, statuses=list(OPEN_STATUSES)):
            seen[o.r_id] = seen.get(o.r_id, 0) + 1
    intervals = duration_s / config.interval_s
    a = np.asarray(store_ms) if store_ms else np.asarray([float("nan")])
    return ScaleRow(
        n_cd=n_cd,
        n_sd=n_sd,
        requests=total,
        lost=total - len(seen),
        duplicated=sum(1 for v in seen.values() if v > 1),
        cpu_ms_per_drone_min=cpu_s * 1e3 / (n_cd + n_sd) / (duration_s / 60.0),
        store_p50_ms=float(np.percentile(a, 50)),
        store_p99_ms=float(np.percentile(a, 99)),
        cd_beat_bytes_per_interval=tally.bytes / intervals,
        cd_beat_full_bytes_per_interval=tally.whole_list_bytes / intervals,
        sd_beat_bytes_per_interval=float(
            sum(_sd_beat_bytes("cd00", f"sd{i}") for i in range(n_sd))
        ),
        detected_after_s=detected_after,
        reassigned=0 if rec is None else rec.reassigned,
        rebalance_ms=None if rec is None else rec.work_ms,
        pack_ms=None if rec is None else rec.pack_ms,
        wall_s=wall_s,
        query_ms=None if rec is None else rec.query_ms,
        write_ms=None if rec is None else rec.write_ms,
        group_size=group_size,
        cd_beat_msgs_per_s=tally.messages / duration_s,
        cd_beat_bytes_per_s=tally.bytes / duration_s,
        busiest_cd_bytes_per_s=max(tally.per_cd_bytes.values(), default=0) / duration_s,
        busiest_cd_msgs_per_s=max(tally.per_cd_msgs.values(), default=0) / duration_s,
    )


def growth(rows: list[ScaleRow], attr: str) -> float | None:
    """The exponent k of ``attr ~ drones^k`` fitted over the sizes (1: linear; 2: quadratic)."""
    pts = [(r.drones, getattr(r, attr)) for r in rows if getattr(r, attr) not in (None, 0, 0.0)]
    if len(pts) < 2:
        return None
    x = np.log([p[0] for p in pts])
    y = np.log([float(p[1]) for p in pts])
    return float(np.polyfit(x, y, 1)[0])
