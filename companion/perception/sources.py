"""Frame sources: an image folder, a video file, a camera (V4L2 / GStreamer on the Jetson).

Each yields :class:`~companion.perception.base.Frame` objects, geotagged from telemetry by
``position_fn``: a callable returning the drone's current ``(lat_deg, lon_deg, alt_m)``
(or ``None`` when no fix), read at the moment each frame is taken.

Video and camera need OpenCV (the ``camera`` extra: ``pip install -e '.[camera]'``).
On a Jetson with a CSI camera, use a GStreamer pipeline such as::

    nvarguscamerasrc sensor-id=0 ! video/x-raw(memory:NVMM),width=1280,height=720,framerate=30/1 !
      nvvidconv ! video/x-raw,format=BGRx ! videoconvert ! video/x-raw,format=BGR ! appsink drop=1

(:func:`jetson_csi_pipeline`), and for a USB (UVC) camera ``CameraSource(device=0)`` (V4L2).
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from companion.perception.base import Frame
from companion.perception.errors import BackendUnavailableError, FrameSourceError
from missions.clock import Clock, SystemClock

PositionFn = Callable[[], tuple[float, float, float] | None]
IMAGE_SUFFIXES = (".jpg", ".jpeg", ".png", ".bmp", ".webp")
# Larger frames are refused before decoding (a 61 MP full-frame sensor fits; 20000 x 20000
# would take 1.2 GB of RGB and minutes of resizing on a Jetson).
MAX_IMAGE_PIXELS = 64_000_000


def read_image(path: Path) -> NDArray[np.uint8]:
    """An image file as H x W x 3 RGB uint8; a clear error if it cannot be decoded or is too big."""
    # deferred: loads PIL only when needed
    from PIL import Image, UnidentifiedImageError

    try:
        with Image.open(path) as im:
            w, h = im.size
            if w * h > MAX_IMAGE_PIXELS:
                raise FrameSourceError(
                    f"image {path} is {w} x {h} pixels, more than the {MAX_IMAGE_PIXELS:,} "
                    "read (downscale it first)"
                )
            return np.asarray(im.convert("RGB"))
    except FileNotFoundError as exc:
        raise FrameSourceError(f"image {path} not found") from exc
    except Image.DecompressionBombError as exc:
        raise FrameSourceError(f"image {path} is too large to decode: {exc}") from exc
    except (UnidentifiedImageError, OSError, ValueError) as exc:
        raise FrameSourceError(f"image {path} cannot be decoded: {exc}") from exc


def _frame(
    image: NDArray[np.uint8],
    *,
    clock: Clock,
    position_fn: PositionFn | None,
    source: str,
    labels: tuple[str, ...] = (),
) -> Frame:
    pos = position_fn() if position_fn is not None else None
    lat, lon, alt = pos if pos is not None else (None, None, None)
    return Frame(
        image=image,
        t_mono_s=clock.monotonic(),
        t_wall_s=clock.wall(),
        lat_deg=lat,
        lon_deg=lon,
        alt_m=alt,
        source=source,
        labels=labels,
    )


class ImageFolderSource:
    """The images of a folder (or one file), sorted by name.

    Parameters
    ----------
    path
        A folder of images, or a single image file.
    position_fn
        Telemetry: returns ``(lat_deg, lon_deg, alt_m)`` for each frame, or ``None``.
    clock
        Time stamps (default: the system clock).
    recursive
        Walk sub-folders too.
    labels_fn
        Ground-truth labels per image path (for emulation image sets).
    """

    def __init__(
        self,
        path: Path | str,
        *,
        position_fn: PositionFn | None = None,
        clock: Clock | None = None,
        recursive: bool = False,
        labels_fn: Callable[[Path], tuple[str, ...]] | None = None,
    ) -> None:
        self.path = Path(path)
        if not self.path.exists():
            raise FrameSourceError(f"image folder {self.path} not found")
        self.position_fn = position_fn
        self.clock = clock or SystemClock()
        self.recursive = recursive
        self.labels_fn = labels_fn

    def paths(self) -> list[Path]:
        if self.path.is_file():
            return [self.path]
        it = self.path.rglob("*") if self.recursive else self.path.iterdir()
        return sorted(p for p in it if p.is_file() and p.suffix.lower() in IMAGE_SUFFIXES)

    def __len__(self) -> int:
        return len(self.paths())

    def frames(self) -> Iterator[Frame]:
        for p in self.paths():
            labels = self.labels_fn(p) if self.labels_fn else ()
            yield _frame(
                read_image(p),
                clock=self.clock,
                position_fn=self.position_fn,
                source=str(p),
                labels=labels,
            )


def _cv2() -> Any:
    try:
        # deferred: cv2 is optional (the camera extra)
        import cv2
    except ImportError as exc:
        raise BackendUnavailableError(
            "video and camera sources need OpenCV: pip install -e '.[camera]' "
            "(opencv-python-headless)"
        ) from exc
    return cv2


class VideoFileSource:
    """Frames of a video file, every ``stride``-th one.

    Parameters
    ----------
    path
        A file OpenCV can open (mp4, avi, mkv...).
    stride
        Keep one frame in ``stride`` (a drone at 5 m/s needs about one every 2 s).
    position_fn, clock
        As for :class:`ImageFolderSource`.
    """

    def __init__(
        self,
        path: Path | str,
        *,
        stride: int = 1,
        position_fn: PositionFn | None = None,
        clock: Clock | None = None,
    ) -> None:
        self.path = Path(path)
        if not self.path.is_file():
            raise FrameSourceError(f"video file {self.path} not found")
        if stride < 1:
            raise FrameSourceError(f"stride must be >= 1, got {stride}")
        self.stride, self.position_fn = stride, position_fn
        self.clock = clock or SystemClock()

    def frames(self) -> Iterator[Frame]:
        cv2 = _cv2()
        cap = cv2.VideoCapture(str(self.path))
        if not cap.isOpened():
            raise FrameSourceError(f"video file {self.path} cannot be opened by OpenCV")
        try:
            i = 0
            while True:
                ok, bgr = cap.read()
                if not ok:
                    break
                if i % self.stride == 0:
                    yield _frame(
                        np.ascontiguousarray(bgr[..., ::-1]),
                        clock=self.clock,
                        position_fn=self.position_fn,
                        source=f"{self.path}#{i}",
                    )
                i += 1
        finally:
            cap.release()


def jetson_csi_pipeline(
    *, sensor_id: int = 0, width: int = 1280, height: int = 720, fps: int = 30
) -> str:
    """The GStreamer pipeline for a CSI camera on a Jetson (nvarguscamerasrc)."""
    return (
        f"nvarguscamerasrc sensor-id={sensor_id} ! video/x-raw(memory:NVMM),width={width},"
        f"height={height},framerate={fps}/1 ! nvvidconv ! video/x-raw,format=BGRx ! "
        f"videoconvert ! video/x-raw,format=BGR ! appsink drop=1 max-buffers=1"
    )


class CameraSource:
    """A live camera: a V4L2 device number/path, or a GStreamer pipeline string.

    Parameters
    ----------
    device
        ``0`` or ``/dev/video0`` (V4L2), or a GStreamer pipeline (:func:`jetson_csi_pipeline`).
    period_s
        Minimum time between frames yielded (the paper's SD takes one every 2 s).
    max_frames
        Stop after this many frames (default: run until the camera stops).
    """

    def __init__(
        self,
        device: int | str = 0,
        *,
        period_s: float = 0.0,
        max_frames: int | None = None,
        position_fn: PositionFn | None = None,
        clock: Clock | None = None,
    ) -> None:
        self.device, self.period_s, self.max_frames = device, period_s, max_frames
        self.position_fn = position_fn
        self.clock = clock or SystemClock()

    def frames(self) -> Iterator[Frame]:
        cv2 = _cv2()
        gst = isinstance(self.device, str) and "!" in self.device
        cap = (
            cv2.VideoCapture(self.device, cv2.CAP_GSTREAMER)
            if gst
            else cv2.VideoCapture(self.device, cv2.CAP_V4L2)
        )
        if not cap.isOpened():
            raise FrameSourceError(
                f"camera {self.device!r} cannot be opened ({'GStreamer' if gst else 'V4L2'})"
            )
        n, last = 0, -float("inf")
        try:
            while self.max_frames is None or n < self.max_frames:
                ok, bgr = cap.read()
                if not ok:
                    raise FrameSourceError(f"camera {self.device!r} stopped delivering frames")
                now = self.clock.monotonic()
                if now - last < self.period_s:
                    time.sleep(0.001)
                    continue
                last = now
                n += 1
                yield _frame(
                    np.ascontiguousarray(bgr[..., ::-1]),
                    clock=self.clock,
                    position_fn=self.position_fn,
                    source=f"camera:{self.device}",
                )
        finally:
            cap.release()
