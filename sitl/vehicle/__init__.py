"""Simulated ArduCopter vehicles that real ground stations accept.

>>> from sitl.vehicle import SitlFleet, VehicleConfig   # doctest: +SKIP
>>> with SitlFleet(instances=2, home=(39.7596, -121.6219), speedup=10) as fleet:  # doctest: +SKIP
...     print(fleet.vehicles[1].url, fleet.vehicles[1].sysid)
tcp:127.0.0.1:5770 2
"""

from __future__ import annotations

from sitl.vehicle.autopilot import Vehicle, VehicleState
from sitl.vehicle.config import VehicleConfig
from sitl.vehicle.control import control_call
from sitl.vehicle.errors import SitlError
from sitl.vehicle.modes import MODE_NAMES
from sitl.vehicle.vehicle_host import SitlFleet, SitlVehicle

__all__ = [
    "MODE_NAMES",
    "SitlError",
    "SitlFleet",
    "SitlVehicle",
    "Vehicle",
    "VehicleConfig",
    "VehicleState",
    "control_call",
]
