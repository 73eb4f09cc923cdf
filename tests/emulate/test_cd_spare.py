"""A CD whose pack runs low is replaced by a spare CD from the pool, in a real emulation.

Real processes (base station, CDs, SD processes, the spare CD's companion started mid-run
from its drone file), SITL vehicles drained by the energy model, one shared SQLite store and
the failover's ownership move: the spare ends owning the old CD's open requests, the old CD
flies home and leaves the fleet, the SDs send to the spare, nothing is lost and no loss is
declared.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from companion.store import open_store
from companion.store.base import RequestStatus
from sitl.emulate.run import EmulateConfig, run_emulation

OPEN = (RequestStatus.PENDING, RequestStatus.ACTIVE)


@pytest.mark.slow
def test_a_low_cd_hands_its_requests_to_a_spare_cd(tmp_path: Path) -> None:
    out = tmp_path / "em"
    cfg = EmulateConfig(
        fire="paradise",
        at="07:45",
        fleet="3+4",
        duration_s=900.0,
        max_time_s=960.0,
        speedup=40.0,
        ignore_energy=True,
        out=str(out),
        cd_spares=1,
        # cd1 (a heartbeat server, hovering 8 km out) drops to 60 %: ~990 s of hover to its
        # reserve, less than a spare's lead (800 s of transit + the margin), so the watch
        # decides at once; the autopilot's own low-battery RTL (22 %) comes after the run.
        faults=["drain:cd1@10=60"],
    )
    report = run_emulation(cfg)
    ho = report["handoffs"]
    assert not ho["errors"], ho
    (h,) = ho["cds"]
    assert (h["old"], h["spare"]) == ("cd1", "cd3"), ho
    assert h["requests_moved"] > 0 and h["lost"] == 0, ho
    assert h["old_sent_home_at_s"] is not None, ho
    kinds = [(e["event"], e["drone"]) for e in ho["events"]]
    assert ("spare_on_station", "cd3") in kinds and ("home", "cd1") in kinds
    # The spare owns what moved (under a higher epoch); the old CD owns nothing open.
    store = open_store(f"sqlite:{out / 'store' / 'fleet.sqlite'}")
    try:
        rows = store.list()
    finally:
        store.close()
    assert sum(r.c_id_p == "cd3" for r in rows) >= h["requests_moved"]
    assert not [r.r_id for r in rows if r.c_id_p == "cd1" and r.status in OPEN]
    # The spare is on its way to cd1's hover point (8 km from the pad); cd1 was sent home by
    # the base station and left the fleet, not lost.
    assert h["spare_from_hover_m"] is not None and h["spare_from_hover_m"] < 4000.0, h
    # The SDs learnt the spare in cd1's place and sent it requests of their own.
    coords = json.loads((out / "status" / "coordinators-sdp0.json").read_text())
    assert {c["c_id"] for c in coords} == {"cd0", "cd2", "cd3"}
    st3 = json.loads((out / "status" / "cd3.json").read_text())
    assert st3["received"] > 0, st3
    # It joined the heartbeat view; cd1 left it.
    for c in ("cd0", "cd2", "cd3"):
        st = json.loads((out / "status" / f"{c}.json").read_text())
        assert st["fleet_view"] == ["cd0", "cd2", "cd3"], (c, st["fleet_view"], st["fleet_errors"])
    st1 = json.loads((out / "status" / "cd1.json").read_text())
    assert st1["left_fleet"] is not None, st1
    assert (
        "mode RTL" in st1["left_fleet"]["reason"] and "Battery" not in st1["left_fleet"]["reason"]
    )
    assert report["requests"]["lost"] == 0
    fo = report.get("failover", {})
    assert not [p for p in fo.get("replans", []) if "cd1" in p.get("lost", [])], fo
    # The drain fault: no loss detected; what cd1 took after the move went to live CDs.
    (f,) = report["failures"]
    assert f["detected_after_s"] is None and f["lost"] == 0, f
