"""``aeroresq companion sd``: run one or several service drones (frames → detector → requests)."""

from __future__ import annotations

import argparse
from typing import Any

from companion.sd import CAMERAS, DETECTORS
from missions.cliutil import add_fire_args, any_int, finite_float, positive_float
from missions.errors import InputError


def _pairs(text: str) -> dict[str, str]:
    out = {}
    for part in filter(None, (p.strip() for p in text.split(","))):
        key, sep, val = part.partition("=")
        if not sep or not key or not val:
            raise InputError(f"--mavlink expects SD=URL[,SD=URL...], got {part!r}")
        out[key] = val
    return out


def _run(args: argparse.Namespace) -> int:
    # deferred: loads PIL, cryptography, grpc, ... only when needed
    from companion.sd.runtime import SdConfig, ServiceDroneProcess, load_coordinators
    from missions.fires import resolve_perimeter

    perimeter = None
    if args.fire or args.perimeter:
        perimeter = resolve_perimeter(fire=args.fire, perimeter_path=args.perimeter, at=args.at)
    cfg = SdConfig(
        sd_ids=[s for s in args.ids.split(",") if s],
        mavlink_urls=_pairs(args.mavlink),
        coordinators=load_coordinators(args.coordinators),
        frames_dir=args.frames,
        duration_s=args.duration,
        base_station=args.base_station,
        perimeter=perimeter,
        detector=args.detector,
        camera=args.camera,
        frame_interval_s=args.frame_interval,
        certs_dir=args.certs,
        speedup=args.speedup,
        anchor_wall_s=args.anchor_wall_s,
        port_file=args.port_file,
        status_file=args.status_file,
        stats_file=args.stats_file,
        outbox_dir=args.outbox_dir,
        p_start=args.p_start,
        p_end=args.p_end,
        seed=args.seed,
    )
    return ServiceDroneProcess(cfg).run()


def register(subparsers: Any) -> None:
    p = subparsers.add_parser(
        "sd",
        help="run service drones",
        description="Run service drones: fly, take frames, detect, send requests.",
    )
    p.add_argument("--ids", required=True, help="comma-separated SD ids hosted by this process")
    p.add_argument("--mavlink", required=True, help="SD=URL pairs, e.g. sd0=tcp:127.0.0.1:5760")
    p.add_argument(
        "--coordinators", required=True, help="JSON list of {c_id, target, lat_deg, lon_deg}"
    )
    p.add_argument("--frames", required=True, help="labelled frame folder (labels.json)")
    p.add_argument(
        "--detector",
        default="replay",
        choices=list(DETECTORS),
        help="replay: the emulation's label replay (not a real detector); onnx/torch/tensorrt: "
        "the real person+pose and fire models on that backend",
    )
    p.add_argument(
        "--camera",
        default="rgb",
        choices=list(CAMERAS),
        help="thermal: HIT-UAV frames (--frames), the thermal model, detections on the ground",
    )
    p.add_argument(
        "--frame-interval",
        type=positive_float,
        default=2.0,
        help="fleet s between frames (paper: 2)",
    )
    p.add_argument(
        "--duration", type=finite_float, required=True, help="surveillance time, fleet seconds"
    )
    add_fire_args(p)
    p.add_argument("--base-station", default=None, help="HOST:PORT of the BaseStation service")
    p.add_argument("--certs", default=None, help="fleet certificate folder (mTLS)")
    p.add_argument("--speedup", type=finite_float, default=1.0)
    p.add_argument("--anchor-wall-s", type=finite_float, default=None)
    p.add_argument("--port-file", default=None, help="write {sd_id: port} here")
    p.add_argument("--status-file", default=None)
    p.add_argument("--stats-file", default=None)
    p.add_argument(
        "--outbox-dir",
        default=None,
        help="folder of the durable outboxes (one SQLite file per SD; a restart resends "
        "what was not acknowledged)",
    )
    p.add_argument(
        "--p-start", type=finite_float, default=0.8, help="person-image probability at the start"
    )
    p.add_argument("--p-end", type=finite_float, default=0.2, help="... at the end")
    p.add_argument("--seed", type=any_int, default=0)
    p.set_defaults(func=_run)
