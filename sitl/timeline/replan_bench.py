"""``aeroresq bench replan``: the Camp Fire replayed at the coordinator level, with and without replanning.

The measurable core of the moving fire, without drones: a real
coordinator (fast planner, SQLite store, the guided walk on a virtual mission
clock) lives through the Camp Fire's perimeter versions from 06:25 to
``--until`` (16:00). Shortly before each version ``--people`` evacuees are
detected 200-2000 m outside the current fire (the fleet keeps detecting
people) and routed; when the version arrives the :class:`~companion.cd.reroute.Rerouter`
rebuilds the planner and replans every ACTIVE route the fire reached (or, with
lookahead, will reach before the walker).

Runs on the same people and the same replay:

* ``replan`` — Rerouter with lookahead (the default horizons);
* ``replan-nolookahead`` — Rerouter, current fire only;
* ``no-replan`` — the paper's behaviour: new requests are planned on the
  newest fire, routes already given never change.

An independent judge counts, per run, the evacuees whose *remaining* route the
fire crossed ahead of them (after the coordinator's response to a version, so
0 is the target for replanning where a route existed), the evacuees found
inside the fire during the walk, and the NoEscapeRoute events. Numbers are
printed; with ``--out`` a JSON record, PNG frames and an animated GIF of the
fire, the routes and the evacuees are written.
"""

from __future__ import annotations

import argparse
import datetime as dt
import json
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import shapely
from tqdm import tqdm

from companion.cd.coordinator import Coordinator
from companion.cd.dedup import Deduplicator
from companion.cd.reroute import DEFAULT_LOOKAHEAD_S, RerouteEvent, Rerouter, remaining_route
from companion.cd.walk import GuidedWalk
from companion.escape.blocked import FireCheck
from companion.escape.groundmap import GroundMap, load_groundmap
from companion.escape.planners import make_planner
from companion.escape.route import SafeZone
from companion.escape.safezones import load_safe_zones
from companion.store.base import Request, RequestStatus
from companion.store.sqlite import SQLiteRequestStore
from missions.cliutil import any_int, finite_float
from missions.clock import VirtualClock
from missions.errors import InputError
from missions.fires import PST, fire_versions, safe_zones_path
from missions.perimeter import Perimeter

INSIDE_EVERY = 1  # tracker rounds between checks of who is inside the fire
RUNS = {
    "replan": {"enabled": True, "lookahead": True},
    "replan-nolookahead": {"enabled": True, "lookahead": False},
    "no-replan": {"enabled": False, "lookahead": False},
}


def register(subparsers: Any) -> None:
    p = subparsers.add_parser(
        "replan",
        help="Camp Fire replay: reroute on every perimeter version vs never",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument(
        "--fire", default="paradise", help="a fire with dated versions and a road graph (paradise)"
    )
    p.add_argument(
        "--until", default="16:00", help="end of the replay, HH:MM local (default 16:00)"
    )
    p.add_argument(
        "--people",
        type=any_int,
        default=500,
        help="evacuees detected before each version (default 500)",
    )
    p.add_argument(
        "--lead-min",
        type=finite_float,
        default=15.0,
        help="they are detected this many minutes before it",
    )
    p.add_argument(
        "--walk-interval",
        type=finite_float,
        default=10.0,
        help="guided-walk interval ε, s (default 10)",
    )
    p.add_argument(
        "--round",
        type=finite_float,
        default=300.0,
        help="tracker round (store write) interval, s (default 300; the walk catches up in steps of ε)",
    )
    p.add_argument(
        "--margin", type=finite_float, default=30.0, help="fire buffer and route-check margin, m"
    )
    p.add_argument(
        "--lookahead",
        default=",".join(f"{h:g}" for h in DEFAULT_LOOKAHEAD_S),
        help="forecast horizons, fire seconds (comma list)",
    )
    p.add_argument("--runs", default=",".join(RUNS), help=f"which runs (of {', '.join(RUNS)})")
    p.add_argument("--seed", type=any_int, default=0)
    p.add_argument("--out", default=None, help="folder for replan.json, frames and the GIF")
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=run)


def _groundmap_path(fire: str) -> Path:
    # deferred: loads networkx only when needed
    from groundstation.groundmap import ensure_groundmap

    return Path(ensure_groundmap(fire, progress=False))


@dataclass
class Person:
    lat_deg: float
    lon_deg: float
    t_s: float  # mission seconds since the first version


def people_for(
    gm: GroundMap, versions: list[Perimeter], t_s: list[float], *, n: int, lead_s: float, seed: int
) -> list[Person]:
    """``n`` people on road nodes 200-2000 m outside the fire, detected ``lead_s`` before each version."""
    rng = np.random.default_rng(seed)
    out: list[Person] = []
    for k, v in enumerate(versions):
        d = FireCheck(v).distance_m(gm.node_lat_deg, gm.node_lon_deg)
        pool = np.flatnonzero((d > 200.0) & (d < 2000.0))
        if len(pool) == 0:
            continue
        t = max(0.0, t_s[k] - lead_s)
        jitter = rng.uniform(-1e-4, 1e-4, size=(n, 2))  # about ±10 m, snapped back to the roads
        for j, (dlat, dlon) in zip(rng.choice(pool, size=n, replace=True), jitter, strict=True):
            out.append(
                Person(float(gm.node_lat_deg[j] + dlat), float(gm.node_lon_deg[j] + dlon), t)
            )
    return out


@dataclass
class RunResult:
    name: str
    versions: list[dict[str, Any]] = field(default_factory=list)
    events: list[RerouteEvent] = field(default_factory=list)
    crossed_ahead: set[str] = field(default_factory=set)
    cut_on_arrival: set[str] = field(default_factory=set)
    inside_fire: set[str] = field(
        default_factory=set
    )  # walked into the fire after a version arrived
    overrun: set[str] = field(default_factory=set)  # inside the fire the moment a version arrived
    through_fire: set[str] = field(
        default_factory=set
    )  # rerouted out through the fire: the only way
    reroutes: dict[str, int] = field(default_factory=dict)
    requests: int = 0
    processed: int = 0
    frames: list[dict[str, Any]] = field(default_factory=list)
    wall_s: float = 0.0


def _inside(check: FireCheck, reqs: list[Request]) -> list[bool]:
    """Whether each request's person (λ_f, else λ_d) stands inside the fire."""
    if not reqs or check.empty:
        return [False] * len(reqs)
    pos = np.array([r.lambda_f or r.lambda_d for r in reqs])
    e, n = check.enu.to_en(pos[:, 0], pos[:, 1])
    return [bool(h) for h in shapely.contains_xy(check.fire, e, n)]


def replay_once(
    name: str,
    gm: GroundMap,
    zones: list[SafeZone],
    versions: list[Perimeter],
    t_s: list[float],
    people: list[Person],
    *,
    until_s: float,
    walk_interval_s: float,
    round_s: float,
    margin_m: float,
    lookahead_s: list[float],
    t0_wall_s: float,
    db: Path,
    progress: bool,
) -> RunResult:
    spec = RUNS[name]
    clock = VirtualClock(start_s=0.0, wall_offset_s=t0_wall_s)
    planner = make_planner("fast", gm, zones, perimeter=versions[0], buffer_m=margin_m)
    store = SQLiteRequestStore(db)
    cd = Coordinator(
        c_id="cd0",
        planner=planner,
        store=store,
        clock=clock,
        safe_zones=zones,
        walk_interval_s=round_s,
        position_source=GuidedWalk(interval_s=walk_interval_s),
        # people are placed at random near nodes: two close together are two people
        dedup=Deduplicator(radius_m=0.1, window_s=1.0),
    )
    rr = Rerouter(
        cd,
        margin_m=margin_m,
        lookahead_s=lookahead_s if spec["lookahead"] else (),
        enabled=bool(spec["enabled"]),
    )
    rr.previous = versions[0]
    res = RunResult(name=name)
    cd.start(tracker=False)
    t_wall0 = time.perf_counter()
    todo = sorted(people, key=lambda p: p.t_s)
    nxt_v = 1
    fire = versions[0]
    inside_check = FireCheck(fire)
    overrun_now: set[str] = set()
    steps = int(until_s // round_s) + 1
    bar = tqdm(
        total=steps, desc=f"replay {name}", disable=not progress, file=sys.stderr, leave=False
    )
    try:
        for step in range(steps):
            now = step * round_s
            if clock.monotonic() < now:
                clock.advance(now - clock.monotonic())
            while todo and todo[0].t_s <= now:
                p = todo.pop(0)
                cd.submit(s_id="sd", t_d_s=clock.wall(), lat_deg=p.lat_deg, lon_deg=p.lon_deg)
                res.requests += 1
            while not cd.idle():
                time.sleep(0.002)
            if nxt_v < len(versions) and t_s[nxt_v] <= now:
                fire = versions[nxt_v]
                judge = FireCheck(fire)
                before = store.list(c_id_p="cd0", statuses=[RequestStatus.ACTIVE])
                res.cut_on_arrival |= {r.r_id for r in before if judge.blocked(remaining_route(r))}
                # the version jumped over them: no planner could have helped before it arrived
                overrun_now = {
                    r.r_id for r, h in zip(before, _inside(judge, before), strict=True) if h
                }
                res.overrun |= overrun_now
                vr = rr.apply(fire)
                res.versions.append({**vr.summary(), "active_before": len(before)})
                res.events += vr.events
                after = store.list(c_id_p="cd0", statuses=[RequestStatus.ACTIVE])
                res.crossed_ahead |= {r.r_id for r in after if judge.blocked(remaining_route(r))}
                res.through_fire |= {
                    e.r_id for e in vr.events if e.kind == "rerouted" and e.exit_m > 0
                }
                inside_check = judge
                no_way = [e.position for e in vr.events if e.kind == "no_way_out"]
                res.frames.append(
                    {
                        "version_id": fire.version_id,
                        "fire": fire,
                        "routes": [remaining_route(r) for r in after],
                        "crossed": [r.r_id in res.crossed_ahead for r in after],
                        "no_way_out": no_way,
                    }
                )
                nxt_v += 1
            if cd.load()[1] or step % 10 == 0:
                cd.track_once()
            if step % INSIDE_EVERY == 0 and cd.load()[1]:
                # where the walkers are vs the fire (a store read: not every round, it costs one)
                act = store.list(c_id_p="cd0", statuses=[RequestStatus.ACTIVE])
                hit = _inside(inside_check, act)
                res.inside_fire |= {
                    r.r_id for r, h in zip(act, hit, strict=True) if h
                } - overrun_now
            bar.update(1)
    finally:
        bar.close()
        cd.stop()
    every = store.list()
    res.reroutes = {r.r_id: r.reroutes for r in every}
    res.processed = sum(r.status is RequestStatus.PROCESSED for r in every)
    res.wall_s = time.perf_counter() - t_wall0
    store.close()
    return res


def summarize(r: RunResult) -> dict[str, Any]:
    vs = r.versions
    big = [v for v in vs if v["active_before"] >= 500]
    counts = np.bincount(list(r.reroutes.values())) if r.reroutes else np.zeros(1, dtype=int)
    return {
        "requests": r.requests,
        "processed": r.processed,
        "versions": vs,
        "rebuild_ms_max": round(max((v["rebuild_ms"] for v in vs), default=0.0), 1),
        "rebuild_ms_p50": round(float(np.median([v["rebuild_ms"] for v in vs])) if vs else 0.0, 1),
        "update_to_all_rerouted_ms_max": round(
            max((v["update_to_all_rerouted_ms"] for v in vs), default=0.0), 1
        ),
        "update_to_all_rerouted_ms_max_500plus_active": round(
            max((v["update_to_all_rerouted_ms"] for v in big), default=float("nan")), 1
        ),
        "update_cpu_ms_max_500plus_active": round(
            max((v["cpu_ms"] for v in big), default=float("nan")), 1
        ),
        "max_active_at_update": max((v["active_before"] for v in vs), default=0),
        "rerouted_total": sum(v["rerouted"] for v in vs),
        "reroutes_per_request": {str(i): int(c) for i, c in enumerate(counts) if c},
        "cut_on_arrival": len(r.cut_on_arrival),
        "crossed_ahead_after_response": len(r.crossed_ahead),
        "crossed_ahead_with_a_route": len(
            r.crossed_ahead - r.through_fire - {e.r_id for e in r.events if e.kind == "no_way_out"}
        ),
        "rerouted_out_through_fire": len(r.through_fire),
        "walked_into_fire": len(r.inside_fire),
        "walked_into_fire_with_a_route": len(
            r.inside_fire - r.through_fire - {e.r_id for e in r.events if e.kind == "no_way_out"}
        ),
        "overrun_by_a_version": len(r.overrun),
        "no_escape_route": [
            {
                "r_id": e.r_id,
                "version_id": e.version_id,
                "t_fleet_s": e.t_fleet_s,
                "lat_deg": e.position[0],
                "lon_deg": e.position[1],
            }
            for e in r.events
            if e.kind == "no_way_out"
        ],
        "wall_s": round(r.wall_s, 1),
    }


def _frames(gm: GroundMap, runs: list[RunResult], out: Path) -> list[str]:
    # deferred: loads PIL, matplotlib only when needed
    import matplotlib

    matplotlib.use("Agg")
    # deferred: loads PIL, matplotlib only when needed
    import matplotlib.pyplot as plt
    from matplotlib.collections import LineCollection
    from PIL import Image

    lat, lon = gm.node_lat_deg, gm.node_lon_deg
    edges = np.stack(
        [
            np.column_stack([lon[gm.arc_src], lat[gm.arc_src]]),
            np.column_stack([lon[gm.arc_dst], lat[gm.arc_dst]]),
        ],
        axis=1,
    )
    paths = []
    for k in range(min(len(r.frames) for r in runs)):
        fig, axes = plt.subplots(1, len(runs), figsize=(6 * len(runs), 6), squeeze=False)
        for ax, r in zip(axes[0], runs, strict=True):
            f = r.frames[k]
            ax.add_collection(LineCollection(list(edges), colors="0.8", linewidths=0.4))
            for poly in f["fire"].geometry.geoms:
                ax.fill(*poly.exterior.xy, color="tab:red", alpha=0.45, lw=0)
            ok = [
                np.asarray(w)[:, ::-1]
                for w, c in zip(f["routes"], f["crossed"], strict=True)
                if not c
            ]
            bad = [
                np.asarray(w)[:, ::-1] for w, c in zip(f["routes"], f["crossed"], strict=True) if c
            ]
            ax.add_collection(LineCollection(ok, colors="tab:blue", linewidths=0.5, alpha=0.3))
            ax.add_collection(LineCollection(bad, colors="black", linewidths=0.8, alpha=0.6))
            if f["routes"]:
                pos = np.array([w[0] for w in f["routes"]])
                ax.scatter(
                    pos[:, 1],
                    pos[:, 0],
                    s=3,
                    c=["black" if c else "tab:blue" for c in f["crossed"]],
                )
            if f["no_way_out"]:
                nw = np.array(f["no_way_out"])
                ax.scatter(nw[:, 1], nw[:, 0], s=25, marker="x", c="black")
            ax.set_xlim(lon.min(), lon.max())
            ax.set_ylim(lat.min(), lat.max())
            ax.set_aspect(1 / np.cos(np.radians(lat.mean())))
            ax.set_title(
                f"{r.name}: {f['version_id']}\n{len(f['routes'])} walking, "
                f"{sum(f['crossed'])} routes crossed by the fire ahead",
                fontsize=9,
            )
            ax.ticklabel_format(useOffset=False)
        fig.tight_layout()
        p = out / f"frame_{k:02d}.png"
        fig.savefig(p, dpi=90)
        plt.close(fig)
        paths.append(str(p))
    if paths:
        imgs = [Image.open(p).convert("P", palette=Image.Palette.ADAPTIVE) for p in paths]
        imgs[0].save(
            out / "timelapse.gif", save_all=True, append_images=imgs[1:], duration=1200, loop=0
        )
        paths.append(str(out / "timelapse.gif"))
    return paths


def run(args: argparse.Namespace) -> int:
    progress = not args.json
    versions = [v for v in fire_versions(args.fire) if v.time_utc is not None]
    if len(versions) < 2:
        raise InputError(
            f"bench replan needs a fire with dated versions; {args.fire!r} has {len(versions)}"
        )
    first = versions[0].time_utc
    assert first is not None
    try:
        hh, mm = (int(x) for x in args.until.split(":"))
    except ValueError:
        raise InputError(f"--until must be HH:MM, got {args.until!r}") from None
    end = dt.datetime.combine(first.astimezone(PST).date(), dt.time(hh, mm), tzinfo=PST)
    until_s = (end - first).total_seconds()
    t_s = [(v.time_utc - first).total_seconds() for v in versions]  # type: ignore[operator]
    names = [n.strip() for n in args.runs.split(",") if n.strip()]
    for n in names:
        if n not in RUNS:
            raise InputError(f"unknown run {n!r}; choose from {', '.join(RUNS)}")
    lookahead = [float(h) for h in args.lookahead.split(",") if h.strip()]
    gm = load_groundmap(_groundmap_path(args.fire))
    zones = load_safe_zones(safe_zones_path(args.fire))
    people = people_for(
        gm, versions, t_s, n=args.people, lead_s=args.lead_min * 60.0, seed=args.seed
    )
    results = []
    with tempfile.TemporaryDirectory(prefix="aeroresq-replan-") as tmp:
        for n in names:
            results.append(
                replay_once(
                    n,
                    gm,
                    zones,
                    versions,
                    t_s,
                    people,
                    until_s=until_s,
                    walk_interval_s=args.walk_interval,
                    round_s=args.round,
                    margin_m=args.margin,
                    lookahead_s=lookahead,
                    t0_wall_s=first.timestamp(),
                    db=Path(tmp) / f"{n}.sqlite",
                    progress=progress,
                )
            )
    report: dict[str, Any] = {
        "fire": args.fire,
        "graph": {"nodes": gm.n_nodes, "arcs": len(gm.arc_src)},
        "replay": {
            "from": versions[0].version_id,
            "until_local": args.until,
            "versions": len(versions),
            "people_per_version": args.people,
            "walk_interval_s": args.walk_interval,
            "round_s": args.round,
            "margin_m": args.margin,
            "lookahead_s": lookahead,
        },
        "runs": {r.name: summarize(r) for r in results},
    }
    if args.out:
        out = Path(args.out)
        out.mkdir(parents=True, exist_ok=True)
        report["figures"] = _frames(gm, results, out)
        (out / "replan.json").write_text(json.dumps(report, indent=1))
    if args.json:
        print(json.dumps(report))
        return 0
    print(
        f"Camp Fire replay {versions[0].version_id} -> {args.until} on {gm.n_nodes:,} nodes; "
        f"{args.people} people before each of {len(versions)} versions"
    )
    print(
        f"{'run':<20} {'rebuild p50/max ms':>19} {'update->rerouted max ms':>24} {'(500+ active)':>13} "
        f"{'rerouted':>9} {'cut on arrival':>15} {'crossed ahead':>14} {'walked in fire':>15} {'overrun':>8} {'no way out':>11}"
    )
    for name, s in report["runs"].items():
        print(
            f"{name:<20} {s['rebuild_ms_p50']:>9.1f}/{s['rebuild_ms_max']:<9.1f} "
            f"{s['update_to_all_rerouted_ms_max']:>24.1f} {s['update_to_all_rerouted_ms_max_500plus_active']:>13.1f} "
            f"{s['rerouted_total']:>9} {s['cut_on_arrival']:>15} {s['crossed_ahead_after_response']:>14} "
            f"{s['walked_into_fire']:>15} {s['overrun_by_a_version']:>8} {len(s['no_escape_route']):>11}"
        )
    if args.out:
        print(json.dumps({"report": f"{args.out}/replan.json", "gif": f"{args.out}/timelapse.gif"}))
    return 0
