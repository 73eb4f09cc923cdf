"""Failures in a short SMALL-fleet emulation: a CD and an SD killed with ``kill -9`` mid-run.

Real processes, SITL vehicles, gRPC heartbeats and one shared SQLite store: the new
heartbeat client must move the lost CD's requests (none lost, none duplicated), and the
base station must re-partition the lost SD's waypoints and upload new missions.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from missions.errors import AeroResQError
from sitl.emulate.fault_run import sd_groups
from sitl.emulate.run import EmulateConfig, run_emulation
from sitl.fault_spec import parse_faults


def test_sd_groups_give_each_targeted_sd_its_own_process() -> None:
    groups = sd_groups([f"sd{i}" for i in range(10)], per_process=4, isolate={"sd3", "sd9"})
    assert ["sd3"] in groups and ["sd9"] in groups
    assert sorted(s for g in groups for s in g) == sorted(f"sd{i}" for i in range(10))
    assert max(len(g) for g in groups) == 4


def test_a_bad_fault_spec_is_a_typed_error_naming_it() -> None:
    with pytest.raises(AeroResQError, match="explode"):
        parse_faults(["explode:cd0@10"])


@pytest.mark.slow
def test_cd_and_sd_killed_mid_run_are_detected_and_recovered(tmp_path: Path) -> None:
    out = tmp_path / "em"
    # The SD first, detected (3 x 10 s) before the client dies: the client beats the SDs, and an SD lost
    # together with it waits for the next client to notice (measured: 100 s).
    cfg = EmulateConfig(
        fire="paradise",
        at="07:45",
        fleet="small",
        duration_s=150.0,
        max_time_s=190.0,
        speedup=10.0,
        ignore_energy=True,
        out=str(out),
        heartbeat_interval_s=10.0,
        faults=["kill:sd3@30", "kill:client@90"],
    )
    report = run_emulation(cfg)
    on_disk = json.loads((out / "report.json").read_text())
    assert on_disk["failures"] == report["failures"]
    by_kind = {f["drone"][:2]: f for f in report["failures"]}
    assert set(by_kind) == {"cd", "sd"}
    cd, sd = by_kind["cd"], by_kind["sd"]
    assert cd["drone"] in ("cd0", "cd1", "cd2") and sd["drone"] == "sd3"
    # 3 missed beats of 10 s: detected after >= ~20 s of silence, well before the run ends.
    assert cd["detected_after_s"] is not None and 10.0 <= cd["detected_after_s"] <= 100.0
    assert sd["detected_after_s"] is not None and sd["detected_after_s"] <= 100.0
    fo = report["failover"]
    (rec,) = [r for r in fo["recoveries"] if r["lost_cd"] == cd["drone"]]
    # SDs send requests from t = 0, so the lost CD owned open requests at 90 s.
    assert cd["reassigned"] == rec["reassigned"] > 0
    assert cd["rebalance_ms"] is not None and cd["rebalance_ms"] > 0
    assert cd["lost"] == 0 and report["requests"]["lost"] == 0
    assert fo["duplicated_rows"] == 0 and fo["moved"] == cd["reassigned"]
    assert fo["moved_not_on_one_survivor"] == 0
    assert fo["processed_by_more_than_one_cd"] == 0
    # The base station replanned for both losses; the SD survivors took new missions over gRPC.
    (sd_plan,) = [p for p in fo["replans"] if p["lost"] == ["sd3"]]
    assert sorted(sd_plan["uploaded"]) == sorted(f"sd{i}" for i in range(10) if i != 3)
    assert sd_plan["failed"] == {} and sum(sd_plan["per_sd"].values()) == sd_plan["unsurveyed"] > 0
    (cd_plan,) = [p for p in fo["replans"] if p["lost"] == [cd["drone"]]]
    assert cd["drone"] not in cd_plan["after"] and len(cd_plan["after"]) == 2
    # Both surviving CDs flew (GUIDED, through their own companion) to the replanned hover points.
    assert set(fo["hover_flown"]) == set(cd_plan["after"])
    for c, (lat, lon) in fo["hover_flown"].items():
        assert abs(lat - cd_plan["after"][c][0]) < 1e-5 and abs(lon - cd_plan["after"][c][1]) < 1e-5
    assert any("repartition" in f for f in report["figures"]) and any(
        "hover" in f for f in report["figures"]
    )
    for f in report["figures"]:
        assert Path(f).stat().st_size > 10_000
