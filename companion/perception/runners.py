"""Inference backends: run a YOLO network on a preprocessed batch and return the raw head.

Every runner takes an N x 3 x H x W float32 batch in [0, 1] and returns the head output
``(N, 4 + nc + extra, anchors)``; letterbox, decode and NMS are shared numpy code
(:mod:`companion.perception.preprocess`, :mod:`companion.perception.postprocess`).

* ``onnx``: ONNX Runtime on CPU, the default (no torch needed).
* ``tensorrt``: a TensorRT engine built on the Jetson from the same ONNX::

      /usr/src/tensorrt/bin/trtexec --onnx=models/yolo11n_pose.onnx \\
          --saveEngine=models/yolo11n_pose.engine --fp16 \\
          --minShapes=images:1x3x320x320 --optShapes=images:1x3x640x640 \\
          --maxShapes=images:1x3x640x640

  (the same with ``fire_yolo11n``). ``tensorrt`` and ``cuda-python`` are imported only
  when this backend is chosen.
* ``torch``: the Ultralytics ``.pt`` through torch (the ``train`` extra), for comparison.
"""

from __future__ import annotations

import ast
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol

import numpy as np
from numpy.typing import NDArray

from companion.perception.errors import BackendUnavailableError, WeightsError


@dataclass(frozen=True)
class NetInfo:
    """What the network was exported with (from the Ultralytics ONNX metadata)."""

    names: dict[int, str]
    stride: int
    task: str  # "detect" or "pose"
    kpt_shape: tuple[int, int] | None
    imgsz: tuple[int, int]
    dynamic: bool


class Runner(Protocol):
    """Runs the network; ``info`` describes it."""

    backend: str
    info: NetInfo

    def run(self, batch: NDArray[np.float32]) -> NDArray[np.float32]: ...


def _parse_meta(meta: dict[str, str], *, dynamic: bool) -> NetInfo:
    names = {int(k): str(v) for k, v in ast.literal_eval(meta["names"]).items()}
    kpt = ast.literal_eval(meta["kpt_shape"]) if "kpt_shape" in meta else None
    imgsz = ast.literal_eval(meta.get("imgsz", "[640, 640]"))
    return NetInfo(
        names=names,
        stride=int(meta.get("stride", "32")),
        task=meta.get("task", "detect"),
        kpt_shape=None if kpt is None else (int(kpt[0]), int(kpt[1])),
        imgsz=(int(imgsz[0]), int(imgsz[1])),
        dynamic=dynamic,
    )


def onnx_info(path: Path, rebuild: str = "") -> NetInfo:
    """Read the Ultralytics metadata of an ONNX file without building a session."""
    sess = _ort_session(path, rebuild=rebuild, threads=1)
    return OnnxRuntimeRunner._info(sess)


def host_cores() -> int:
    """CPU cores this process may run on (its affinity mask, not the machine's count)."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # not Linux
        return max(1, os.cpu_count() or 1)


def session_options(*, threads: int | None) -> Any:
    """Lean ONNX Runtime options for one frame at a time on a CPU.

    All graph optimisations (constant folding, Conv+activation fusion and, on x86, the
    blocked NCHWc conv layout); one sequential stream (a YOLO graph is a chain, so an
    inter-op pool only adds threads); ``threads`` intra-op threads (default: the cores
    this process may use). With one thread per session, as when many SDs share a host,
    no pool is built at all.
    """
    # deferred: loads onnxruntime only when needed
    import onnxruntime as ort

    opts = ort.SessionOptions()
    opts.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
    opts.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
    opts.inter_op_num_threads = 1
    opts.intra_op_num_threads = threads or host_cores()
    opts.log_severity_level = 3
    return opts


def _ort_session(path: Path, *, rebuild: str, threads: int | None) -> Any:
    # deferred: loads onnxruntime only when needed
    import onnxruntime as ort

    if not path.is_file():
        raise WeightsError(f"model file {path} not found; rebuild it with: {rebuild}")
    opts = session_options(threads=threads)
    try:
        return ort.InferenceSession(
            str(path), sess_options=opts, providers=["CPUExecutionProvider"]
        )
    except Exception as exc:  # onnxruntime raises its own untyped errors on a bad file
        raise WeightsError(
            f"model file {path} is corrupt or not an ONNX model ({exc.__class__.__name__}: "
            f"{str(exc).splitlines()[0][:200]}); rebuild it with: {rebuild}"
        ) from exc


class OnnxRuntimeRunner:
    """ONNX Runtime on the CPU."""

    backend = "onnx"

    def __init__(self, path: Path, *, rebuild: str = "", threads: int | None = None) -> None:
        self.path = Path(path)
        self.threads = threads or host_cores()
        self._sess = _ort_session(self.path, rebuild=rebuild, threads=self.threads)
        try:
            self.info = self._info(self._sess)
        except (KeyError, ValueError, SyntaxError) as exc:
            raise WeightsError(
                f"{self.path} has no Ultralytics metadata (names/stride); "
                f"rebuild it with: {rebuild}"
            ) from exc
        self._input = self._sess.get_inputs()[0].name

    @staticmethod
    def _info(sess: Any) -> NetInfo:
        shape = sess.get_inputs()[0].shape
        dynamic = any(not isinstance(d, int) for d in shape[2:])
        return _parse_meta(sess.get_modelmeta().custom_metadata_map, dynamic=dynamic)

    def run(self, batch: NDArray[np.float32]) -> NDArray[np.float32]:
        # A C-contiguous float32 array is handed to ONNX Runtime without a copy.
        batch = np.ascontiguousarray(batch, dtype=np.float32)
        out: NDArray[np.float32] = self._sess.run(None, {self._input: batch})[0]
        return out


class TensorRTRunner:
    """A TensorRT engine (TensorRT >= 10 API) with cuda-python for device buffers.

    The engine carries no Ultralytics metadata; it is read from the ONNX it was built
    from (``onnx_path``), which must sit beside it.
    """

    backend = "tensorrt"

    def __init__(self, engine_path: Path, *, onnx_path: Path, rebuild: str = "") -> None:
        try:
            # deferred: tensorrt is optional (Jetson only)
            import tensorrt as trt

            try:
                from cuda.bindings import runtime as cudart  # cuda-python >= 12.6
            except ImportError:
                from cuda import cudart  # older cuda-python (JetPack 5/6)
        except ImportError as exc:
            raise BackendUnavailableError(
                f"the tensorrt backend needs the `tensorrt` and `cuda-python` packages and a CUDA GPU "
                f"({exc}); use --backend onnx on a machine without one"
            ) from exc
        if not Path(engine_path).is_file():
            raise WeightsError(
                f"TensorRT engine {engine_path} not found; build it on the target with: {rebuild}"
            )
        self._trt, self._cudart = trt, cudart
        logger = trt.Logger(trt.Logger.WARNING)
        runtime = trt.Runtime(logger)
        engine = runtime.deserialize_cuda_engine(Path(engine_path).read_bytes())
        if engine is None:
            raise WeightsError(
                f"{engine_path} could not be deserialised (built by another TensorRT "
                f"version or GPU?); rebuild it with: {rebuild}"
            )
        self._engine = engine
        self._ctx = engine.create_execution_context()
        names = [engine.get_tensor_name(i) for i in range(engine.num_io_tensors)]
        self._in = next(n for n in names if engine.get_tensor_mode(n) == trt.TensorIOMode.INPUT)
        self._out = next(n for n in names if engine.get_tensor_mode(n) == trt.TensorIOMode.OUTPUT)
        self.info = onnx_info(onnx_path, rebuild)
        err, self._stream = cudart.cudaStreamCreate()
        self._check(err)
        self._bufs: dict[str, tuple[int, int]] = {}

    def _check(self, err: Any) -> None:
        if int(err) != 0:
            raise BackendUnavailableError(f"CUDA error {err}")

    def _buffer(self, name: str, nbytes: int) -> int:
        ptr, size = self._bufs.get(name, (0, 0))
        if size < nbytes:
            if ptr:
                self._check(self._cudart.cudaFree(ptr)[0])
            err, ptr = self._cudart.cudaMalloc(nbytes)
            self._check(err)
            self._bufs[name] = (ptr, nbytes)
        return ptr

    def run(self, batch: NDArray[np.float32]) -> NDArray[np.float32]:
        cudart = self._cudart
        batch = np.ascontiguousarray(batch, dtype=np.float32)
        self._ctx.set_input_shape(self._in, tuple(batch.shape))
        out_shape = tuple(self._ctx.get_tensor_shape(self._out))
        out = np.empty(out_shape, dtype=np.float32)
        d_in, d_out = self._buffer("in", batch.nbytes), self._buffer("out", out.nbytes)
        h2d, d2h = (
            cudart.cudaMemcpyKind.cudaMemcpyHostToDevice,
            cudart.cudaMemcpyKind.cudaMemcpyDeviceToHost,
        )
        self._check(
            cudart.cudaMemcpyAsync(d_in, batch.ctypes.data, batch.nbytes, h2d, self._stream)[0]
        )
        self._ctx.set_tensor_address(self._in, d_in)
        self._ctx.set_tensor_address(self._out, d_out)
        if not self._ctx.execute_async_v3(int(self._stream)):
            raise BackendUnavailableError("TensorRT execute_async_v3 failed")
        self._check(
            cudart.cudaMemcpyAsync(out.ctypes.data, d_out, out.nbytes, d2h, self._stream)[0]
        )
        self._check(cudart.cudaStreamSynchronize(self._stream)[0])
        return out


class TorchRunner:
    """The Ultralytics ``.pt`` model run through torch (optional ``train`` extra)."""

    backend = "torch"

    def __init__(self, pt_path: Path, *, rebuild: str = "") -> None:
        try:
            # deferred: torch and ultralytics are optional (the train extra)
            import torch
            from ultralytics import YOLO
        except ImportError as exc:
            raise BackendUnavailableError(
                f"the torch backend needs torch and ultralytics (pip install -e '.[train]'): {exc}"
            ) from exc
        if not Path(pt_path).is_file():
            raise WeightsError(f"torch weights {pt_path} not found; rebuild them with: {rebuild}")
        self._torch = torch
        model = YOLO(str(pt_path))
        net = model.model
        net.eval()
        net = net.fuse() if hasattr(net, "fuse") else net
        self._net = net
        names = {int(k): str(v) for k, v in model.names.items()}
        kpt = getattr(net, "kpt_shape", None) if model.task == "pose" else None
        args = getattr(net, "args", {}) or {}
        imgsz = args.get("imgsz", 640)
        imgsz = (imgsz, imgsz) if isinstance(imgsz, int) else tuple(imgsz)
        self.info = NetInfo(
            names=names,
            stride=int(max(net.stride)),
            task=str(model.task),
            kpt_shape=None if kpt is None else (int(kpt[0]), int(kpt[1])),
            imgsz=(int(imgsz[0]), int(imgsz[1])),
            dynamic=True,
        )

    def run(self, batch: NDArray[np.float32]) -> NDArray[np.float32]:
        torch = self._torch
        with torch.inference_mode():
            y = self._net(torch.from_numpy(batch))
        y = y[0] if isinstance(y, (list, tuple)) else y
        out: NDArray[np.float32] = y.float().cpu().numpy()
        return out
