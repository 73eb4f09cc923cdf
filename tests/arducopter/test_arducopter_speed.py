"""Our SITL flies the cruise speed real ArduCopter flies: ``WPNAV_SPEED`` against
``DO_CHANGE_SPEED`` across mode changes (:mod:`sitl.vehicle.speed_rules`).

The same script runs on our SITL (always) and on the real binary (marker ``real_sitl``, run by
default when ``../shared/tools/ardupilot/arducopter`` or ``$ARDUPILOT_SITL`` exists).
"""

from __future__ import annotations

import asyncio

import pytest

from sitl.vehicle.speed_rules import HOME, Phase, speed_rules

SPEEDUP = 10.0


def _check(phases: list[Phase], tol_mps: float) -> None:
    assert len(phases) == 5
    for p in phases:
        assert abs(p.flown_mps - p.expected_mps) <= tol_mps, p


def test_our_sitl_drops_a_speed_on_each_mode_change_as_arducopter_does() -> None:
    from sitl.vehicle import SitlFleet

    with SitlFleet(instances=1, home=HOME, speedup=SPEEDUP, base_port=0, ekf_settle_s=3.0) as f:
        phases = asyncio.run(asyncio.wait_for(speed_rules(f.vehicles[0].url, speedup=SPEEDUP), 120))
    _check(phases, tol_mps=0.3)


@pytest.mark.real_sitl
@pytest.mark.slow
def test_real_arducopter_speed_rules() -> None:
    from sitl.arducopter import ArduCopterError, ArduCopterFleet

    try:
        fleet = ArduCopterFleet(instances=1, home=HOME, speedup=SPEEDUP, first_instance=70)
    except ArduCopterError as exc:
        pytest.skip(str(exc))
    with fleet:
        phases = asyncio.run(
            asyncio.wait_for(
                speed_rules(fleet.instances[0].url, speedup=SPEEDUP, settle_s=10.0), 300
            )
        )
    _check(phases, tol_mps=0.6)
