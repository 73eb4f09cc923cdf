"""``bench faults`` rows: every fault of the matrix ends with nothing lost and no split."""

from __future__ import annotations

import pytest

from sitl.scenarios.faultbench import run_fault


@pytest.mark.parametrize("fault", ["kill_last_cd", "cut", "kill_sd"])
def test_fault_row_recovers_with_nothing_lost_or_doubled(fault: str) -> None:
    row = run_fault(fault, run_s=100.0)
    assert row.recover_s is not None, row
    assert (row.lost, row.duplicated, row.split, row.in_outboxes) == (0, 0, 0, 0), row
    assert row.made == row.acked > 0
    if fault != "kill_sd":
        assert row.detect_s is not None and row.detect_s <= row.recover_s


@pytest.mark.slow
def test_store_node_row_kills_a_datanode_of_its_own_cluster_and_loses_nothing() -> None:
    row = run_fault("kill_store_node")
    if row.note.startswith("not run:"):
        pytest.skip(f"no IoTDB cluster can start here: {row.note}")
    assert row.detect_s is not None and row.recover_s is not None, row
    assert (row.lost, row.duplicated, row.in_outboxes) == (0, 0, 0), row
    assert row.made == row.acked > 0
