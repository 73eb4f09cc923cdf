"""SD fire reports become perimeter versions, pushed to every coordinator (§3.2).

The BaseStation service hands each ``ReportFire`` to :class:`FireFollower`: the report
goes into the base station's :class:`groundstation.firemap.FireMap` (its confirmation
rule: independent reports close together, never one alone). A confirmed report makes a
new perimeter version; it becomes the base station's current version (hover plans use
it) and is pushed with :class:`groundstation.basestation.push.PerimeterPusher` to every
CD, and to the base station's own coordinator when it routes (its no-route list is then
retried, :mod:`groundstation.basestation.fallback`).

Pushing runs in a worker thread: a ``ReportFire`` answer never waits for the CDs'
rebuilds.
"""

from __future__ import annotations

import json
import logging
import queue
import threading
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import TYPE_CHECKING

from groundstation.basestation.push import PerimeterPusher, PushResult
from groundstation.firemap import FireMap, FireReport
from missions.clock import Clock
from missions.perimeter import Perimeter
from missions.proto import aeroresq_pb2 as pb
from missions.proto.rpc import FleetTLS

if TYPE_CHECKING:
    from groundstation.basestation.service import BaseStationService

log = logging.getLogger(__name__)


def targets_from_fleet_file(
    path: str | Path, *, own: Mapping[str, str] | None = None
) -> dict[str, str]:
    """The CDs' ``Coordinator`` addresses from a fleet file (empty until it exists)."""
    p = Path(path)
    if not p.exists():
        return dict(own or {})
    data = json.loads(p.read_text())
    return {**{str(k): str(v) for k, v in data.get("cds", {}).items()}, **dict(own or {})}


class FireFollower:
    """FireMap plus pusher, for ``BaseStationService(on_fire_report=...)``.

    Parameters
    ----------
    start : the perimeter the fleet was planned on.
    targets : () -> c_id -> ``host:port`` of every coordinator to push to (read per version,
        so CDs that join later get the next one).
    clock : the fleet clock.
    on_version : called with each new version (e.g. the service's ``perimeter_version``).
    """

    def __init__(
        self,
        *,
        start: Perimeter,
        targets: Callable[[], Mapping[str, str]],
        clock: Clock,
        tls: FleetTLS | None = None,
        on_version: Callable[[Perimeter], None] | None = None,
        timeout_s: float = 120.0,
    ) -> None:
        self.firemap = FireMap(current=start)
        self.targets = targets
        self.clock = clock
        self.tls = tls
        self.on_version = on_version
        self.timeout_s = timeout_s
        self.results: list[PushResult] = []
        self._lock = threading.Lock()
        self._q: queue.Queue[Perimeter | None] = queue.Queue()
        self._worker = threading.Thread(target=self._push_loop, name="fire-push", daemon=True)
        self._worker.start()

    def __call__(self, msg: pb.FireReport) -> None:
        report = FireReport(
            lat_deg=msg.location.lat_deg,
            lon_deg=msg.location.lon_deg,
            t_wall_s=msg.t_wall_s,
            drone_id=msg.sd_id,
            conf=msg.conf,
        )
        with self._lock:
            version = self.firemap.report(report)
        if version is None:
            return
        log.info("fire reports confirmed: perimeter version %s", version.version_id)
        if self.on_version is not None:
            self.on_version(version)
        self._q.put(version)

    def _push_loop(self) -> None:
        while True:
            version = self._q.get()
            try:
                if version is None:
                    return
                targets = dict(self.targets())
                if not targets:
                    continue
                pusher = PerimeterPusher(
                    targets, clock=self.clock, tls=self.tls, timeout_s=self.timeout_s
                )
                try:
                    got = pusher.push(version)
                finally:
                    pusher.close()
                with self._lock:
                    self.results += got
            except Exception:  # keep following the fire; the next version is pushed too
                log.exception("pushing a perimeter version failed")
            finally:
                self._q.task_done()

    def wait_idle(self) -> None:
        self._q.join()

    def close(self) -> None:
        self._q.put(None)
        self._worker.join(10.0)


def attach_fire_follower(
    svc: BaseStationService,
    *,
    start: Perimeter,
    targets: Callable[[], Mapping[str, str]],
    clock: Clock,
    tls: FleetTLS | None = None,
    also: Callable[[Perimeter], None] | None = None,
) -> FireFollower:
    """Make ``svc`` turn confirmed fire reports into versions and push them.

    ``also`` gets each version too (the loss responder re-plans the SDs over it).
    """

    def on_version(v: Perimeter) -> None:
        svc.state.perimeter_version = v.version_id
        svc.current_perimeter = v
        if also is not None:
            also(v)

    follower = FireFollower(
        start=start, targets=targets, clock=clock, tls=tls, on_version=on_version
    )
    svc.current_perimeter = start
    svc.on_fire_report = follower
    return follower
