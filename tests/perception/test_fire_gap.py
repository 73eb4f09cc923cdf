"""The fire-below-smoke analysis (models/fire_gap.py) on the real fire data and the shipped model."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from companion.perception.detectors import MODELS, YoloDetector, models_dir
from companion.perception.runners import OnnxRuntimeRunner
from models.fire_gap import bootstrap, class_ap, per_image, recall_at, select_split
from models.train_fire import prepare


@pytest.fixture(scope="module")
def fire_data(shared_data: Path) -> Path:
    data = shared_data / "fire"
    if not (data / "valid" / "images").is_dir():
        pytest.skip(f"{data} missing (fire-wrpgm)")
    return data


def test_select_split_is_the_one_training_picked_epochs_on(fire_data: Path, tmp_path: Path) -> None:
    prepare(fire_data, tmp_path / "yolo")
    trained_select = sorted(p.name for p in (tmp_path / "yolo" / "select" / "images").iterdir())
    ours = select_split(fire_data)
    assert [p.name for p in ours] == trained_select and len(ours) == 70
    valid = {p.name for p in (fire_data / "valid" / "images").iterdir()}
    assert not valid & set(trained_select)  # valid/ stays held out


def test_looser_matching_never_lowers_ap_and_bootstrap_brackets_it(fire_data: Path) -> None:
    spec = MODELS["fire"]
    det = YoloDetector(
        OnnxRuntimeRunner(models_dir() / spec.onnx), name="fire", imgsz=320, conf=0.001
    )
    images = sorted((fire_data / "valid" / "images").glob("*.jpg"))[::6]
    rows = per_image(det, images, fire_data / "valid" / "labels")
    for c in (0, 1):
        ap50, ap30, ap10 = (class_ap(rows, c, t) for t in range(3))
        assert 0.0 < ap50 <= ap30 <= ap10 <= 1.0, (c, ap50, ap30, ap10)
        assert 0.0 <= recall_at(rows, c, 0.25) <= 1.0
    ci = bootstrap(rows, n=200)
    fire = class_ap(rows, 0, 0)
    assert ci["fire_AP50"][0] <= fire <= ci["fire_AP50"][1] + 1e-9
    assert np.diff(ci["fire_minus_smoke"])[0] > 0
