"""The paper's failure presets on the fleet logic, on virtual time, with a real store.

:func:`run_preset` is the resilience layer of an emulation without the processes:
8 CD membership engines (``CoordinatorNode``) beating over an in-process network
with the paper's timing (30 s, 3 misses), SD detections arriving as requests into a
real ``RequestStore`` (SQLite, or the IoTDB cluster) at the paper's rate (one frame
every 2 s per SD, person probability falling 0.8 → 0.2), each to a live CD — a dead
CD's share goes to the others, so requests during a failover are queued and served.
The preset's faults fire through :func:`~sitl.fault_schedule.schedule_faults`;
each loss is recovered by the (new) client with
:func:`~companion.fleet.recovery.recover_lost_cd`, and the base station's hover
replan is computed for the survivors. The output is the emulation report's
``failures`` list plus the pre/post hover map per CD loss.

Times: ``at_s`` and ``detected_after_s`` are virtual (fleet) seconds; ``rebalance_ms``
is the real processor time of the move (store query + packing + store writes).
The full multi-process run is ``aeroresq emulate --fleet large ...`` (sitl.emulate).
"""

from __future__ import annotations

import random
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from tqdm import tqdm

from companion.fleet.bench import new_requests, person_probability
from companion.fleet.heartbeat import HeartbeatConfig
from companion.fleet.local import LocalFleet
from companion.fleet.membership import CdLoss
from companion.fleet.recovery import OPEN_STATUSES, RecoveryService
from companion.store.base import RequestStore
from missions.clock import VirtualClock
from sitl.fault_schedule import FaultActions, schedule_faults
from sitl.scenarios.faults import preset

PAPER_CONFIG = HeartbeatConfig(interval_s=30.0, miss_count=3)


@dataclass
class PresetRun:
    """What :func:`run_preset` measured."""

    name: str
    failures: list[dict[str, Any]]
    requests_total: int
    open_by_cd: dict[str, int]
    lost: int
    duplicated: int
    maps: list[str] = field(default_factory=list)
    roles: list[str] = field(default_factory=list)
    # The store path of intake per request (the routed put, real wall ms).
    intake_store_ms: dict[str, Any] = field(default_factory=dict)


def run_preset(
    name: str,
    *,
    store: RequestStore,
    n_cd: int = 8,
    n_sd: int = 40,
    duration_s: float | None = None,
    config: HeartbeatConfig = PAPER_CONFIG,
    rate_scale: float = 1.0,
    seed: int = 0,
    fire: str | None = None,
    out_dir: Path | None = None,
    progress: bool = True,
) -> PresetRun:
    """Run preset ``name`` (A, B, C, P) on ``store``; ``rate_scale`` thins the request rate.

    ``duration_s`` defaults to the last fault plus ten heartbeat windows.
    """
    p = preset(name)
    faults = p.parsed()
    if any(f.kind not in ("kill", "cut") or f.target.startswith("sd") for f in faults):
        raise ValueError(
            f"preset {name} has SD or store faults; run_preset covers CD losses "
            f"(A, B, C, P); the SD re-partition is `aeroresq bench failover`"
        )
    horizon = (
        duration_s
        if duration_s is not None
        else max(f.end_s or f.at_s for f in faults) + 10 * config.timeout_s
    )
    cds = [f"cd{i}" for i in range(n_cd)]
    clock = VirtualClock()
    rng = random.Random(seed)
    loads = dict.fromkeys(cds, 0.0)
    fleet = LocalFleet(
        cd_ids=cds,
        clock=clock,
        config=config,
        load_fns={cd: _getter(loads, cd) for cd in cds},
        on_lost=lambda loss: _on_lost(loss),
    )
    recovery = {
        cd: RecoveryService(node=n, store=store, clock=clock) for cd, n in fleet.nodes.items()
    }
    dead: set[str] = set()

    def kill(cd: str) -> None:
        dead.add(cd)
        fleet.kill(cd)

    def cut(cd: str) -> None:
        fleet.network.partition({cd})

    def heal(cd: str) -> None:
        fleet.network.heal()

    def client() -> str:
        live = [n for n in fleet.alive() if n.role.value == "client" and n.has_lease()]
        return live[0].cd_id if live else min(c for c in cds if c not in dead)

    def servers() -> list[str]:
        c = client()
        return [x for x in cds if x not in dead and x != c]

    sched = schedule_faults(
        faults,
        clock=clock,
        start=False,
        actions=FaultActions(
            kill=kill,
            cut=cut,
            restore=heal,
            resolve=lambda t: client() if t == "client" else (servers()[0] if t == "server" else t),
        ),
    )
    losses: list[CdLoss] = []

    def _on_lost(loss: CdLoss) -> None:
        losses.append(loss)
        rs = recovery[loss.detected_by]
        rs.handle(loss)
        rec = rs.records[-1].reassignment
        if rec is not None and rec.packing is not None:
            loads.update(rec.packing.loads_m)  # the survivors' loads after the move
        loads.pop(loss.cd_id, None)
        sched.record_detection(
            loss.cd_id,
            detected_at_mono_s=loss.detected_at_s,
            reassigned=0 if rec is None else rec.reassigned,
            rebalance_ms=None if rec is None else rec.work_ms,
            lost=0 if rec is None else rec.lost,
        )

    total = 0
    intake: list[tuple[float, float]] = []  # (virtual arrival s, store path ms) per request
    next_beat = config.interval_s
    steps = int(horizon)
    for _ in tqdm(range(steps), desc=f"preset {name}", file=sys.stderr, disable=not progress):
        clock.advance(1.0)
        t = clock.monotonic()
        sched.run_due()
        # One frame every 2 s per SD, a person with probability p(t); thinned by rate_scale.
        expected = n_sd / 2.0 * person_probability(t, horizon) * rate_scale
        # SDs submit to a CD they can reach; a dead or cut-off CD's share goes to the others.
        live = [c for c in cds if c not in dead and fleet.network.can_talk(c, "sd")]
        fresh = new_requests(
            rng, expected=expected, owners=live, t_wall_s=clock.wall(), loads=loads
        )
        total += len(fresh)
        # A CD's store path for each request, committed as a group (companion.cd.writer does it
        # live): the routed request, one write, before the SD is acknowledged.
        t_w = time.perf_counter()
        store.put_many(fresh)
        write_ms = (time.perf_counter() - t_w) * 1e3
        intake.extend((t, write_ms) for _ in fresh)
        if t >= next_beat:
            next_beat += config.interval_s
            for node in fleet.alive():
                node.tick()
            for node in fleet.alive():
                recovery[node.cd_id].sweep()
    owners: dict[str, int] = {}
    seen: dict[str, int] = {}
    for cd in cds:
        rs = store.list(c_id_p=cd, statuses=list(OPEN_STATUSES))
        owners[cd] = len(rs)
        for r in rs:
            seen[r.r_id] = seen.get(r.r_id, 0) + 1
    # Requests arriving from each fault until 30 s after its detection: "during the failover".
    windows = [
        (e["at_s"], e["at_s"] + (e["detected_after_s"] or 0.0) + 30.0) for e in sched.entries()
    ]
    during = sorted(ms for t, ms in intake if any(a <= t <= b for a, b in windows))
    allms = sorted(ms for _, ms in intake)
    run_intake = {
        "n": len(allms),
        "p50_ms": _q(allms, 0.5),
        "p99_ms": _q(allms, 0.99),
        "during_failover": {
            "n": len(during),
            "p50_ms": _q(during, 0.5),
            "p99_ms": _q(during, 0.99),
        },
    }
    run = PresetRun(
        name=name,
        failures=[dict(e) for e in sched.entries()],
        requests_total=total,
        open_by_cd=owners,
        lost=total - len(seen),
        duplicated=sum(1 for v in seen.values() if v > 1),
        roles=[
            f"{rc.cd_id}:{rc.role.value}@{rc.at_s:.0f}s/t{rc.term}"
            for n in fleet.nodes.values()
            for rc in n.role_log[1:]
        ],
        intake_store_ms=run_intake,
    )
    if out_dir is not None and fire is not None:
        run.maps = _hover_maps(
            fire=fire, cds=cds, losses=losses, out_dir=out_dir, name=name, seed=seed
        )
    return run


def _q(xs: Sequence[float], q: float) -> float | None:
    return round(xs[min(len(xs) - 1, int(q * len(xs)))], 3) if xs else None


def _getter(loads: dict[str, float], cd: str) -> Any:
    return lambda: loads.get(cd, 0.0)


def _hover_maps(
    *, fire: str, cds: Sequence[str], losses: Sequence[CdLoss], out_dir: Path, name: str, seed: int
) -> list[str]:
    # deferred: loads PIL, matplotlib, scipy, ... only when needed
    from groundstation.planning.replan import reassign_hover_points, replace_hover_points
    from missions.fires import load_fire
    from sitl.scenarios.plots import plot_hover_map

    perimeter = load_fire(fire)
    pts = replace_hover_points(perimeter=perimeter, n_cd=len(cds), seed=seed)
    hover = dict(zip(cds, pts, strict=True))
    out = []
    for k, loss in enumerate(losses):
        survivors = {cd: p for cd, p in hover.items() if cd != loss.cd_id}
        after = reassign_hover_points(perimeter=perimeter, current=survivors, seed=seed)
        out.append(
            str(
                plot_hover_map(
                    before=hover,
                    after=after,
                    lost=[loss.cd_id],
                    perimeter=perimeter,
                    path=out_dir / f"hover_{name}_{k + 1}_{loss.cd_id}.png",
                    title=f"preset {name}: hover points after losing {loss.cd_id}",
                )
            )
        )
        hover = dict(after)
    return out
