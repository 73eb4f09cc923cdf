"""A live camera for a service drone: always the newest frame, never a queue.

:class:`LatestFrameCamera` reads video through OpenCV (the ``camera`` extra) on its own
thread at the configured rate and keeps only the newest frame. When inference is slower
than the camera, the frames it had no time for are dropped, not queued (a queue would make
every detection later than the last), and counted in :attr:`LatestFrameCamera.dropped`.

Sources (``CameraSettings.source``): ``v4l2`` (``/dev/video0``, a USB/UVC or loopback
device), ``gstreamer`` (a pipeline ending in ``appsink``, e.g. a Jetson CSI camera:
:func:`companion.perception.sources.jetson_csi_pipeline`), ``rtsp`` (an IP camera) or
``file`` (a recorded flight, paced at ``fps`` as if it were live). Frames are RGB.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Iterator
from typing import Any

import numpy as np
from numpy.typing import NDArray

from companion.perception.base import Frame
from companion.perception.errors import FrameSourceError
from companion.perception.sources import _cv2
from missions.clock import Clock, SystemClock


def _capture(source: str, target: str) -> Any:
    cv2 = _cv2()
    if source == "gstreamer":
        cap = cv2.VideoCapture(target, cv2.CAP_GSTREAMER)
    elif source == "v4l2":
        cap = cv2.VideoCapture(target, cv2.CAP_V4L2)
    else:  # file, rtsp: FFmpeg
        cap = cv2.VideoCapture(target)
    if not cap.isOpened():
        raise FrameSourceError(f"camera {source}:{target} cannot be opened by OpenCV")
    return cap


class LatestFrameCamera:
    """Frames of one camera at up to ``fps``, newest first, drops counted.

    Parameters
    ----------
    source, target
        ``v4l2``/``gstreamer``/``rtsp``/``file`` and its device, pipeline, URL or path.
    fps
        Capture rate kept (a faster camera is decimated; frames beyond it are not read out).
    clock
        Time stamps of frames (the fleet clock); pacing itself runs on real time.
    loop
        Files only: start again at the end instead of stopping.
    """

    def __init__(
        self,
        *,
        source: str,
        target: str,
        fps: float = 5.0,
        clock: Clock | None = None,
        loop: bool = False,
        spectrum: str = "rgb",
        name: str = "camera",
        open_timeout_s: float = 10.0,
    ) -> None:
        if fps <= 0:
            raise FrameSourceError(f"camera fps must be > 0, got {fps}")
        self.source, self.target, self.fps = source, target, fps
        self.spectrum, self.name, self.loop = spectrum, name, loop
        self.clock = clock or SystemClock()
        self.open_timeout_s = open_timeout_s
        self.captured = 0  # frames kept from the camera (at <= fps)
        self.delivered = 0  # frames handed to the detector
        self.error: BaseException | None = None
        self._cond = threading.Condition()
        self._latest: tuple[int, NDArray[np.uint8], float, float] | None = None
        self._taken = 0  # sequence number of the last frame delivered
        self._ended = False
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    @property
    def dropped(self) -> int:
        """Frames captured but overwritten by a newer one before anyone took them."""
        with self._cond:
            waiting = 1 if self._latest is not None and self._latest[0] > self._taken else 0
            return max(0, self.captured - self.delivered - waiting)

    def start(self) -> LatestFrameCamera:
        if self._thread is None:
            cap = _capture(
                self.source, self.target
            )  # fail here, in the caller, when it cannot open
            self._thread = threading.Thread(
                target=self._pump, args=(cap,), name=f"{self.name}-camera", daemon=True
            )
            self._thread.start()
        return self

    def _pump(self, cap: Any) -> None:
        period = 1.0 / self.fps
        paced = self.source == "file"  # a file has no clock of its own: replay it in real time
        next_t = time.monotonic()
        try:
            while not self._stop.is_set():
                if paced:
                    delay = next_t - time.monotonic()
                    if delay > 0:
                        self._stop.wait(delay)
                    next_t = max(next_t + period, time.monotonic() - period)
                ok, bgr = cap.read()
                if not ok:
                    if paced and self.loop and self.captured:
                        cap.set(1, 0)  # CAP_PROP_POS_FRAMES
                        continue
                    if not paced:
                        self.error = FrameSourceError(
                            f"camera {self.source}:{self.target} stopped delivering frames"
                        )
                    break
                now = time.monotonic()
                if not paced:
                    if now < next_t:
                        continue  # a live camera faster than fps: decimate
                    next_t = max(next_t + period, now - period)
                rgb = np.ascontiguousarray(
                    bgr[..., ::-1] if bgr.ndim == 3 else np.repeat(bgr[..., None], 3, axis=2)
                )
                with self._cond:
                    self.captured += 1
                    self._latest = (self.captured, rgb, self.clock.monotonic(), self.clock.wall())
                    self._cond.notify_all()
        except Exception as exc:  # surface it to the consumer, never die silently
            self.error = exc
        finally:
            cap.release()
            with self._cond:
                self._ended = True
                self._cond.notify_all()

    def read(self, timeout_s: float | None = None) -> Frame | None:
        """The newest frame not yet delivered; ``None`` once the source ended (raises its error)."""
        deadline = None if timeout_s is None else time.monotonic() + timeout_s
        with self._cond:
            while self._latest is None or self._latest[0] <= self._taken:
                if self._ended:
                    if self.error is not None:
                        raise FrameSourceError(str(self.error)) from self.error
                    return None
                remaining = None if deadline is None else deadline - time.monotonic()
                if remaining is not None and remaining <= 0:
                    raise FrameSourceError(
                        f"camera {self.source}:{self.target}: no frame within {timeout_s:.1f} s"
                    )
                self._cond.wait(remaining if remaining is not None else 0.5)
            seq, rgb, t_mono, t_wall = self._latest
            self._taken = seq
            self.delivered += 1
        return Frame(
            image=rgb,
            t_mono_s=t_mono,
            t_wall_s=t_wall,
            source=f"{self.name}:{self.source}:{self.spectrum}#{seq}",
        )

    def frames(self) -> Iterator[Frame]:
        self.start()
        while True:
            f = self.read(timeout_s=self.open_timeout_s + 10.0 / self.fps)
            if f is None:
                return
            yield f

    def stats(self) -> dict[str, int]:
        return {"captured": self.captured, "delivered": self.delivered, "dropped": self.dropped}

    def close(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(2.0)


def open_camera(
    settings: Any, *, clock: Clock | None = None, source: str = "camera"
) -> LatestFrameCamera:
    """A started :class:`LatestFrameCamera` for :class:`companion.deploy.config.CameraSettings`."""
    cam = LatestFrameCamera(
        source=settings.source,
        target=settings.target,
        fps=settings.fps,
        clock=clock,
        loop=settings.loop,
        spectrum=settings.spectrum,
        name=source,
    )
    return cam.start()
