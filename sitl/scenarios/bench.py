"""``aeroresq bench failover``: rebalancing after a CD loss, and SD re-partition + upload.

Prints each figure beside its target:

* **rebalance**: 1,000 requests of a lost CD moved onto 7 survivors on a real store
  (SQLite; IoTDB with ``--store iotdb`` when the cluster of ``python -m sitl.iotdb
  ci-start`` runs), from detection to all reassigned and read back. Target ≤ 100 ms;
  the paper: 757 requests in 1,018 ms;
* **packing gap**: each bin-packing method's makespan over the brute-force optimum
  on small random cases;
* **SD re-partition**: one SD of a planned fleet lost; the unsurveyed perimeter
  re-partitioned among the survivors and uploaded and started on their SITL
  vehicles over MAVLink, from detection to every survivor in AUTO. Target ≤ 2 s.

This lives in ``sitl`` (not ``companion.fleet``) because it drives the base station's
replanner and the SITL, which the companion may not import.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import random
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

from companion.fleet.bench import bench_packing_gap, bench_rebalance
from companion.store import RequestStore, open_store
from missions.cliutil import any_int, finite_float
from missions.clock import SystemClock
from missions.errors import AeroResQError
from sitl.iotdb.state import load_state, state_path
from sitl.scenarios.faults import preset
from sitl.scenarios.preset_run import run_preset


def _iotdb_urls() -> list[str]:
    st = load_state()
    if not st or "cluster" not in st:
        raise AeroResQError(
            f"no IoTDB cluster state at {state_path()}: start one with "
            "`python -m sitl.iotdb ci-start`, or pass --store iotdb:HOST:PORT,..."
        )
    urls: list[str] = st["cluster"]["node_urls"]
    return urls


def _store_factory(spec: str, tmp: Path) -> Any:
    if spec == "sqlite":
        return lambda i: open_store(f"sqlite:{tmp / f'failover-{i}.db'}")
    if spec == "iotdb" or spec.startswith("iotdb:"):
        urls = _iotdb_urls() if spec == "iotdb" else spec.split(":", 1)[1].split("/")[0].split(",")

        def opener(i: int) -> RequestStore:
            db = f"bench_failover_{os.getpid()}_{i}"
            store = open_store(f"iotdb:{','.join(urls)}/{db}")
            close = store.close

            def close_and_drop() -> None:
                drop = getattr(store, "drop_database", None)
                if drop is not None:
                    drop()
                close()

            store.close = close_and_drop  # type: ignore[method-assign]
            return store

        return opener
    return lambda i: open_store(spec)


def _sitl_process(
    *, instances: int, home: tuple[float, float], speedup: float, timeout_s: float = 30.0
) -> tuple[subprocess.Popen[str], list[str]]:
    """``aeroresq sitl vehicle`` in its own process (as the vehicles are, in the field); its URLs."""
    exe = Path(sys.executable).with_name("aeroresq")
    cmd = [
        str(exe) if exe.exists() else "aeroresq",
        "sitl",
        "vehicle",
        "--instances",
        str(instances),
        "--home",
        f"{home[0]},{home[1]}",
        "--speedup",
        str(speedup),
        "--base-port",
        "0",
        "--ekf-settle-s",
        "2",
    ]
    proc = subprocess.Popen(cmd, stderr=subprocess.PIPE, stdout=subprocess.DEVNULL, text=True)
    urls: list[str] = []
    deadline = time.monotonic() + timeout_s
    assert proc.stderr is not None
    while len(urls) < instances and time.monotonic() < deadline:
        line = proc.stderr.readline()
        if not line:
            break
        m = re.match(r"vehicle \d+: sysid \d+ (\S+)", line.strip())
        if m:
            urls.append(m.group(1))
    if len(urls) < instances:
        proc.kill()
        proc.wait()
        raise AeroResQError(f"the SITL process did not start {instances} vehicles: {' '.join(cmd)}")
    return proc, urls


def bench_sd_replan(
    *,
    fire: str = "kenneth",
    n_sd: int = 10,
    n_cd: int = 3,
    seed: int = 0,
    speedup: float = 5.0,
    alt_m: float = 40.0,
    out_dir: Path | None = None,
    separate_process: bool = True,
    lost_sd: str | None = None,
) -> dict[str, Any]:
    """Lose one SD of a planned fleet; re-partition and upload to the survivors' SITL vehicles.

    The vehicles run in their own process (``aeroresq sitl vehicle``) unless
    ``separate_process`` is False, so the base station's timing is not the SITL's.
    """
    # deferred: loads cryptography, grpc, pymavlink, ... only when needed
    from groundstation.planning.planner import plan_fleet
    from groundstation.planning.replan import unsurveyed_from_plan
    from groundstation.replan import VehicleFleet, remaining_waypoints, replan_after_sd_loss
    from groundstation.replan.vehicles import FLEET_LINK_CONFIG, FLEET_RETRY
    from missions.fires import load_fire
    from missions.mavlink import Vehicle
    from sitl.vehicle import SitlFleet

    perimeter = load_fire(fire)
    plan = plan_fleet(
        perimeter=perimeter, n_sd=n_sd, n_cd=n_cd, base_latlon=None, check_energy=False
    )
    rng = random.Random(seed)
    flown = {s.drone_id: rng.randint(1, max(1, len(s.route_latlon) - 1)) for s in plan.sd}
    pos = {s.drone_id: s.route_latlon[flown[s.drone_id] - 1] for s in plan.sd}
    rem = remaining_waypoints(
        missions={s.drone_id: s.route_latlon for s in plan.sd}, current_index=flown
    )
    lost = lost_sd if lost_sd is not None else plan.sd[len(plan.sd) // 2].drone_id
    if lost not in pos:
        raise AeroResQError(
            f"{lost!r} is not a service drone of the plan ({', '.join(sorted(pos))})"
        )
    survivors = [s.drone_id for s in plan.sd if s.drone_id != lost]
    unsurveyed = unsurveyed_from_plan(plan, surveyed=flown)

    async def run(urls: list[str]) -> Any:
        links = await asyncio.gather(
            *(
                Vehicle.connect(
                    urls[i], clock=SystemClock(), config=FLEET_LINK_CONFIG, retry=FLEET_RETRY
                )
                for i in range(len(survivors))
            )
        )
        vs = dict(zip(survivors, links, strict=True))
        try:
            await asyncio.gather(*(v.takeoff(alt_m=alt_m) for v in vs.values()))
            clock = SystemClock()
            return await replan_after_sd_loss(
                lost=[lost],
                remaining=rem,
                positions=pos,
                unsurveyed=unsurveyed,
                base_latlon=plan.base_latlon,
                sink=VehicleFleet(vs),
                clock=clock,
                alt_m=alt_m,
                detected_at_s=clock.monotonic(),
            )
        finally:
            for v in vs.values():
                await v.close()

    if separate_process:
        proc, urls = _sitl_process(instances=len(survivors), home=plan.base_latlon, speedup=speedup)
        try:
            res = asyncio.run(asyncio.wait_for(run(urls), 300))
        finally:
            proc.terminate()
            proc.wait(timeout=10)
    else:
        with SitlFleet(
            instances=len(survivors),
            home=plan.base_latlon,
            speedup=speedup,
            base_port=0,
            ekf_settle_s=2.0,
        ) as fleet:
            res = asyncio.run(asyncio.wait_for(run([v.url for v in fleet.vehicles]), 300))
    out = {
        "fire": fire,
        "n_sd": n_sd,
        "lost": lost,
        **res.summary(),
        "mission_items": sum(len(v) for v in res.missions.values()),
    }
    if out_dir is not None:
        # deferred: loads PIL, matplotlib, shapely only when needed
        from sitl.scenarios.plots import plot_repartition_map

        out["map"] = str(
            plot_repartition_map(
                before=rem,
                after=res.parts,
                lost=[lost],
                positions=pos,
                perimeter=perimeter,
                path=out_dir / "repartition.png",
            )
        )
    return out


def run_scenario(args: argparse.Namespace) -> int:
    """``--scenario NAME``: a preset on the fleet logic (virtual time) with a real store."""
    p = preset(args.scenario)
    out = Path(args.out) if args.out else None
    if out is not None:
        out.mkdir(parents=True, exist_ok=True)
    if p.name == "SD":
        f = p.parsed()[0]
        n = int(f.target[2:]) if f.target[2:].isdigit() else 7
        sd = bench_sd_replan(
            fire=args.sd_fire or p.fire,
            n_sd=args.sd_count or 40,
            n_cd=8,
            lost_sd=f"sd-{n}",
            out_dir=out,
        )
        report: dict[str, Any] = {"scenario": p.name, "sd_replan": sd}
        print(
            f"preset SD ({p.description}): {sd['lost']} lost, {sd['unsurveyed']} unsurveyed waypoints to "
            f"{len(sd['survivors'])} survivors; detection -> all flying the new plan "
            f"{sd['after_detection_s']:.3f} s (plan {sd['plan_ms']:.1f} ms, upload+start {sd['upload_ms']:.1f} ms)"
        )
    else:
        with tempfile.TemporaryDirectory(prefix="aeroresq-scenario-") as tmp:
            store = _store_factory(args.store, Path(tmp))(0)
            try:
                rep = run_preset(
                    p.name,
                    store=store,
                    fire=p.fire,
                    out_dir=out,
                    rate_scale=args.rate_scale,
                    progress=not args.json,
                )
            finally:
                store.close()
        report = {
            "scenario": p.name,
            "description": p.description,
            "store": args.store,
            "failures": rep.failures,
            "requests": {
                "total": rep.requests_total,
                "lost": rep.lost,
                "duplicated": rep.duplicated,
            },
            "open_by_cd": rep.open_by_cd,
            "roles": rep.roles,
            "maps": rep.maps,
            "intake_store_ms": rep.intake_store_ms,
        }
        if not args.json:
            print(f"preset {p.name}: {p.description}")
            print(
                f"  {rep.requests_total} requests into {args.store}; lost {rep.lost}, duplicated {rep.duplicated}"
            )
            for e in rep.failures:
                print(
                    f"  {e['kind']} {e['drone']} at {e['at_s']:.0f} s: detected after {e['detected_after_s']} s, "
                    f"{e['reassigned']} reassigned in {e['rebalance_ms']} ms, lost {e['lost']}"
                )
            print("  roles: " + ", ".join(rep.roles))
            im = rep.intake_store_ms
            if im.get("n"):
                d = im["during_failover"]
                print(
                    f"  store path of intake (the routed put, grouped per second): p50 {im['p50_ms']} ms, "
                    f"p99 {im['p99_ms']} ms; during failover (n {d['n']}): p50 {d['p50_ms']} ms, p99 {d['p99_ms']} ms"
                )
    if out is not None:
        (out / f"failures_{p.name}.json").write_text(json.dumps(report, indent=2) + "\n")
    if args.json:
        print(json.dumps(report, indent=2))
    return 0


def run(args: argparse.Namespace) -> int:
    if args.scenario:
        return run_scenario(args)
    report: dict[str, Any] = {}
    with tempfile.TemporaryDirectory(prefix="aeroresq-failover-") as tmp:
        try:
            factory = _store_factory(args.store, Path(tmp))
            report["rebalance"] = bench_rebalance(
                open_store=factory,
                n_requests=args.requests,
                n_cd=args.cds,
                per_survivor=args.per_survivor,
                repeat=args.repeat,
                method=args.method,
                progress=not args.json,
                warm=not args.cold,
            )
        except AeroResQError as exc:
            print(f"rebalance: skipped: {exc}", file=sys.stderr)
            report["rebalance"] = {"skipped": str(exc)}
    report["packing_gap"] = bench_packing_gap(cases=args.gap_cases)
    if not args.no_sd:
        try:
            report["sd_replan"] = bench_sd_replan(
                fire=args.sd_fire or "kenneth",
                n_sd=args.sd_count or 10,
                out_dir=Path(args.out) if args.out else None,
            )
        except (AeroResQError, ImportError) as exc:
            print(f"sd re-partition: skipped: {exc}", file=sys.stderr)
            report["sd_replan"] = {"skipped": str(exc)}
    if args.json:
        for r in report.get("rebalance", {}).get("runs", []):
            r.pop("lost_cd", None)
        print(json.dumps(report, indent=2))
        return 0
    rb = report["rebalance"]
    if "skipped" not in rb:
        print(
            f"rebalance ({args.store}, {rb['n_requests']} requests of 1 lost CD -> {rb['n_cd'] - 1} survivors, "
            f"{rb['repeat']} runs, {rb['method']}, {'warm' if rb['warm'] else 'cold'} client):"
        )
        print(
            f"  detection -> all reassigned: p50 {rb['rebalance_ms']['p50']:.1f} ms, "
            f"max {rb['rebalance_ms']['max']:.1f} ms   (target <= 100 ms; paper A: 757 in 1,018 ms)"
        )
        print(
            "  breakdown p50: "
            + ", ".join(
                f"{k.split('_')[0]} {rb[k]['p50']:.1f} ms"
                for k in ("query_ms", "pack_ms", "write_ms", "verify_ms")
            )
        )
        print(
            f"  reassigned {rb['reassigned']}, lost {rb['lost']}, duplicated {rb['duplicated']}; "
            f"makespan / lower bound <= {rb['makespan_over_lower_bound']}"
        )
    print(f"packing vs brute-force optimum ({args.gap_cases} cases, <= 8 requests, <= 4 CDs):")
    for m, g in report["packing_gap"].items():
        print(
            f"  {m:7s} mean {g['mean']:.4f}  p99 {g['p99']:.4f}  max {g['max']:.4f}  optimal in "
            f"{100 * g['optimal_share']:.1f} %"
        )
    sd = report.get("sd_replan")
    if sd and "skipped" not in sd:
        print(
            f"SD re-partition ({sd['fire']}, {sd['n_sd']} SDs, {sd['lost']} lost, {sd['unsurveyed']} unsurveyed "
            f"waypoints, {sd['mission_items']} items to {len(sd['survivors'])} SITL vehicles):"
        )
        print(
            f"  detection -> all survivors flying the new plan: {sd['after_detection_s']:.3f} s "
            f"(plan {sd['plan_ms']:.1f} ms, upload+start {sd['upload_ms']:.1f} ms; target <= 2 s)"
        )
    return 0


def register(subparsers: Any) -> None:
    p = subparsers.add_parser(
        "failover",
        help="CD-loss rebalancing and SD re-partition after detection",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument(
        "--store",
        default="sqlite",
        help="sqlite (temp files), iotdb (the ci-start cluster), or a store spec (default sqlite)",
    )
    p.add_argument(
        "--requests", type=any_int, default=1000, help="requests on the lost CD (default 1000)"
    )
    p.add_argument(
        "--cds", type=any_int, default=8, help="coordinators before the loss (default 8, LARGE)"
    )
    p.add_argument(
        "--per-survivor", type=any_int, default=100, help="requests each survivor already has"
    )
    p.add_argument("--repeat", type=any_int, default=3)
    p.add_argument("--method", default="lpt+ls", choices=["lpt", "ffd", "lpt+ls"])
    p.add_argument(
        "--cold",
        action="store_true",
        help="the client never read the peers' ownership before the loss (default: warm, "
        "as the heartbeat sweep keeps it)",
    )
    p.add_argument("--gap-cases", type=any_int, default=300)
    p.add_argument("--no-sd", action="store_true", help="skip the SD re-partition on the SITL")
    p.add_argument(
        "--sd-fire",
        default=None,
        help="fire of the SD re-partition (default kenneth; palisades for --scenario SD)",
    )
    p.add_argument(
        "--sd-count",
        type=any_int,
        default=None,
        help="SDs of the planned fleet (default 10, SMALL; 40, LARGE, for --scenario SD)",
    )
    p.add_argument("--out", default=None, help="write the re-partition map here")
    p.add_argument(
        "--scenario",
        default=None,
        choices=["A", "B", "C", "P", "SD"],
        help="run a failure preset instead (sitl.scenarios.PRESETS): CD presets on the fleet "
        "logic on virtual time with the real store; SD on the SITL (LARGE, Palisades)",
    )
    p.add_argument(
        "--rate-scale",
        type=finite_float,
        default=1.0,
        help="thin the paper's request rate for --scenario (e.g. 0.05 on IoTDB)",
    )
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=run)
