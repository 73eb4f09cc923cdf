"""Why the fire class scores below smoke: per-class AP with bootstrap intervals, by IoU and size.

Runs the shipped fire ONNX through the product's detector (as ``models/eval_fire.py``)::

    PYTHONPATH=. .venv/bin/python models/fire_gap.py --data ../shared/data/fire

For each class it reports, on the held-out ``valid/`` split:

* AP at IoU 0.5 with a 95 % bootstrap interval over images (the split has 18 fire and 30
  smoke boxes, so one box is 5 % of fire recall);
* AP at IoU 0.3 and 0.1: if fire catches up with smoke when boxes need only touch, the gap
  is where a flame's box ends (a loose, split or merged box), not flames missed;
* recall at the operating threshold (conf 0.25) and the boxes' size.

Input sizes are compared on the ``select`` split (8 % of ``train/``, seeded as in
``models/train_fire.py``) only, so ``valid/`` stays held out from any choice.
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
from companion.perception.runners import OnnxRuntimeRunner
from companion.perception.sources import read_image
from models.eval_fire import _ap, greedy_tp, read_labels
from models.train_fire import split_train

REPO = Path(__file__).resolve().parents[1]
CLASSES = {0: "fire", 1: "smoke"}
IOUS = (0.5, 0.3, 0.1)
OPERATING_CONF = 0.25

# Per image and class: (true positive at each IoU for each prediction, confidences, n labels, sizes)
ImageClass = tuple[NDArray[np.bool_], NDArray[np.float64], int, NDArray[np.float64]]


def select_split(data: Path) -> list[Path]:
    """The train images ``train_fire.py`` held out to pick its best epoch (same split)."""
    return split_train(sorted((data / "train" / "images").glob("*.jpg")))[0]


def per_image(det: YoloDetector, images: list[Path], labels: Path) -> list[dict[int, ImageClass]]:
    """Greedy matching (by score, best IoU) at each of ``IOUS``, per image and class."""
    out = []
    for p in images:
        img = read_image(p)
        gcls, gbox = read_labels(labels / f"{p.stem}.txt", img.shape[1], img.shape[0])
        raw = det.raw(img)
        row: dict[int, ImageClass] = {}
        for c in CLASSES:
            g = gbox[gcls == c]
            sel = raw.cls == c
            pb, pc = raw.boxes_xyxy[sel].astype(np.float64), raw.conf[sel].astype(np.float64)
            tp = greedy_tp(pb, pc, g, IOUS)
            side = np.sqrt((g[:, 2] - g[:, 0]) * (g[:, 3] - g[:, 1])) if len(g) else np.zeros(0)
            row[c] = (tp, pc, len(g), side)
        out.append(row)
    return out


def class_ap(rows: list[dict[int, ImageClass]], c: int, t: int) -> float:
    tp = np.concatenate([r[c][0][:, t] for r in rows]) if rows else np.zeros(0, bool)
    cf = np.concatenate([r[c][1] for r in rows]) if rows else np.zeros(0)
    return _ap(tp, cf, sum(r[c][2] for r in rows))


def recall_at(rows: list[dict[int, ImageClass]], c: int, conf: float) -> float:
    n = sum(r[c][2] for r in rows)
    hit = sum(int(r[c][0][r[c][1] >= conf, 0].sum()) for r in rows)
    return hit / n if n else float("nan")


def bootstrap(
    rows: list[dict[int, ImageClass]], *, n: int = 1000, seed: int = 0
) -> dict[str, list[float]]:
    """95 % intervals of each class's AP50 and of fire minus smoke, resampling images."""
    rng = np.random.default_rng(seed)
    fire, smoke, diff = [], [], []
    for _ in range(n):
        s = [rows[i] for i in rng.integers(0, len(rows), len(rows))]
        f, m = class_ap(s, 0, 0), class_ap(s, 1, 0)
        if np.isfinite(f) and np.isfinite(m):
            fire.append(f)
            smoke.append(m)
            diff.append(f - m)

    def ci(v: list[float]) -> list[float]:
        return [round(float(np.percentile(v, 2.5)), 3), round(float(np.percentile(v, 97.5)), 3)]

    return {"fire_AP50": ci(fire), "smoke_AP50": ci(smoke), "fire_minus_smoke": ci(diff)}


def summary(rows: list[dict[int, ImageClass]]) -> dict[str, Any]:
    res: dict[str, Any] = {}
    for c, name in CLASSES.items():
        sides = np.concatenate([r[c][3] for r in rows])
        res[name] = {
            "labels": int(sum(r[c][2] for r in rows)),
            **{f"AP@{thr}": round(class_ap(rows, c, t), 3) for t, thr in enumerate(IOUS)},
            "recall@0.25": round(recall_at(rows, c, OPERATING_CONF), 3),
            "box_side_px_median": round(float(np.median(sides)), 1) if len(sides) else None,
        }
    return res


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("--data", type=Path, default=REPO.parent / "shared" / "data" / "fire")
    ap.add_argument("--sizes", default="256,288,320,384,416", help="input sizes tried on select/")
    ap.add_argument(
        "--valid-sizes", default="320,256", help="sizes scored on valid/: shipped, select's pick"
    )
    ap.add_argument("--out", type=Path, default=REPO / "models" / "fire_gap.json")
    args = ap.parse_args(argv)
    spec = MODELS["fire"]
    runner = OnnxRuntimeRunner(models_dir() / spec.onnx, rebuild=spec.rebuild)

    def det(imgsz: int) -> YoloDetector:
        return YoloDetector(runner, name="fire", imgsz=imgsz, conf=0.001, labels=spec.labels)

    sel = select_split(args.data)
    by_size = {
        s: summary(per_image(det(s), sel, args.data / "train" / "labels"))
        for s in (int(x) for x in args.sizes.split(","))
    }
    valid = sorted((args.data / "valid" / "images").glob("*.jpg"))
    on_valid = {}
    for s in (int(x) for x in args.valid_sizes.split(",")):
        rows = per_image(det(s), valid, args.data / "valid" / "labels")
        on_valid[str(s)] = {**summary(rows), "bootstrap_95": bootstrap(rows)}
    doc = {
        "model": f"{spec.onnx}, shipped at {spec.imgsz}",
        "box_side_px": "sqrt(box area) in frame pixels (608 x 608 frames)",
        "valid_by_imgsz": {"images": len(valid), **on_valid},
        "select_by_imgsz": {"images": len(sel), **{str(k): v for k, v in by_size.items()}},
    }
    args.out.write_text(json.dumps(doc, indent=1) + "\n")
    print(json.dumps(doc, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
