"""Score the thermal detector on HIT-UAV ``val/``: AP50 and recall, by altitude and camera angle.

Runs the exported ONNX through the product's own detector (``load_detector("thermal")``,
native, and :class:`~companion.perception.tiling.TiledDetector`), so the figures are what
``aeroresq companion detect --model thermal`` gives. Runs in the runtime venv::

    PYTHONPATH=. .venv/bin/python models/eval_thermal.py --data ../shared/data/thermal-persons

AP50: all detections down to ``conf 0.001`` ranked, greedy IoU >= 0.5 matching per
class, 101-point interpolated precision (as Ultralytics and COCO). Recall is at the
operating threshold (the product default, ``MODELS["thermal"].conf``: 0.15). Ground truth: ``Person`` ->
person, ``Car`` and ``OtherVehicle`` -> car (models/train_thermal.py); ``Bicycle`` and
``DontCare`` are not scored. Groups come from the file name
``<day 0 / night 1>_<altitude m>_<camera angle deg>_0_<frame>.jpg``.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from collections import defaultdict
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from tqdm import tqdm

from companion.perception.detectors import MODELS, load_detector, models_dir
from companion.perception.sources import read_image
from companion.perception.tiling import TiledDetector
from companion.sd.thermal_frames import parse_hituav_name
from models.ultra_env import sha256

REPO = Path(__file__).resolve().parents[1]
CLASSES = {0: "person", 1: "car"}
REMAP: dict[int, int | None] = {0: 0, 1: 1, 2: None, 3: 1, 4: None}
OPERATING_CONF = MODELS["thermal"].conf  # the product default: what `companion detect` reports
SCORE_CONF = 0.001


def load_ground_truth(data: Path, split: str) -> dict[str, dict[int, NDArray[np.float64]]]:
    """``{file name: {class: (n, 4) xyxy}}`` for the images of ``split`` that are present."""
    doc = json.loads((data / "annotations" / f"{split}.json").read_text())
    names = {
        int(im["id"]): str(im["filename"])
        for im in doc["images"]
        if (data / "images" / split / im["filename"]).exists()
    }
    gt: dict[str, dict[int, list[list[float]]]] = {n: defaultdict(list) for n in names.values()}
    for a in doc["annotation"]:
        name = names.get(int(a["image_id"]))
        cls = REMAP.get(int(a["category_id"]))
        if name is None or cls is None:
            continue
        x, y, w, h = (float(v) for v in a["bbox"])
        gt[name][cls].append([x, y, x + w, y + h])
    return {
        n: {c: np.asarray(gt[n].get(c, []), np.float64).reshape(-1, 4) for c in CLASSES}
        for n in sorted(gt)
    }


def _iou(box: NDArray[np.float64], boxes: NDArray[np.float64]) -> NDArray[np.float64]:
    lt = np.maximum(box[:2], boxes[:, :2])
    rb = np.minimum(box[2:], boxes[:, 2:])
    inter = np.clip(rb - lt, 0, None).prod(axis=1)
    a = (box[2:] - box[:2]).prod()
    b = (boxes[:, 2:] - boxes[:, :2]).prod(axis=1)
    out: NDArray[np.float64] = inter / np.maximum(a + b - inter, 1e-12)
    return out


def match(
    pred_boxes: NDArray[np.float64], pred_conf: NDArray[np.float64], gt: NDArray[np.float64]
) -> NDArray[np.bool_]:
    """True positives of one image's predictions of one class (greedy, by score, IoU >= 0.5)."""
    tp = np.zeros(len(pred_boxes), bool)
    used = np.zeros(len(gt), bool)
    for i in np.argsort(-pred_conf, kind="stable"):
        if not len(gt):
            break
        ious = _iou(pred_boxes[i], gt)
        ious[used] = -1.0
        j = int(np.argmax(ious))
        if ious[j] >= 0.5:
            tp[i] = True
            used[j] = True
    return tp


def average_precision(conf: NDArray[np.float64], tp: NDArray[np.bool_], n_gt: int) -> float:
    """101-point interpolated AP from every prediction's score and TP flag."""
    if n_gt == 0:
        return float("nan")
    order = np.argsort(-conf, kind="stable")
    tps = np.cumsum(tp[order])
    fps = np.cumsum(~tp[order])
    recall = tps / n_gt
    precision = tps / np.maximum(tps + fps, 1e-12)
    mrec = np.concatenate([[0.0], recall, [1.0]])
    mpre = np.concatenate([[1.0], precision, [0.0]])
    mpre = np.flip(np.maximum.accumulate(np.flip(mpre)))
    x = np.linspace(0, 1, 101)
    return float(np.trapezoid(np.interp(x, mrec, mpre), x))


def score(
    preds: dict[str, list[tuple[int, float, list[float]]]],
    gt: dict[str, dict[int, NDArray[np.float64]]],
    names: list[str],
) -> dict[str, Any]:
    """AP50 per class and person recall/precision at the operating threshold over ``names``."""
    out: dict[str, Any] = {"images": len(names)}
    for c, label in CLASSES.items():
        confs, tps = [], []
        n_gt = n_tp_op = n_pred_op = 0
        for n in names:
            g = gt[n][c]
            n_gt += len(g)
            p = [(conf, box) for k, conf, box in preds.get(n, []) if k == c]
            if not p:
                continue
            conf = np.asarray([q[0] for q in p], np.float64)
            boxes = np.asarray([q[1] for q in p], np.float64).reshape(-1, 4)
            tp = match(boxes, conf, g)
            confs.append(conf)
            tps.append(tp)
            op = conf >= OPERATING_CONF
            n_pred_op += int(op.sum())
            # Recall at the operating point: match only the boxes that would be reported.
            n_tp_op += int(match(boxes[op], conf[op], g).sum())
        allc = np.concatenate(confs) if confs else np.zeros(0)
        allt = np.concatenate(tps) if tps else np.zeros(0, bool)
        ap = average_precision(allc, allt, n_gt)
        out[label] = {
            "instances": n_gt,
            "AP50": None if np.isnan(ap) else round(ap, 4),
            "recall": round(n_tp_op / n_gt, 4) if n_gt else None,
            "precision": round(n_tp_op / n_pred_op, 4) if n_pred_op else None,
        }
    return out


def person_at(
    preds: dict[str, list[tuple[int, float, list[float]]]],
    gt: dict[str, dict[int, NDArray[np.float64]]],
    names: list[str],
    *,
    conf: float,
) -> dict[str, float]:
    """Person recall and precision with the threshold at ``conf``."""
    n_gt = n_tp = n_pred = 0
    for n in names:
        p = [(c, b) for k, c, b in preds.get(n, []) if k == 0 and c >= conf]
        n_gt += len(gt[n][0])
        n_pred += len(p)
        if p:
            boxes = np.asarray([q[1] for q in p], np.float64).reshape(-1, 4)
            n_tp += int(match(boxes, np.asarray([q[0] for q in p]), gt[n][0]).sum())
    return {
        "recall": round(n_tp / max(n_gt, 1), 4),
        "precision": round(n_tp / max(n_pred, 1), 4),
    }


def grouped(
    preds: dict[str, list[tuple[int, float, list[float]]]],
    gt: dict[str, dict[int, NDArray[np.float64]]],
) -> dict[str, Any]:
    """Scores overall (and the person curve over thresholds) and by altitude, angle, light."""
    names = sorted(gt)
    flights = {n: parse_hituav_name(n) for n in names}
    res: dict[str, Any] = {"all": score(preds, gt, names)}
    res["person_by_conf"] = {
        str(c): person_at(preds, gt, names, conf=c) for c in (0.15, 0.25, 0.35, 0.45, 0.55)
    }
    for key, fn in (
        ("by_alt_m", lambda f: f.alt_m),
        ("by_angle_deg", lambda f: f.angle_deg),
        ("by_light", lambda f: "night" if f.night else "day"),
    ):
        groups: dict[Any, list[str]] = defaultdict(list)
        for n in names:
            groups[fn(flights[n])].append(n)
        res[key] = {str(k): score(preds, gt, v) for k, v in sorted(groups.items())}
    return res


def run_detector(det: Any, folder: Path, names: list[str]) -> tuple[dict[str, Any], list[float]]:
    preds: dict[str, list[tuple[int, float, list[float]]]] = {}
    ms = []
    for n in tqdm(names, desc=det.name, file=sys.stderr):
        img = read_image(folder / n)
        t0 = time.perf_counter()
        raw = det.raw(img)
        ms.append((time.perf_counter() - t0) * 1e3)
        preds[n] = [
            (int(k), float(c), [float(v) for v in b])
            for k, c, b in zip(raw.cls, raw.conf, raw.boxes_xyxy, strict=True)
        ]
    return preds, ms


def _plot(results: dict[str, Any], path: Path) -> None:
    # deferred: loads PIL, matplotlib only when needed
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(10, 3.8), sharey=True)
    for ax, key, xlabel in (
        (axes[0], "by_alt_m", "altitude (m)"),
        (axes[1], "by_angle_deg", "camera angle below horizon (deg)"),
    ):
        for mode, r in results.items():
            ks = list(r[key])
            ax.plot(ks, [r[key][k]["person"]["AP50"] or 0 for k in ks], "o-", label=f"{mode} AP50")
            ax.plot(
                ks, [r[key][k]["person"]["recall"] or 0 for k in ks], "x--", label=f"{mode} recall"
            )
        ax.set_xlabel(xlabel)
        ax.grid(alpha=0.3)
    axes[0].set_ylabel("person, HIT-UAV val")
    axes[0].set_ylim(0, 1)
    axes[1].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument(
        "--data", type=Path, default=REPO.parent / "shared" / "data" / "thermal-persons"
    )
    ap.add_argument("--split", default="val")
    ap.add_argument("--models-dir", type=Path, default=None)
    ap.add_argument("--modes", default="native,tiled", help="comma list: native,tiled")
    ap.add_argument("--limit", type=int, default=None)
    ap.add_argument("--every", type=int, default=1, help="score every K-th frame (by name)")
    ap.add_argument("--threads", type=int, default=None)
    ap.add_argument("--imgsz", type=int, default=None, help="network input (default: 640, native)")
    ap.add_argument("--out", type=Path, default=REPO / "models" / "thermal_metrics.json")
    ap.add_argument(
        "--plot", default=str(REPO / "models" / "thermal_val.png"), help="PNG path ('' for none)"
    )
    args = ap.parse_args(argv)

    gt = load_ground_truth(args.data, args.split)
    if not gt:
        raise SystemExit(f"no {args.split} images under {args.data}")
    names = sorted(gt)[:: args.every][: args.limit] if args.limit else sorted(gt)[:: args.every]
    gt = {n: gt[n] for n in names}
    base = load_detector(
        "thermal", conf=SCORE_CONF, folder=args.models_dir, threads=args.threads, imgsz=args.imgsz
    )
    results: dict[str, Any] = {}
    timing: dict[str, Any] = {}
    for mode in args.modes.split(","):
        det = base if mode == "native" else TiledDetector(base)
        preds, ms = run_detector(det, args.data / "images" / args.split, names)
        results[mode] = grouped(preds, gt)
        timing[mode] = {
            "p50_ms": round(float(np.percentile(ms, 50)), 1),
            "p90_ms": round(float(np.percentile(ms, 90)), 1),
            "note": f"raw() at conf {SCORE_CONF} (more boxes into NMS than at 0.25)",
        }
        if mode != "native":
            timing[mode]["grid"] = TiledDetector(base).grid.label
        print(
            f"{mode}: person AP50 {results[mode]['all']['person']['AP50']} recall "
            f"{results[mode]['all']['person']['recall']} | car AP50 "
            f"{results[mode]['all']['car']['AP50']} | {timing[mode]['p50_ms']} ms p50",
            file=sys.stderr,
        )

    onnx = (args.models_dir or models_dir()) / MODELS["thermal"].onnx
    doc = {
        "data": f"HIT-UAV {args.split}/ ({len(names)} images), CC BY 4.0, Suo et al. 2023",
        "selection_and_scoring_split": args.split,
        "onnx_sha256": sha256(onnx),
        "operating_conf": OPERATING_CONF,
        "results": results,
        "timing": timing,
    }
    args.out.write_text(json.dumps(doc, indent=1) + "\n")
    if args.plot:
        _plot(results, Path(args.plot))
    print(json.dumps({m: r["all"] for m, r in results.items()}, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
