"""The thermal person/car model on real HIT-UAV val frames (the ONNX, ONNX Runtime, CPU).

A handful of shared val frames spread over altitude, camera angle and day/night: the
model must find most of their people where HIT-UAV's boxes are, with few false alarms,
through the same entry point an operator uses (``aeroresq companion detect``).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from perception_common import runner

from companion.perception.base import POSE_UNSEEN
from companion.perception.detectors import MODELS, YoloDetector, load_detector
from companion.perception.sources import read_image
from companion.perception.tiling import TiledDetector
from groundstation.cli import main
from models.eval_thermal import load_ground_truth, match

# Spread over the flights: day/night, 60-130 m, 30-90 deg; each has people.
FRAMES = (
    "0_60_50_0_01706.jpg",
    "0_100_40_0_03329.jpg",
    "0_130_30_0_09661.jpg",
    "0_70_90_0_02066.jpg",
    "0_110_70_0_03695.jpg",
    "1_60_30_0_00002.jpg",
    "1_130_50_0_03915.jpg",
    "1_60_70_0_00556.jpg",
    "1_110_90_0_05936.jpg",
)
# Every val frame with no box at all (night, 130 m); 6 false people at 0.25 with either model.
EMPTY = ("1_130_60_0_10056.jpg", "1_130_40_0_10003.jpg", "1_130_40_0_09996.jpg")
DEFAULT_CONF = MODELS["thermal"].conf


@pytest.fixture(scope="module")
def val(shared_data: Path) -> tuple[Path, dict[str, dict[int, np.ndarray]]]:
    data = shared_data / "thermal-persons"
    if not (data / "annotations" / "val.json").exists():
        pytest.skip(f"{data} missing (HIT-UAV)")
    return data / "images" / "val", load_ground_truth(data, "val")


def _recall_precision(
    det: YoloDetector | TiledDetector, folder: Path, gt: dict[str, dict[int, np.ndarray]]
) -> tuple[float, float]:
    n_gt = n_tp = n_pred = 0
    for name in FRAMES:
        raw = det.raw(read_image(folder / name))
        person = raw.cls == 0
        boxes, conf = raw.boxes_xyxy[person].astype(np.float64), raw.conf[person]
        n_gt += len(gt[name][0])
        n_pred += len(boxes)
        n_tp += int(match(boxes, conf.astype(np.float64), gt[name][0]).sum())
    return n_tp / n_gt, n_tp / max(n_pred, 1)


def test_detect_cli_thermal_json(
    val: tuple[Path, dict[str, dict[int, np.ndarray]]], capsys: pytest.CaptureFixture[str]
) -> None:
    runner("thermal")  # skips when the ONNX is not built
    folder, _ = val

    def people(*extra: str) -> list[dict[str, Any]]:
        argv = ["companion", "detect", "--model", "thermal", *extra, "--json"]
        assert main([*argv, str(folder / FRAMES[0])]) == 0
        (entry,) = json.loads(capsys.readouterr().out)
        assert {d["label"] for d in entry["detections"]} <= {"person", "car"}
        return [d for d in entry["detections"] if d["label"] == "person"]

    found = people()
    assert len(found) >= 10  # 12 people in this frame
    for d in found:
        # The same format as the pose model's people; no keypoints, pose unseen.
        assert set(d) == {"label", "conf", "box_xyxy", "keypoints", "pose_class"}
        assert d["keypoints"] is None and d["pose_class"] == POSE_UNSEEN
        x0, y0, x1, y1 = d["box_xyxy"]
        assert 0 <= x0 < x1 <= 640 and 0 <= y0 < y1 <= 512 and d["conf"] >= DEFAULT_CONF
    # --conf overrides the default: recall first (0.15) reports the people scored 0.15-0.25 too.
    wide = people("--conf", "0.15")
    assert len(wide) > len(found) and any(d["conf"] < 0.25 for d in wide)


def test_finds_most_people_in_val_frames_with_few_false_alarms(
    val: tuple[Path, dict[str, dict[int, np.ndarray]]],
) -> None:
    folder, gt = val
    det = YoloDetector(runner("thermal"), name="thermal", imgsz=640, conf=DEFAULT_CONF)
    recall, precision = _recall_precision(det, folder, gt)
    assert recall >= RECALL_MIN, recall
    assert precision >= PRECISION_MIN, precision
    # The val frames with no label at all: warm ground taken for people, at most 2 a frame.
    false_people = sum(
        d.label == "person" for name in EMPTY for d in det.detect_image(read_image(folder / name))
    )
    assert false_people <= 2 * len(EMPTY), false_people


@pytest.mark.slow
def test_tiles_enlarged_past_the_trained_scale_lose_people(
    val: tuple[Path, dict[str, dict[int, np.ndarray]]],
) -> None:
    """The model learnt people at native pixel scale; 2x2 tiles enlarged 1.8x miss them.

    The measured cost/gain of tiling (models/thermal_yolo11n.md): it must stay visible.
    """
    folder, gt = val
    base = YoloDetector(runner("thermal"), name="thermal", imgsz=640, conf=DEFAULT_CONF)
    tiled = TiledDetector(base)
    recall_n, _ = _recall_precision(base, folder, gt)
    recall_t, _ = _recall_precision(tiled, folder, gt)
    assert recall_t < recall_n, (recall_t, recall_n)
    # Boxes come back in frame pixels, merged across the tile overlaps.
    raw = tiled.raw(read_image(folder / FRAMES[0]))
    assert len(raw.conf) and raw.boxes_xyxy[:, 2].max() <= 640 and raw.boxes_xyxy[:, 3].max() <= 512


# Floors at the thermal default (0.25): on these 9 frames the model scores recall 0.75,
# precision 0.74 (at 0.15: 0.82 / 0.51; whole val at 0.25: 0.794 / 0.663, models/thermal_yolo11n.md).
RECALL_MIN = 0.70
PRECISION_MIN = 0.65


def test_thermal_default_threshold_is_the_selected_one_and_overridable() -> None:
    runner("thermal")  # skips when the ONNX is not built
    assert DEFAULT_CONF == 0.25  # models/thermal_yolo11n.md: recall 0.794, precision 0.663 on val
    assert load_detector("thermal").conf == 0.25
    assert load_detector("thermal", conf=0.3).conf == 0.3
    assert MODELS["fire"].conf == MODELS["person"].conf == 0.25
