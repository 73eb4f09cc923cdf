"""INT8 static quantization of the thermal detector, calibrated on HIT-UAV ``train/`` frames only.

Run in the training venv (it needs ``onnx`` and ``onnxruntime`` together)::

    nice -n 19 /work/venv-train/bin/python models/quantize_thermal.py \\
        --onnx models/thermal_yolo11n.onnx --out /tmp/thermal_int8.onnx

What it does:

1. Draws ``--frames`` train frames (seeded) and preprocesses them with the product's own
   letterbox (native 640 x 512, no resize), so calibration sees exactly the tensors the SD
   feeds the network.
2. ``quant_pre_process`` (shape inference and folding), then ``quantize_static`` in QDQ
   form: activations uint8, weights int8 per channel, MinMax (or percentile) ranges.
3. The Detect head's decoding (``/model.23/dfl`` and the box arithmetic after it) and,
   with ``--keep-head-float``, the head's last box and class convolutions stay float:
   they carry coordinates in pixels and sigmoid scores, where 8 bits cost the most.

The val split scores the result (``models/eval_thermal.py --models-dir`` on a folder
holding the INT8 file as ``thermal_yolo11n.onnx``); the test split is never read.
"""

from __future__ import annotations

import argparse
import json
import random
import sys
import tempfile
from collections.abc import Iterator
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from companion.perception.preprocess import letterbox, to_nchw
from companion.perception.sources import read_image
from models.ultra_env import REPO, sha256

HEAD_PREFIX = "/model.23/"
# The convs after /model.23/cv2.k.2 and cv3.k.2 give box distributions and class logits.
HEAD_OUTPUT_CONVS = tuple(
    f"/model.23/{branch}.{k}/{branch}.{k}.2/Conv" for branch in ("cv2", "cv3") for k in range(3)
)


def calibration_frames(data: Path, *, n: int, seed: int = 0) -> list[Path]:
    """``n`` train frames drawn with ``seed`` (train only: val selects, test is held out)."""
    frames = sorted((data / "images" / "train").glob("*.jpg"))
    if not frames:
        raise SystemExit(f"{data}/images/train: no frames (HIT-UAV, see its README)")
    return sorted(random.Random(seed).sample(frames, min(n, len(frames))))


class FrameReader:
    """``onnxruntime.quantization.CalibrationDataReader`` over preprocessed frames."""

    def __init__(self, paths: list[Path], *, input_name: str, imgsz: int = 640) -> None:
        self._batches = [
            to_nchw([letterbox(read_image(p), imgsz=imgsz, stride=32, auto=True)[0]]) for p in paths
        ]
        self._input = input_name
        self._it: Iterator[Any] = iter(self._batches)

    def get_next(self) -> dict[str, Any] | None:
        batch = next(self._it, None)
        return None if batch is None else {self._input: batch}

    def rewind(self) -> None:
        self._it = iter(self._batches)


def excluded_nodes(model_path: Path, *, keep_head_float: bool) -> list[str]:
    """Node names that stay float: the head's decoding, optionally its output convs."""
    # deferred: onnx is optional (the train extra)
    import onnx

    names = [n.name for n in onnx.load(str(model_path)).graph.node]
    # In the Detect head, everything outside its conv branches (cv2: boxes, cv3: classes)
    # is decoding: the DFL, anchors, strides, concatenation and the class sigmoid.
    keep = {
        n
        for n in names
        if n.startswith(HEAD_PREFIX)
        and not n.startswith((HEAD_PREFIX + "cv2", HEAD_PREFIX + "cv3"))
    }
    if keep_head_float:
        keep |= {n for n in names if n in HEAD_OUTPUT_CONVS}
    return sorted(keep)


def quantize(
    onnx_in: Path,
    onnx_out: Path,
    *,
    data: Path,
    frames: int,
    method: str = "minmax",
    keep_head_float: bool = False,
    conv_only: bool = False,
) -> dict[str, Any]:
    # deferred: loads onnxruntime only when needed; its quantization needs onnx (the train extra)
    import onnxruntime as ort
    from onnxruntime.quantization import (
        CalibrationMethod,
        QuantFormat,
        QuantType,
        quantize_static,
    )
    from onnxruntime.quantization.shape_inference import quant_pre_process

    calib = calibration_frames(data, n=frames)
    with tempfile.TemporaryDirectory() as tmp:
        pre = Path(tmp) / "pre.onnx"
        # dynamic N/H/W defeats the symbolic pass; ONNX shape inference and folding suffice
        quant_pre_process(str(onnx_in), str(pre), skip_symbolic_shape=True)
        sess = ort.InferenceSession(str(pre), providers=["CPUExecutionProvider"])
        reader = FrameReader(calib, input_name=sess.get_inputs()[0].name)
        exclude = excluded_nodes(pre, keep_head_float=keep_head_float)
        extra: dict[str, Any] = {}
        if method == "percentile":
            extra["CalibPercentile"] = 99.999
        quantize_static(
            str(pre),
            str(onnx_out),
            reader,
            quant_format=QuantFormat.QDQ,
            activation_type=QuantType.QUInt8,
            weight_type=QuantType.QInt8,
            per_channel=True,
            calibrate_method=(
                CalibrationMethod.Percentile if method == "percentile" else CalibrationMethod.MinMax
            ),
            nodes_to_exclude=exclude,
            op_types_to_quantize=["Conv"] if conv_only else None,
            extra_options=extra,
        )
    _copy_metadata(onnx_in, onnx_out)
    return {
        "onnx_in": str(onnx_in),
        "onnx_in_sha256": sha256(onnx_in),
        "out": str(onnx_out),
        "out_sha256": sha256(onnx_out),
        "calibration": f"{len(calib)} HIT-UAV train frames (seed 0), native 640x512",
        "method": method,
        "keep_head_float": keep_head_float,
        "conv_only": conv_only,
        "nodes_kept_float": len(exclude),
    }


def _copy_metadata(src: Path, dst: Path) -> None:
    """Carry the Ultralytics metadata (names, stride, imgsz) over to the quantized file."""
    # deferred: onnx is optional (the train extra)
    import onnx

    a, b = onnx.load(str(src)), onnx.load(str(dst))
    have = {p.key for p in b.metadata_props}
    for p in a.metadata_props:
        if p.key not in have:
            b.metadata_props.add(key=p.key, value=p.value)
    onnx.save(b, str(dst))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument(
        "--data", type=Path, default=REPO.parent / "shared" / "data" / "thermal-persons"
    )
    ap.add_argument("--onnx", type=Path, default=REPO / "models" / "thermal_yolo11n.onnx")
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--frames", type=int, default=64, help="train frames to calibrate on")
    ap.add_argument("--method", choices=("minmax", "percentile"), default="minmax")
    ap.add_argument("--keep-head-float", action="store_true")
    ap.add_argument("--conv-only", action="store_true", help="quantize only Conv nodes")
    args = ap.parse_args(argv)
    summary = quantize(
        args.onnx.resolve(),
        args.out.resolve(),
        data=args.data.resolve(),
        frames=args.frames,
        method=args.method,
        keep_head_float=args.keep_head_float,
        conv_only=args.conv_only,
    )
    print(json.dumps(summary, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
