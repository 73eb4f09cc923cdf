"""One simulated ArduCopter: its state, modes, arming, faults and the simulation loop.

The vehicle knows nothing about sockets. The fleet loop feeds it decoded
messages (:meth:`Vehicle.handle`) with the channel they came on, steps it on
the injected clock (:meth:`Vehicle.update`), and drains :attr:`Vehicle.outbox`,
a list of ``(channel or None, frame bytes)``; ``None`` means every channel.

Each of its other jobs has its own module: :mod:`~sitl.vehicle.handlers` (MAVLink
input and commands), :mod:`~sitl.vehicle.mission_exec` (AUTO),
:mod:`~sitl.vehicle.navigation` (how it moves), :mod:`~sitl.vehicle.failsafes`
(battery and EKF), :mod:`~sitl.vehicle.telemetry` (when streams are due) and
:mod:`~sitl.vehicle.streams` (their encoders).

Behaviour follows a real ArduCopter V4.8.0-dev, held to recorded traces by
``tests/sitl/test_sitl_conformance.py`` (see ``sitl/vehicle/README.md``): HEARTBEAT
type 2 / autopilot 3 with ArduCopter's base_mode bits, STABILIZE at boot, streams only
as asked (REQUEST_DATA_STREAM, SET_MESSAGE_INTERVAL, ``MAVn_*``), arming refused until
the simulated EKF uses GPS, takeoff only in GUIDED, COMMAND_ACK for commands
but none for the SET_MODE message, MISSION_CURRENT / MISSION_ITEM_REACHED and
"Reached command #N" as it flies.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from missions.geodesy import LocalENU
from missions.items import MissionItem
from missions.mavlink.signing import signing_timestamp
from sitl.fault_spec import FaultKind
from sitl.vehicle import failsafes, handlers, navigation, streams, telemetry
from sitl.vehicle import mission_exec as mexec
from sitl.vehicle import params as vparams
from sitl.vehicle.battery import BatteryModel
from sitl.vehicle.config import VehicleConfig
from sitl.vehicle.missionserver import MissionServer
from sitl.vehicle.modes import (
    ACCEPTED,
    AUTO,
    FAILED,
    GPS_MODES,
    GUIDED,
    LAND,
    MISSION_STATE_NONE,
    MODE_NAMES,
    NAV_TAKEOFF,
    RTL,
    STABILIZE,
)

L = mavlink2
log = logging.getLogger(__name__)

MAX_SUBSTEP_S = 0.1  # also the finest stream sampling after a slow tick (10 Hz simulated)
BACKFILL_S = 2.0  # after a slow tick, streams are sampled over at most this much simulated time
# Disarmed on the ground nothing moves, so the battery (the launcher's largest cost for 48
# idle vehicles at 100 Hz) is stepped this often, with the time summed: the same charge.
IDLE_BATTERY_STEP_S = 0.1


@dataclass(frozen=True)
class VehicleState:
    """A snapshot of one vehicle, as the simulation knows it (ground truth)."""

    sysid: int
    t_s: float
    lat_deg: float
    lon_deg: float
    alt_rel_m: float
    alt_amsl_m: float
    groundspeed_mps: float
    climb_mps: float
    heading_deg: float
    mode: str
    custom_mode: int
    armed: bool
    landed: bool
    battery_remaining_pct: float
    battery_used_wh: float
    battery_voltage_v: float
    battery_failsafe: str | None
    mission_count: int
    mission_seq: int
    mission_reached: tuple[int, ...]
    mission_log: tuple[tuple[int, float, float], ...]  # (seq, t_s, battery_used_wh) when reached
    home_set: bool
    gps_ok: bool
    ekf_ok: bool
    killed: bool
    link_up: bool
    loss_pct: float
    latency_ms: float
    client_connected: bool
    signing_rejected: int


class Vehicle:
    """One ArduCopter-like autopilot (protocol and simulation, no I/O)."""

    def __init__(self, *, config: VehicleConfig, index: int, t0_s: float) -> None:
        self.cfg = config
        self.index = index
        self.sysid = config.sysid
        self.mav = L.MAVLink(None, srcSystem=config.sysid, srcComponent=1)
        self.signing_rejected = 0
        self.input_errors = 0
        # last signing timestamp per (link id, system, component), for every channel
        self.signing_streams: dict[tuple[int, int, int], int] = {}
        if config.signing_key is not None:
            self.mav.signing.secret_key = config.signing_key
            self.mav.signing.sign_outgoing = True
            self.mav.signing.timestamp = signing_timestamp()
        self.outbox: list[tuple[Any, bytes]] = []
        self.t_boot = t0_s
        self.t_last = t0_s
        self.enu = LocalENU(lat0_deg=config.home[0], lon0_deg=config.home[1])
        self.airframe = config.airframe
        cruise = config.cruise_speed_mps or config.airframe.cruise_speed_mps
        plist = vparams.default_params(
            sysid=config.sysid,
            airframe=config.airframe,
            cells=config.cells,
            cruise_speed_mps=cruise,
            stream_hz=config.stream_hz,
        )
        self.param_list = plist
        self.params = {p.name: p for p in plist}
        self._param_index = {p.name: i for i, p in enumerate(plist)}
        self._param_queue: list[tuple[Any, int]] = []
        # kinematic state, ENU metres about the configured home
        self.e = self.n = self.u = 0.0
        self.ve = self.vn = self.vu = 0.0
        self.yaw_deg = 0.0
        self.mode = STABILIZE
        self.armed = False
        self.landed = True
        self.home: tuple[int, int, float] | None = None  # lat e7, lon e7, alt AMSL m
        self.home_enu = (0.0, 0.0)
        self.ekf_ready = False
        self.gps_ok = True
        self._gps_lost_t: float | None = None
        # navigation
        self._target: tuple[float, float, float] | None = None
        self._stop_at_target = True
        self._speed_mps = cruise
        self._takeoff_alt: float | None = None
        self._rtl_phase: str | None = None
        self._rtl_loiter_until = 0.0
        self._rtl_alt = 0.0
        self._landed_armed_since: float | None = None
        # mission execution
        self.missions = MissionServer(
            mav=self.mav,
            capacity=config.capacity,
            send=self.send,
            statustext=self.statustext,
            home=self._home_e7,
            on_change=lambda mtype: mexec.on_plan_change(self, mtype),
        )
        self.mission_seq = 0
        self.mission_state = MISSION_STATE_NONE
        self._nav: MissionItem | None = None
        self._nav_reached_t: float | None = None
        self._nav_started_t = 0.0
        self._jump_counts: dict[int, int] = {}
        self.reached: list[int] = []
        self.reached_log: list[tuple[int, float, float]] = []
        # battery
        self.battery = BatteryModel(cells=config.cells, capacity_wh=config.airframe.battery_wh)
        self._idle_dt = 0.0  # idle time not yet drawn from the battery, at _idle_w
        self._idle_w = 0.0
        # faults and link
        self.killed = False
        self.link_up = True
        self.loss_pct = 0.0
        self.latency_ms = 0.0
        self.client_connected = False
        # streams: msgid -> interval s (simulated); next due time
        self._interval: dict[int, float] = {}
        self._next_due: dict[int, float] = {}
        self._earliest_due = math.inf
        self._hb_next = t0_s
        self._prearm_next = t0_s + 30.0
        for group in vparams.STREAM_PARAMS:
            telemetry.set_group_rate(
                self, vparams.STREAM_PARAMS[group], self.params[f"MAV1_{group}"].value, t0_s
            )
        self._m_att: Any = None
        self._m_gpi: Any = None
        streams.prebuild(self)

    # ------------------------------------------------------------------ output
    def send(self, msg: Any, chan: Any = None) -> None:
        """Queue one message (``chan`` None: every channel)."""
        buf = msg.pack(self.mav)
        self.mav.seq = (self.mav.seq + 1) % 256
        self.outbox.append((chan, buf))

    def statustext(self, text: str, severity: int = 6) -> None:
        self.send(self.mav.statustext_encode(severity, text.encode()[:50], 0, 0))

    def _ack(self, command: int, result: int, msg: Any, chan: Any) -> None:
        self.send(
            self.mav.command_ack_encode(
                command, result, 0, 0, msg.get_srcSystem(), msg.get_srcComponent()
            ),
            chan,
        )

    # ------------------------------------------------------------------ queries
    def now_boot_ms(self, now: float) -> int:
        return int((now - self.t_boot) * 1000.0) & 0xFFFFFFFF

    def latlon(self) -> tuple[float, float]:
        lat, lon = self.enu.to_latlon(self.e, self.n)
        return float(lat), float(lon)

    def _home_e7(self) -> tuple[int, int, float] | None:
        return self.home

    @property
    def wpnav_speed_mps(self) -> float:
        return self.params["WPNAV_SPEED"].value / 100.0

    def battery_remaining_frac(self) -> float:
        return self.battery.remaining_frac()

    def voltage_v(self) -> float:
        return self.battery.voltage_v()

    @property
    def used_wh(self) -> float:
        return self.battery.used_wh

    @used_wh.setter
    def used_wh(self, wh: float) -> None:
        self.battery.used_wh = wh

    @property
    def used_mah(self) -> float:
        return self.battery.used_mah

    @used_mah.setter
    def used_mah(self, mah: float) -> None:
        self.battery.used_mah = mah

    @property
    def current_a(self) -> float:
        return self.battery.current_a

    @property
    def batt_failsafe(self) -> str | None:
        return self.battery.failsafe

    @property
    def batt_failed(self) -> bool:
        return self.battery.failed

    def position_ok(self) -> bool:
        return self.ekf_ready and self.gps_ok

    def state(self, now: float) -> VehicleState:
        lat, lon = self.latlon()
        home_alt = self.cfg.home_alt_m
        return VehicleState(
            sysid=self.sysid,
            t_s=now - self.t_boot,
            lat_deg=lat,
            lon_deg=lon,
            alt_rel_m=self.u,
            alt_amsl_m=home_alt + self.u,
            groundspeed_mps=math.hypot(self.ve, self.vn),
            climb_mps=self.vu,
            heading_deg=self.yaw_deg,
            mode=MODE_NAMES.get(self.mode, str(self.mode)),
            custom_mode=self.mode,
            armed=self.armed,
            landed=self.landed,
            battery_remaining_pct=100.0 * self.battery_remaining_frac(),
            battery_used_wh=self.used_wh,
            battery_voltage_v=self.voltage_v(),
            battery_failsafe=self.batt_failsafe,
            mission_count=len(self.missions.plan()),
            mission_seq=self.mission_seq,
            mission_reached=tuple(self.reached),
            mission_log=tuple(self.reached_log),
            home_set=self.home is not None,
            gps_ok=self.gps_ok,
            ekf_ok=self.position_ok(),
            killed=self.killed,
            link_up=self.link_up,
            loss_pct=self.loss_pct,
            latency_ms=self.latency_ms,
            client_connected=self.client_connected,
            signing_rejected=self.signing_rejected,
        )

    # ------------------------------------------------------------------ faults
    def apply_fault(self, kind: FaultKind, params: dict[str, float], now: float) -> None:
        if kind is FaultKind.KILL:
            self.killed = True
            self.outbox.clear()
        elif kind is FaultKind.LINK:
            self.link_up = False
        elif kind is FaultKind.LOSS:
            self.loss_pct = params["pct"]
        elif kind is FaultKind.LATENCY:
            self.latency_ms = params["ms"]
        elif kind is FaultKind.GPS:
            self.gps_ok = False
            self._gps_lost_t = now
        elif kind is FaultKind.DRAIN:  # charge lost, pack still healthy
            self._drain_to(params["remaining_pct"] / 100.0)
        elif kind is FaultKind.BATTERY:
            self.battery.failed = True
            self._drain_to(params.get("remaining_pct", 3.0) / 100.0)

    def _drain_to(self, rem: float) -> None:
        self.used_wh = max(self.used_wh, self.airframe.battery_wh * (1.0 - rem))
        cap_mah = self.params["BATT_CAPACITY"].value
        self.used_mah = max(self.used_mah, cap_mah * (1.0 - rem))

    def clear_fault(self, kind: FaultKind) -> None:
        if kind is FaultKind.LINK:
            self.link_up = True
        elif kind is FaultKind.LOSS:
            self.loss_pct = 0.0
        elif kind is FaultKind.LATENCY:
            self.latency_ms = 0.0
        elif kind is FaultKind.GPS:
            self.gps_ok = True
            self._gps_lost_t = None
        # a kill or a failed battery does not heal

    # ------------------------------------------------------------------ input
    def handle(self, msg: Any, chan: Any, now: float) -> None:
        """React to one decoded message from a ground station."""
        if self.killed:
            return
        t = msg.get_msgId()
        tgt = getattr(msg, "target_system", None)
        if tgt is not None and tgt not in (0, self.sysid):
            return
        h = handlers.HANDLERS.get(t)
        if h is None:
            return
        try:
            h(self, msg, chan, now)
        except (ValueError, TypeError, OverflowError, KeyError, IndexError) as exc:
            # a malformed field (NaN where an integer belongs, ...) must not stop the vehicle
            self.input_errors += 1
            log.warning("sysid %d: dropped a malformed %s: %s", self.sysid, msg.get_type(), exc)
            if t in (L.MAVLINK_MSG_ID_COMMAND_LONG, L.MAVLINK_MSG_ID_COMMAND_INT):
                self._ack(int(msg.command), FAILED, msg, chan)

    # ------------------------------------------------------------------ commands

    def arming_failure(self) -> str | None:
        """Why arming would be refused now, or ``None``."""
        if self.params["ARMING_CHECK"].value == 0:
            return None
        if self.home is None:
            return "AHRS: waiting for home"
        if not self.position_ok():
            return "Need Position Estimate"
        if self.batt_failsafe is not None or self.batt_failed:
            return "Battery 1 below minimum arming capacity"
        return None

    def disarm(self) -> None:
        if self.armed:
            self.armed = False
            self._takeoff_alt = None
            self._landed_armed_since = None
            self.statustext("Disarming motors", 6)

    # ------------------------------------------------------------------ modes
    def set_mode(self, mode: int, now: float) -> int:
        if mode not in MODE_NAMES:
            self.statustext(f"Mode change to {mode} failed: unknown mode", 4)
            return FAILED
        name = MODE_NAMES[mode]
        # ArduCopter checks position only when armed (ignore_checks while disarmed)
        if self.armed and mode in GPS_MODES and not self.position_ok():
            self.statustext(f"Mode change to {name} failed: requires position", 4)
            return FAILED
        if mode == AUTO:
            plan = self.missions.plan()
            if len(plan) < 2:
                self.statustext(f"Mode change to {name} failed: init failed", 4)
                return FAILED
            if self.armed and self.landed and not mexec.starts_with_takeoff(self):
                self.statustext("Auto: Missing Takeoff Cmd", 4)
                self.statustext(f"Mode change to {name} failed: init failed", 4)
                return FAILED
        if mode == self.mode:
            return ACCEPTED
        self.mode = mode
        self._rtl_phase = None
        if mode in (AUTO, GUIDED):
            # ArduCopter re-initialises its waypoint controller on entering these modes:
            # they start at WPNAV_SPEED, and a DO_CHANGE_SPEED sent before is lost.
            self._speed_mps = self.wpnav_speed_mps
        if mode != GUIDED:
            self._takeoff_alt = None
        if mode == AUTO:
            mexec.start_mission(self, now)
        elif mode == RTL:
            self._rtl_phase = "climb" if not self.landed else None
            if self.landed:
                self.disarm()
        elif mode == LAND:
            self._rtl_phase = "land"
        else:
            self.hold_here()
        return ACCEPTED

    def hold_here(self) -> None:
        """Stop at the current position (nothing to hold while landed)."""
        self._target = None if self.landed else (self.e, self.n, self.u)
        self._stop_at_target = True

    # ------------------------------------------------------------------ simulation
    def update(self, now: float) -> None:
        """Advance the simulation to ``now`` and queue what is due."""
        if self.killed:
            self.t_last = now
            return
        if self.cfg.signing_key is not None:
            # pymavlink only adds 1 (10 us) per frame sent: keep it on the wall clock, or a
            # signed peer soon rejects the vehicle's frames as older than a minute
            sg = self.mav.signing
            sg.timestamp = max(sg.timestamp, signing_timestamp())
        dt = now - self.t_last
        if dt > 0:
            # Streams are sampled inside the sub-steps: after a slow tick (a busy CPU, a
            # VirtualClock jump) the client still gets every sample, stamped and placed
            # where the vehicle was at that simulated time, only delivered late.
            # Only the last BACKFILL_S are sampled: a CPU that cannot keep up drops
            # samples instead of spiralling into ever longer ticks.
            steps = max(1, math.ceil(dt / MAX_SUBSTEP_S))
            h = dt / steps
            t = self.t_last
            sample_from = now - BACKFILL_S
            for _ in range(steps):
                t += h
                if self.landed and not self.armed:
                    self._idle_step(h, t)
                else:
                    self._settle_idle(t - h)
                    self._step(h, t)
                if t >= sample_from:
                    telemetry.emit_streams(self, t)
        else:
            telemetry.emit_streams(self, now)
        self.t_last = now
        self.missions.update(now)

    def _boot_events(self, now: float) -> None:
        t = now - self.t_boot
        if self.home is None and t >= self.cfg.ekf_settle_s / 2 and self.gps_ok:
            lat, lon = self.latlon()
            self.home = (round(lat * 1e7), round(lon * 1e7), self.cfg.home_alt_m + self.u)
            self.home_enu = (self.e, self.n)
            self.send(streams.gps_global_origin(self, now))
            self.send(streams.home_position(self, now))
            self.statustext("EKF3 IMU0 origin set", 6)
        if not self.ekf_ready and t >= self.cfg.ekf_settle_s and self.gps_ok:
            self.ekf_ready = True
            self.statustext("EKF3 IMU0 is using GPS", 6)
        if not self.armed and now >= self._prearm_next:
            self._prearm_next = now + 30.0
            why = self.arming_failure()
            if why is not None:
                self.statustext(f"PreArm: {why}", 2)

    def _idle_step(self, dt: float, now: float) -> None:
        """Disarmed on the ground: boot events every step, the battery every
        :data:`IDLE_BATTERY_STEP_S` (a threshold is seen at most that much later)."""
        self._boot_events(now)
        if self._idle_dt == 0.0:
            self._idle_w = failsafes.power_w(self)  # constant while idle
        self._idle_dt += dt
        if self._idle_dt >= IDLE_BATTERY_STEP_S - 1e-9:
            self._settle_idle(now)

    def _settle_idle(self, now: float) -> None:
        """Draw the idle time not yet drawn, at the idle power (the vehicle may be armed now)."""
        if self._idle_dt > 0.0:
            failsafes.battery_step(self, self._idle_dt, now, draw_w=self._idle_w)
            self._idle_dt = 0.0

    def _step(self, dt: float, now: float) -> None:
        self._boot_events(now)
        failsafes.gps_failsafe(self, now)
        if self.armed and not self.landed:
            navigation.navigate(self, dt, now)
        elif self.armed and self.landed:
            navigation.stop_moving(self)
            if self.mode == AUTO and self._nav is not None and self._nav.command == NAV_TAKEOFF:
                self.landed = False  # armed in AUTO (AUTO_OPTIONS) with a takeoff pending
                return
            if self._takeoff_alt is None and self.mode != AUTO:
                since = self._landed_armed_since if self._landed_armed_since is not None else now
                self._landed_armed_since = since
                delay = self.params["DISARM_DELAY"].value
                if delay > 0 and now - since >= delay:
                    self.disarm()
        failsafes.battery_step(self, dt, now)
