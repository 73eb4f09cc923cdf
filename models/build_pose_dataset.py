"""Build the pose-classifier training set from real keypoints: ``models/data/pose_keypoints.csv``.

Run in the runtime venv (ONNX Runtime only, no torch)::

    .venv/bin/python models/build_pose_dataset.py --fire ../shared/data/fire

Where the rows come from (column ``source``):

``real``
    People that our ONNX yolo11n-pose pipeline finds (conf >= 0.5, >= 8 keypoints seen)
    in the fire-wrpgm *train* images (CCTV frames: kitchens, shops, streets, firefighters),
    labelled by hand in ``models/data/pose_labels_manual.csv`` (a person looked at each
    crop: 86 standing, 1 with an arm raised, 21 rejected as smoke plumes, blur or
    half-bodies). The fire ``valid/`` split and the Ultralytics bus/zidane images are
    *not* used: bus/zidane are the test set of the classifier.
``rot_image``
    The same images rotated by 90 and 270 degrees and run through the detector again: the
    model's real keypoints for a person lying across the frame (label ``lying``).
``aug_*``
    Geometric augmentation of each real keypoint set, labelled by construction:
    ``aug_rotate`` (the whole body rotated 60-120 or 240-300 degrees: lying),
    ``aug_sit`` (thighs swung to near horizontal, shins down: sitting on a seat),
    ``aug_crouch`` (torso leant 15-45 degrees, knees up to or above the hips: crouching,
    labelled ``sitting``), ``aug_wave`` (one or both arms swung up above the head:
    waving), ``aug_stand`` (mirrored, +-10 degrees, rescaled: standing).
    Bone lengths are the person's own; visibility is the original keypoint's.

``group`` ties every row to its source clip, so cross-validation never trains and tests
on the same person (GroupKFold in ``train_pose_classifier.py``).
"""

from __future__ import annotations

import argparse
import csv
import math
import re
import sys
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from collections import Counter

from tqdm import tqdm

from companion.perception.detectors import YoloDetector
from companion.perception.postprocess import box_iou as iou
from companion.perception.runners import OnnxRuntimeRunner

MODELS = Path(__file__).resolve().parent
FLIP = [0, 2, 1, 4, 3, 6, 5, 8, 7, 10, 9, 12, 11, 14, 13, 16, 15]
VIS = 0.5


def group_of(name: str) -> str:
    """Source clip of a Roboflow frame: ``fire1_mp4-24_jpg...`` -> fire1_mp4; ``img_472`` -> img_9."""
    m = re.match(r"(.+?_mp4)-\d+_jpg", name)
    if m:
        return m.group(1)
    m = re.match(r"img_(\d+)", name)
    return f"img_{int(m.group(1)) // 50}" if m else name  # neighbouring numbers share a clip


def box_from(
    kp: NDArray[np.float64], ref_kp: NDArray[np.float64], ref_box: NDArray[np.float64]
) -> NDArray[np.float64]:
    """A box around moved keypoints with the original box's margin round the keypoints."""
    vis, rvis = kp[:, 2] > VIS, ref_kp[:, 2] > VIS
    r = ref_kp[rvis, :2]
    margin = max(float(np.max(np.r_[r.min(0) - ref_box[:2], ref_box[2:] - r.max(0)])), 2.0)
    p = kp[vis, :2]
    out: NDArray[np.float64] = np.r_[p.min(0) - margin, p.max(0) + margin]
    return out


def rotate(kp: NDArray[np.float64], box: NDArray[np.float64], deg: float) -> NDArray[np.float64]:
    c = np.r_[(box[0] + box[2]) / 2, (box[1] + box[3]) / 2]
    t = math.radians(deg)
    rot = np.array([[math.cos(t), -math.sin(t)], [math.sin(t), math.cos(t)]])
    out = kp.copy()
    out[:, :2] = (kp[:, :2] - c) @ rot.T + c
    return out


def mirror(kp: NDArray[np.float64], box: NDArray[np.float64]) -> NDArray[np.float64]:
    out = kp[FLIP].copy()
    out[:, 0] = box[0] + box[2] - out[:, 0]
    return out


def _limb(kp: NDArray[np.float64], a: int, b: int, default: float) -> float:
    if kp[a, 2] > VIS and kp[b, 2] > VIS:
        return float(np.linalg.norm(kp[b, :2] - kp[a, :2]))
    return default


def torso(kp: NDArray[np.float64]) -> float:
    sho, hip = kp[[5, 6], :2].mean(0), kp[[11, 12], :2].mean(0)
    return float(np.linalg.norm(sho - hip))


def sit(kp: NDArray[np.float64], rng: np.random.Generator, *, crouch: bool) -> NDArray[np.float64]:
    out = kp.copy()
    t = torso(kp)
    facing = rng.choice([-1.0, 1.0])
    if crouch:  # lean the upper body forward about the hips
        hip = kp[[11, 12], :2].mean(0)
        lean = math.radians(rng.uniform(15, 45)) * facing
        rot = np.array([[math.cos(lean), -math.sin(lean)], [math.sin(lean), math.cos(lean)]])
        upper = list(range(0, 11))
        out[upper, :2] = (kp[upper, :2] - hip) @ rot.T + hip
    for hip_i, kne_i, ank_i in ((11, 13, 15), (12, 14, 16)):
        thigh = _limb(kp, hip_i, kne_i, 0.9 * t) * rng.uniform(
            0.35, 1.0
        )  # foreshortened when facing us
        shin = _limb(kp, kne_i, ank_i, 0.9 * t)
        a = math.radians(
            rng.uniform(25, 70) if crouch else rng.uniform(-15, 20)
        )  # thigh above horizontal
        knee = kp[hip_i, :2] + thigh * np.r_[facing * math.cos(a), -math.sin(a)]
        b = math.radians(rng.uniform(-20, 20) if not crouch else rng.uniform(-40, 0) * facing)
        ankle = knee + shin * np.r_[math.sin(b), math.cos(b)]
        out[kne_i, :2], out[ank_i, :2] = knee, ankle
    return out


def wave(kp: NDArray[np.float64], rng: np.random.Generator) -> NDArray[np.float64]:
    out = kp.copy()
    t = torso(kp)
    sides = [(5, 7, 9), (6, 8, 10)]
    chosen = sides if rng.random() < 0.5 else [sides[int(rng.integers(2))]]
    mid_x = kp[[5, 6], 0].mean()
    for sho, elb, wri in chosen:
        outward = 1.0 if kp[sho, 0] >= mid_x else -1.0
        upper = _limb(kp, sho, elb, 0.6 * t)
        fore = _limb(kp, elb, wri, 0.55 * t)
        phi = math.radians(rng.uniform(-10, 60)) * outward  # from straight up, leaning outwards
        phi2 = phi + math.radians(rng.uniform(-35, 35))
        e = kp[sho, :2] + upper * np.r_[math.sin(phi), -math.cos(phi)]
        w = e + fore * np.r_[math.sin(phi2), -math.cos(phi2)]
        out[elb, :2], out[wri, :2] = e, w
        out[elb, 2], out[wri, 2] = max(out[elb, 2], 0.9), max(out[wri, 2], 0.9)
    return out


def truncate(
    kp: NDArray[np.float64], box: NDArray[np.float64], rng: np.random.Generator
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """The frame's bottom edge cuts the person between the hips and the ankles."""
    hip_y = float(kp[[11, 12], 1].mean())
    low = float(kp[[15, 16], 1].max()) if (kp[[15, 16], 2] > VIS).any() else box[3]
    cut = rng.uniform(hip_y - 0.05 * (low - hip_y), hip_y + 0.8 * (low - hip_y))
    out = kp.copy()
    out[out[:, 1] > cut, 2] = 0.0
    b = box.copy()
    b[3] = min(b[3], cut)
    return out, b


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("--fire", type=Path, default=MODELS.parents[1] / "shared" / "data" / "fire")
    ap.add_argument("--labels", type=Path, default=MODELS / "data" / "pose_labels_manual.csv")
    ap.add_argument("--out", type=Path, default=MODELS / "data" / "pose_keypoints.csv")
    ap.add_argument(
        "--per-person", type=int, default=3, help="augmented copies per class and person"
    )
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)
    rng = np.random.default_rng(args.seed)
    # deferred: loads PIL only when needed
    from PIL import Image

    det = YoloDetector(
        OnnxRuntimeRunner(MODELS / "yolo11n_pose.onnx", threads=1),
        name="person",
        imgsz=640,
        conf=0.25,
    )
    manual: dict[str, list[tuple[NDArray[np.float64], str]]] = {}
    with args.labels.open() as f:
        for r in csv.DictReader(f):
            box = np.array([float(r[k]) for k in ("x1", "y1", "x2", "y2")])
            manual.setdefault(r["image"], []).append((box, r["label"]))
    rows: list[dict[str, object]] = []

    def add(
        source: str,
        group: str,
        image: str,
        label: str,
        kp: NDArray[np.float64],
        box: NDArray[np.float64],
    ) -> None:
        row: dict[str, object] = {
            "source": source,
            "group": group,
            "image": image,
            "label": label,
            "x1": box[0],
            "y1": box[1],
            "x2": box[2],
            "y2": box[3],
        }
        for i in range(17):
            row[f"k{i}_x"], row[f"k{i}_y"], row[f"k{i}_v"] = kp[i]
        rows.append(row)

    for name in tqdm(sorted(manual), desc="images", file=sys.stderr):
        path = args.fire / "train" / "images" / name
        rgb = np.asarray(Image.open(path).convert("RGB"))
        h, w = rgb.shape[:2]
        raw = det.raw(rgb)
        group = group_of(name)
        for box, label in manual[name]:
            if label == "reject" or not len(raw.conf):
                continue
            j = int(np.argmax([iou(box, b.astype(np.float64)) for b in raw.boxes_xyxy]))
            if iou(box, raw.boxes_xyxy[j].astype(np.float64)) < 0.7:
                continue
            kp = raw.keypoints[j].astype(np.float64) if raw.keypoints is not None else None
            assert kp is not None
            b = raw.boxes_xyxy[j].astype(np.float64)
            add("real", group, name, label, kp, b)
            # The same frame rotated: the detector's own keypoints of a person across the frame.
            for k in (1, 3):
                rot = np.ascontiguousarray(np.rot90(rgb, k))
                rr = det.raw(rot)
                # np.rot90 k=1 (counter-clockwise): (x, y) -> (y, w - x); k=3: (x, y) -> (h - y, x)
                if k == 1:
                    rb = np.r_[b[1], w - b[2], b[3], w - b[0]]
                else:
                    rb = np.r_[h - b[3], b[0], h - b[1], b[2]]
                if len(rr.conf) and rr.keypoints is not None:
                    m = int(np.argmax([iou(rb, x.astype(np.float64)) for x in rr.boxes_xyxy]))
                    if iou(rb, rr.boxes_xyxy[m].astype(np.float64)) > 0.5:
                        add(
                            "rot_image",
                            group,
                            f"{name}#rot90k{k}",
                            "lying",
                            rr.keypoints[m].astype(np.float64),
                            rr.boxes_xyxy[m].astype(np.float64),
                        )
            if (kp[[5, 6, 11, 12], 2] <= 0.5).any():
                continue  # articulation needs both shoulders and hips
            for _ in range(args.per_person):
                base = mirror(kp, b) if rng.random() < 0.5 else kp
                st = rotate(base, b, rng.uniform(-10, 10))
                st[:, :2] = (st[:, :2] - b[:2]) * rng.uniform(0.5, 2.0) + b[:2]
                add("aug_stand", group, name, label, st, box_from(st, kp, b))
                ang = rng.uniform(60, 120) + (180 if rng.random() < 0.5 else 0)
                src = base if rng.random() < 0.6 else sit(base, rng, crouch=False)
                ly = rotate(src, b, ang)
                add("aug_rotate", group, name, "lying", ly, box_from(ly, kp, b))
                s = sit(base, rng, crouch=False)
                add("aug_sit", group, name, "sitting", s, box_from(s, kp, b))
                c = sit(base, rng, crouch=True)
                add("aug_crouch", group, name, "sitting", c, box_from(c, kp, b))
                if label != "waving":
                    wv = wave(base, rng)
                    add("aug_wave", group, name, "waving", wv, box_from(wv, kp, b))
                # Cut at the frame's bottom edge: an upright upper body is standing (or waving);
                # a seated person needs the legs in view to be told apart.
                src_kp, lab = (wave(base, rng), "waving") if rng.random() < 0.3 else (base, label)
                tk, tb = truncate(src_kp, box_from(src_kp, kp, b), rng)
                if (tk[:, 2] > VIS).sum() >= 5:
                    add("aug_trunc", group, name, lab, tk, tb)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    with args.out.open("w", newline="") as f:
        wr = csv.DictWriter(f, fieldnames=list(rows[0]))
        wr.writeheader()
        for r in rows:
            wr.writerow(
                {k: (f"{v:.2f}" if isinstance(v, float | np.floating) else v) for k, v in r.items()}
            )

    print(f"{len(rows)} rows -> {args.out}")
    print(dict(Counter((str(r["source"]), str(r["label"])) for r in rows)))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
