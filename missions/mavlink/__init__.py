"""MAVLink for both sides of the link: transport, link, mission protocol, commands, telemetry, signing.

It lives in ``missions`` because the ground station (uploads) and the
companion (onboard flight) both need it and may import only ``missions``
(see docs/mavlink.md). ``companion.mavlink`` wraps it with the companion's
identity.
"""

from missions.mavlink.commands import CommandPolicy, send_command
from missions.mavlink.errors import (
    CommandDenied,
    CommandTimeout,
    LinkLost,
    LinkUrlError,
    MavlinkError,
    MissionDownloadError,
    MissionUploadError,
    MissionVerifyError,
    NoVehicle,
    SigningKeyError,
)
from missions.mavlink.link import COMPANION_CONFIG, GCS_CONFIG, LinkConfig, MavLink, connect
from missions.mavlink.mission_protocol import MissionProtocol, RetryPolicy
from missions.mavlink.modes import Autopilot
from missions.mavlink.signing import SigningPolicy, derive_key, load_fleet_key, write_fleet_key
from missions.mavlink.telemetry import (
    Battery,
    Home,
    MissionProgress,
    ModeState,
    Position,
    StatusText,
    VehicleState,
)
from missions.mavlink.transport import (
    LossyTransport,
    Transport,
    memory_pair,
    open_transport,
    parse_url,
)
from missions.mavlink.vehicle import MissionDownload, Vehicle
from missions.mavlink.verify import compare_items

__all__ = [
    "COMPANION_CONFIG",
    "GCS_CONFIG",
    "Autopilot",
    "Battery",
    "CommandDenied",
    "CommandPolicy",
    "CommandTimeout",
    "Home",
    "LinkConfig",
    "LinkLost",
    "LinkUrlError",
    "LossyTransport",
    "MavLink",
    "MavlinkError",
    "MissionDownload",
    "MissionDownloadError",
    "MissionProgress",
    "MissionProtocol",
    "MissionUploadError",
    "MissionVerifyError",
    "ModeState",
    "NoVehicle",
    "Position",
    "RetryPolicy",
    "SigningKeyError",
    "SigningPolicy",
    "StatusText",
    "Transport",
    "Vehicle",
    "VehicleState",
    "compare_items",
    "connect",
    "derive_key",
    "load_fleet_key",
    "memory_pair",
    "open_transport",
    "parse_url",
    "send_command",
    "write_fleet_key",
]
