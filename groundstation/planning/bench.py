"""``aeroresq bench plan``: planning and replanning times on Palisades LARGE (40 SD + 8 CD).

Timed, each ``--repeat`` times (median and max printed, in ms):

* the full plan (:func:`~groundstation.planning.planner.plan_fleet`);
* SD re-partition after 1, 5 and 10 losses, a third of the way into the
  survey (:func:`~groundstation.planning.replan.repartition_after_sd_loss`);
* CD re-placement after one loss, from scratch and keeping survivors close.

Targets: each well under 1 s. Numbers only, no asserts.
"""

from __future__ import annotations

import argparse
import json
import statistics
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from groundstation.planning.planner import FLEETS, plan_fleet
from groundstation.planning.replan import (
    reassign_hover_points,
    repartition_after_sd_loss,
    replace_hover_points,
    unsurveyed_from_plan,
)
from missions.cliutil import any_int
from missions.fires import load_fire


def register(subparsers: Any) -> None:
    p = subparsers.add_parser(
        "plan", help="time planning and replanning on a fire (default Palisades LARGE)"
    )
    p.add_argument("--fire", default="palisades")
    p.add_argument("--fleet", default="large", choices=list(FLEETS))
    p.add_argument("--repeat", type=any_int, default=5)
    p.add_argument("--seed", type=any_int, default=0)
    p.add_argument("--json", action="store_true")
    p.add_argument(
        "--map",
        default=None,
        metavar="DIR",
        help="also draw the plan and the re-partition after 10 losses (PNG) into DIR",
    )
    p.set_defaults(func=run)


def _time(fn: Callable[[], object], repeat: int) -> tuple[float, float, float]:
    """(median wall ms, max wall ms, median CPU ms): CPU time shows the cost on a busy machine."""
    ts, cpu = [], []
    for _ in range(repeat):
        t0, c0 = time.perf_counter(), time.process_time()
        fn()
        ts.append((time.perf_counter() - t0) * 1e3)
        cpu.append((time.process_time() - c0) * 1e3)
    return statistics.median(ts), max(ts), statistics.median(cpu)


def run(args: argparse.Namespace) -> int:
    perimeter = load_fire(args.fire)
    n_sd, n_cd = FLEETS[args.fleet]
    rows: dict[str, tuple[float, float, float]] = {}

    def full() -> object:
        # energy is checked; a seed that is infeasible would time the search for the minimum too
        return plan_fleet(
            perimeter=perimeter, n_sd=n_sd, n_cd=n_cd, seed=args.seed, check_energy=False
        )

    plan_fleet(
        perimeter=perimeter, n_sd=n_sd, n_cd=n_cd, seed=args.seed, check_energy=False
    )  # warm caches
    rows["full plan"] = _time(full, args.repeat)
    plan = plan_fleet(perimeter=perimeter, n_sd=n_sd, n_cd=n_cd, seed=args.seed, check_energy=False)
    surveyed = {s.drone_id: len(s.waypoint_indices) // 3 for s in plan.sd}
    unsurveyed = unsurveyed_from_plan(plan, surveyed=surveyed)
    rng = np.random.default_rng(args.seed)
    for n_lost in (1, 5, 10):
        lost = set(
            rng.choice(
                [s.drone_id for s in plan.sd], size=min(n_lost, n_sd - 1), replace=False
            ).tolist()
        )
        survivors = {
            s.drone_id: (
                s.route_latlon[surveyed[s.drone_id] - 1]
                if surveyed[s.drone_id]
                else plan.base_latlon
            )
            for s in plan.sd
            if s.drone_id not in lost
        }

        def repart(survivors: dict[str, tuple[float, float]] = survivors) -> object:
            return repartition_after_sd_loss(
                unsurveyed=unsurveyed,
                survivors=survivors,
                base_latlon=plan.base_latlon,
                seed=args.seed,
            )

        rows[f"SD re-partition, {n_lost} lost ({len(unsurveyed)} waypoints)"] = _time(
            repart, args.repeat
        )
        last = (lost, survivors)
    current = {c.drone_id: c.hover_latlon for c in plan.cd[1:]}
    rows[f"CD re-placement, {n_cd - 1} survivors"] = _time(
        lambda: replace_hover_points(perimeter=perimeter, n_cd=n_cd - 1, seed=args.seed),
        args.repeat,
    )
    rows[f"CD re-placement keeping survivors close, {n_cd - 1}"] = _time(
        lambda: reassign_hover_points(perimeter=perimeter, current=current, seed=args.seed),
        args.repeat,
    )
    if args.map:
        # deferred: loads PIL, matplotlib only when needed
        from groundstation.planning.mapplot import plot_plan, plot_replan

        lost_ids, surv = last
        assignment = repartition_after_sd_loss(
            unsurveyed=unsurveyed, survivors=surv, base_latlon=plan.base_latlon, seed=args.seed
        )
        after = replace_hover_points(perimeter=perimeter, n_cd=n_cd - 1, seed=args.seed)
        out = Path(args.map)
        plot_plan(plan, geometry=perimeter.geometry, path=out / "plan.png")
        plot_replan(
            plan,
            assignment=assignment,
            survivors=surv,
            lost=sorted(lost_ids),
            hover_after=after,
            path=out / "replan_after_losses.png",
        )
    if args.json:
        print(
            json.dumps(
                {
                    k: {
                        "median_ms": round(v[0], 2),
                        "max_ms": round(v[1], 2),
                        "cpu_median_ms": round(v[2], 2),
                    }
                    for k, v in rows.items()
                },
                indent=2,
            )
        )
        return 0
    print(
        f"bench plan: {perimeter.fire} {args.fleet.upper()} ({n_sd} SD + {n_cd} CD), "
        f"{len(plan.waypoints)} waypoints, {args.repeat} repeats"
    )
    print(f"{'step':<58} {'median ms':>10} {'max ms':>9} {'CPU ms':>8}")
    for k, (med, mx, cpu) in rows.items():
        print(f"{k:<58} {med:>10.1f} {mx:>9.1f} {cpu:>8.1f}")
    return 0


__all__ = ["register", "run"]
