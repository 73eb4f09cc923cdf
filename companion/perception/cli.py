"""``aeroresq companion detect``: run a detector on image files."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

from companion.perception.base import Detection
from companion.perception.detectors import BACKENDS, MODELS, load_detector
from companion.perception.errors import PerceptionError
from companion.perception.sources import read_image
from companion.perception.tiling import TiledDetector
from missions.cliutil import number


def detection_json(d: Detection) -> dict[str, Any]:
    """One detection as the ``--json`` output has it."""
    out: dict[str, Any] = {
        "label": d.label,
        "conf": round(d.conf, 4),
        "box_xyxy": [round(v, 1) for v in d.box_xyxy],
    }
    if d.label == "person":
        out["keypoints"] = (
            None if d.keypoints is None else [[round(float(v), 3) for v in k] for k in d.keypoints]
        )
        out["pose_class"] = d.pose_class
    return out


def _run(args: argparse.Namespace) -> int:
    try:
        det: Any = load_detector(args.model, backend=args.backend, imgsz=args.imgsz, conf=args.conf)
        if args.tiles:
            det = TiledDetector(det)
    except PerceptionError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    results: list[dict[str, Any]] = []
    rc = 0
    for name in args.images:
        try:
            dets = det.detect_image(read_image(Path(name)))
        except PerceptionError as exc:
            print(f"error: {exc}", file=sys.stderr)
            results.append({"image": name, "error": str(exc), "detections": []})
            rc = 1
            continue
        results.append({"image": name, "detections": [detection_json(d) for d in dets]})
        if not args.json:
            print(f"{name}: {len(dets)} detection(s)")
            for d in dets:
                pose = f" pose={d.pose_class}" if d.label == "person" else ""
                box = ", ".join(f"{v:.0f}" for v in d.box_xyxy)
                print(f"  {d.label:<7} {d.conf:.2f}  [{box}]{pose}")
    if args.json:
        json.dump(results, sys.stdout, indent=1)
        print()
    return rc


def register(subparsers: Any) -> None:
    p = subparsers.add_parser(
        "detect",
        help="run the person/pose, fire/smoke or thermal person/car detector on images",
        description="Run a detector on image files. Person detection needs oblique views: "
        "from straight above, COCO-trained models find almost nobody (models/PERSON_POSE.md).",
    )
    p.add_argument("images", nargs="+", metavar="IMAGE")
    p.add_argument("--model", choices=sorted(MODELS), default="person")
    p.add_argument("--backend", choices=BACKENDS, default="onnx")
    p.add_argument(
        "--imgsz",
        type=number(lo=32, hi=4096, integer=True, multiple_of=32, what="an input size"),
        default=None,
        help="network input size, a multiple of 32 (default: 640 person/thermal, 320 fire)",
    )
    p.add_argument(
        "--tiles",
        action="store_true",
        help="run on 2x2 overlapping tiles, each enlarged to --imgsz (small people; ~4x the time)",
    )
    p.add_argument(
        "--conf",
        type=number(lo=0, hi=1, what="a score threshold"),
        default=None,
        help="score threshold in [0, 1] (default: 0.15 thermal, 0.25 person/fire)",
    )
    p.add_argument("--json", action="store_true", help="print a JSON list, one entry per image")
    p.set_defaults(func=_run)
