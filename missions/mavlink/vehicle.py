"""A vehicle over one link: missions with each autopilot's conventions, flight commands.

This is the API the ground station and the companion services call::

    v = await Vehicle.connect("tcp:127.0.0.1:5760")
    await v.upload_mission(items)            # flight items; home goes in front on ArduPilot
    await v.takeoff(alt_m=30)                # GUIDED, arm (retrying), NAV_TAKEOFF
    await v.start_mission()                  # MISSION_START, falling back to AUTO
    async for pos in v.telemetry.positions(): ...
    await v.close()

Conventions. A mission in ``missions`` (``MissionFile.items``,
``missions.plan_items``) starts with home at ``items[0]``. ArduPilot's
MISSION list does too (whatever is uploaded at seq 0 it replaces by its own
home), so it is sent as is. PX4 has no home item: the flight items go from
seq 0, and :meth:`Vehicle.download_mission` puts a home item (from
HOME_POSITION) back in front. FENCE and RALLY never have a home item.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, replace
from typing import Any

from missions.clock import Clock
from missions.errors import InputError
from missions.items import MissionItem, MissionType, deg_to_e7
from missions.mavlink.commands import (
    MAV_CMD_COMPONENT_ARM_DISARM,
    MAV_CMD_DO_CHANGE_SPEED,
    MAV_CMD_DO_REPOSITION,
    MAV_CMD_DO_SET_MODE,
    MAV_CMD_MISSION_START,
    MAV_CMD_NAV_LAND,
    MAV_CMD_NAV_RETURN_TO_LAUNCH,
    MAV_CMD_NAV_TAKEOFF,
    CommandPolicy,
    send_command,
)
from missions.mavlink.envelope import Envelope, check_items
from missions.mavlink.errors import CommandDenied, CommandTimeout
from missions.mavlink.link import GCS_CONFIG, LinkConfig, MavLink, connect
from missions.mavlink.mission_protocol import MissionProtocol, Progress, RetryPolicy
from missions.mavlink.modes import Autopilot, copter_mode_number, px4_custom_mode, same_mode
from missions.mavlink.signing import SigningPolicy
from missions.mavlink.telemetry import Home, Telemetry, VehicleState
from missions.mavlink.verify import compare_items
from missions.plan_items import home_item

# STATUSTEXTs of arming checks that clear by themselves as the EKF settles.
TRANSIENT_ARM_TEXTS = (
    "need position estimate",
    "waiting for home",
    "ahrs",
    "ekf",
    "gps",
    "accels inconsistent",
    "gyros inconsistent",
    "initialising",
    "not initialised",  # "Arm: System not initialised" in the first seconds after boot
    "not healthy",
    "bad velocity",
    "compass",
)
MAV_DO_REPOSITION_FLAGS_CHANGE_MODE = 1
MAV_STATE_BOOT = 1


def _param_name(raw: Any) -> str:
    s = raw.decode("ascii", "replace") if isinstance(raw, (bytes, bytearray)) else str(raw)
    return s.split("\0", 1)[0]


_POSITION_ONLY_MASK = 0b0000_1101_1111_1000  # SET_POSITION_TARGET: use lat/lon/alt only


@dataclass(frozen=True)
class MissionDownload:
    """A downloaded MISSION in the ``missions`` convention: ``items[0]`` is home.

    ``home`` is None where the vehicle has none yet (ArduPilot reports 0,0,0
    before its EKF sets home; PX4 before HOME_POSITION). ``wire`` is exactly
    what the vehicle sent.
    """

    home: Home | None
    items: list[MissionItem]
    wire: list[MissionItem]


class Vehicle:
    """Missions, commands and telemetry of one vehicle."""

    def __init__(
        self,
        link: MavLink,
        *,
        retry: RetryPolicy | None = None,
        commands: CommandPolicy | None = None,
    ) -> None:
        self.link = link
        self.missions = MissionProtocol(link, policy=retry)
        self.command_policy = commands or CommandPolicy()

    @classmethod
    async def connect(
        cls,
        url: str,
        *,
        clock: Clock | None = None,
        config: LinkConfig = GCS_CONFIG,
        signing: SigningPolicy | None = None,
        retry: RetryPolicy | None = None,
        commands: CommandPolicy | None = None,
        transport: Any = None,
    ) -> Vehicle:
        """Connect to ``url`` and wait for the vehicle (see :func:`missions.mavlink.link.connect`)."""
        link = await connect(url, clock=clock, config=config, signing=signing, transport=transport)
        return cls(link, retry=retry, commands=commands)

    async def close(self) -> None:
        await self.link.close()

    async def __aenter__(self) -> Vehicle:
        return self

    async def __aexit__(self, *exc: object) -> None:
        await self.close()

    @property
    def state(self) -> VehicleState:
        return self.link.state

    @property
    def telemetry(self) -> Telemetry:
        return self.link.telemetry

    @property
    def autopilot(self) -> Autopilot:
        return self.link.state.autopilot

    @property
    def has_home_item(self) -> bool:
        """Whether MISSION seq 0 is home (ArduPilot) rather than the first flight item."""
        return self.autopilot is not Autopilot.PX4

    @property
    def mission_seq_offset(self) -> int:
        """Vehicle seq minus ``items`` index (MISSION_ITEM_REACHED counts vehicle seqs)."""
        return 0 if self.has_home_item else -1

    # -- missions --------------------------------------------------------------
    def mission_wire(self, items: Sequence[MissionItem]) -> list[MissionItem]:
        """The exact list the vehicle gets for ``items`` (``items[0]`` is home)."""
        if not items:
            return []
        flight = list(items) if self.has_home_item else list(items[1:])
        return [replace(it, seq=i, mission_type=MissionType.MISSION) for i, it in enumerate(flight)]

    async def upload_mission(
        self,
        items: Sequence[MissionItem],
        *,
        progress: Progress | None = None,
        verify: bool = False,
        envelope: Envelope | None = None,
    ) -> list[MissionItem]:
        """Upload a mission whose ``items[0]`` is home; returns the wire list sent.

        Every item is first checked against the safe envelope
        (:func:`missions.mavlink.envelope.check_items`; :class:`EnvelopeError` and nothing
        sent). ``verify`` reads it back and raises :class:`MissionVerifyError` on a
        difference in a field the autopilot keeps.
        """
        wire = self.mission_wire(items)
        check_items(
            wire,
            mission_type=MissionType.MISSION,
            envelope=envelope,
            first_is_home=self.has_home_item,
        )
        sent = await self.missions.upload(wire, mission_type=MissionType.MISSION, progress=progress)
        if verify:
            got = await self.missions.download(mission_type=MissionType.MISSION)
            self.verify(sent, got, mission_type=MissionType.MISSION)
        return sent

    async def download_mission(self, *, progress: Progress | None = None) -> MissionDownload:
        wire = await self.missions.download(mission_type=MissionType.MISSION, progress=progress)
        if self.has_home_item:
            if not wire:
                return MissionDownload(None, [], wire)
            h = wire[0]
            home = None if (h.x == 0 and h.y == 0) else Home(h.lat_deg, h.lon_deg, h.z)
            return MissionDownload(home, list(wire), wire)
        home = self.state.home
        h0 = (
            home_item(lat_deg=home.lat_deg, lon_deg=home.lon_deg, alt_m=home.alt_amsl_m)
            if home is not None
            else home_item(lat_deg=0.0, lon_deg=0.0)
        )
        return MissionDownload(home, [h0, *(it.with_seq(i + 1) for i, it in enumerate(wire))], wire)

    async def upload_items(
        self,
        items: Sequence[MissionItem],
        *,
        mission_type: MissionType,
        progress: Progress | None = None,
        verify: bool = False,
        envelope: Envelope | None = None,
    ) -> list[MissionItem]:
        """Upload a FENCE or RALLY list (or a raw MISSION list, home included), after the
        envelope check of :meth:`upload_mission`."""
        check_items(
            items,
            mission_type=mission_type,
            envelope=envelope,
            first_is_home=mission_type is MissionType.MISSION and self.has_home_item,
        )
        sent = await self.missions.upload(items, mission_type=mission_type, progress=progress)
        if verify:
            got = await self.missions.download(mission_type=mission_type)
            self.verify(sent, got, mission_type=mission_type)
        return sent

    def verify(
        self, sent: Sequence[MissionItem], got: Sequence[MissionItem], *, mission_type: MissionType
    ) -> None:
        """Raise :class:`MissionVerifyError` where a read-back differs on a field this
        autopilot keeps for that command (:mod:`missions.mavlink.stored_fields`)."""
        compare_items(
            sent,
            got,
            skip_seq0=mission_type is MissionType.MISSION and self.has_home_item,
            mission_type=mission_type,
            ardupilot=self.autopilot is Autopilot.ARDUPILOT,
        )

    async def download_items(
        self, *, mission_type: MissionType, progress: Progress | None = None
    ) -> list[MissionItem]:
        return await self.missions.download(mission_type=mission_type, progress=progress)

    async def clear(self, *, mission_type: MissionType = MissionType.MISSION) -> None:
        await self.missions.clear(mission_type=mission_type)

    # -- commands ----------------------------------------------------------------
    async def command(self, command: int, params: Sequence[float] = (), **kw: Any) -> Any:
        return await send_command(self.link, command, params, policy=self.command_policy, **kw)

    async def set_param(
        self, name: str, value: float, *, timeout_s: float = 2.0, attempts: int = 3
    ) -> float:
        """``PARAM_SET`` until the vehicle echoes ``PARAM_VALUE`` for ``name``; returns the
        value it reports (integer params come back rounded)."""
        ts, tc = self.link.target
        raw = name.encode()
        if len(raw) > 16:
            raise InputError(f"parameter name {name!r} is longer than 16 characters")
        with self.link.subscribe(
            {"PARAM_VALUE"}, predicate=lambda m: _param_name(m.param_id) == name
        ) as sub:
            for _ in range(attempts):
                self.link.send(self.link.mav.param_set_encode(ts, tc, raw, float(value), 9))
                try:
                    m = await sub.next(timeout_s)
                except TimeoutError:
                    continue
                return float(m.param_value)
        raise CommandTimeout(f"PARAM_SET {name}", attempts, attempts * timeout_s)

    async def set_mode(self, mode: str, *, confirm_timeout_s: float | None = None) -> None:
        """Switch to ``mode`` (ArduCopter names; PX4 names or their ArduCopter aliases)."""
        params: tuple[float, ...]
        if self.autopilot is Autopilot.PX4:
            cm = px4_custom_mode(mode)
            params = (1.0, float((cm >> 16) & 0xFF), float((cm >> 24) & 0xFF))
        else:
            params = (1.0, float(copter_mode_number(mode)))
        if same_mode(self.autopilot, mode, self.state.mode):
            return
        await self.command(MAV_CMD_DO_SET_MODE, params)
        await self.wait_for(
            lambda s: same_mode(self.autopilot, mode, s.mode),
            timeout_s=confirm_timeout_s or self.command_policy.confirm_timeout_s,
            what=f"mode {mode}",
        )

    async def wait_for(self, cond: Any, *, timeout_s: float, what: str) -> VehicleState:
        """Wait until ``cond(state)`` holds (re-checked on every message)."""
        clock = self.link.clock
        deadline = clock.monotonic() + timeout_s
        with self.link.subscribe(None, maxsize=1, drop_oldest=True) as sub:
            while not cond(self.state):
                if self.link.lost is not None:
                    raise self.link.lost  # waiting on a silent vehicle would never end
                remaining = deadline - clock.monotonic()
                if remaining <= 0:
                    raise CommandTimeout(what, 1, timeout_s)
                try:
                    await sub.next(remaining)
                except TimeoutError:
                    continue
        return self.state

    async def arm(
        self, *, timeout_s: float = 90.0, retry_every_s: float = 1.0, force: bool = False
    ) -> None:
        """Arm, retrying while the vehicle's refusal is transient ("Arm: Need Position Estimate")."""
        clock = self.link.clock
        deadline = clock.monotonic() + timeout_s
        params = (1.0, 21196.0 if force else 0.0)
        while True:
            try:
                await self.command(MAV_CMD_COMPONENT_ARM_DISARM, params)
                break
            except CommandDenied as exc:
                transient = any(t in exc.statustext.lower() for t in TRANSIENT_ARM_TEXTS)
                if not transient or clock.monotonic() + retry_every_s > deadline:
                    raise
                await self.link.sleep(retry_every_s)
        await self.wait_for(
            lambda s: s.armed, timeout_s=self.command_policy.confirm_timeout_s, what="armed state"
        )

    async def disarm(self, *, force: bool = False) -> None:
        await self.command(MAV_CMD_COMPONENT_ARM_DISARM, (0.0, 21196.0 if force else 0.0))
        await self.wait_for(
            lambda s: not s.armed,
            timeout_s=self.command_policy.confirm_timeout_s,
            what="disarmed state",
        )

    async def takeoff(
        self,
        *,
        alt_m: float,
        wait: bool = True,
        timeout_s: float = 120.0,
        arm_timeout_s: float = 90.0,
    ) -> None:
        """Take off to ``alt_m`` above home (ArduPilot: GUIDED first, then arm, then NAV_TAKEOFF)."""
        if self.autopilot is Autopilot.PX4:
            if not self.state.armed:
                await self.arm(timeout_s=arm_timeout_s)
            home_alt = self.state.home.alt_amsl_m if self.state.home else 0.0
            await self.command(
                MAV_CMD_NAV_TAKEOFF,
                (-1.0, 0.0, 0.0, math.nan, math.nan, math.nan, home_alt + alt_m),
            )
        else:
            # ArduCopter resets to its boot mode when it finishes initialising
            # (HEARTBEAT system_status BOOT -> STANDBY): a GUIDED set before is lost.
            await self.wait_for(
                lambda s: s.system_status != MAV_STATE_BOOT,
                timeout_s=arm_timeout_s,
                what="the vehicle to finish booting",
            )
            for attempt in range(3):
                # again each time: a failsafe while waiting to arm may have changed the mode
                await self.set_mode("GUIDED")
                if not self.state.armed:
                    await self.arm(timeout_s=arm_timeout_s)
                    if not same_mode(self.autopilot, "GUIDED", self.state.mode):
                        await self.disarm()  # armed in another mode: start over in GUIDED
                        continue
                try:
                    await self.command(MAV_CMD_NAV_TAKEOFF, (0.0, 0.0, 0.0, 0.0, 0.0, 0.0, alt_m))
                    break
                except CommandDenied as exc:
                    # ArduCopter disarms an idle armed copter after DISARM_DELAY (10 s);
                    # a slow link or a sped-up SITL can lose that race: arm again. The
                    # HEARTBEAT saying so may come just after the refusal.
                    if attempt == 2:
                        raise
                    if self.state.armed and "disarming" in exc.statustext.lower():
                        await self.wait_for(
                            lambda s: not s.armed, timeout_s=3.0, what="disarmed state"
                        )
                    if self.state.armed:
                        raise
        if wait:
            await self.wait_for(
                lambda s: s.position is not None and s.position.rel_alt_m >= 0.9 * alt_m,
                timeout_s=timeout_s,
                what=f"takeoff to {alt_m:.0f} m",
            )

    async def start_mission(self) -> None:
        """Fly the uploaded mission (MISSION_START; AUTO mode where that is unsupported)."""
        try:
            await self.command(MAV_CMD_MISSION_START, (0.0, 0.0))
        except CommandDenied as exc:
            if "UNSUPPORTED" not in exc.result:
                raise
            await self.set_mode("AUTO")
            return
        await self.wait_for(
            lambda s: same_mode(self.autopilot, "AUTO", s.mode),
            timeout_s=self.command_policy.confirm_timeout_s,
            what="mode AUTO",
        )

    async def goto(
        self, *, lat_deg: float, lon_deg: float, alt_m: float, speed_mps: float | None = None
    ) -> None:
        """Fly to a point, ``alt_m`` above home (GUIDED reposition).

        ``speed_mps`` is commanded after the switch to GUIDED: ArduCopter starts GUIDED at
        ``WPNAV_SPEED``, dropping a speed set before.
        """
        try:
            await self.command(
                MAV_CMD_DO_REPOSITION,
                (-1.0, float(MAV_DO_REPOSITION_FLAGS_CHANGE_MODE), 0.0, math.nan),
                use_int=True,
                frame=6,
                x=deg_to_e7(lat_deg),
                y=deg_to_e7(lon_deg),
                z=alt_m,
            )
            if speed_mps is not None:
                await self.change_speed(speed_mps=speed_mps)
            return
        except (CommandDenied, CommandTimeout) as exc:
            if isinstance(exc, CommandDenied) and "UNSUPPORTED" not in exc.result:
                raise
        # ArduCopter before DO_REPOSITION, or a vehicle without it: GUIDED + position target.
        await self.set_mode("GUIDED")
        ts, tc = self.link.target
        self.link.send(
            self.link.mav.set_position_target_global_int_encode(
                0,
                ts,
                tc,
                6,
                _POSITION_ONLY_MASK,
                deg_to_e7(lat_deg),
                deg_to_e7(lon_deg),
                alt_m,
                0,
                0,
                0,
                0,
                0,
                0,
                0,
                0,
            )
        )
        if speed_mps is not None:
            await self.change_speed(speed_mps=speed_mps)

    async def rtl(self) -> None:
        if self.autopilot is Autopilot.PX4:
            await self.command(MAV_CMD_NAV_RETURN_TO_LAUNCH)
        else:
            await self.set_mode("RTL")

    async def land(self) -> None:
        if self.autopilot is Autopilot.PX4:
            await self.command(
                MAV_CMD_NAV_LAND, (0.0, 0.0, 0.0, math.nan, math.nan, math.nan, math.nan)
            )
        else:
            await self.set_mode("LAND")

    async def change_speed(self, *, speed_mps: float) -> None:
        await self.command(MAV_CMD_DO_CHANGE_SPEED, (1.0, speed_mps, -1.0, 0.0))

    async def wait_landed(self, *, timeout_s: float) -> None:
        """Wait until the vehicle has disarmed (ArduCopter disarms after landing)."""
        await self.wait_for(lambda s: not s.armed, timeout_s=timeout_s, what="landing")
