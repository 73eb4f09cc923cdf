"""``bench scale`` prices flat against hierarchical heartbeats on the same fleet and store."""

from __future__ import annotations

from pathlib import Path

from companion.store.sqlite import SQLiteRequestStore
from sitl.scale.fleet import ScaleRow, run_size


def _run(tmp_path: Path, *, hierarchical: bool) -> ScaleRow:
    store = SQLiteRequestStore(tmp_path / f"scale-{hierarchical}.sqlite")
    try:
        return run_size(
            n_cd=20,
            n_sd=20,
            store=store,
            duration_s=300.0,
            kill_at_s=60.0,
            hierarchical=hierarchical,
        )
    finally:
        store.close()


def test_hierarchical_beats_lose_nothing_and_cost_the_client_less(tmp_path: Path) -> None:
    flat = _run(tmp_path, hierarchical=False)
    tree = _run(tmp_path, hierarchical=True)
    assert flat.group_size == 0 and tree.group_size == 5
    for row in (flat, tree):
        assert row.requests > 100 and row.lost == 0 and row.duplicated == 0
        assert row.reassigned > 0
    # Same detection rule, so the same detection time after the client's kill.
    assert tree.detected_after_s == flat.detected_after_s
    # Every CD still hears one beat per interval; the client sends to 4 leaders, not 19 CDs.
    assert abs(tree.cd_beat_msgs_per_s - flat.cd_beat_msgs_per_s) < 0.1 * flat.cd_beat_msgs_per_s
    assert tree.busiest_cd_msgs_per_s < 0.6 * flat.busiest_cd_msgs_per_s
    # Members get neither load list nor an unchanged view: fewer bytes in all.
    assert tree.cd_beat_bytes_per_s < 0.7 * flat.cd_beat_bytes_per_s
