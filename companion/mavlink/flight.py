"""The flight seam of every drone (SD and CD) and its one MAVLink implementation.

:class:`FlightLink` is what the SD and CD services need from a vehicle: fly a mission, report
where it is. :class:`MavlinkFlight` implements it over :mod:`missions.mavlink` (our SITL,
ArduPilot or PX4): it runs the link's asyncio loop on a private thread, so the services stay
synchronous, and answers ``telemetry()`` from the latest-state snapshot. The async helpers
(:func:`fly_mission`, :func:`hover_at`) run on the caller's loop.

Timeouts run on the fleet clock; :func:`scaled_link` is the one rule that stretches them for a
sped-up emulation, so a busy host's half-second stall is not a lost link at 10x.
"""

from __future__ import annotations

import asyncio
import logging
import threading
from collections.abc import Coroutine, Sequence
from concurrent.futures import Future
from dataclasses import dataclass, replace
from typing import Any, Protocol, TypeVar, runtime_checkable

from companion.mavlink.takeover import AutopilotTakeover, detect_takeover
from missions.clock import Clock
from missions.errors import AeroResQError
from missions.geodesy import haversine_m
from missions.items import (
    MAV_CMD_NAV_LAND,
    MAV_CMD_NAV_RETURN_TO_LAUNCH,
    MAV_CMD_NAV_TAKEOFF,
    MAV_CMD_NAV_WAYPOINT,
    MissionItem,
    MissionType,
)
from missions.mavlink import SigningPolicy, Vehicle
from missions.mavlink.commands import CommandPolicy
from missions.mavlink.errors import MissionUploadError
from missions.mavlink.link import COMPANION_CONFIG, LinkConfig, MavLink
from missions.mavlink.mission_protocol import RetryPolicy

log = logging.getLogger(__name__)
T = TypeVar("T")

NAV_COMMANDS = {
    MAV_CMD_NAV_WAYPOINT,
    MAV_CMD_NAV_TAKEOFF,
    MAV_CMD_NAV_LAND,
    MAV_CMD_NAV_RETURN_TO_LAUNCH,
    17,  # MAV_CMD_NAV_LOITER_UNLIM
}
DEFAULT_TAKEOFF_ALT_M = 30.0


class FlightError(AeroResQError):
    """The vehicle could not be made to fly its mission."""


@dataclass(frozen=True)
class Telemetry:
    """The latest fix of the vehicle."""

    lat_deg: float
    lon_deg: float
    alt_m: float
    t_wall_s: float
    mission_seq: int = 0
    battery_pct: float = -1.0
    heading_deg: float | None = None  # GLOBAL_POSITION_INT hdg: turns the camera footprint


@runtime_checkable
class FlightLink(Protocol):
    """Flies a mission and reports position; SDs geotag their frames from it."""

    def fly(
        self, items: Sequence[MissionItem], *, speed_mps: float, preloaded: bool = False
    ) -> None:
        """Upload ``items`` and start flying them (arm, take off, AUTO); ``preloaded``: the
        base station already uploaded them, so check the autopilot holds them instead."""
        ...

    def telemetry(self) -> Telemetry | None:
        """The latest position, or None before the first fix."""
        ...

    def finished(self) -> bool:
        """True once the last navigation item is reached."""
        ...

    def close(self) -> None: ...


def last_nav_seq(v: Vehicle, items: Sequence[MissionItem]) -> int:
    """The vehicle seq whose MISSION_ITEM_REACHED ends ``items`` (``items[0]`` is home)."""
    idx = max((i for i, it in enumerate(items) if i > 0 and it.command in NAV_COMMANDS), default=0)
    return idx + v.mission_seq_offset


AIRBORNE_M = 2.0  # armed and this high above home: in the air


def takeoff_alt_m(items: Sequence[Any], default_m: float = DEFAULT_TAKEOFF_ALT_M) -> float:
    """The altitude to take off to: the mission's takeoff item, else its first waypoint.

    ``items[0]`` is home and never counts.
    """
    rest = list(items)[1:]
    for wanted in (MAV_CMD_NAV_TAKEOFF, MAV_CMD_NAV_WAYPOINT):
        for it in rest:
            if it.command == wanted and it.z > 0:
                return float(it.z)
    return default_m


@dataclass(frozen=True)
class ScaledLink:
    """Link settings and protocol timeouts for a drone on a clock ``scale`` times the wall."""

    config: LinkConfig
    retry: RetryPolicy
    commands: CommandPolicy
    scale: float


def scaled_link(
    *,
    speedup: float,
    stream_rate_hz: float | None = None,
    tick_s: float | None = None,
    link_timeout_s: float | None = None,
    base: LinkConfig = COMPANION_CONFIG,
) -> ScaledLink:
    """The companion's link with every timeout stretched by ``max(1, speedup)``.

    ``link_timeout_s`` (clock s) replaces the scaled silence after which the link is lost.
    """
    k = max(1.0, float(speedup))
    lost_s = link_timeout_s if link_timeout_s is not None else 5.0 * k
    cfg = replace(base, link_timeout_s=lost_s, connect_timeout_s=30.0 * k)
    if stream_rate_hz is not None:
        cfg = replace(cfg, stream_rate_hz=stream_rate_hz)
    if tick_s is not None:
        cfg = replace(cfg, tick_s=tick_s)
    return ScaledLink(
        config=cfg,
        retry=RetryPolicy(ack_timeout_s=1.5 * k, item_timeout_s=0.25 * k, stall_timeout_s=10.0 * k),
        commands=CommandPolicy(
            ack_timeout_s=1.5 * k, in_progress_timeout_s=30.0 * k, confirm_timeout_s=5.0 * k
        ),
        scale=k,
    )


async def fly_mission(
    v: Vehicle,
    items: Sequence[MissionItem],
    *,
    speed_mps: float | None = None,
    alt_m: float | None = None,
    verify: bool = True,
) -> None:
    """Upload ``items`` (home first), take off and start the mission.

    The speed is commanded once in AUTO: ArduCopter resets to ``WPNAV_SPEED`` on entering
    AUTO (or GUIDED), so a ``DO_CHANGE_SPEED`` sent before the mode change is lost.
    """
    await v.upload_mission(items, verify=verify)
    await v.takeoff(alt_m=alt_m if alt_m is not None else takeoff_alt_m(items))
    await v.start_mission()
    if speed_mps is not None:
        await v.change_speed(speed_mps=speed_mps)


async def check_preloaded(v: Vehicle, items: Sequence[MissionItem]) -> None:
    """Raise :class:`MissionVerifyError` unless the autopilot holds ``items`` (home first),
    compared on the fields it keeps: a drone flies only the mission it was assigned."""
    d = await v.download_mission()
    v.verify(v.mission_wire(items), d.wire, mission_type=MissionType.MISSION)


async def hover_at(
    v: Vehicle,
    *,
    lat_deg: float,
    lon_deg: float,
    alt_m: float,
    radius_m: float = 3.0,
    timeout_s: float = 600.0,
) -> None:
    """Fly to a hover point (GUIDED) and wait until within ``radius_m`` of it."""
    await v.goto(lat_deg=lat_deg, lon_deg=lon_deg, alt_m=alt_m)

    def there(s: Any) -> bool:
        p = s.position
        return (
            p is not None
            and haversine_m(p.lat_deg, p.lon_deg, lat_deg, lon_deg) <= radius_m
            and abs(p.rel_alt_m - alt_m) <= max(1.0, radius_m)
        )

    await v.wait_for(there, timeout_s=timeout_s, what=f"hover at {lat_deg:.5f},{lon_deg:.5f}")


class MavlinkFlight:
    """:class:`FlightLink` over a MAVLink connection, for SDs and CDs alike.

    Parameters
    ----------
    url : ``tcp:HOST:PORT``, ``serial:DEV:BAUD`` etc. (see :func:`missions.mavlink.link.connect`).
    clock : the fleet clock (the link's liveness and retries run on it).
    link : settings from :func:`scaled_link` (default: the companion's, unscaled).
    signing : the fleet's MAVLink signing policy, when it signs.
    transport : a byte stream to use instead of opening ``url`` (e.g. a reconnecting serial
        port); one with an ``on_reopen`` list gets the stream requests re-sent on reopen.
    arm_timeout_s : how long (clock s, before scaling) to keep retrying arming.
    upload_attempts : whole-mission uploads before giving up.
    """

    def __init__(
        self,
        url: str,
        *,
        clock: Clock | None = None,
        link: ScaledLink | None = None,
        signing: SigningPolicy | None = None,
        transport: Any = None,
        arm_timeout_s: float = 120.0,
        upload_attempts: int = 3,
    ) -> None:
        self.url = url
        self.link = link or scaled_link(speedup=1.0)
        self.arm_timeout_s = arm_timeout_s * self.link.scale
        self.upload_attempts = upload_attempts
        self._loop = asyncio.new_event_loop()
        self._thread = threading.Thread(
            target=self._loop.run_forever, name=f"mav-{url}", daemon=True
        )
        self._thread.start()
        self.vehicle: Vehicle = self._call(
            Vehicle.connect(
                url,
                clock=clock,
                config=self.link.config,
                signing=signing,
                retry=self.link.retry,
                commands=self.link.commands,
                transport=transport,
            ),
            timeout_s=self.link.config.connect_timeout_s + 10.0,
        )
        self._mav: MavLink = self.vehicle.link
        reopen = getattr(transport, "on_reopen", None)
        if reopen is not None:  # a rebooted autopilot forgets its stream rates: ask again
            reopen.append(self._mav.request_streams)
        self.clock: Clock = self._mav.clock
        self._items: list[MissionItem] = []
        self._flying: Future[None] | None = None
        self.error: BaseException | None = None
        self._commanded_home = False  # rtl() was called: a homeward mode is ours

    def _call(self, coro: Coroutine[Any, Any, T], timeout_s: float | None = 120.0) -> T:
        fut: Future[T] = asyncio.run_coroutine_threadsafe(coro, self._loop)
        return fut.result(timeout_s)

    async def _fly(self, items: Sequence[MissionItem], speed_mps: float, preloaded: bool) -> None:
        v = self.vehicle
        for attempt in range(1, 0 if preloaded else self.upload_attempts + 1):
            try:
                await v.upload_mission(items)
                break
            except MissionUploadError as exc:
                if attempt == self.upload_attempts:
                    raise
                log.warning("%s: upload attempt %d failed (%s); retrying", self.url, attempt, exc)
        if preloaded:
            await check_preloaded(v, items)
        st = self._mav.state
        airborne = st.armed and st.position is not None and st.position.rel_alt_m > AIRBORNE_M
        if not airborne:  # a new mission for a drone in the air (a re-partition) needs no takeoff
            await v.takeoff(
                alt_m=takeoff_alt_m(items),
                timeout_s=120.0 * self.link.scale,
                arm_timeout_s=self.arm_timeout_s,
            )
        await v.start_mission()
        await v.change_speed(speed_mps=speed_mps)

    def fly(
        self, items: Sequence[MissionItem], *, speed_mps: float, preloaded: bool = False
    ) -> None:
        """Start flying ``items`` in the background; :meth:`wait_airborne` joins it.

        ``preloaded``: the base station uploaded ``items`` over its own link; they are read
        back and compared (:func:`check_preloaded`) instead of uploaded again.
        """
        if not items:
            raise FlightError("an empty mission cannot be flown")
        self._items = list(items)
        fut = asyncio.run_coroutine_threadsafe(
            self._fly(self._items, speed_mps, preloaded), self._loop
        )

        def _done(f: Future[None]) -> None:
            exc = f.exception()
            if exc is not None:
                self.error = exc
                log.error("%s: flight failed: %s", self.url, exc)

        fut.add_done_callback(_done)
        self._flying = fut

    def goto(
        self, *, lat_deg: float, lon_deg: float, alt_m: float, timeout_s: float | None = 60.0
    ) -> None:
        """Fly to a point (GUIDED reposition, ``alt_m`` above home); blocks until accepted."""
        self._call(
            self.vehicle.goto(lat_deg=lat_deg, lon_deg=lon_deg, alt_m=alt_m), timeout_s=timeout_s
        )

    def rtl(self, *, timeout_s: float | None = 60.0) -> None:
        """Fly home and land now (RTL): a drone handed off, or one told to come back."""
        self._commanded_home = True
        self._call(self.vehicle.rtl(), timeout_s=timeout_s)

    def takeover(self) -> AutopilotTakeover | None:
        """Whether the autopilot took the drone over (failsafe RTL/LAND, a mode change not
        commanded here, a failed pack on the ground); see :mod:`companion.mavlink.takeover`."""
        return detect_takeover(self._mav.state, commanded_home=self._commanded_home)

    def wait_airborne(self, timeout_s: float | None = None) -> None:
        """Block until ``fly()`` has the vehicle in AUTO (raises what went wrong)."""
        if self._flying is None:
            raise FlightError("fly() was not called")
        self._flying.result(timeout_s)

    def telemetry(self) -> Telemetry | None:
        st = self._mav.state
        p = st.position
        if p is None:
            return None
        batt = (
            st.battery.remaining_pct
            if st.battery is not None and st.battery.remaining_pct is not None
            else -1
        )
        return Telemetry(
            lat_deg=p.lat_deg,
            lon_deg=p.lon_deg,
            alt_m=p.rel_alt_m,
            t_wall_s=self.clock.wall(),
            mission_seq=max(st.mission_current_seq, 0),
            battery_pct=float(batt),
            heading_deg=p.heading_deg,
        )

    def finished(self) -> bool:
        if not self._items:
            return False
        s = self._mav.state
        return bool(s.reached) and s.reached[-1] >= last_nav_seq(self.vehicle, self._items)

    def close(self) -> None:
        try:
            self._call(self._mav.close(), timeout_s=10.0)
        except Exception as exc:  # closing a lost link may fail; the loop still stops
            log.debug("%s: close: %s", self.url, exc)
        self._loop.call_soon_threadsafe(self._loop.stop)
        self._thread.join(5.0)
