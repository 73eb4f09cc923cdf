"""A running drone's health, for its heartbeats: the doctor's checks that need no second link.

The autopilot link, GPS fix, camera and detector are read from the live objects (the
running drone holds the autopilot's only port); certificates and disk are checked as the
doctor does, at most once a minute. A coordinator (:class:`CdLiveHealth`) reports its
autopilot link and GPS, its store (writes waiting in its buffer, and a fresh probe of the
store), its fleet peers as its heartbeats see them, certificates and disk.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from companion.deploy.doctor import FAIL, OK, WARN, Check, certs_dir_checks, disk_free_check
from companion.store import open_store
from missions.proto import aeroresq_pb2 as pb

SLOW_CHECKS_EVERY_S = 60.0


def _link_checks(flight: Any) -> list[Check]:
    link = getattr(getattr(flight, "vehicle", None), "link", None)
    if link is None:
        tel = flight.telemetry()
        return [Check("autopilot", OK if tel is not None else WARN, "no MAVLink link object")]
    st = link.state
    lost = link.lost
    if lost is not None:
        ap = Check("autopilot", FAIL, f"silent: {lost}")
    else:
        v = st.flight_sw_version
        ver = f"{(v >> 24) & 0xFF}.{(v >> 16) & 0xFF}.{(v >> 8) & 0xFF}" if v else "unknown"
        ap = Check("autopilot", OK, f"heard, firmware {ver}, {link.rx_messages} messages")
    fix = st.gps_fix_type
    gps = Check(
        "gps", OK if fix >= 3 else FAIL, f"fix type {fix}, {st.satellites} satellites", float(fix)
    )
    return [ap, gps]


def _camera_check(frames: Any) -> Check:
    stats = getattr(frames, "stats", None)
    if stats is None:
        return Check("camera", OK, f"{type(frames).__name__} (emulation frames)")
    err = getattr(frames, "error", None)
    s = stats()
    if err is not None:
        return Check("camera", FAIL, f"{err}")
    return Check(
        "camera",
        OK if s["captured"] else WARN,
        f"{s['captured']} frames captured, {s['dropped']} dropped (inference slower than the camera)",
        float(s["dropped"]),
    )


class LiveHealth:
    """``checks(drone)`` for one :class:`companion.sd.drone.ServiceDrone`."""

    def __init__(self, *, drone_id: str, certs_dir: str | None, log_dir: str | None) -> None:
        self.drone_id, self.certs_dir, self.log_dir = drone_id, certs_dir, log_dir
        self._slow: list[Check] = []
        self._slow_t = -float("inf")

    def checks(self, drone: Any) -> list[Check]:
        out = _link_checks(drone.flight)
        out.append(_camera_check(getattr(drone, "frame_source", None) or object()))
        ms = drone.stats.detect_ms
        out.append(
            Check(
                "model",
                OK,
                f"{drone.detector.name}" + (f", last inference {ms[-1]:.0f} ms" if ms else ""),
                float(ms[-1]) if ms else None,
            )
        )
        now = time.monotonic()
        if now - self._slow_t >= SLOW_CHECKS_EVERY_S:
            self._slow = [
                *certs_dir_checks(self.certs_dir, self.drone_id),
                disk_free_check(self.log_dir),
            ]
            self._slow_t = now
        return out + self._slow


class SlowChecks:
    """Checks that may block (a store probe, a file system) run on their own thread.

    :meth:`latest` never waits: a heartbeat carries the last finished result, and one run
    starts when the last is older than ``every_s``.
    """

    def __init__(self, fn: Callable[[], list[Check]], *, every_s: float, name: str) -> None:
        self.fn, self.every_s, self.name = fn, every_s, name
        self._result: list[Check] = []
        self._t = -float("inf")
        self._running = threading.Lock()

    def _run(self) -> None:
        try:
            self._result = self.fn()
        except Exception as exc:  # a check that crashes is a failed check
            self._result = [Check("health", FAIL, f"{type(exc).__name__}: {exc}")]
        finally:
            self._running.release()

    def latest(self) -> list[Check]:
        now = time.monotonic()
        if now - self._t >= self.every_s and self._running.acquire(blocking=False):
            self._t = now
            threading.Thread(target=self._run, name=f"{self.name}-health", daemon=True).start()
        return list(self._result)


def store_probe_check(uri: str, *, drone_id: str) -> Check:
    """A fresh connection to the store and one read (the CD's own sessions may be buffering)."""
    kind, _, rest = uri.partition(":")
    if kind == "sqlite" and not Path(rest).is_file():
        # Its open session writes to a file that is gone (the volume went away or was wiped).
        return Check("store", FAIL, f"{uri}: the store file is gone")
    t0 = time.monotonic()
    try:
        store = open_store(uri, iotdb_retry_s=3.0)
        try:
            store.get(f"{drone_id}-health-probe")
        finally:
            store.close()
    except Exception as exc:
        return Check("store", FAIL, f"{uri}: not reachable: {exc}")
    ms = (time.monotonic() - t0) * 1000.0
    return Check("store", OK, f"{uri}: reachable ({ms:.0f} ms)", ms)


def _fleet_check(member: Any) -> Check:
    if member is None:
        return Check("peers", WARN, "not in a fleet yet (no peers file or registry list)")
    node = member.node
    others = [m for m in node.members if m != node.cd_id]
    silent = node.liveness.silent(others)
    if silent:
        return Check(
            "peers",
            FAIL,
            f"silent: {', '.join(silent)} (of {len(others)} CDs in the view)",
            float(len(silent)),
        )
    return Check(
        "peers",
        OK,
        f"{len(others)} CDs heard, {len(member.transport.sd_targets)} SDs watched, "
        f"role {node.role.value}",
        0.0,
    )


class CdLiveHealth:
    """``checks(process)`` for one :class:`companion.cd.runtime.CoordinatorProcess`."""

    def __init__(
        self,
        *,
        drone_id: str,
        store_uri: str,
        certs_dir: str | None,
        log_dir: str | None,
        slow_every_s: float = SLOW_CHECKS_EVERY_S,
    ) -> None:
        self.slow = SlowChecks(
            lambda: [
                store_probe_check(store_uri, drone_id=drone_id),
                *certs_dir_checks(certs_dir, drone_id),
                disk_free_check(log_dir),
            ],
            every_s=slow_every_s,
            name=drone_id,
        )

    def checks(self, proc: Any) -> list[Check]:
        flight = getattr(proc, "flight", None)
        if flight is not None:
            out = _link_checks(flight)
        else:
            out = [Check("autopilot", OK, "no autopilot link (a CD without a vehicle)")]
        slow = self.slow.latest()
        waiting = proc._buffered()
        if waiting:
            out.append(
                Check(
                    "store_buffer",
                    FAIL,
                    f"{waiting} writes wait in the buffer: the store does not take them",
                    float(waiting),
                )
            )
        out.append(_fleet_check(proc.member))
        return out + slow


def to_pb(checks: list[Check], *, t_wall_s: float) -> Any:
    """:class:`missions.proto.aeroresq_pb2.DroneHealth` of ``checks``."""
    return pb.DroneHealth(
        ok=all(c.status != FAIL for c in checks),
        t_wall_s=t_wall_s,
        checks=[
            pb.HealthCheck(name=c.name, status=c.status, detail=c.detail, value=c.value or 0.0)
            for c in checks
        ],
    )
