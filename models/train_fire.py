"""Train the fire/smoke detector: YOLO11n on fire-wrpgm v8, initialised from yolo11n-pose.

Run in the training venv (``.venv-train``, the ``train`` extra)::

    .venv-train/bin/python models/train_fire.py --data ../shared/data/fire \\
        --pose-weights .cache/models/yolo11n-pose.pt --imgsz 320 --hours 0.95

What it does, in order:

1. Builds a two-class copy of the data set under ``.cache/fire-2cls`` (images are
   symlinks, labels rewritten). Class 1 ``default`` of the source is a whole-frame box on
   frames *without* fire (CCTV street scenes, a firefighter in a corridor): those frames
   are kept as background images and the box is dropped. ``smoke`` (2) becomes 1.
2. Holds out 8 % of ``train/`` (seeded) as the per-epoch validation set used to pick
   ``best.pt``. The data set's ``valid/`` split is never seen in training or selection:
   it is the held-out split we report on (the ``test/`` split is not distributed here).
3. Trains ``yolo11n.yaml`` with ``pretrained=<abs path of yolo11n-pose.pt>`` (passing the
   weights this way is what transfers the backbone; ``.load()`` plus ``pretrained=False``
   silently trains from scratch).
4. Evaluates ``best.pt`` on ``valid/`` and exports ONNX (opset 17) to
   ``models/fire_yolo11n.onnx``; metrics go to ``models/fire_metrics.json``.
"""

from __future__ import annotations

import argparse
import json
import random
import shutil
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from models.ultra_env import CACHE, MODELS_DIR, REPO, pose_weights, setup_offline, sha256

NAMES = {0: "fire", 1: "smoke"}
# source class -> our class (None: drop the box, keep the image as background)
REMAP: dict[int, int | None] = {0: 0, 1: None, 2: 1}


def _rewrite_labels(src: Path, dst: Path) -> tuple[int, int]:
    kept = dropped = 0
    lines = []
    for line in src.read_text().splitlines():
        parts = line.split()
        if not parts:
            continue
        new = REMAP[int(parts[0])]
        if new is None:
            dropped += 1
            continue
        kept += 1
        lines.append(" ".join([str(new), *parts[1:]]))
    dst.write_text("\n".join(lines) + ("\n" if lines else ""))
    return kept, dropped


def _link_split(images: list[Path], labels_dir: Path, out: Path) -> dict[str, int]:
    (out / "images").mkdir(parents=True, exist_ok=True)
    (out / "labels").mkdir(parents=True, exist_ok=True)
    kept = dropped = 0
    for img in images:
        link = out / "images" / img.name
        if not link.exists():
            link.symlink_to(img.resolve())
        k, d = _rewrite_labels(
            labels_dir / (img.stem + ".txt"), out / "labels" / (img.stem + ".txt")
        )
        kept += k
        dropped += d
    return {"images": len(images), "boxes": kept, "dropped_default_boxes": dropped}


def split_train(
    train_imgs: list[Path], *, holdout: float = 0.08, seed: int = 0
) -> tuple[list[Path], list[Path]]:
    """``(select, fit)``: ``holdout`` of ``train/`` (seeded) picks the best epoch, the rest fits."""
    rng = random.Random(seed)
    shuffled = sorted(train_imgs)
    rng.shuffle(shuffled)
    n_hold = max(1, round(holdout * len(shuffled)))
    return sorted(shuffled[:n_hold]), sorted(shuffled[n_hold:])


def prepare(
    data: Path, out: Path, *, holdout: float = 0.08, seed: int = 0, limit: int | None = None
) -> tuple[Path, dict[str, dict[str, int]]]:
    """Write the two-class data set and a data.yaml with absolute paths."""
    if out.exists():
        shutil.rmtree(out)
    train_imgs = sorted((data / "train" / "images").glob("*.jpg"))
    valid_imgs = sorted((data / "valid" / "images").glob("*.jpg"))
    if not train_imgs or not valid_imgs:
        raise SystemExit(f"no images under {data}/train/images or {data}/valid/images")
    sel, fit = split_train(train_imgs, holdout=holdout, seed=seed)
    if limit:
        fit, sel, valid_imgs = (
            fit[:limit],
            sel[: max(2, limit // 10)],
            valid_imgs[: max(2, limit // 10)],
        )
    stats = {
        "train": _link_split(fit, data / "train" / "labels", out / "train"),
        "select": _link_split(sel, data / "train" / "labels", out / "select"),
        "valid": _link_split(valid_imgs, data / "valid" / "labels", out / "valid"),
    }
    yaml = out / "data.yaml"
    yaml.write_text(
        f"path: {out}\ntrain: {out / 'train' / 'images'}\nval: {out / 'select' / 'images'}\n"
        f"test: {out / 'valid' / 'images'}\nnames:\n  0: fire\n  1: smoke\n"
    )
    return yaml, stats


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("--data", type=Path, default=REPO.parent / "shared" / "data" / "fire")
    ap.add_argument("--pose-weights", type=Path, default=None)
    ap.add_argument("--imgsz", type=int, default=320)
    ap.add_argument("--epochs", type=int, default=60, help="upper bound; --hours stops earlier")
    ap.add_argument(
        "--hours", type=float, default=None, help="wall-time budget (Ultralytics `time`)"
    )
    ap.add_argument("--batch", type=int, default=16)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument(
        "--limit", type=int, default=None, help="use only N training images (smoke test)"
    )
    ap.add_argument("--work", type=Path, default=CACHE / "fire-train")
    ap.add_argument("--out-onnx", type=Path, default=MODELS_DIR / "fire_yolo11n.onnx")
    ap.add_argument(
        "--export-imgsz",
        type=int,
        default=640,
        help="trace size; the ONNX has dynamic batch/height/width axes",
    )
    args = ap.parse_args(argv)

    setup_offline()
    weights = pose_weights(args.pose_weights)
    yaml, stats = prepare(args.data.resolve(), REPO / ".cache" / "fire-2cls", limit=args.limit)
    print(json.dumps(stats), file=sys.stderr)

    # deferred: ultralytics is optional (the train extra)
    from ultralytics import YOLO

    t0 = time.monotonic()
    model = YOLO("yolo11n.yaml")
    kw: dict[str, object] = {}
    if args.hours:
        kw["time"] = args.hours
    model.train(
        data=str(yaml),
        pretrained=str(weights),
        imgsz=args.imgsz,
        epochs=args.epochs,
        batch=args.batch,
        workers=args.workers,
        device="cpu",
        project=str(args.work),
        name="run",
        exist_ok=True,
        plots=True,
        seed=0,
        deterministic=False,
        patience=100,
        amp=False,
        **kw,
    )
    train_s = time.monotonic() - t0
    best = Path(args.work) / "run" / "weights" / "best.pt"

    # The held-out report: valid/ at the training size and at 640.
    results = {}
    for sz in sorted({args.imgsz, 640}):
        m = YOLO(str(best))
        r = m.val(
            data=str(yaml),
            split="test",
            imgsz=sz,
            batch=8,
            device="cpu",
            plots=False,
            project=str(args.work),
            name=f"valid{sz}",
            exist_ok=True,
        )
        per_class = {
            NAMES[int(c)]: {"mAP50": float(r.box.ap50[i]), "mAP50_95": float(r.box.ap[i])}
            for i, c in enumerate(r.box.ap_class_index)
        }
        results[str(sz)] = {
            "mAP50": float(r.box.map50),
            "mAP50_95": float(r.box.map),
            "precision": float(r.box.mp),
            "recall": float(r.box.mr),
            "per_class": per_class,
        }
    onnx = Path(
        YOLO(str(best)).export(
            format="onnx", opset=17, simplify=True, imgsz=args.export_imgsz, dynamic=True
        )
    )
    args.out_onnx.parent.mkdir(parents=True, exist_ok=True)
    shutil.copyfile(onnx, args.out_onnx)
    csv = Path(args.work) / "run" / "results.csv"
    epochs_run = max(0, len(csv.read_text().splitlines()) - 1) if csv.exists() else None
    metrics = {
        "data": "fire-wrpgm v8, Roboflow Universe (custom-thxhn), CC BY 4.0",
        "splits": stats,
        "held_out_split": "valid/ (47 images; never used for training or model selection)",
        "train_imgsz": args.imgsz,
        "epochs_run": epochs_run,
        "train_wall_s": round(train_s, 1),
        "init": f"yolo11n-pose.pt (sha256 {sha256(weights)})",
        "valid": results,
        "onnx": {
            "path": args.out_onnx.name,
            "imgsz": args.export_imgsz,
            "sha256": sha256(args.out_onnx),
            "bytes": args.out_onnx.stat().st_size,
        },
    }
    if args.limit is None:
        (MODELS_DIR / "fire_metrics.json").write_text(json.dumps(metrics, indent=2) + "\n")
    print(json.dumps(metrics, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
