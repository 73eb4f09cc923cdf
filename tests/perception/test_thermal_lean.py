"""The lean CPU path of the thermal model: preprocessing without copies, session settings, bench rows.

Real HIT-UAV frames (the emulation's copies in ``sitl/emulate/images_thermal``) and the
shipped ONNX; speed itself is measured by ``aeroresq bench perception``, never asserted.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from companion.perception.bench import _threads, bench_one
from companion.perception.preprocess import letterbox, to_nchw
from companion.perception.runners import OnnxRuntimeRunner, host_cores, session_options
from companion.perception.sources import read_image

REPO = Path(__file__).resolve().parents[2]
FRAME = REPO / "sitl" / "emulate" / "images_thermal" / "1_60_30_0_00002.jpg"


def _reference_nchw(images: list[np.ndarray]) -> np.ndarray:
    """Ultralytics' own order of operations (stack, transpose, float, / 255)."""
    batch = np.stack(images).transpose(0, 3, 1, 2).astype(np.float32)
    batch /= np.float32(255.0)
    return np.ascontiguousarray(batch)


def test_native_frame_needs_no_copy_and_gives_the_same_tensor() -> None:
    img = read_image(FRAME)
    assert img.shape == (512, 640, 3)
    padded, lb = letterbox(img, imgsz=640, stride=32, auto=True)
    assert padded is img  # 640 x 512 is already a stride multiple: nothing resized or padded
    assert (lb.pad_x, lb.pad_y, lb.gain_x, lb.gain_y) == (0, 0, 1.0, 1.0)
    batch = to_nchw([padded])
    assert batch.flags.c_contiguous and batch.dtype == np.float32
    assert np.array_equal(batch, _reference_nchw([padded]))  # bit for bit


def test_padded_frames_and_a_reused_buffer() -> None:
    img = read_image(FRAME)
    sq, lb = letterbox(img, imgsz=640, stride=32, auto=False)  # square: grey bars
    assert sq.shape == (640, 640, 3) and lb.pad_y == 64
    assert (sq[:64] == 114).all() and np.array_equal(sq[64:576], img)
    buf = np.empty((2, 3, 640, 640), np.float32)
    out = to_nchw([sq, sq[::-1].copy()], out=buf)
    assert out is buf
    assert np.array_equal(out, _reference_nchw([sq, sq[::-1].copy()]))
    assert to_nchw([sq], out=buf) is not buf  # a buffer of the wrong shape is not written


def test_session_options_are_lean() -> None:
    import onnxruntime as ort

    opts = session_options(threads=None)
    assert opts.graph_optimization_level == ort.GraphOptimizationLevel.ORT_ENABLE_ALL
    assert opts.execution_mode == ort.ExecutionMode.ORT_SEQUENTIAL
    assert opts.inter_op_num_threads == 1
    assert opts.intra_op_num_threads == host_cores() >= 1
    assert session_options(threads=1).intra_op_num_threads == 1


def test_bench_row_reports_cpu_time_threads_and_load() -> None:
    onnx = REPO / "models" / "thermal_yolo11n.onnx"
    if not onnx.exists():
        pytest.skip(f"{onnx} missing")
    assert OnnxRuntimeRunner(onnx, threads=1).threads == 1
    row = bench_one("thermal", "onnx", 640, [read_image(FRAME)], frames=2, warmup=0, threads=1)
    assert row["threads"] == 1 and row["model"] == "thermal"
    # CPU time is reported beside wall time (no timing is compared: the host may be busy).
    assert row["cpu_p50_ms"] > 0 and row["p50_ms"] > 0 and row["net_p50_ms"] > 0
    assert row["load_avg_1m"] is None or row["load_avg_1m"] >= 0
    assert _threads("1,2") == [1, 2] and _threads("") == [None]
