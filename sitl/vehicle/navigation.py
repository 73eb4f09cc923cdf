"""How the simulated ArduCopter moves while it flies: GUIDED and AUTO targets, the RTL
phases (climb, return, loiter, land) and LAND, down to touchdown.

Each step applies the pure :func:`~sitl.vehicle.kinematics.step_towards` to the
vehicle's state with its ``WPNAV_*`` limits; AUTO items are completed through
:mod:`sitl.vehicle.mission_exec`.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

from sitl.vehicle import mission_exec as mexec
from sitl.vehicle.kinematics import Kin, Limits, step_towards
from sitl.vehicle.modes import (
    AUTO,
    GUIDED,
    NAV_LOITER_TIME,
    NAV_SPLINE_WAYPOINT,
    NAV_TAKEOFF,
    NAV_WAYPOINT,
)

if TYPE_CHECKING:
    from sitl.vehicle.autopilot import Vehicle

TAKEOFF_DONE_M = 1.0  # ArduCopter completes a takeoff within ~1 m of the target altitude


def stop_moving(v: Vehicle) -> None:
    v.ve = v.vn = v.vu = 0.0


def navigate(v: Vehicle, dt: float, now: float) -> None:
    """One airborne step: an RTL/LAND phase, or towards the GUIDED/AUTO target."""
    if v._rtl_phase is not None:
        _rtl_step(v, dt, now)
        return
    tgt = v._target or (v.e, v.n, v.u)
    dist_h, dz = move_towards(v, tgt, v._speed_mps, dt, stop=v._stop_at_target)
    radius = v.params["WPNAV_RADIUS"].value / 100.0
    if v.mode == GUIDED and v._takeoff_alt is not None and abs(dz) < TAKEOFF_DONE_M:
        v._takeoff_alt = None
    if v.mode == AUTO and v._nav is not None:
        it = v._nav
        if it.command == NAV_TAKEOFF:
            if abs(dz) < TAKEOFF_DONE_M:
                mexec.nav_complete(v, now)
        elif (
            it.command in (NAV_WAYPOINT, NAV_SPLINE_WAYPOINT, NAV_LOITER_TIME)
            and dist_h <= radius
            and abs(dz) <= 1.0
        ):
            if v._nav_reached_t is None:
                v._nav_reached_t = now
            if now - v._nav_reached_t >= max(0.0, it.param1):
                mexec.nav_complete(v, now)
        # LOITER_UNLIM holds at its point forever


def _rtl_step(v: Vehicle, dt: float, now: float) -> None:
    prm = v.params
    wpnav_dn = prm["WPNAV_SPEED_DN"].value / 100.0
    land_speed = prm["LAND_SPEED"].value / 100.0
    land_alt_low = prm["LAND_ALT_LOW"].value / 100.0
    rtl_alt = prm["RTL_ALT"].value / 100.0
    he, hn = v.home_enu
    rtl_speed = prm["RTL_SPEED"].value / 100.0 or v.wpnav_speed_mps
    if v._rtl_phase == "climb":
        v._rtl_alt = max(v.u, rtl_alt)
        v._rtl_phase = "return"
    if v._rtl_phase == "return":
        dist_h, dz = move_towards(
            v, (he, hn, v._rtl_alt), rtl_speed, dt, stop=True, climb_first=True
        )
        if dist_h <= 1.0 and abs(dz) <= 1.0:
            v._rtl_phase = "loiter"
            v._rtl_loiter_until = now + prm["RTL_LOIT_TIME"].value / 1000.0
    elif v._rtl_phase == "loiter":
        move_towards(v, (he, hn, v._rtl_alt), rtl_speed, dt, stop=True)
        if now >= v._rtl_loiter_until:
            v._rtl_phase = "land"
    elif v._rtl_phase == "land_goto":
        tgt = v._target or (v.e, v.n, v.u)
        dist_h, _ = move_towards(v, tgt, v._speed_mps, dt, stop=True)
        if dist_h <= 1.0:
            v._rtl_phase = "land"
    elif v._rtl_phase == "land":
        vz = -(wpnav_dn if v.u > land_alt_low else land_speed)
        v.ve *= max(0.0, 1.0 - 2.0 * dt)
        v.vn *= max(0.0, 1.0 - 2.0 * dt)
        v.e += v.ve * dt
        v.n += v.vn * dt
        v.vu = vz
        v.u += vz * dt
        if v.u <= 0.0:
            _touchdown(v, now)


def _touchdown(v: Vehicle, now: float) -> None:
    v.u = 0.0
    stop_moving(v)
    v.landed = True
    v._rtl_phase = None
    v._target = None
    if v.mode == AUTO and v._nav is not None:
        mexec.nav_complete(v, now)
    v.disarm()


def move_towards(
    v: Vehicle,
    tgt: tuple[float, float, float],
    speed: float,
    dt: float,
    *,
    stop: bool,
    climb_first: bool = False,
) -> tuple[float, float]:
    """One kinematic step (:func:`~sitl.vehicle.kinematics.step_towards`) applied to
    ``v``; returns the horizontal distance and height still to go."""
    s = step_towards(
        Kin(v.e, v.n, v.u, v.ve, v.vn, v.vu, v.yaw_deg),
        tgt,
        speed_mps=speed,
        dt_s=dt,
        limits=Limits(
            accel_mps2=v.params["WPNAV_ACCEL"].value / 100.0,
            up_mps=v.params["WPNAV_SPEED_UP"].value / 100.0,
            dn_mps=v.params["WPNAV_SPEED_DN"].value / 100.0,
        ),
        stop=stop,
        climb_first=climb_first,
    )
    v.e, v.n, v.u = s.e, s.n, s.u
    v.ve, v.vn, v.vu, v.yaw_deg = s.ve, s.vn, s.vu, s.yaw_deg
    return math.hypot(tgt[0] - s.e, tgt[1] - s.n), tgt[2] - s.u
