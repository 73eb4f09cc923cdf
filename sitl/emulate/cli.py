"""``aeroresq emulate``: run the emulated fleet (the main job) and write report.json + figures."""

from __future__ import annotations

import argparse
import json
from typing import Any

from companion.sd import CAMERAS, DETECTORS
from missions.cliutil import any_int, finite_float, number, positive_int
from missions.errors import InputError
from sitl.emulate.failsafe_report import failsafe_lines
from sitl.emulate.fault_run import emulation_heartbeat_s
from sitl.emulate.run import FLEETS, EmulateConfig, run_emulation
from sitl.evacuate.bench import parse_share
from sitl.scenarios.faults import add_fault_args, faults_from_args, preset

DEFAULT_FIRE = "paradise"
PARADISE_AT = "08:30"  # the paradise version the fleet plans on (HH:MM local)


def resolve_defaults(args: argparse.Namespace) -> argparse.Namespace:
    """Fill ``--fire/--at/--fleet/--duration`` the user left out (in place; returns ``args``).

    What was typed wins; else a ``--scenario`` preset's fleet, fire and duration; else the
    command's defaults. ``--at`` defaults to 08:30 on paradise and to the fire's final
    version elsewhere (palisades versions are ISO date-times, not HH:MM).
    """
    defaults = dict(
        getattr(args, "emulate_defaults", None)
        or {"fire": DEFAULT_FIRE, "fleet": "small", "duration": 1800.0}
    )
    if getattr(args, "scenario", None):
        p = preset(args.scenario)
        defaults.update(fire=p.fire, fleet=p.fleet, duration=p.duration_s)
    for name in ("fire", "fleet", "duration"):
        if getattr(args, name, None) is None:
            setattr(args, name, defaults[name])
    if getattr(args, "at", None) is None:
        args.at = PARADISE_AT if str(args.fire).lower() == DEFAULT_FIRE else None
    return args


def add_emulate_args(
    p: argparse.ArgumentParser,
    *,
    fleet: str = "small",
    duration_s: float = 1800.0,
    speedup: float = 10.0,
) -> None:
    # --fire, --at, --fleet and --duration default to None: a --scenario preset brings its own
    # (sitl.scenarios.faults.Preset), and only what the user typed overrides it (resolve_defaults).
    p.add_argument(
        "--fire",
        default=None,
        help="paradise (default) or palisades: fires with a road graph (a --scenario: its own fire)",
    )
    p.add_argument(
        "--at",
        default=None,
        help="perimeter version (paradise: HH:MM local, default 08:30; other fires: their final one)",
    )
    p.add_argument(
        "--fleet",
        default=None,
        choices=list(FLEETS),
        help=f"small 3+10, medium 5+20, large 8+40, xl 80+400 (default {fleet}; "
        "a --scenario: its own fleet)",
    )
    p.add_argument(
        "--cd", type=positive_int, default=None, help="CDs (with --sd: a fleet of any size)"
    )
    p.add_argument("--sd", type=positive_int, default=None, help="SDs (with --cd)")
    p.add_argument(
        "--duration",
        type=finite_float,
        default=None,
        help=f"surveillance time, fleet seconds (default {duration_s:g}; a --scenario: its own)",
    )
    p.set_defaults(emulate_defaults={"fire": DEFAULT_FIRE, "fleet": fleet, "duration": duration_s})
    p.add_argument(
        "--max-time",
        type=finite_float,
        default=None,
        help="give up after this much fleet time (default: duration + 4 h of walking)",
    )
    p.add_argument(
        "--speedup", type=finite_float, default=speedup, help="fleet seconds per wall second"
    )
    p.add_argument("--store", default="sqlite", choices=["sqlite", "iotdb"])
    p.add_argument(
        "--iotdb-nodes", default=None, help="HOST:PORT,... of a running IoTDB (default: start one)"
    )
    p.add_argument(
        "--detector",
        default="replay",
        choices=list(DETECTORS),
        help="replay: the emulation's label replay (not a real detector, for large fast runs); "
        "onnx/torch/tensorrt: the real person+pose and fire models on every frame",
    )
    p.add_argument(
        "--camera",
        default="rgb",
        choices=list(CAMERAS),
        help="thermal: real HIT-UAV thermal frames (sitl/emulate/images_thermal) and, with a "
        "real --detector, the thermal person/car model; requests at the person's ground position",
    )
    p.add_argument(
        "--frame-interval",
        type=number(lo=0.01, hi=100, what="seconds between frames in [0.01, 100]"),
        default=2.0,
        help="fleet s between an SD's frames (paper: 2); a DNN fleet may need more",
    )
    p.add_argument(
        "--planner", default="fast", choices=["fast", "paper"], help="escape planner on the CDs"
    )
    p.add_argument(
        "--mtls", action="store_true", help="run every gRPC link over mTLS (fleet CA in OUT/certs)"
    )
    p.add_argument("--sds-per-process", type=any_int, default=10, help="SDs sharing one process")
    p.add_argument(
        "--serial-sd",
        type=number(lo=0, integer=True, what="a count >= 0"),
        default=0,
        help="this many SDs reach their autopilot over a serial pty (serial:PATH:921600), as on a UART",
    )
    p.add_argument("--seed", type=any_int, default=0)
    p.add_argument(
        "--ignore-energy",
        action="store_true",
        help="plan even when the battery model says the fleet cannot cover the perimeter",
    )
    p.add_argument(
        "--timeline",
        action="store_true",
        help="the fire moves: replay the fire's dated versions from the first (paradise: 06:25) and "
        "push each to every CD, which reroutes (report: moving_fire)",
    )
    p.add_argument(
        "--static-fire",
        action="store_true",
        help="keep the planning perimeter for the whole run (default with no --at: the fire moves)",
    )
    p.add_argument(
        "--mode-share",
        default="car=0.8",
        metavar="car=F",
        help="share of evacuees in cars, drawn per request (default car=0.8; the rest walk)",
    )
    p.add_argument(
        "--heartbeat-interval-s",
        type=finite_float,
        default=None,
        help="CD heartbeat period in fleet s; a peer is lost after 3 silent periods "
        "(default with faults: max(3, 1.0 x speedup), so detection fits a short run; else the paper's 30)",
    )
    p.add_argument(
        "--autopilot",
        default="ours",
        metavar="ours|arducopter[:N|:cds|:sds|:ID,...]",
        help="fly these drones on real ArduCopter SITL processes: all, the first N of "
        "CDs-then-SDs, the CDs, the SDs, or the ids listed; the base station uploads their missions "
        "(the binary: $ARDUPILOT_SITL or ../shared/tools/ardupilot/arducopter)",
    )
    p.add_argument(
        "--map",
        default=None,
        metavar="[HOST:]PORT",
        help="serve the operator's live map during the run (loopback unless HOST; 0 picks a port, "
        "written to OUT/status/map.port)",
    )
    p.add_argument("--map-token", default=None, help="the map's token (required off loopback)")
    p.add_argument(
        "--spares",
        type=number(lo=0, hi=64, integer=True, what="a spare-SD count"),
        default=None,
        help="the fleet's spare pool: SDs on the pad at the base, launched by the battery watch "
        "to take over a drone before its reserve (default 0; a --scenario: its own)",
    )
    p.add_argument(
        "--cd-spares",
        type=number(lo=0, hi=16, integer=True, what="a spare-CD count"),
        default=0,
        help="CDs in the spare pool: one is started when a CD's battery nears its reserve, flies "
        "to that CD's hover point and takes its open requests (ownership move); the old CD flies "
        "home and leaves the fleet (default 0)",
    )

    add_fault_args(p)
    p.add_argument(
        "--out", required=True, help="output folder (report.json, figures, logs, stores)"
    )


def config_from_args(args: argparse.Namespace) -> Any:
    n_cd, n_sd = getattr(args, "cd", None), getattr(args, "sd", None)
    if (n_cd is None) != (n_sd is None) or min(n_cd or 1, n_sd or 1) < 1:
        raise InputError(f"--cd and --sd go together, each >= 1 (got --cd {n_cd} --sd {n_sd})")
    if n_cd is not None:
        args.fleet = f"{n_cd}+{n_sd}"
    typed_at = getattr(args, "at", None)
    resolve_defaults(args)
    # the fire moves by default (dated versions pushed to the CDs); --at or --static-fire pin it
    timeline = bool(getattr(args, "timeline", False)) or (
        typed_at is None
        and not getattr(args, "static_fire", False)
        and not getattr(args, "scenario", None)
        and not getattr(args, "fault", None)
        and str(getattr(args, "fire", "")).lower() == "paradise"
    )
    if timeline:
        # deferred: loads cryptography, grpc only when needed
        from sitl.timeline.emulate import TIMELINE_START_AT

        args.at = TIMELINE_START_AT

    faults = [str(f) for f in faults_from_args(args)]
    hb = getattr(args, "heartbeat_interval_s", None)
    hb = hb if hb is not None else (emulation_heartbeat_s(args.speedup) if faults else 30.0)
    spares = getattr(args, "spares", None)
    if spares is None:
        spares = preset(args.scenario).spares if getattr(args, "scenario", None) else 0
    if not 0 <= spares <= 64:
        raise InputError(f"--spares {spares}: the pool holds 0 to 64 spare SDs")
    cd_spares = int(getattr(args, "cd_spares", 0) or 0)
    if not 0 <= cd_spares <= 16:
        raise InputError(f"--cd-spares {cd_spares}: the pool holds 0 to 16 spare CDs")
    return EmulateConfig(
        spares=spares,
        cd_spares=cd_spares,
        faults=faults,
        heartbeat_interval_s=hb,
        fire=args.fire,
        at=args.at,
        fleet=args.fleet,
        duration_s=args.duration,
        max_time_s=args.max_time,
        speedup=args.speedup,
        store=args.store,
        iotdb_nodes=args.iotdb_nodes,
        detector=args.detector,
        camera=args.camera,
        frame_interval_s=args.frame_interval,
        planner=args.planner,
        mtls=args.mtls,
        sds_per_process=args.sds_per_process,
        serial_sd=getattr(args, "serial_sd", 0),
        seed=args.seed,
        ignore_energy=args.ignore_energy,
        out=args.out,
        car_share=parse_share(getattr(args, "mode_share", "car=0.8")),
        extra={
            **({"timeline": True} if timeline else {}),
            **(
                {"autopilot": args.autopilot}
                if getattr(args, "autopilot", "ours") != "ours"
                else {}
            ),
            **(
                {"map": args.map, "map_token": args.map_token} if getattr(args, "map", None) else {}
            ),
        },
    )


def headline(report: dict[str, Any]) -> str:
    r, lat = report["requests"], report["latency_ms"]
    e2e = lat["end_to_end"]
    fails = "".join(
        f"\n{f['kind']} {f['drone']} @ {f['at_s']} s: detected after {f['detected_after_s']} s, "
        f"reassigned {f['reassigned']} in {f['rebalance_ms']} ms, lost {f['lost']}"
        for f in report.get("failures", [])
    ) + failsafe_lines(report)
    drain = report.get("drain")
    drained = (
        ""
        if not drain
        else (
            f" | drain {drain['wall_s']} s"
            + (
                ""
                if drain["complete"]
                else f" (gave up: {drain['buffered_left']} buffered, {drain['queued_left']} queued)"
            )
        )
    )
    return (
        fails.lstrip("\n")
        + ("\n" if fails else "")
        + (
            f"requests {r['total']}: processed {r['processed']}, active {r['active']}, pending {r['pending']}, "
            f"lost {r['lost']} | end-to-end p50 {e2e['p50']} ms, p99 {e2e['p99']} ms, max {e2e['max']} ms "
            f"| route p50 {lat['route']['p50']} ms{_late_routes(lat)} | wall {report['wall_s']} s"
            f"{drained}"
        )
        + _outcome_lines(report.get("outcomes"))
    )


def _late_routes(lat: dict[str, Any]) -> str:
    late = lat.get("late_route") or {}
    if not late.get("n"):
        return ""
    return f" | {late['n']} routed late (no route at first): p50 {late['p50']} ms"


def _outcome_lines(outcomes: dict[str, Any] | None) -> str:
    """One line per policy: reached / overtaken / en route / no route, time to safety."""
    if not outcomes:
        return ""
    lines = []
    src = outcomes.get("sources", {})
    rows = dict(outcomes.get("policies", {}))
    if "replay_aeroresq" in outcomes:
        rows["aeroresq*"] = outcomes["replay_aeroresq"]
    for name, o in rows.items():
        t = o["time_to_safety_s"]
        p50 = "-" if t["p50"] is None else f"{t['p50'] / 60:.1f}"
        lines.append(
            f"\n  {name:9s} {o['reached']:5d} of {o['evacuees']} reached safety, "
            f"{o['overtaken']} overtaken, {o['en_route']} en route, {o['no_route']} no route "
            f"| time to safety p50 {p50} min" + ("" if name == "aeroresq" else "  (replay)")
        )
    if src:
        lines.append(
            "\n  (replay: the same requests through sitl.evacuate.sim; aeroresq*: the fleet's policy)"
        )
    return "".join(lines)


def _run(args: argparse.Namespace) -> int:
    report = run_emulation(config_from_args(args))
    print(headline(report))
    print(
        json.dumps(
            {
                "report": f"{args.out}/report.json",
                "figures": [
                    f"{args.out}/fig_latency.png",
                    f"{args.out}/fig_store.png",
                    f"{args.out}/fig_map.png",
                    *report.get("figures", []),
                ],
            }
        )
    )
    return 0


def register(subparsers: Any) -> None:
    p = subparsers.add_parser(
        "emulate",
        help="run the whole fleet on this machine (the main job)",
        description="Emulate the fleet: base station, CDs and SDs as processes over "
        "loopback, each drone on its own SITL vehicle; writes report.json.",
    )
    add_emulate_args(p)
    p.set_defaults(func=_run)
