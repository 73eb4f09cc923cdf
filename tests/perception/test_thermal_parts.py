"""Thermal pieces without the trained model: tiles, merge, scoring, frames, ground spots."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from companion.mavlink.flight import Telemetry
from companion.perception.base import POSE_UNSEEN, Detection, Frame
from companion.perception.geoproject import CameraView
from companion.perception.tiling import TileGrid, merge_boxes, tile_origins, tiles
from companion.sd.ground import person_spots
from companion.sd.thermal_frames import (
    ThermalFrames,
    load_thermal_folder,
    parse_hituav_name,
    view_of,
)
from missions.clock import SystemClock
from missions.errors import InputError
from missions.geodesy import bearing_deg, haversine_m
from models.eval_thermal import average_precision, match, score

REPO = Path(__file__).resolve().parents[2]
THERMAL = REPO / "sitl" / "emulate" / "images_thermal"
LAT, LON = 39.7596, -121.6219


def test_tiles_cover_the_frame_with_the_overlap() -> None:
    assert tile_origins(640, tile=352, overlap=64) == [0, 288]
    assert tile_origins(300, tile=352, overlap=64) == [0]
    rects = tiles(640, 512, TileGrid())
    assert len(rects) == 4
    covered = np.zeros((512, 640), int)
    for x0, y0, x1, y1 in rects:
        assert x1 - x0 == 352 and y1 - y0 == 288
        covered[y0:y1, x0:x1] += 1
    assert covered.min() == 1
    # The overlap strips are seen twice: 64 px wide in both directions.
    assert (covered[0] == 2).sum() == 64 and (covered[:, 0] == 2).sum() == 64
    with pytest.raises(Exception, match="overlap"):
        TileGrid(tile_w=64, tile_h=64, overlap_px=64)


def test_merge_joins_a_box_cut_by_a_tile_edge_and_keeps_neighbours() -> None:
    boxes = np.array(
        [
            [280, 100, 352, 130],  # left tile: cut at its right edge (x=352)
            [288, 100, 310, 130],  # right tile: the rest of the same car... partly
            [290, 98, 330, 131],  # right tile: the car, most of it
            [400, 100, 415, 120],  # a person next to it: another object
            [402, 101, 414, 119],  # the same person from the other tile
        ],
        np.float32,
    )
    conf = np.array([0.6, 0.5, 0.9, 0.8, 0.7], np.float32)
    cls = np.array([1, 1, 1, 0, 0], np.int64)
    b, c, k = merge_boxes(boxes, conf, cls)
    assert len(b) == 2
    car = b[k == 1][0]
    assert car.tolist() == [280.0, 98.0, 352.0, 131.0]  # grown to the union
    assert c[k == 1][0] == pytest.approx(0.9)
    assert b[k == 0][0].tolist() == [400.0, 100.0, 415.0, 120.0]


def test_average_precision_and_matching() -> None:
    gt = np.array([[0, 0, 10, 10], [20, 20, 30, 30]], np.float64)
    # Perfect detections: AP 0.995, as Ultralytics' 101-point rule gives (the last half step).
    tp = match(gt, np.array([0.9, 0.8]), gt)
    assert tp.all()
    assert average_precision(np.array([0.9, 0.8]), tp, 2) == pytest.approx(0.995, abs=1e-6)
    # One hit, one false alarm ranked above it, one person missed:
    # the precision envelope is 0.5 up to recall 0.5, then (Ultralytics' rule) linear to 0 at
    # recall 1: 0.5 * 0.5 + 0.5 * 0.5 / 2 = 0.375.
    preds = np.array([[50, 50, 60, 60], [0, 0, 10, 10]], np.float64)
    tp = match(preds, np.array([0.9, 0.5]), gt)
    assert tp.tolist() == [False, True]
    ap = average_precision(np.array([0.9, 0.5]), tp, 2)
    assert ap == pytest.approx(0.375, abs=0.005)
    # score(): recall at the operating threshold (the product default, 0.25) counts only boxes above it.
    preds_d = {"0_60_90_0_00001.jpg": [(0, 0.9, [0, 0, 10, 10]), (0, 0.1, [20, 20, 30, 30])]}
    gt_d = {"0_60_90_0_00001.jpg": {0: gt, 1: np.zeros((0, 4))}}
    s = score(preds_d, gt_d, list(gt_d))
    assert s["person"]["recall"] == 0.5 and s["person"]["AP50"] == pytest.approx(0.995, abs=1e-6)
    assert s["car"]["AP50"] is None


def test_hituav_names_and_views() -> None:
    m = parse_hituav_name("1_80_60_0_01343.jpg")
    assert (m.night, m.alt_m, m.angle_deg) == (True, 80, 60)
    for bad in ("person_lying_0.jpg", "2_80_60_0_1.jpg", "0_80_120_0_1.jpg"):
        with pytest.raises(InputError):
            parse_hituav_name(bad)
    images = load_thermal_folder(THERMAL)
    assert len(images) >= 20 and any(im.has_person for im in images)
    for im in images:
        v = view_of(im)
        assert (v.width_px, v.height_px) == (640, 512)
        assert v.gimbal_pitch_deg == -parse_hituav_name(im.name).angle_deg
    frames = ThermalFrames(images=images, clock=SystemClock(), duration_s=60.0, seed=3).frames()
    for _ in range(5):
        f = next(frames)
        assert f.view is not None
        name = f.source.rsplit("/", 1)[-1]
        assert f.view.gimbal_pitch_deg == -parse_hituav_name(name).angle_deg


def _person(box: tuple[float, float, float, float], conf: float) -> Detection:
    return Detection(label="person", conf=conf, box_xyxy=box, pose_class=POSE_UNSEEN)


def test_person_spots_on_the_ground_not_at_the_drone() -> None:
    assert _person((0, 0, 1, 1), 0.5).in_distress  # an unseen pose still needs help
    view = CameraView(width_px=640, height_px=512, hfov_deg=90.0, gimbal_pitch_deg=-90.0)
    img = np.zeros((512, 640, 3), np.uint8)
    frame = Frame(image=img, t_mono_s=0.0, t_wall_s=0.0, view=view)
    tel = Telemetry(lat_deg=LAT, lon_deg=LON, alt_m=100.0, t_wall_s=0.0, heading_deg=0.0)
    persons = [
        _person((630, 250, 640, 262), 0.9),  # right edge: ~100 m east
        _person((631, 251, 640, 263), 0.6),  # the same person boxed twice
        _person((315, 0, 325, 12), 0.7),  # top edge: ~ 80 m north
    ]
    spots = person_spots(frame, tel, persons)
    assert len(spots) == 2 and all(s.projected for s in spots)
    east, north = spots
    assert east.conf == pytest.approx(0.9)
    assert haversine_m(LAT, LON, east.lat_deg, east.lon_deg) == pytest.approx(
        100.0 * (635 - 320) / 320, abs=0.5
    )
    assert bearing_deg(LAT, LON, east.lat_deg, east.lon_deg) == pytest.approx(90.0, abs=1.0)
    assert haversine_m(LAT, LON, north.lat_deg, north.lon_deg) == pytest.approx(
        100.0 * (256 - 6) / 320, abs=0.5
    )
    # Heading east: the top of the frame is east.
    tel_e = Telemetry(lat_deg=LAT, lon_deg=LON, alt_m=100.0, t_wall_s=0.0, heading_deg=90.0)
    (top,) = person_spots(frame, tel_e, [persons[2]])
    assert bearing_deg(LAT, LON, top.lat_deg, top.lon_deg) == pytest.approx(90.0, abs=1.0)
    # No camera model: the drone's own position, one spot.
    (here,) = person_spots(Frame(image=img, t_mono_s=0.0, t_wall_s=0.0), tel, persons)
    assert not here.projected and (here.lat_deg, here.lon_deg) == (LAT, LON)
    # Heading unknown (NaN from GLOBAL_POSITION_INT) counts as north, not a crash.
    tel_nan = Telemetry(lat_deg=LAT, lon_deg=LON, alt_m=100.0, t_wall_s=0.0, heading_deg=math.nan)
    assert len(person_spots(frame, tel_nan, persons)) == 2
    # On the ground (alt 0): cannot project; the drone's position stands in.
    tel_0 = Telemetry(lat_deg=LAT, lon_deg=LON, alt_m=0.0, t_wall_s=0.0)
    (s0,) = person_spots(frame, tel_0, persons)
    assert not s0.projected and s0.conf == pytest.approx(0.9)
