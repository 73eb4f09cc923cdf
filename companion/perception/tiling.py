"""Tiled inference: overlapping tiles of a frame, each enlarged to the network input, merged.

People 100 m below a 640×512 thermal camera are 10-20 px tall. Cutting the frame into
overlapping tiles and enlarging each to the network's input makes them 1.5-2× bigger
for the network, at the cost of one network pass per tile (batched into one call).
Detections from different tiles that are one object are merged greedily (highest score
first) when one box covers most of the other (intersection over the smaller box), and
the kept box grows to their union, so an object cut by a tile edge comes back whole.

>>> tile_origins(640, tile=352, overlap=64)
[0, 288]
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from companion.perception.base import Detection, Frame
from companion.perception.detectors import YoloDetector, load_detector
from companion.perception.errors import PerceptionError
from companion.perception.postprocess import RawDetections, decode, to_frame
from companion.perception.preprocess import letterbox, to_nchw

MERGE_IOS = 0.6


@dataclass(frozen=True)
class TileGrid:
    """Tile size and overlap in frame pixels."""

    tile_w: int = 352
    tile_h: int = 288
    overlap_px: int = 64

    def __post_init__(self) -> None:
        if min(self.tile_w, self.tile_h) <= self.overlap_px or self.overlap_px < 0:
            raise PerceptionError(
                f"tiles {self.tile_w}x{self.tile_h} must be larger than the overlap "
                f"{self.overlap_px} (>= 0)"
            )

    @property
    def label(self) -> str:
        return f"{self.tile_w}x{self.tile_h}+{self.overlap_px}"


def tile_origins(length: int, *, tile: int, overlap: int) -> list[int]:
    """Evenly spread start offsets covering ``length`` with tiles overlapping >= ``overlap``."""
    if length <= tile:
        return [0]
    n = math.ceil((length - overlap) / (tile - overlap))
    return [round(i * (length - tile) / (n - 1)) for i in range(n)]


def tiles(width: int, height: int, grid: TileGrid) -> list[tuple[int, int, int, int]]:
    """Tile rectangles ``(x0, y0, x1, y1)`` covering a ``width`` × ``height`` frame."""
    xs = tile_origins(width, tile=grid.tile_w, overlap=grid.overlap_px)
    ys = tile_origins(height, tile=grid.tile_h, overlap=grid.overlap_px)
    return [
        (x, y, min(x + grid.tile_w, width), min(y + grid.tile_h, height)) for y in ys for x in xs
    ]


def merge_boxes(
    boxes_xyxy: NDArray[np.float32],
    conf: NDArray[np.float32],
    cls: NDArray[np.int64],
    *,
    ios_thres: float = MERGE_IOS,
) -> tuple[NDArray[np.float32], NDArray[np.float32], NDArray[np.int64]]:
    """Greedy class-aware merge by intersection over the smaller box; kept boxes grow to the union."""
    order = np.argsort(-conf, kind="stable")
    b = boxes_xyxy.astype(np.float64)
    area = np.clip(b[:, 2] - b[:, 0], 0, None) * np.clip(b[:, 3] - b[:, 1], 0, None)
    alive = np.ones(len(b), bool)
    out_b, out_c, out_k = [], [], []
    for i in order:
        if not alive[i]:
            continue
        alive[i] = False
        rest = np.flatnonzero(alive & (cls == cls[i]))
        box = b[i].copy()
        if rest.size:
            iw = np.clip(np.minimum(b[i, 2], b[rest, 2]) - np.maximum(b[i, 0], b[rest, 0]), 0, None)
            ih = np.clip(np.minimum(b[i, 3], b[rest, 3]) - np.maximum(b[i, 1], b[rest, 1]), 0, None)
            ios = iw * ih / np.maximum(np.minimum(area[i], area[rest]), 1e-9)
            same = rest[ios > ios_thres]
            if same.size:
                alive[same] = False
                box[:2] = np.minimum(box[:2], b[same, :2].min(axis=0))
                box[2:] = np.maximum(box[2:], b[same, 2:].max(axis=0))
        out_b.append(box)
        out_c.append(conf[i])
        out_k.append(cls[i])
    if not out_b:
        return np.zeros((0, 4), np.float32), np.zeros(0, np.float32), np.zeros(0, np.int64)
    return (
        np.asarray(out_b, np.float32),
        np.asarray(out_c, np.float32),
        np.asarray(out_k, np.int64),
    )


class TiledDetector:
    """A :class:`YoloDetector` run on overlapping tiles, one batched network call per frame.

    Parameters
    ----------
    detector
        The per-tile detector (its ``imgsz`` is the size each tile is enlarged to).
    grid
        Tile size and overlap in frame pixels.
    """

    def __init__(self, detector: YoloDetector, *, grid: TileGrid | None = None) -> None:
        if detector.runner.info.kpt_shape is not None:
            raise PerceptionError("tiling is for detect models; pose keypoints are not merged")
        self.detector = detector
        self.grid = grid or TileGrid()
        self.runner = detector.runner
        self.rect = detector.rect
        self.backend = detector.backend
        self.name = f"{detector.name}-tiled"

    def raw(self, image: NDArray[np.uint8]) -> RawDetections:
        """Merged boxes, scores and classes of one RGB image, in its pixels."""
        d = self.detector
        h, w = image.shape[:2]
        rects = tiles(w, h, self.grid)
        crops, lbs = [], []
        for x0, y0, x1, y1 in rects:
            padded, lb = letterbox(
                np.ascontiguousarray(image[y0:y1, x0:x1]),
                imgsz=d.imgsz,
                stride=self.runner.info.stride,
                auto=d.rect,
            )
            crops.append(padded)
            lbs.append(lb)
        same_shape = len({c.shape for c in crops}) == 1
        # One batched call on ONNX Runtime; engines built for batch 1 (TensorRT) go tile by tile.
        if self.backend == "onnx" and self.runner.info.dynamic and same_shape:
            outs = list(self.runner.run(to_nchw(crops)))
        else:
            outs = [self.runner.run(to_nchw([c]))[0] for c in crops]
        boxes, confs, classes = [], [], []
        nc = len(self.runner.info.names)
        for (x0, y0, _, _), lb, out in zip(rects, lbs, outs, strict=True):
            rows, _ = decode(out, nc=nc, conf_thres=d.conf, iou_thres=d.iou, max_det=d.max_det)
            r = to_frame(rows, lb, kpt_shape=None)
            boxes.append(r.boxes_xyxy + np.array([x0, y0, x0, y0], np.float32))
            confs.append(r.conf)
            classes.append(r.cls)
        mb, mc, mk = merge_boxes(
            np.concatenate(boxes), np.concatenate(confs), np.concatenate(classes)
        )
        keep = np.argsort(-mc, kind="stable")[: d.max_det]
        return RawDetections(boxes_xyxy=mb[keep], conf=mc[keep], cls=mk[keep], keypoints=None)

    def detect_image(self, image: NDArray[np.uint8]) -> list[Detection]:
        raw = self.raw(image)
        return self.detector.detections(
            raw, tiles=len(tiles(image.shape[1], image.shape[0], self.grid))
        )

    def detect(self, frame: Frame) -> list[Detection]:
        return self.detect_image(frame.image)


def load_tiled_detector(
    model: str = "thermal", *, grid: TileGrid | None = None, **kwargs: Any
) -> TiledDetector:
    """:func:`~companion.perception.detectors.load_detector` (same arguments), run on tiles."""
    return TiledDetector(load_detector(model, **kwargs), grid=grid)
