"""The simulated ArduCopter's failsafes: battery (draw, ``BATT_*`` thresholds, the
``BATT_FS_*_ACT`` action) and the EKF failsafe after a GPS loss.

The charge itself is :class:`~sitl.vehicle.battery.BatteryModel`; this module decides
what the vehicle draws and what it does when a threshold is crossed, as ArduCopter.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

from sitl.vehicle.battery import Thresholds
from sitl.vehicle.modes import GPS_MODES, LAND, RTL

if TYPE_CHECKING:
    from sitl.vehicle.autopilot import Vehicle

GPS_FAILSAFE_S = 1.0  # GPS lost this long while flying a GPS mode: EKF failsafe


def gps_failsafe(v: Vehicle, now: float) -> None:
    """LAND once GPS has been lost for :data:`GPS_FAILSAFE_S` in a GPS mode, airborne."""
    if (
        v._gps_lost_t is not None
        and v.armed
        and not v.landed
        and v.mode in GPS_MODES
        and now - v._gps_lost_t >= GPS_FAILSAFE_S
    ):
        v.statustext("EKF variance", 2)
        v.statustext("EKF Failsafe: changed to LAND Mode", 2)
        v.mode = LAND
        v._rtl_phase = "land"


def power_w(v: Vehicle) -> float:
    """What the vehicle draws now: nothing disarmed, a tenth of hover armed on the ground."""
    if not v.armed:
        return 0.0
    if v.landed:
        return 0.1 * v.airframe.hover_power_w
    return v.airframe.power_w(speed_mps=math.hypot(v.ve, v.vn), climb_mps=v.vu)


def battery_step(v: Vehicle, dt: float, now: float, *, draw_w: float | None = None) -> None:
    """Draw ``dt`` seconds of power (``draw_w``, or :func:`power_w` now) and act on each
    ``BATT_*`` threshold crossed."""
    p = power_w(v) if draw_w is None else draw_w
    prm = v.params
    th = Thresholds(
        capacity_mah=prm["BATT_CAPACITY"].value,
        low_mah=prm["BATT_LOW_MAH"].value,
        crt_mah=prm["BATT_CRT_MAH"].value,
        low_volt=prm["BATT_LOW_VOLT"].value,
        crt_volt=prm["BATT_CRT_VOLT"].value,
        low_timer_s=prm["BATT_LOW_TIMER"].value,
    )
    for level in v.battery.step(power_w=p, dt_s=dt, now_s=now, th=th):
        _battery_failsafe(v, level, v.voltage_v(), now)


def _battery_failsafe(v: Vehicle, level: str, volt_v: float, now: float) -> None:
    v.statustext(f"Battery 1 is {level} {volt_v:.2f}V used {v.used_mah:.0f} mAh", 2)
    act = int(v.params["BATT_FS_LOW_ACT" if level == "low" else "BATT_FS_CRT_ACT"].value)
    if not v.armed:
        return
    if v.landed:
        v.disarm()
        return
    if act == 2 and v.mode not in (RTL, LAND):
        v.set_mode(RTL, now)
    elif act == 1 and v.mode != LAND:
        v.set_mode(LAND, now)
