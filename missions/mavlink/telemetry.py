"""Vehicle state from the MAVLink stream: records, a tracker, async streams.

:class:`VehicleState` is the latest-state snapshot; the link feeds it every
message it accepts. :class:`Telemetry` turns the same messages into async
iterators. Each stream has a bounded queue that drops its *oldest* record
when a consumer falls behind: a slow reader sees fresh positions, never a
growing backlog.
"""

from __future__ import annotations

import collections
from collections.abc import AsyncIterator
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

from missions.mavlink.modes import Autopilot, autopilot_from_heartbeat, mode_name

if TYPE_CHECKING:
    from missions.mavlink.link import MavLink

MAV_MODE_FLAG_SAFETY_ARMED = 128
MAV_TYPE_GCS = 6
MAV_TYPE_ONBOARD_CONTROLLER = 18
_NOT_VEHICLES = {MAV_TYPE_GCS, MAV_TYPE_ONBOARD_CONTROLLER, 26, 27}  # + gimbal, ADSB
# Modes in which an autopilot takes the drone home or down by itself.
HOME_MODES = ("RTL", "LAND", "SMART_RTL")


@dataclass(frozen=True)
class Position:
    t_mono_s: float
    lat_deg: float
    lon_deg: float
    alt_amsl_m: float
    rel_alt_m: float
    vn_mps: float
    ve_mps: float
    vd_mps: float
    heading_deg: float


@dataclass(frozen=True)
class Battery:
    t_mono_s: float
    voltage_v: float
    current_a: float | None
    remaining_pct: int | None
    charge_state: int = 0  # BATTERY_STATUS MAV_BATTERY_CHARGE_STATE (0: not sent / undefined)


@dataclass(frozen=True)
class ModeState:
    t_mono_s: float
    mode: str
    armed: bool
    system_status: int


@dataclass(frozen=True)
class MissionProgress:
    """``current_seq`` from MISSION_CURRENT; ``reached_seq`` set for MISSION_ITEM_REACHED."""

    t_mono_s: float
    current_seq: int
    reached_seq: int | None = None


@dataclass(frozen=True)
class StatusText:
    t_mono_s: float
    severity: int
    text: str


@dataclass(frozen=True)
class Home:
    lat_deg: float
    lon_deg: float
    alt_amsl_m: float


def is_vehicle_heartbeat(msg: Any) -> bool:
    """An autopilot's HEARTBEAT (not a GCS, companion, gimbal...)."""
    return bool(
        msg.get_type() == "HEARTBEAT" and msg.type not in _NOT_VEHICLES and msg.autopilot != 8
    )


@dataclass
class VehicleState:
    """Everything the link knows about its vehicle, updated as messages arrive."""

    system_id: int | None = None
    component_id: int | None = None
    autopilot: Autopilot = Autopilot.UNKNOWN
    vehicle_type: int | None = None
    mode: str = ""
    custom_mode: int = -1
    armed: bool = False
    system_status: int = 0
    position: Position | None = None  # None until the vehicle reports a real fix (not 0, 0)
    home: Home | None = None
    battery: Battery | None = None
    gps_fix_type: int = 0
    satellites: int = 0
    mission_current_seq: int = -1
    mission_total: int | None = None
    reached: list[int] = field(default_factory=list)
    statustexts: collections.deque[StatusText] = field(
        default_factory=lambda: collections.deque(maxlen=100)
    )
    mode_history: list[ModeState] = field(default_factory=list)
    capabilities: int = 0
    flight_sw_version: int = 0
    messages: collections.Counter[str] = field(default_factory=collections.Counter)
    last_rx_mono_s: float | None = None
    # The autopilot's own failsafe (battery, GCS link, fence, EKF), from its STATUSTEXT:
    # (t_mono_s, text) of the first one, and of the latest.
    failsafe: StatusText | None = None
    failsafe_last: StatusText | None = None

    @property
    def returning_on_its_own(self) -> bool:
        """The autopilot declared a failsafe and is in RTL / LAND / SMART_RTL: it is taking
        the drone home or down by itself. Fleet logic treats such a drone as lost."""
        return self.failsafe is not None and self.mode in HOME_MODES

    def update(self, msg: Any, t_mono_s: float) -> None:
        """Fold one message from the vehicle into the state."""
        mtype = msg.get_type()
        self.messages[mtype] += 1
        self.last_rx_mono_s = t_mono_s
        handler = _HANDLERS.get(mtype)
        if handler is not None:
            handler(self, msg, t_mono_s)

    @property
    def supports_mission_int(self) -> bool:
        return bool(self.capabilities & 4)  # MAV_PROTOCOL_CAPABILITY_MISSION_INT

    def last_statustext(self, contains: str = "") -> StatusText | None:
        for st in reversed(self.statustexts):
            if contains.lower() in st.text.lower():
                return st
        return None

    def snapshot(self) -> dict[str, Any]:
        """A JSON-friendly dict (what ``gs watch --json`` prints)."""
        p, b, h = self.position, self.battery, self.home
        return {
            "system_id": self.system_id,
            "autopilot": self.autopilot.value,
            "mode": self.mode,
            "armed": self.armed,
            "lat_deg": p.lat_deg if p else None,
            "lon_deg": p.lon_deg if p else None,
            "rel_alt_m": round(p.rel_alt_m, 2) if p else None,
            "ground_speed_mps": round((p.vn_mps**2 + p.ve_mps**2) ** 0.5, 2) if p else None,
            "battery_v": round(b.voltage_v, 2) if b else None,
            "battery_pct": b.remaining_pct if b else None,
            "home": [h.lat_deg, h.lon_deg, h.alt_amsl_m] if h else None,
            "mission_seq": self.mission_current_seq,
            "reached": list(self.reached),
            "gps_fix": self.gps_fix_type,
            "satellites": self.satellites,
            "last_text": self.statustexts[-1].text if self.statustexts else "",
            "failsafe": self.failsafe_last.text if self.failsafe_last else None,
            "returning_on_its_own": self.returning_on_its_own,
        }


def _on_heartbeat(s: VehicleState, m: Any, t: float) -> None:
    if not is_vehicle_heartbeat(m):
        return
    s.autopilot = autopilot_from_heartbeat(m.autopilot)
    s.vehicle_type = m.type
    s.armed = bool(m.base_mode & MAV_MODE_FLAG_SAFETY_ARMED)
    s.custom_mode = m.custom_mode
    s.mode = mode_name(s.autopilot, m.custom_mode)
    s.system_status = m.system_status
    last = s.mode_history[-1] if s.mode_history else None
    if last is None or last.mode != s.mode or last.armed != s.armed:
        s.mode_history.append(ModeState(t, s.mode, s.armed, m.system_status))


def _on_gpi(s: VehicleState, m: Any, t: float) -> None:
    if m.lat == 0 and m.lon == 0:
        return  # ArduPilot's "no position yet" (before the EKF has an origin)
    s.position = Position(
        t,
        m.lat / 1e7,
        m.lon / 1e7,
        m.alt / 1000.0,
        m.relative_alt / 1000.0,
        m.vx / 100.0,
        m.vy / 100.0,
        m.vz / 100.0,
        (m.hdg / 100.0) if m.hdg != 65535 else float("nan"),
    )


def _on_sys_status(s: VehicleState, m: Any, t: float) -> None:
    cur = None if m.current_battery < 0 else m.current_battery / 100.0
    rem = None if m.battery_remaining < 0 else int(m.battery_remaining)
    # SYS_STATUS has no charge state: keep the last one BATTERY_STATUS gave.
    state = s.battery.charge_state if s.battery is not None else 0
    s.battery = Battery(t, m.voltage_battery / 1000.0, cur, rem, state)


def _on_battery_status(s: VehicleState, m: Any, t: float) -> None:
    cells = [v for v in m.voltages if v != 65535]
    volts = sum(cells) / 1000.0 if cells else (s.battery.voltage_v if s.battery else 0.0)
    cur = None if m.current_battery < 0 else m.current_battery / 100.0
    rem = None if m.battery_remaining < 0 else int(m.battery_remaining)
    s.battery = Battery(t, volts, cur, rem, int(getattr(m, "charge_state", 0) or 0))


def _on_home(s: VehicleState, m: Any, t: float) -> None:
    if m.latitude == 0 and m.longitude == 0:
        return  # home not set yet
    s.home = Home(m.latitude / 1e7, m.longitude / 1e7, m.altitude / 1000.0)


def _on_gps(s: VehicleState, m: Any, t: float) -> None:
    s.gps_fix_type = m.fix_type
    s.satellites = m.satellites_visible


def _on_mission_current(s: VehicleState, m: Any, t: float) -> None:
    s.mission_current_seq = m.seq
    total = getattr(m, "total", 0)
    if total and total != 65535:
        s.mission_total = total


def _on_reached(s: VehicleState, m: Any, t: float) -> None:
    if not s.reached or s.reached[-1] != m.seq:
        s.reached.append(m.seq)


# STATUSTEXTs with which ArduCopter announces a failsafe action (GCS_MAVLink / AP_BattMonitor /
# AC_Fence / ekf_check): "Battery 1 is low 10.40V used 20 mAh", "GCS Failsafe On",
# "Fence Breach", "EKF Failsafe: changed to LAND Mode", "Radio Failsafe".
FAILSAFE_TEXTS = ("failsafe", "fence breach", "battery 1 is low", "battery 1 is critical")


def _on_statustext(s: VehicleState, m: Any, t: float) -> None:
    st = StatusText(t, m.severity, _text(m.text))
    s.statustexts.append(st)
    low = st.text.lower()
    if any(k in low for k in FAILSAFE_TEXTS) and "cleared" not in low and " off" not in low:
        s.failsafe_last = st
        if s.failsafe is None:
            s.failsafe = st


def _on_autopilot_version(s: VehicleState, m: Any, t: float) -> None:
    s.capabilities = m.capabilities
    s.flight_sw_version = m.flight_sw_version


def _text(raw: Any) -> str:
    if isinstance(raw, (bytes, bytearray)):
        raw = raw.decode("utf-8", errors="replace")
    return str(raw).rstrip("\x00")


_HANDLERS = {
    "HEARTBEAT": _on_heartbeat,
    "GLOBAL_POSITION_INT": _on_gpi,
    "SYS_STATUS": _on_sys_status,
    "BATTERY_STATUS": _on_battery_status,
    "HOME_POSITION": _on_home,
    "GPS_RAW_INT": _on_gps,
    "MISSION_CURRENT": _on_mission_current,
    "MISSION_ITEM_REACHED": _on_reached,
    "STATUSTEXT": _on_statustext,
    "AUTOPILOT_VERSION": _on_autopilot_version,
}


class Telemetry:
    """Async streams over one link's messages.

    >>> # async for pos in link.telemetry.positions(): ...
    """

    def __init__(self, link: MavLink, *, queue_len: int = 64) -> None:
        self._link = link
        self._queue_len = queue_len

    async def _stream(self, types: set[str]) -> AsyncIterator[Any]:
        with self._link.subscribe(types, maxsize=self._queue_len, drop_oldest=True) as sub:
            while True:
                yield await sub.next()

    async def positions(self) -> AsyncIterator[Position]:
        async for _m in self._stream({"GLOBAL_POSITION_INT"}):
            if self._link.state.position is not None:
                yield self._link.state.position

    async def battery(self) -> AsyncIterator[Battery]:
        async for _m in self._stream({"SYS_STATUS", "BATTERY_STATUS"}):
            if self._link.state.battery is not None:
                yield self._link.state.battery

    async def mission_progress(self) -> AsyncIterator[MissionProgress]:
        async for m in self._stream({"MISSION_CURRENT", "MISSION_ITEM_REACHED"}):
            t = self._link.clock.monotonic()
            if m.get_type() == "MISSION_ITEM_REACHED":
                yield MissionProgress(t, self._link.state.mission_current_seq, int(m.seq))
            else:
                yield MissionProgress(t, int(m.seq))

    async def mode(self, *, changes_only: bool = True) -> AsyncIterator[ModeState]:
        last: tuple[str, bool] | None = None
        async for m in self._stream({"HEARTBEAT"}):
            if not is_vehicle_heartbeat(m):
                continue
            s = self._link.state
            if changes_only and last == (s.mode, s.armed):
                continue
            last = (s.mode, s.armed)
            yield ModeState(self._link.clock.monotonic(), s.mode, s.armed, s.system_status)

    async def statustext(self) -> AsyncIterator[StatusText]:
        async for m in self._stream({"STATUSTEXT"}):
            yield StatusText(self._link.clock.monotonic(), int(m.severity), _text(m.text))
