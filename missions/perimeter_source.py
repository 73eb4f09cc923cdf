"""The ``PerimeterSource`` seam: a fire's extent over time.

Sources
-------
* :class:`StaticPerimeterSource` — one version, the paper's frozen fire.
* :class:`TimelinePerimeterSource` — dated versions (WFIGS progression, the
  Camp Fire report windows), replayed on an emulation clock.
* Live versions merged from drone fire reports are produced by the base
  station (``groundstation.firemap``) and pushed to the same consumers.

Every version is a :class:`~missions.perimeter.Perimeter` with id, time and source.

>>> from missions.fires import fire_versions
>>> src = TimelinePerimeterSource(fire_versions("paradise"), t0_s=0.0, seconds_per_fire_second=1 / 60)
>>> src.current(at_s=0.0).version_id
'camp-nist@06:25'
>>> src.current(at_s=126.0).version_id   # 126 fire-minutes later, at 1 s per fire-minute
'camp-nist@08:30'
"""

from __future__ import annotations

import bisect
import datetime as dt
import math
from collections.abc import Sequence
from typing import Protocol, runtime_checkable

import shapely
from shapely.geometry.base import BaseGeometry

from missions.errors import InputError
from missions.geodesy import EARTH_RADIUS_M
from missions.perimeter import Perimeter, area_m2, as_multipolygon


@runtime_checkable
class PerimeterSource(Protocol):
    """Which perimeter version is current at an emulation/mission time."""

    def current(self, *, at_s: float) -> Perimeter: ...

    def versions(self) -> Sequence[Perimeter]: ...


class StaticPerimeterSource:
    """A fire frozen at one version (the paper's assumption)."""

    def __init__(self, perimeter: Perimeter) -> None:
        self._p = perimeter

    def current(self, *, at_s: float) -> Perimeter:
        return self._p

    def versions(self) -> Sequence[Perimeter]:
        return (self._p,)


class TimelinePerimeterSource:
    """Dated versions replayed on a clock.

    Mission time ``at_s`` maps to fire time as
    ``first_version_time + (at_s - t0_s) / seconds_per_fire_second``; so
    ``seconds_per_fire_second=1/60`` plays one fire-minute per mission second.
    """

    def __init__(
        self,
        versions: Sequence[Perimeter],
        *,
        t0_s: float = 0.0,
        seconds_per_fire_second: float = 1.0,
    ) -> None:
        timed = sorted((v for v in versions if v.time_utc is not None), key=lambda v: v.time_utc)  # type: ignore[arg-type, return-value]
        if not timed:
            raise InputError("a perimeter timeline needs at least one dated version")
        if seconds_per_fire_second <= 0:
            raise InputError("seconds_per_fire_second must be > 0")
        self._versions = timed
        self._times = [(v.time_utc - timed[0].time_utc).total_seconds() for v in timed]  # type: ignore[operator]
        self.t0_s = t0_s
        self.scale = seconds_per_fire_second

    def fire_time(self, *, at_s: float) -> dt.datetime:
        t_first = self._versions[0].time_utc
        assert t_first is not None
        return t_first + dt.timedelta(seconds=(at_s - self.t0_s) / self.scale)

    def mission_time_of(self, version: Perimeter) -> float:
        """Mission time at which ``version`` becomes current."""
        i = self._versions.index(version)
        return self.t0_s + self._times[i] * self.scale

    def current(self, *, at_s: float) -> Perimeter:
        fire_s = (at_s - self.t0_s) / self.scale
        i = max(0, bisect.bisect_right(self._times, fire_s) - 1)
        return self._versions[i]

    def versions(self) -> Sequence[Perimeter]:
        return tuple(self._versions)

    @property
    def duration_s(self) -> float:
        """Mission seconds from the first to the last version."""
        return self._times[-1] * self.scale


def spread_rate_mps(previous: Perimeter, current: Perimeter) -> float:
    """Mean outward spread between two versions, metres per second of fire time.

    The growth in equivalent radius, ``(sqrt(A2/π) − sqrt(A1/π)) / Δt``, is a
    deliberately simple, direction-free estimate used for route lookahead:
    it never shrinks a fire and needs only two versions.

    >>> from missions.fires import load_fire
    >>> r = spread_rate_mps(load_fire("paradise", at="07:45"), load_fire("paradise", at="09:00"))
    >>> 0.0 < r < 5.0
    True
    """
    if previous.time_utc is None or current.time_utc is None:
        raise InputError("spread rate needs two dated perimeter versions")
    dt_s = (current.time_utc - previous.time_utc).total_seconds()
    if dt_s <= 0:
        raise InputError(
            f"versions are not in time order ({previous.version_id} → {current.version_id})"
        )
    r1 = math.sqrt(area_m2(previous.geometry) / math.pi)
    r2 = math.sqrt(area_m2(current.geometry) / math.pi)
    return max(0.0, (r2 - r1) / dt_s)


def grow_geometry(geometry: BaseGeometry, *, distance_m: float) -> BaseGeometry:
    """Buffer a (lon, lat) geometry outward by metres, in a local metric frame."""
    if distance_m <= 0:
        return geometry

    _w, s, _e, n = geometry.bounds
    lat0 = math.radians((s + n) / 2)

    k = math.pi * EARTH_RADIUS_M / 180.0
    sx, sy = k * math.cos(lat0), k
    metric = shapely.transform(geometry, lambda xy: xy * [sx, sy])
    grown = metric.buffer(distance_m, quad_segs=4)
    return as_multipolygon(shapely.transform(grown, lambda xy: xy / [sx, sy]))


def predicted(current: Perimeter, *, rate_mps: float, horizon_s: float) -> Perimeter:
    """The fire ``horizon_s`` ahead if it keeps spreading at ``rate_mps`` in every direction."""
    geom = grow_geometry(current.geometry, distance_m=rate_mps * horizon_s)
    t = current.time_utc + dt.timedelta(seconds=horizon_s) if current.time_utc else None
    return current.with_geometry(
        geom,
        version_id=f"{current.version_id}+{horizon_s:.0f}s-forecast",
        source=f"forecast from {current.source}",
        time_utc=t,
    )
