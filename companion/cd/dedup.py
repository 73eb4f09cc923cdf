"""Duplicate detections: the same person seen twice becomes one request.

Two detections are the same person when they are at most ``radius_m`` apart
and their detection times at most ``window_s`` apart (two SDs whose clusters
touch, or one SD passing twice), or when an SD retries a submit with the same
``detection_id``. A grid of ``radius_m`` cells keeps the look-up O(1).
"""

from __future__ import annotations

import math
import threading
from collections import deque
from dataclasses import dataclass

from missions.geodesy import EARTH_RADIUS_M, haversine_m

DEDUP_RADIUS_M = 5.0
DEDUP_WINDOW_S = 120.0


@dataclass(frozen=True)
class _Seen:
    r_id: str
    t_d_s: float
    lat_deg: float
    lon_deg: float


class Deduplicator:
    """Remembers recent detections and maps a new one to an earlier request when it repeats."""

    def __init__(
        self, *, radius_m: float = DEDUP_RADIUS_M, window_s: float = DEDUP_WINDOW_S
    ) -> None:
        if radius_m < 0 or window_s < 0:
            raise ValueError(f"radius_m and window_s must be >= 0, got {radius_m}, {window_s}")
        self.radius_m = radius_m
        self.window_s = window_s
        self._cell_deg = max(radius_m, 1.0) / (math.pi * EARTH_RADIUS_M / 180.0)
        self._grid: dict[tuple[int, int], list[_Seen]] = {}
        self._order: deque[tuple[tuple[int, int], _Seen]] = deque()
        self._by_detection: dict[str, str] = {}
        self._detection_order: deque[tuple[float, str]] = deque()
        self._lock = threading.Lock()

    def _cell(self, lat_deg: float, lon_deg: float) -> tuple[int, int]:
        return math.floor(lat_deg / self._cell_deg), math.floor(lon_deg / self._cell_deg)

    def _expire(self, t_d_s: float) -> None:
        while self._order and self._order[0][1].t_d_s < t_d_s - self.window_s:
            cell, seen = self._order.popleft()
            bucket = self._grid.get(cell)
            if bucket is not None:
                bucket.remove(seen)
                if not bucket:
                    del self._grid[cell]
        while self._detection_order and self._detection_order[0][0] < t_d_s - self.window_s:
            _, det = self._detection_order.popleft()
            self._by_detection.pop(det, None)

    def _remember(
        self, r_id: str, t_d_s: float, lat_deg: float, lon_deg: float, cell: tuple[int, int]
    ) -> None:
        seen = _Seen(r_id=r_id, t_d_s=t_d_s, lat_deg=lat_deg, lon_deg=lon_deg)
        self._grid.setdefault(cell, []).append(seen)
        self._order.append((cell, seen))

    def forget(self, r_id: str) -> None:
        """Drop what was recorded for ``r_id`` (a request that was not taken after all)."""
        with self._lock:
            for cell, bucket in list(self._grid.items()):
                bucket[:] = [seen for seen in bucket if seen.r_id != r_id]
                if not bucket:
                    del self._grid[cell]
            self._order = deque((c, seen) for c, seen in self._order if seen.r_id != r_id)
            for det in [d for d, r in self._by_detection.items() if r == r_id]:
                del self._by_detection[det]

    def request_of(self, detection_id: str) -> str | None:
        """The request a detection was already mapped to here (within the window), or None."""
        if not detection_id:
            return None
        with self._lock:
            return self._by_detection.get(detection_id)

    def check_and_add(
        self, *, r_id: str, t_d_s: float, lat_deg: float, lon_deg: float, detection_id: str = ""
    ) -> str | None:
        """The earlier request's id if this detection repeats one, else record it and return None."""
        with self._lock:
            self._expire(t_d_s)
            if detection_id and detection_id in self._by_detection:
                return self._by_detection[detection_id]
            ci, cj = self._cell(lat_deg, lon_deg)
            # A degree of longitude is shorter than one of latitude: look across more lon cells.
            k = math.ceil(1.0 / max(math.cos(math.radians(lat_deg)), 1e-6))
            for di in (-1, 0, 1):
                for dj in range(-k, k + 1):
                    for seen in self._grid.get((ci + di, cj + dj), ()):
                        if (
                            abs(seen.t_d_s - t_d_s) <= self.window_s
                            and haversine_m(lat_deg, lon_deg, seen.lat_deg, seen.lon_deg)
                            <= self.radius_m
                        ):
                            if detection_id:
                                self._by_detection[detection_id] = seen.r_id
                                self._detection_order.append((t_d_s, detection_id))
                            # Remember where this sighting was too: the same person seen
                            # next from another drone lands near it, not near the first.
                            self._remember(seen.r_id, t_d_s, lat_deg, lon_deg, (ci, cj))
                            return seen.r_id
            self._remember(r_id, t_d_s, lat_deg, lon_deg, (ci, cj))
            if detection_id:
                self._by_detection[detection_id] = r_id
                self._detection_order.append((t_d_s, detection_id))
            return None
