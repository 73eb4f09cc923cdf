"""mAP of the committed fire/smoke ONNX on a YOLO-format split, with our own runtime (no torch).

    .venv/bin/python models/eval_fire.py ../shared/data/fire/valid --imgsz 640

Runs ``companion.perception`` (ONNX Runtime, numpy letterbox/NMS) at conf 0.001 as
Ultralytics' validator does, matches predictions to labels greedily by IoU per class,
and reports AP50 and AP50-95 with 101-point interpolation (the COCO/Ultralytics rule).
Source class 1 (``default``, whole-frame boxes on fire-free frames) is ignored; source
class 2 (``smoke``) is our class 1. Numbers land close to, not bit-equal with,
``yolo val`` (which batches rectangular letterboxes differently).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from companion.perception.detectors import MODELS, YoloDetector, models_dir
from companion.perception.postprocess import iou_matrix
from companion.perception.runners import OnnxRuntimeRunner
from companion.perception.sources import read_image

SOURCE_TO_OURS = {0: 0, 2: 1}
IOUS = np.linspace(0.5, 0.95, 10)


def greedy_tp(
    pred_xyxy: NDArray[np.float64],
    conf: NDArray[np.float64],
    gt_xyxy: NDArray[np.float64],
    ious: Any,
) -> NDArray[np.bool_]:
    """True positives per prediction and IoU threshold: by score, each to its best free box."""
    tp = np.zeros((len(pred_xyxy), len(ious)), bool)
    if len(pred_xyxy) and len(gt_xyxy):
        iou = iou_matrix(pred_xyxy, gt_xyxy)
        for t, thr in enumerate(ious):
            used = np.zeros(len(gt_xyxy), bool)
            for i in np.argsort(-conf, kind="stable"):
                cand = np.where((iou[i] >= thr) & ~used)[0]
                if len(cand):
                    j = cand[np.argmax(iou[i, cand])]
                    used[j] = True
                    tp[i, t] = True
    return tp


def _ap(tp: NDArray[np.bool_], conf: NDArray[np.float64], n_gt: int) -> float:
    if n_gt == 0:
        return float("nan")
    if len(conf) == 0:
        return 0.0
    order = np.argsort(-conf, kind="stable")
    tpc = np.cumsum(tp[order])
    fpc = np.cumsum(~tp[order])
    recall = tpc / n_gt
    precision = tpc / (tpc + fpc)
    mrec = np.concatenate(([0.0], recall, [1.0]))
    mpre = np.concatenate(([1.0], precision, [0.0]))
    mpre = np.flip(np.maximum.accumulate(np.flip(mpre)))
    x = np.linspace(0, 1, 101)
    return float(np.trapezoid(np.interp(x, mrec, mpre), x))


def read_labels(path: Path, w: int, h: int) -> tuple[NDArray[np.int64], NDArray[np.float64]]:
    cls, boxes = [], []
    if path.exists():
        for line in path.read_text().splitlines():
            p = line.split()
            if not p or int(p[0]) not in SOURCE_TO_OURS:
                continue
            cx, cy, bw, bh = (float(v) for v in p[1:5])
            cls.append(SOURCE_TO_OURS[int(p[0])])
            boxes.append(
                [(cx - bw / 2) * w, (cy - bh / 2) * h, (cx + bw / 2) * w, (cy + bh / 2) * h]
            )
    return np.array(cls, np.int64), np.array(boxes, np.float64).reshape(-1, 4)


def evaluate(split: Path, *, imgsz: int = 640, onnx: Path | None = None) -> dict[str, Any]:
    """mAP50, mAP50-95 and per-class AP of the fire ONNX on ``split`` (images/ + labels/)."""
    spec = MODELS["fire"]
    det = YoloDetector(
        OnnxRuntimeRunner(onnx or models_dir() / spec.onnx, rebuild=spec.rebuild),
        name="fire",
        imgsz=imgsz,
        conf=0.001,
        labels=spec.labels,
    )
    images = sorted((split / "images").glob("*.jpg"))
    if not images:
        raise SystemExit(f"no images in {split}/images")
    nc = len(spec.labels)
    tps: list[list[NDArray[np.bool_]]] = [[] for _ in range(nc)]
    confs: list[list[NDArray[np.float64]]] = [[] for _ in range(nc)]
    n_gt = np.zeros(nc, np.int64)
    for p in images:
        img = read_image(p)
        gcls, gbox = read_labels(split / "labels" / f"{p.stem}.txt", img.shape[1], img.shape[0])
        raw = det.raw(img)
        for c in range(nc):
            g = gbox[gcls == c]
            n_gt[c] += len(g)
            sel = raw.cls == c
            pb, pc = raw.boxes_xyxy[sel].astype(np.float64), raw.conf[sel].astype(np.float64)
            tp = greedy_tp(pb, pc, g, IOUS)
            tps[c].append(tp)
            confs[c].append(pc)
    per_class = {}
    ap50s, aps = [], []
    for c in range(nc):
        tp = np.concatenate(tps[c]) if tps[c] else np.zeros((0, len(IOUS)), bool)
        cf = np.concatenate(confs[c]) if confs[c] else np.zeros(0)
        ap_t = [_ap(tp[:, t], cf, int(n_gt[c])) for t in range(len(IOUS))]
        per_class[spec.labels[c]] = {
            "AP50": ap_t[0],
            "AP50_95": float(np.mean(ap_t)),
            "labels": int(n_gt[c]),
        }
        ap50s.append(ap_t[0])
        aps.append(float(np.mean(ap_t)))
    return {
        "images": len(images),
        "imgsz": imgsz,
        "mAP50": float(np.nanmean(ap50s)),
        "mAP50_95": float(np.nanmean(aps)),
        "per_class": per_class,
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("split", type=Path, help="a folder with images/ and labels/ (e.g. fire/valid)")
    ap.add_argument("--imgsz", type=int, default=640)
    ap.add_argument("--onnx", type=Path, default=None)
    args = ap.parse_args(argv)
    print(json.dumps(evaluate(args.split, imgsz=args.imgsz, onnx=args.onnx), indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
