"""``aeroresq bench evacuate``: how many people get out, with drones and without.

A fast coordinator-level replay (no drone processes) over the whole dated
timeline of a fire (Paradise: ``camp-nist@06:25`` … ``@14:00`` in force until
16:00), three policies on the same evacuees (:mod:`sitl.evacuate.sim`). Prints
``{"policies": {name: {"evacuees", "reached", "overtaken", "en_route",
"no_route", "time_to_safety_s": {"p50", "p90"}, ...}}, "evacuees": N, ...}``
with ``--json`` (else a table), and writes ``table.md``, ``outcomes.png`` (bars),
``timelapse.png`` (the aeroresq run at six times) and ``outcomes.json`` (every
evacuee) into ``--out``.
"""

from __future__ import annotations

import argparse
import datetime as dt
import json
import sys
import time
from pathlib import Path
from typing import Any

from tqdm import tqdm

from missions.cliutil import any_int, number, positive_float, positive_int
from missions.errors import InputError
from sitl.evacuate.outcomes import summarize

PST = dt.timezone(dt.timedelta(hours=-8))


def register(subparsers: Any) -> None:
    p = subparsers.add_parser(
        "evacuate",
        help="people reaching safety: aeroresq vs the paper's frozen routes vs no drones",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("--fire", default="paradise", help="a fire with dated versions (paradise)")
    p.add_argument(
        "--mode-share",
        default="car=0.8",
        metavar="car=F",
        help="share of evacuees in cars (default car=0.8; the rest walk)",
    )
    p.add_argument(
        "--evacuees", type=positive_int, default=400, help="how many people (default 400)"
    )
    p.add_argument("--seed", type=any_int, default=0)
    p.add_argument(
        "--dt-s", type=positive_float, default=15.0, help="simulation step (default 15 s)"
    )
    p.add_argument("--until", default="16:00", help="local end time (default 16:00 PST)")
    p.add_argument(
        "--buffer-m",
        type=number(lo=0, what="a margin in metres >= 0"),
        default=200.0,
        help="routing margin (default 200)",
    )
    p.add_argument(
        "--beta",
        type=number(lo=0, what="a climb weight >= 0"),
        default=1.0,
        help="seconds of cost per metre climbed",
    )
    p.add_argument("--policies", default="aeroresq,paper,no_drones", help="comma-separated subset")
    p.add_argument("--out", default="out/evacuate", help="folder for table, plots, outcomes")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(func=run)


def parse_share(text: str) -> float:
    """``car=0.8`` → 0.8."""
    key, _, val = text.partition("=")
    if key.strip() != "car" or not val:
        raise InputError(f"--mode-share {text!r}: write car=F with F in [0, 1], e.g. car=0.8")
    try:
        f = float(val)
    except ValueError:
        raise InputError(f"--mode-share {text!r}: {val!r} is not a number") from None
    if not 0 <= f <= 1:
        raise InputError(f"--mode-share {text!r}: the share must be in [0, 1]")
    return f


def run_bench(args: argparse.Namespace) -> dict[str, Any]:
    # deferred: loads networkx, scipy, shapely only when needed
    from companion.escape import load_groundmap, load_safe_zones
    from groundstation.groundmap.cache import ensure_groundmap
    from missions.fires import fire_versions, safe_zones_path

    # deferred: loads PIL, matplotlib, scipy, ... only when needed
    from sitl.evacuate.plots import write_bars, write_table, write_timelapse
    from sitl.evacuate.population import sample_evacuees
    from sitl.evacuate.sim import POLICIES, SimConfig, simulate

    share = parse_share(args.mode_share)
    policies = [x.strip() for x in args.policies.split(",") if x.strip()]
    bad = [x for x in policies if x not in POLICIES]
    if bad or not policies:
        raise InputError(f"--policies: unknown {bad}; choose from {', '.join(POLICIES)}")
    versions = fire_versions(args.fire)
    if len(versions) < 2 or versions[0].time_utc is None:
        raise InputError(f"--fire {args.fire}: needs dated fire versions (paradise has them)")
    t0 = versions[0].time_utc
    vs = [((v.time_utc or t0) - t0).total_seconds() for v in versions]
    hh, _, mm = args.until.partition(":")
    try:
        end_local = t0.astimezone(PST).replace(hour=int(hh), minute=int(mm or 0))
    except ValueError:
        raise InputError(f"--until {args.until!r}: write HH:MM (local time)") from None
    end_s = (end_local - t0).total_seconds()
    if end_s <= vs[-1]:
        raise InputError(f"--until {args.until}: must be after the last fire version")
    gm = load_groundmap(ensure_groundmap(args.fire, progress=not args.json)).warm()
    zones = load_safe_zones(safe_zones_path(args.fire))
    evs = sample_evacuees(
        gm, versions, n=args.evacuees, car_share=share, seed=args.seed, end_s=end_s
    )
    cfg = SimConfig(dt_s=args.dt_s, end_s=end_s, buffer_m=args.buffer_m, beta=args.beta)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    frame_s = [end_s * f for f in (0.1, 0.2, 0.3, 0.45, 0.65, 1.0)]
    frames: list[tuple[float, list[Any], list[tuple[float, float]]]] = []
    results: dict[str, Any] = {}
    everyone: dict[str, Any] = {}
    wall: dict[str, float] = {}
    for name in tqdm(policies, desc="policies", file=sys.stderr, disable=args.json):
        w0 = time.perf_counter()
        got = simulate(
            name,
            evs,
            groundmap=gm,
            zones=zones,
            versions=versions,
            version_s=vs,
            cfg=cfg,
            on_frame=(lambda t, o, p: frames.append((t, o, p))) if name == "aeroresq" else None,
            frame_s=frame_s if name == "aeroresq" else (),
        )
        wall[name] = round(time.perf_counter() - w0, 2)
        results[name] = summarize(got)
        everyone[name] = [o.to_json() for o in got]
    report = {
        "fire": args.fire,
        "evacuees": len(evs),
        "car_share": share,
        "start_positions": "residential OSM edges within 1 km of the final Camp Fire extent "
        "(no population data shipped), uniform by length",
        "found": "when the version in force first comes within 3 km, + up to 10 min",
        "timeline": {
            "versions": [v.version_id for v in versions],
            "start_local": t0.astimezone(PST).strftime("%H:%M"),
            "end_local": end_local.strftime("%H:%M"),
        },
        "config": {
            "dt_s": cfg.dt_s,
            "buffer_m": cfg.buffer_m,
            "overtaken_margin_m": cfg.overtaken_margin_m,
            "beta_s_per_m": cfg.beta,
            "traffic_window_s": cfg.traffic_window_s,
        },
        "zones": {z.id: {"name": z.name, "kind": z.kind} for z in zones},
        "policies": results,
        "wall_s": wall,
        "files": {},
    }
    report["files"] = {
        "table": str(write_table(out / "table.md", report)),
        "bars": str(write_bars(out / "outcomes.png", report)),
        "outcomes": str(out / "outcomes.json"),
    }
    if frames:
        report["files"]["timelapse"] = str(
            write_timelapse(
                out / "timelapse.png",
                gm=gm,
                versions=versions,
                version_s=vs,
                zones=zones,
                frames=frames,
                t0=t0,
            )
        )
    (out / "outcomes.json").write_text(json.dumps({"report": report, "evacuees": everyone}))
    return report


def run(args: argparse.Namespace) -> int:
    # deferred: loads PIL, matplotlib only when needed
    from sitl.evacuate.plots import table_text

    report = run_bench(args)
    if args.json:
        print(json.dumps(report, indent=1))
    else:
        print(table_text(report))
        for k, v in report["files"].items():
            print(f"  {k:9s} {v}")
    return 0
