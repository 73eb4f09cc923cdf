"""Rebalancing benchmark: a lost CD's requests moved onto survivors on a real store.

:func:`bench_rebalance` fills a fresh store with ``n_requests`` open requests owned by
the lost CD (80 % ACTIVE with walked routes, 20 % PENDING) plus the survivors' own,
then times :func:`~companion.fleet.recovery.recover_lost_cd` from "detection" to
"all reassigned and read back". :func:`bench_packing_gap` compares the packing
methods with the brute-force optimum on small cases.

``aeroresq bench failover`` (registered by :mod:`sitl.scenarios.bench`) prints both,
and the SD re-partition + upload figure measured on the SITL.
"""

from __future__ import annotations

import random
import statistics
import sys
from collections.abc import Callable, Sequence
from typing import Any

from tqdm import tqdm

from companion.fleet.binpack import METHODS, brute_force, pack
from companion.fleet.election import fencing_epoch
from companion.fleet.recovery import recover_lost_cd
from companion.store.base import Request, RequestStatus, RequestStore
from missions.clock import SystemClock
from missions.geodesy import destination_deg, path_length_m

PALISADES_LATLON = (34.0452, -118.5253)


def synthetic_request(
    rng: random.Random,
    *,
    owner: str,
    status: RequestStatus,
    t_wall_s: float,
    center: tuple[float, float] = PALISADES_LATLON,
) -> Request:
    """A request as a CD stores it: a 3–8 leg walked route, part way along (ACTIVE)."""
    lat, lon = destination_deg(
        center[0], center[1], bearing_deg=rng.uniform(0, 360), distance_m=rng.uniform(200, 4000)
    )
    route = [(lat, lon)]
    for _ in range(rng.randint(3, 8)):
        route.append(
            destination_deg(
                *route[-1], bearing_deg=rng.uniform(0, 360), distance_m=rng.uniform(80, 600)
            )
        )
    r = Request(
        r_id=Request.new_id(),
        t_d_s=t_wall_s - 5,
        lambda_d=(lat, lon),
        s_id=f"sd{rng.randint(0, 39)}",
        c_id_e=owner,
        c_id_p=owner,
        status=status,
        t_e_s=t_wall_s,
    )
    if status is RequestStatus.ACTIVE:
        r.lambda_esc = route
        r.len_m = path_length_m(route)
        r.ind = rng.randint(1, len(route) - 1)
        r.lambda_f = route[r.ind - 1]
        r.t_f_s = t_wall_s
        r.safe_zone_id = "sz1"
    return r


def person_probability(t_s: float, duration_s: float) -> float:
    """§7: a frame shows a person with probability 0.8 at the start, falling linearly to 0.2
    by ``duration_s``."""
    return 0.8 - 0.6 * min(1.0, max(0.0, t_s / duration_s))


def new_requests(
    rng: random.Random,
    *,
    expected: float,
    owners: Sequence[str],
    t_wall_s: float,
    loads: dict[str, float],
) -> list[Request]:
    """This second's new ACTIVE requests: ``expected``'s whole part, plus one more with its
    fraction's probability, each owned by a CD drawn from ``owners`` (``loads`` gains each
    route length)."""
    n = int(expected) + (1 if rng.random() < expected - int(expected) else 0)
    fresh = []
    for _k in range(n):
        owner = rng.choice(owners)
        r = synthetic_request(rng, owner=owner, status=RequestStatus.ACTIVE, t_wall_s=t_wall_s)
        fresh.append(r)
        loads[owner] = loads.get(owner, 0.0) + r.len_m
    return fresh


def fill_store(
    store: RequestStore,
    *,
    owners: list[str],
    n_per_owner: dict[str, int],
    seed: int = 0,
    active_share: float = 0.8,
    progress: bool = False,
) -> list[Request]:
    rng = random.Random(seed)
    out = []
    total = sum(n_per_owner.values())
    bar = tqdm(
        total=total, desc="filling store", file=sys.stderr, disable=not progress, leave=False
    )
    i = 0
    batch: list[Request] = []
    for owner in owners:
        for _ in range(n_per_owner.get(owner, 0)):
            status = RequestStatus.ACTIVE if rng.random() < active_share else RequestStatus.PENDING
            batch.append(synthetic_request(rng, owner=owner, status=status, t_wall_s=1.7e9 + i))
            i += 1
            if len(batch) == 100:
                store.put_many(batch)
                out += batch
                bar.update(len(batch))
                batch = []
    store.put_many(batch)
    out += batch
    bar.update(len(batch))
    bar.close()
    return out


def _pct(xs: list[float], q: float) -> float:
    s = sorted(xs)
    return s[min(len(s) - 1, max(0, round(q * (len(s) - 1))))]


def bench_rebalance(
    *,
    open_store: Callable[[int], RequestStore],
    n_requests: int = 1000,
    n_cd: int = 8,
    per_survivor: int = 100,
    repeat: int = 3,
    seed: int = 0,
    method: str = "lpt+ls",
    progress: bool = True,
    warm: bool = True,
) -> dict[str, Any]:
    """Time the recovery of ``n_requests`` after a CD loss, ``repeat`` times on fresh stores.

    ``open_store(i)`` returns an empty store for run ``i``. ``warm``: the client read every
    peer's ownership before the loss, as the heartbeat client's sweep does; cold reads the
    lost CD's whole owner log at detection.
    """
    cds = [f"cd{i}" for i in range(n_cd)]
    lost, survivors = cds[0], cds[1:]
    runs = []
    clock = SystemClock()
    for i in tqdm(range(repeat), desc="failover runs", file=sys.stderr, disable=not progress):
        store = open_store(i)
        try:
            counts = {lost: n_requests, **dict.fromkeys(survivors, per_survivor)}
            fill_store(store, owners=cds, n_per_owner=counts, seed=seed + i, progress=progress)
            loads = {
                cd: sum(r.len_m for r in store.list(c_id_p=cd, statuses=[RequestStatus.ACTIVE]))
                for cd in survivors
            }
            if warm:
                # What RecoveryService.sweep does every few heartbeats on every CD: read each
                # peer's ownership, so the failover read is only the newest rows. In a run the
                # lost CD's requests came in over minutes; here the fill took seconds, so let it
                # age past the store's re-read window first (IoTDB: clock_skew_s).
                clock.sleep(float(getattr(store, "clock_skew_s", 0.0)) + 1.0)
                for cd in cds:
                    store.owned(c_id_p=cd)
            t_detect = clock.monotonic()
            rec = recover_lost_cd(
                store=store,
                lost_cd=lost,
                survivors_loads_m=loads,
                epoch=fencing_epoch(term=2, seq=i + 1),
                clock=clock,
                detected_at_s=t_detect,
                method=method,  # type: ignore[arg-type]
            )
            runs.append(rec.summary())
        finally:
            store.close()
    key = ["rebalance_ms", "query_ms", "pack_ms", "write_ms", "verify_ms"]
    out: dict[str, Any] = {
        "n_requests": n_requests,
        "n_cd": n_cd,
        "per_survivor": per_survivor,
        "repeat": repeat,
        "method": method,
        "warm": warm,
        "runs": runs,
    }
    for k in key:
        vals = [float(r[k]) for r in runs]  # type: ignore[arg-type]
        out[k] = {"p50": round(statistics.median(vals), 3), "max": round(max(vals), 3)}
    out["reassigned"] = [r["reassigned"] for r in runs]
    out["lost"] = sum(int(r["lost"]) for r in runs)  # type: ignore[call-overload]
    out["duplicated"] = sum(int(r["duplicated"]) for r in runs)  # type: ignore[call-overload]
    gaps = [
        float(r["makespan_m"]) / float(r["lower_bound_m"])  # type: ignore[arg-type]
        for r in runs
        if r["lower_bound_m"]
    ]
    out["makespan_over_lower_bound"] = round(max(gaps), 5) if gaps else None
    return out


def bench_packing_gap(
    *, cases: int = 300, max_items: int = 8, max_bins: int = 4, seed: int = 0
) -> dict[str, dict[str, float]]:
    """Each method's makespan over the brute-force optimum on random small cases."""
    rng = random.Random(seed)
    ratios: dict[str, list[float]] = {m: [] for m in METHODS}
    for _ in range(cases):
        items = {f"r{i}": float(rng.randint(50, 5000)) for i in range(rng.randint(2, max_items))}
        loads = {
            f"cd{j}": float(rng.choice([0, 0, rng.randint(0, 8000)]))
            for j in range(rng.randint(2, max_bins))
        }
        _, opt = brute_force(items, loads)
        for m in METHODS:
            ratios[m].append(pack(items=items, loads_m=loads, method=m).makespan_m / opt)
    return {
        m: {
            "mean": round(statistics.fmean(v), 5),
            "p99": round(_pct(v, 0.99), 5),
            "max": round(max(v), 5),
            "optimal_share": round(sum(1 for x in v if x < 1 + 1e-9) / len(v), 4),
        }
        for m, v in ratios.items()
    }
