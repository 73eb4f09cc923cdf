"""How one simulated vehicle is set up: :class:`VehicleConfig`."""

from __future__ import annotations

from dataclasses import dataclass, field

from missions.energy import Airframe
from missions.items import MissionType


@dataclass(frozen=True)
class VehicleConfig:
    """How one simulated vehicle is set up.

    Parameters
    ----------
    sysid
        MAVLink system id (``SYSID_THISMAV``).
    home
        ``(lat_deg, lon_deg)`` where it boots and where home is set.
    home_alt_m
        Home altitude above mean sea level.
    airframe
        Power and battery model (the planner's :class:`missions.energy.Airframe`).
    cells
        Battery cells in series (voltage and ``BATT_*`` thresholds follow).
    cruise_speed_mps
        ``WPNAV_SPEED``; ``None`` takes the airframe's cruise speed, so the
        SITL flies at the speed the planner assumed.
    ekf_settle_s
        Simulated seconds after boot until the EKF uses GPS and arming is allowed
        (home is set at half of it). A real ArduCopter SITL takes about 30 s.
    stream_hz
        Default of the ``MAV1_*`` stream-rate parameters. 0 as on ArduCopter 4.8:
        a client that asks for nothing gets only HEARTBEAT.
    capacity
        Most items each plan type may hold.
    seed
        Seed for packet loss.
    signing_key
        32-byte MAVLink 2 signing key: the vehicle signs what it sends and drops
        unsigned or wrongly signed input (RADIO_STATUS excepted, as ArduPilot).
    """

    sysid: int = 1
    home: tuple[float, float] = (39.7596, -121.6219)
    home_alt_m: float = 100.0
    airframe: Airframe = field(default_factory=Airframe)
    cells: int = 12
    cruise_speed_mps: float | None = None
    ekf_settle_s: float = 30.0
    stream_hz: float = 0.0
    capacity: dict[MissionType, int] = field(
        default_factory=lambda: {
            MissionType.MISSION: 5000,
            MissionType.FENCE: 256,
            MissionType.RALLY: 50,
        }
    )
    seed: int = 0
    signing_key: bytes | None = None

    def __post_init__(self) -> None:
        if self.signing_key is not None and len(self.signing_key) != 32:
            raise ValueError(f"signing_key must be 32 bytes, got {len(self.signing_key)}")
