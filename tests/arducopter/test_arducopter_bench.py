"""``bench arducopter``'s pure parts: the looping mission it flies, and what it concludes."""

from __future__ import annotations

from missions.items import MissionType
from missions.mavlink.envelope import DO_JUMP, check_items
from sitl.arducopter.bench import HOME, Row, carried, loop_mission


def test_the_loop_mission_passes_the_envelope_and_jumps_back_to_its_first_corner() -> None:
    items = loop_mission(HOME)
    check_items(items, mission_type=MissionType.MISSION, first_is_home=True)
    jump = items[-1]
    assert jump.command == DO_JUMP and jump.param2 == -1  # forever
    assert items[int(jump.param1)].command == 16 and items[int(jump.param1) - 1].command == 178


def _row(k: int, s: float, cpu: float, speed: float) -> Row:
    return Row(k, s, "flying", cpu, cpu, speed, speed, speed >= 0.95 * s, 1.0)


def test_capacity_counts_cpu_per_simulated_second_not_per_wall_second() -> None:
    rows = [
        _row(1, 10.0, 50.0, 10.0),  # keeps up: 5 % of a core per 1x
        _row(4, 10.0, 25.0, 4.0),  # starved: less CPU only because it simulated less
    ]
    got = carried(rows, cores=2)["10"]
    assert got["most_measured_keeping_up"] == 1
    assert got["cpu_pct_per_instance_at_1x"] == 6.25  # the worse of 5.0 and 25/4
    assert got["cores_estimate"] == 3  # 200 % / (6.25 % x 10)
