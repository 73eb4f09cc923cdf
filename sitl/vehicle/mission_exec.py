"""The simulated ArduCopter's mission execution in AUTO: which item flies next and when
it counts as reached (``MISSION_CURRENT``, ``MISSION_ITEM_REACHED``, "Reached command #N").
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from missions.items import GLOBAL_FRAMES, MissionItem, MissionType
from sitl.vehicle import streams
from sitl.vehicle.modes import (
    AUTO,
    DO_CHANGE_SPEED,
    DO_JUMP,
    MISSION_STATE_ACTIVE,
    MISSION_STATE_COMPLETE,
    MISSION_STATE_NONE,
    MISSION_STATE_NOT_STARTED,
    NAV_DELAY,
    NAV_LAND,
    NAV_NAMES,
    NAV_RTL,
    NAV_SPLINE_WAYPOINT,
    NAV_TAKEOFF,
    NAV_WAYPOINT,
)

if TYPE_CHECKING:
    from sitl.vehicle.autopilot import Vehicle


def set_current(v: Vehicle, seq: int, now: float) -> bool:
    n = len(v.missions.plan())
    if not (1 <= seq < n):
        return False
    v.mission_seq = seq
    if v.mode == AUTO and v.mission_state == MISSION_STATE_ACTIVE:
        start_nav_from(v, seq, now)
    v.send(streams.mission_current(v))
    return True


def starts_with_takeoff(v: Vehicle) -> bool:
    for it in v.missions.plan()[1:]:
        if it.command < 80 or it.command in (NAV_SPLINE_WAYPOINT, NAV_DELAY):
            return it.command == NAV_TAKEOFF
    return False


def on_plan_change(v: Vehicle, mtype: MissionType) -> None:
    n = len(v.missions.plan(mtype))
    name = {
        MissionType.MISSION: "MIS_TOTAL",
        MissionType.FENCE: "FENCE_TOTAL",
        MissionType.RALLY: "RALLY_TOTAL",
    }[mtype]
    v.params[name].value = n
    if mtype is MissionType.MISSION:
        v.reached.clear()
        v.reached_log.clear()
        v._jump_counts.clear()
        v.mission_seq = 1 if n > 1 else 0
        v.mission_state = MISSION_STATE_NOT_STARTED if n > 1 else MISSION_STATE_NONE
        if v.mode == AUTO:
            if n > 1:
                start_mission(v, v.t_last)
            else:
                v._nav = None
                v.hold_here()


def start_mission(v: Vehicle, now: float) -> None:
    if v.mission_state == MISSION_STATE_COMPLETE or v.mission_seq < 1:
        v.mission_seq = 1
        v.reached.clear()
        v.reached_log.clear()
        v._jump_counts.clear()
    v.mission_state = MISSION_STATE_ACTIVE
    start_nav_from(v, v.mission_seq, now)


def start_nav_from(v: Vehicle, seq: int, now: float) -> None:
    plan = v.missions.plan()
    guard = 0
    while seq < len(plan):
        guard += 1
        if guard > 10_000:
            break
        it = plan[seq]
        v.mission_seq = seq
        v.statustext(f"Mission: {seq} {NAV_NAMES.get(it.command, str(it.command))}", 6)
        if it.command == DO_CHANGE_SPEED:
            if it.param2 > 0:
                v._speed_mps = it.param2
            seq += 1
            continue
        if it.command == DO_JUMP:
            done = v._jump_counts.get(seq, 0)
            if it.param2 < 0 or done < it.param2:
                v._jump_counts[seq] = done + 1
                seq = max(1, int(it.param1))
            else:
                seq += 1
            continue
        if it.command >= 80 and it.command not in (NAV_SPLINE_WAYPOINT, NAV_DELAY):
            seq += 1  # other DO_ / CONDITION_ commands have no effect here
            continue
        begin_nav(v, it, now)
        return
    mission_complete(v, now)


def item_target(v: Vehicle, it: MissionItem) -> tuple[float, float, float]:
    if it.x == 0 and it.y == 0:
        e, n = v.e, v.n
    else:
        ee, nn = v.enu.to_en(it.x / 1e7, it.y / 1e7)
        e, n = float(ee), float(nn)
    alt = it.z
    if it.frame in (0, 5):
        alt -= v.cfg.home_alt_m
    if alt == 0 and it.frame not in GLOBAL_FRAMES:
        alt = v.u
    return e, n, alt


def next_nav_is_waypoint(v: Vehicle, seq: int) -> bool:
    for it in v.missions.plan()[seq + 1 :]:
        if it.command in (NAV_WAYPOINT, NAV_SPLINE_WAYPOINT):
            return True
        if it.command < 80:
            return False
    return False


def begin_nav(v: Vehicle, it: MissionItem, now: float) -> None:
    v._nav = it
    v._nav_reached_t = None
    v._nav_started_t = now
    v._rtl_phase = None
    if it.command == NAV_TAKEOFF:
        v._target = (v.e, v.n, max(it.z, 1.0))
        v._stop_at_target = True
        if v.armed:
            v.landed = False  # a disarmed vehicle waits on the ground (see _step)
    elif it.command == NAV_RTL:
        v._rtl_phase = "climb"
    elif it.command == NAV_LAND:
        if it.x == 0 and it.y == 0:
            v._rtl_phase = "land"
        else:
            e, n, _ = item_target(v, it)
            v._target = (e, n, v.u)
            v._rtl_phase = "land_goto"
    else:
        v._target = item_target(v, it)
        v._stop_at_target = not (
            it.command in (NAV_WAYPOINT, NAV_SPLINE_WAYPOINT)
            and it.param1 <= 0
            and next_nav_is_waypoint(v, it.seq)
        )


def nav_complete(v: Vehicle, now: float) -> None:
    it = v._nav
    if it is None:
        return
    if it.command in (NAV_WAYPOINT, NAV_SPLINE_WAYPOINT):
        v.statustext(f"Reached command #{it.seq}", 6)
    v.send(v.mav.mission_item_reached_encode(it.seq))
    v.reached.append(it.seq)
    v.reached_log.append((it.seq, now - v.t_boot, v.used_wh))
    v._nav = None
    start_nav_from(v, it.seq + 1, now)


def mission_complete(v: Vehicle, now: float) -> None:
    v._nav = None
    v.mission_state = MISSION_STATE_COMPLETE
    if v.landed:
        v.disarm()
    else:
        v.hold_here()
