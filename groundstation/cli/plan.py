"""``aeroresq gs plan`` and ``aeroresq gs feasibility``: fleet missions and the feasibility table."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

from tqdm import tqdm

from groundstation.planning.feasibility import feasibility_table, format_table
from groundstation.planning.fleet_plan import DEFAULT_CD_ALT_M, DEFAULT_SD_ALT_M, FleetPlan
from groundstation.planning.planner import fleet_counts, plan_fleet
from missions.cliutil import (
    add_fire_args,
    non_negative_float,
    non_negative_int,
    number,
    positive_int,
)
from missions.densify import OutlineRule
from missions.energy import Airframe
from missions.errors import InputError
from missions.fires import resolve_perimeter
from missions.geodesy import parse_latlon
from missions.missionfiles import write_mission_geojson, write_plan, write_wpl
from missions.partition import InsufficientFleet
from missions.planfolder import check_target, write_plan_folder

FLEET_SIZE = number(lo=1, hi=256, integer=True, what="a drone count")
ITERATIONS = number(lo=1, hi=100, integer=True, what="an iteration count")
ALTITUDE = number(lo=0, hi=500, lo_open=True, what="an altitude above home in m")


def register(subparsers: Any) -> None:
    p = subparsers.add_parser(
        "plan",
        help="plan the fleet's missions for a fire and write mission files",
        description="Partition the perimeter among service drones (paper §4.1), place "
        "coordinators (§4.2), check batteries, write .plan/.waypoints/GeoJSON.",
    )
    add_fire_args(p)
    p.add_argument(
        "--fleet",
        choices=["small", "medium", "large"],
        default=None,
        help="the paper's fleets: small 10 SD + 3 CD, medium 20 + 5, large 40 + 8",
    )
    p.add_argument("--sd", type=FLEET_SIZE, default=None, help="number of service drones")
    p.add_argument("--cd", type=FLEET_SIZE, default=None, help="number of coordinator drones")
    p.add_argument(
        "--base",
        default=None,
        metavar="LAT,LON",
        help="base station (home and rally point); default: 500 m outside the flown outline, "
        "minimising the farthest waypoint",
    )
    p.add_argument("--seed", type=non_negative_int, default=0)
    p.add_argument("--iterations", type=ITERATIONS, default=1, help="k-means iterations (paper: 1)")
    p.add_argument(
        "--sd-alt", type=ALTITUDE, default=DEFAULT_SD_ALT_M, help="SD survey altitude, m above home"
    )
    p.add_argument(
        "--cd-alt", type=ALTITUDE, default=DEFAULT_CD_ALT_M, help="CD hover altitude, m above home"
    )
    p.add_argument(
        "--reserve",
        type=number(lo=0, hi=1, hi_open=True, what="a battery reserve fraction"),
        default=None,
        help="battery reserve fraction in [0, 1) (default 0.2)",
    )
    p.add_argument(
        "--energy-scope",
        choices=["survey", "sortie"],
        default="survey",
        help="what must fit the battery: the cluster path (paper) or the whole sortie",
    )
    p.add_argument(
        "--no-energy-check", action="store_true", help="plan even if a route does not fit"
    )
    p.add_argument(
        "--outline",
        choices=["auto", "rings", "dissolve"],
        default="auto",
        help="how polygons become flown rings (see missions.densify)",
    )
    p.add_argument(
        "--min-area",
        type=non_negative_float,
        default=OutlineRule.min_area_m2,
        help="polygons smaller than this (m²) are not flown",
    )
    p.add_argument("--holes", action="store_true", help="also fly the rings of holes")
    p.add_argument("--out", required=True, help="output folder")
    p.add_argument("--json", action="store_true", help="print plan.json to stdout")
    p.set_defaults(func=run_plan)

    f = subparsers.add_parser(
        "feasibility", help="the feasibility table: 4 fires × SMALL/MEDIUM/LARGE vs the paper"
    )
    f.add_argument("--seeds", type=positive_int, default=10, help="seeds tried per cell")
    f.add_argument("--iterations", type=ITERATIONS, default=1)
    f.add_argument("--json", action="store_true")
    f.set_defaults(func=run_feasibility)


def _write(plan: FleetPlan, out: Path, *, geometry: Any) -> list[Path]:
    """Write the plan folder atomically with its manifest (:mod:`missions.planfolder`)."""
    # deferred: loads PIL, matplotlib only when needed
    from groundstation.planning.mapplot import plot_plan

    drones = [s.drone_id for s in plan.sd] + [c.drone_id for c in plan.cd]

    def write(d: Path) -> list[tuple[str | None, str, Path]]:
        written: list[tuple[str | None, str, Path]] = []
        for did in tqdm(
            drones,
            desc="mission files",
            unit="drone",
            file=sys.stderr,
            disable=not sys.stderr.isatty(),
        ):
            m = plan.mission_file(did)
            write_plan(d / f"{did}.plan", m)
            write_wpl(d / f"{did}.waypoints", m.items)
            write_mission_geojson(d / f"{did}.geojson", m, name=did)
            for role in ("plan", "waypoints", "geojson"):
                written.append((did, role, d / f"{did}.{role}"))
        (d / "plan.json").write_text(json.dumps(plan.summary(), indent=2) + "\n")
        written.append((None, "summary", d / "plan.json"))
        written.append((None, "map", plot_plan(plan, geometry=geometry, path=d / "partition.png")))
        return written

    return write_plan_folder(out, drones=drones, write=write)


def run_plan(args: argparse.Namespace) -> int:
    n_sd, n_cd = fleet_counts(args.fleet, n_sd=args.sd, n_cd=args.cd)
    check_target(Path(args.out))  # before minutes of planning, not after
    perimeter = resolve_perimeter(fire=args.fire, perimeter_path=args.perimeter, at=args.at)
    try:
        base = parse_latlon(args.base) if args.base else None
    except ValueError as exc:
        raise InputError(f"--base: {exc}") from None
    af = Airframe() if args.reserve is None else Airframe(reserve_frac=args.reserve)
    rule = OutlineRule(mode=args.outline, min_area_m2=args.min_area, holes=args.holes)
    try:
        plan = plan_fleet(
            perimeter=perimeter,
            n_sd=n_sd,
            n_cd=n_cd,
            base_latlon=base,
            seed=args.seed,
            iterations=args.iterations,
            airframe=af,
            sd_alt_m=args.sd_alt,
            cd_alt_m=args.cd_alt,
            outline_rule=rule,
            energy_scope=args.energy_scope,
            check_energy=not args.no_energy_check,
        )
    except InsufficientFleet as exc:
        print(f"aeroresq: infeasible: {exc}", file=sys.stderr)
        print(
            "  try more SDs (--sd), another --seed, more --iterations, or --no-energy-check to plan anyway",
            file=sys.stderr,
        )
        return 3
    written = _write(plan, Path(args.out), geometry=perimeter.geometry)
    s = plan.summary()
    if args.json:
        print(json.dumps(s, indent=2))
        return 0
    o = s["outline"]
    print(
        f"{plan.fire} ({plan.perimeter_version}): {len(plan.sd)} SD + {len(plan.cd)} CD, seed {plan.seed}, "
        f"{plan.iterations} k-means iteration(s)"
    )
    print(
        f"outline: {o['mode']} (asked {o['requested_mode']}), {o['polygons_flown']} of {o['polygons_in']} "
        f"polygons flown, {o['dropped_polygons']} dropped below {o['min_area_m2']:g} m² "
        f"({o['dropped_area_m2']:.0f} m²); " + "; ".join(o["notes"])
    )
    print(f"base: {plan.base_latlon[0]:.6f},{plan.base_latlon[1]:.6f} ({plan.base_note})")
    e = s["energy"]
    print(
        f"energy: {e['airframe']}, {e['usable_wh']} Wh usable, {e['cruise_power_w']} W at {e['speed_mps']} m/s; "
        f"enforced scope: {e['scope_enforced']}; every sortie fits: {e['all_sorties_feasible']}"
    )
    print(
        f"{'drone':<7} {'wps':>5} {'survey km':>9} {'sortie km':>9} {'time min':>8} {'Wh':>7} "
        f"{'survey Wh':>9} sortie"
    )
    for d in s["service_drones"]:
        print(
            f"{d['id']:<7} {d['waypoints']:>5} {d['survey_m'] / 1000:>9.2f} {d['distance_m'] / 1000:>9.2f} "
            f"{d['flight_time_s'] / 60:>8.1f} {d['energy_wh']:>7.1f} {d['survey_energy_wh']:>9.1f} "
            f"{'ok' if d['sortie_feasible'] else 'over battery'}"
        )
    for c in s["coordinator_drones"]:
        print(
            f"{c['id']:<7} hover {c['hover_lat_deg']:.6f},{c['hover_lon_deg']:.6f} at {c['alt_m']:g} m, "
            f"{c['transit_m'] / 1000:.2f} km from base, can hover {c['hover_endurance_s'] / 60:.0f} min"
        )
    print(
        f"fence: {s['fence']['vertices']} vertices, max {s['fence']['max_alt_m']:g} m; rally = base"
    )
    for w in s["warnings"]:
        print(f"warning: {w}")
    print(f"planned in {s['timings_ms']['total']:.0f} ms; wrote {len(written)} files to {args.out}")
    return 0


def run_feasibility(args: argparse.Namespace) -> int:
    rows = feasibility_table(
        n_seeds=args.seeds, iterations=args.iterations, progress=sys.stderr.isatty()
    )
    if args.json:
        print(json.dumps([{**r.__dict__, "agrees": r.agrees} for r in rows], indent=2))
    else:
        print(format_table(rows))
    return 0
