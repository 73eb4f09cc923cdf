"""Train the distress (pose) classifier: an RBF SVM over ``companion.perception.pose`` features.

Run in the runtime venv (scikit-learn, no torch)::

    .venv/bin/python models/build_pose_dataset.py      # once: the keypoint CSV
    .venv/bin/python models/train_pose_classifier.py

Reads ``models/data/pose_keypoints.csv``, reports 5-fold *grouped* cross-validation
(no clip in both a training and a test fold), then fits on everything and writes
``models/pose_classifier.pkl`` and ``models/pose_classifier_metrics.json``. It also runs
the held-out check the tests repeat: the Ultralytics bus/zidane photos (never in the
training data) upright must come out ``standing`` and rotated 90 degrees ``lying``.
"""

from __future__ import annotations

import argparse
import csv
import json
import pickle
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from companion.perception.detectors import YoloDetector
from companion.perception.pose import FEATURE_NAMES, POSE_CLASSES, PoseClassifier, pose_features
from companion.perception.runners import OnnxRuntimeRunner

MODELS = Path(__file__).resolve().parent
TEST_DATA = MODELS.parent / "tests" / "perception" / "data"


def load(path: Path) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    X, y, groups, sources = [], [], [], []
    with path.open() as f:
        for r in csv.DictReader(f):
            kp = np.array([[float(r[f"k{i}_{c}"]) for c in "xyv"] for i in range(17)])
            box = tuple(float(r[k]) for k in ("x1", "y1", "x2", "y2"))
            X.append(pose_features(kp, box))  # type: ignore[arg-type]
            y.append(r["label"])
            groups.append(r["group"])
            sources.append(r["source"])
    return np.array(X), np.array(y), np.array(groups), np.array(sources)


def make_estimator() -> object:
    # deferred: loads pandas, scipy, sklearn only when needed
    from sklearn.pipeline import make_pipeline
    from sklearn.preprocessing import StandardScaler
    from sklearn.svm import SVC

    return make_pipeline(
        StandardScaler(), SVC(kernel="rbf", C=10.0, gamma="scale", class_weight="balanced")
    )


def held_out_check(clf: PoseClassifier) -> dict[str, object]:
    """Bus/zidane people, upright and rotated, through the real ONNX pipeline."""
    # deferred: loads PIL only when needed
    from PIL import Image

    det = YoloDetector(
        OnnxRuntimeRunner(MODELS / "yolo11n_pose.onnx"),
        name="person",
        imgsz=640,
        pose_classifier=clf,
    )
    out: dict[str, object] = {}
    for name in ("bus.jpg", "zidane.jpg"):
        rgb = np.asarray(Image.open(TEST_DATA / name).convert("RGB"))
        for k in (0, 1, 3):
            dets = det.detect_image(np.ascontiguousarray(np.rot90(rgb, k)))
            out[f"{name} rot90 k={k}"] = [d.pose_class for d in dets]
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("--data", type=Path, default=MODELS / "data" / "pose_keypoints.csv")
    ap.add_argument("--out", type=Path, default=MODELS / "pose_classifier.pkl")
    args = ap.parse_args(argv)
    # deferred: loads pandas, scipy, sklearn only when needed
    import sklearn
    from sklearn.base import clone
    from sklearn.metrics import accuracy_score, confusion_matrix
    from sklearn.model_selection import GroupKFold

    X, y, groups, sources = load(args.data)
    pred = np.empty_like(y)
    for tr, te in GroupKFold(n_splits=5).split(X, y, groups):
        est = clone(make_estimator())
        est.fit(X[tr], y[tr])
        pred[te] = est.predict(X[te])
    labels = list(POSE_CLASSES)
    per_class = {c: float(np.mean(pred[y == c] == c)) for c in labels if (y == c).any()}
    by_source = {
        s: {
            "n": int((sources == s).sum()),
            "accuracy": float(np.mean(pred[sources == s] == y[sources == s])),
        }
        for s in sorted(set(sources))
    }
    final = make_estimator()
    final.fit(X, y)  # type: ignore[attr-defined]
    blob = {
        "estimator": final,
        "classes": labels,
        "features": list(FEATURE_NAMES),
        "sklearn_version": sklearn.__version__,
    }
    with args.out.open("wb") as f:
        pickle.dump(blob, f)
    clf = PoseClassifier.load(args.out)
    metrics = {
        "rows": len(y),
        "groups": len(set(groups)),
        "class_counts": {c: int((y == c).sum()) for c in labels},
        "cv": "GroupKFold(5) by source clip",
        "cv_accuracy": float(accuracy_score(y, pred)),
        "cv_recall_per_class": per_class,
        "cv_accuracy_by_source": by_source,
        "cv_confusion": {
            "labels": labels,
            "matrix": confusion_matrix(y, pred, labels=labels).tolist(),
        },
        "held_out_bus_zidane": held_out_check(clf),
        "estimator": "StandardScaler + SVC(rbf, C=10, gamma=scale, class_weight=balanced)",
        "sklearn_version": sklearn.__version__,
    }
    (MODELS / "pose_classifier_metrics.json").write_text(json.dumps(metrics, indent=2) + "\n")
    print(json.dumps(metrics, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
