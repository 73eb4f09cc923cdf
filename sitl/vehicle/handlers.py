"""The simulated ArduCopter's MAVLink input: one handler per message, and its commands.

:data:`HANDLERS` maps message id to ``handler(vehicle, msg, chan, now)``; ``COMMAND_LONG``
and ``COMMAND_INT`` go through :func:`command`, which answers every command with a
``COMMAND_ACK`` (``UNSUPPORTED`` for one it does not know, as ArduPilot).
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, Any

from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from sitl.vehicle import mission_exec as mexec
from sitl.vehicle import params as vparams
from sitl.vehicle import streams, telemetry
from sitl.vehicle.modes import (
    ACCEPTED,
    ARMABLE_MODES,
    AUTO,
    FAILED,
    FORCE_ARM,
    FORCE_DISARM,
    GUIDED,
    LAND,
    MISSION_STATE_ACTIVE,
    RTL,
    UNSUPPORTED,
)
from sitl.vehicle.streams import CAPABILITIES, FLIGHT_SW_VERSION, STREAM_GROUPS

if TYPE_CHECKING:
    from sitl.vehicle.autopilot import Vehicle

L = mavlink2


def _cstr(v: Any) -> str:
    s = v.decode("ascii", "replace") if isinstance(v, bytes) else str(v)
    return s.split("\0", 1)[0]


def h_heartbeat(v: Vehicle, msg: Any, chan: Any, now: float) -> None:
    pass  # a GCS heartbeat; FS_GCS_ENABLE is 0 so nothing depends on it


def h_request_data_stream(v: Vehicle, msg: Any, chan: Any, now: float) -> None:
    rate = float(msg.req_message_rate) if msg.start_stop else 0.0
    sid = int(msg.req_stream_id)
    groups = [g for g in STREAM_GROUPS if g not in (13, 14)] if sid == 0 else [sid]
    for g in groups:
        telemetry.set_group_rate(v, g, rate, now)
        for name, gid in vparams.STREAM_PARAMS.items():
            if gid == g:
                v.params[f"MAV1_{name}"].value = round(rate)


def h_param_request_list(v: Vehicle, msg: Any, chan: Any, now: float) -> None:
    v._param_queue = [(chan, i) for i in range(len(v.param_list))]


def h_param_request_read(v: Vehicle, msg: Any, chan: Any, now: float) -> None:
    idx = int(msg.param_index)
    if idx < 0:
        name = _cstr(msg.param_id)
        if name not in v._param_index:
            return  # ArduPilot stays silent on an unknown name
        idx = v._param_index[name]
    if 0 <= idx < len(v.param_list):
        v.send(telemetry.param_value(v, idx), chan)


def h_param_set(v: Vehicle, msg: Any, chan: Any, now: float) -> None:
    name = _cstr(msg.param_id)
    p = v.params.get(name)
    if p is None:
        return
    val = float(msg.param_value)
    if p.ptype != vparams.REAL32:
        val = float(round(val))
    p.value = val
    if name.startswith("MAV1_") and name[5:] in vparams.STREAM_PARAMS:
        telemetry.set_group_rate(v, vparams.STREAM_PARAMS[name[5:]], val, now)
    elif name == "WPNAV_SPEED":
        v._speed_mps = val / 100.0
    v.send(telemetry.param_value(v, v._param_index[name]))


def h_timesync(v: Vehicle, msg: Any, chan: Any, now: float) -> None:
    if msg.tc1 == 0:
        v.send(v.mav.timesync_encode(int((now - v.t_boot) * 1e9), msg.ts1), chan)


def h_set_mode(v: Vehicle, msg: Any, chan: Any, now: float) -> None:
    # ArduCopter V4.8 sends no COMMAND_ACK for the SET_MODE message (see the trace)
    if msg.base_mode & L.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
        v.set_mode(int(msg.custom_mode), now)


def h_mission_count(v: Vehicle, msg: Any, chan: Any, now: float) -> None:
    v.missions.handle_count(msg, chan, now)


def h_mission_item(v: Vehicle, msg: Any, chan: Any, now: float) -> None:
    v.missions.handle_item(msg, chan, now)  # MISSION_ITEM_INT or MISSION_ITEM


def h_mission_request_list(v: Vehicle, msg: Any, chan: Any, now: float) -> None:
    v.missions.handle_request_list(msg, chan)


def h_mission_request_int(v: Vehicle, msg: Any, chan: Any, now: float) -> None:
    v.missions.handle_request(msg, chan, as_int=True)


def h_mission_request(v: Vehicle, msg: Any, chan: Any, now: float) -> None:
    v.missions.handle_request(msg, chan, as_int=False)


def h_mission_clear_all(v: Vehicle, msg: Any, chan: Any, now: float) -> None:
    v.missions.handle_clear_all(msg, chan)


def h_mission_set_current(v: Vehicle, msg: Any, chan: Any, now: float) -> None:
    mexec.set_current(v, int(msg.seq), now)


def h_set_position_target_global_int(v: Vehicle, msg: Any, chan: Any, now: float) -> None:
    if v.mode != GUIDED or not v.armed or v.landed:
        return
    if msg.type_mask & 0b111:  # position ignored: velocity targets are not simulated
        return
    alt = float(msg.alt)
    if msg.coordinate_frame in (0, 5):
        alt -= v.cfg.home_alt_m
    guided_to(v, msg.lat_int / 1e7, msg.lon_int / 1e7, alt)


def h_command_long(v: Vehicle, msg: Any, chan: Any, now: float) -> None:
    p = (msg.param1, msg.param2, msg.param3, msg.param4, msg.param5, msg.param6, msg.param7)
    command(v, int(msg.command), p, msg, chan, now, is_int=False, frame=3)


def h_command_int(v: Vehicle, msg: Any, chan: Any, now: float) -> None:
    p = (msg.param1, msg.param2, msg.param3, msg.param4, msg.x, msg.y, msg.z)
    command(v, int(msg.command), p, msg, chan, now, is_int=True, frame=int(msg.frame))


def command(
    v: Vehicle,
    cmd: int,
    p: tuple[float, ...],
    msg: Any,
    chan: Any,
    now: float,
    *,
    is_int: bool,
    frame: int,
) -> None:
    result = UNSUPPORTED
    if cmd == L.MAV_CMD_COMPONENT_ARM_DISARM:
        result = cmd_arm(v, p, now)
    elif cmd == L.MAV_CMD_DO_SET_MODE:
        result = v.set_mode(int(p[1]), now) if int(p[0]) & 1 else FAILED
    elif cmd == L.MAV_CMD_NAV_TAKEOFF:
        result = cmd_takeoff(v, float(p[6]), now)
    elif cmd == L.MAV_CMD_MISSION_START:
        result = cmd_mission_start(v, int(p[0]), now)
    elif cmd == L.MAV_CMD_DO_REPOSITION:
        result = cmd_reposition(v, p, is_int=is_int, frame=frame, now=now)
    elif cmd == L.MAV_CMD_NAV_RETURN_TO_LAUNCH:
        result = v.set_mode(RTL, now)
    elif cmd == L.MAV_CMD_NAV_LAND:
        result = v.set_mode(LAND, now)
    elif cmd == L.MAV_CMD_DO_CHANGE_SPEED:
        if float(p[1]) > 0:
            v._speed_mps = float(p[1])
            result = ACCEPTED
        else:
            result = FAILED
    elif cmd == L.MAV_CMD_SET_MESSAGE_INTERVAL:
        mid, iv = int(p[0]), float(p[1])
        if mid not in streams.BUILDERS:
            result = FAILED
        else:
            telemetry.set_interval(v, mid, 0.0 if iv < 0 else (iv / 1e6 if iv > 0 else 0.0), now)
            result = ACCEPTED
    elif cmd == L.MAV_CMD_GET_MESSAGE_INTERVAL:
        mid = int(p[0])
        iv = v._interval.get(mid, 0.0)
        v.send(v.mav.message_interval_encode(mid, int(iv * 1e6) if iv > 0 else -1), chan)
        result = ACCEPTED
    elif cmd == L.MAV_CMD_REQUEST_MESSAGE:
        result = request_message(v, int(p[0]), chan, now)
    elif cmd == L.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES:
        result = request_message(v, L.MAVLINK_MSG_ID_AUTOPILOT_VERSION, chan, now)
    elif cmd == L.MAV_CMD_GET_HOME_POSITION:
        result = request_message(v, L.MAVLINK_MSG_ID_HOME_POSITION, chan, now)
    elif cmd == L.MAV_CMD_DO_SET_HOME:
        result = cmd_set_home(v, p, is_int=is_int)
    elif cmd == L.MAV_CMD_DO_SET_MISSION_CURRENT:
        result = ACCEPTED if mexec.set_current(v, int(p[0]), now) else FAILED
    v._ack(cmd, result, msg, chan)


def request_message(v: Vehicle, msgid: int, chan: Any, now: float) -> int:
    if msgid == L.MAVLINK_MSG_ID_AUTOPILOT_VERSION:
        v.send(
            v.mav.autopilot_version_encode(
                CAPABILITIES,
                FLIGHT_SW_VERSION,
                0,
                0,
                0,
                b"\0" * 8,
                b"\0" * 8,
                b"\0" * 8,
                0x1209,
                0x5740,
                0x5349544C00000000 + v.sysid,
                [0] * 18,
            ),
            chan,
        )
        return ACCEPTED
    if msgid == L.MAVLINK_MSG_ID_HOME_POSITION:
        if v.home is None:
            return FAILED
        v.send(streams.home_position(v, now), chan)
        return ACCEPTED
    b = streams.BUILDERS.get(msgid)
    if b is None:
        return FAILED
    v.send(b(v, now), chan)
    return ACCEPTED


def cmd_arm(v: Vehicle, p: tuple[float, ...], now: float) -> int:
    arm = round(p[0]) == 1
    force = round(p[1]) in (FORCE_ARM, FORCE_DISARM)
    if not arm:
        if not v.armed:
            return ACCEPTED
        if not v.landed and not force:
            v.statustext("Disarm: not landed", 4)
            return FAILED
        v.disarm()
        return ACCEPTED
    if v.armed:
        return ACCEPTED
    if v.mode not in ARMABLE_MODES and not (
        v.mode == AUTO and int(v.params["AUTO_OPTIONS"].value) & 1
    ):
        v.statustext("Arm: Mode not armable", 2)
        return FAILED
    why = None if force else v.arming_failure()
    if why is not None:
        v.statustext(f"Arm: {why}", 2)
        return FAILED
    v.armed = True
    v._landed_armed_since = now
    # ArduCopter resets home to where it arms
    lat, lon = v.latlon()
    v.home = (round(lat * 1e7), round(lon * 1e7), v.cfg.home_alt_m + v.u)
    v.home_enu = (v.e, v.n)
    v.send(streams.gps_global_origin(v, now))
    v.send(streams.home_position(v, now))
    v.statustext("Arming motors", 6)
    return ACCEPTED


def cmd_takeoff(v: Vehicle, alt_m: float, now: float) -> int:
    if v.mode != GUIDED or not v.armed or not v.landed or alt_m <= 0:
        return FAILED
    v._takeoff_alt = alt_m
    v._target = (v.e, v.n, alt_m)
    v._stop_at_target = True
    v.landed = False
    return ACCEPTED


def cmd_mission_start(v: Vehicle, first: int, now: float) -> int:
    was_auto = v.mode == AUTO
    if v.set_mode(AUTO, now) != ACCEPTED:
        return FAILED
    if was_auto and v.mission_state != MISSION_STATE_ACTIVE:
        mexec.start_mission(v, now)  # already in AUTO: start (or restart a finished) mission
    if first >= 1:
        mexec.set_current(v, first, now)
    return ACCEPTED


def cmd_reposition(
    v: Vehicle, p: tuple[float, ...], *, is_int: bool, frame: int, now: float
) -> int:
    if v.mode != GUIDED:
        if (
            int(p[1]) & L.MAV_DO_REPOSITION_FLAGS_CHANGE_MODE
            and v.set_mode(GUIDED, now) == ACCEPTED
        ):
            pass
        else:
            return FAILED
    if not v.armed or v.landed:
        return FAILED
    lat = p[4] / 1e7 if is_int else float(p[4])
    lon = p[5] / 1e7 if is_int else float(p[5])
    alt = float(p[6])
    if math.isnan(alt):
        alt = v.u
    elif frame in (0, 5):
        alt -= v.cfg.home_alt_m
    if float(p[0]) > 0:
        v._speed_mps = float(p[0])
    if math.isnan(lat) or math.isnan(lon) or (lat == 0 and lon == 0):
        lat, lon = v.latlon()
    guided_to(v, lat, lon, alt)
    return ACCEPTED


def cmd_set_home(v: Vehicle, p: tuple[float, ...], *, is_int: bool) -> int:
    if round(p[0]) == 1:
        lat, lon = v.latlon()
        alt = v.cfg.home_alt_m + v.u
        v.home_enu = (v.e, v.n)
    else:
        lat = p[4] / 1e7 if is_int else float(p[4])
        lon = p[5] / 1e7 if is_int else float(p[5])
        alt = float(p[6])
        e, n = v.enu.to_en(lat, lon)
        v.home_enu = (float(e), float(n))
    v.home = (round(lat * 1e7), round(lon * 1e7), alt)
    return ACCEPTED


def guided_to(v: Vehicle, lat: float, lon: float, alt_rel: float) -> None:
    e, n = v.enu.to_en(lat, lon)
    v._takeoff_alt = None
    v._target = (float(e), float(n), alt_rel)
    v._stop_at_target = True


HANDLERS: dict[int, Any] = {
    L.MAVLINK_MSG_ID_HEARTBEAT: h_heartbeat,
    L.MAVLINK_MSG_ID_REQUEST_DATA_STREAM: h_request_data_stream,
    L.MAVLINK_MSG_ID_PARAM_REQUEST_LIST: h_param_request_list,
    L.MAVLINK_MSG_ID_PARAM_REQUEST_READ: h_param_request_read,
    L.MAVLINK_MSG_ID_PARAM_SET: h_param_set,
    L.MAVLINK_MSG_ID_TIMESYNC: h_timesync,
    L.MAVLINK_MSG_ID_SET_MODE: h_set_mode,
    L.MAVLINK_MSG_ID_MISSION_COUNT: h_mission_count,
    L.MAVLINK_MSG_ID_MISSION_ITEM_INT: h_mission_item,
    L.MAVLINK_MSG_ID_MISSION_ITEM: h_mission_item,
    L.MAVLINK_MSG_ID_MISSION_REQUEST_LIST: h_mission_request_list,
    L.MAVLINK_MSG_ID_MISSION_REQUEST_INT: h_mission_request_int,
    L.MAVLINK_MSG_ID_MISSION_REQUEST: h_mission_request,
    L.MAVLINK_MSG_ID_MISSION_CLEAR_ALL: h_mission_clear_all,
    L.MAVLINK_MSG_ID_MISSION_SET_CURRENT: h_mission_set_current,
    L.MAVLINK_MSG_ID_SET_POSITION_TARGET_GLOBAL_INT: h_set_position_target_global_int,
    L.MAVLINK_MSG_ID_COMMAND_LONG: h_command_long,
    L.MAVLINK_MSG_ID_COMMAND_INT: h_command_int,
}
