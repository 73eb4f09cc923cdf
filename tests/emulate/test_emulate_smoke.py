"""A short emulation of the SMALL fleet: real processes, SITL vehicles, gRPC, SQLite; report and figures.

One run serves both tests (its launch is most of its wall time): every drone started from its
own drone file, SD ``sd0`` on a serial pty bridged to its SITL vehicle.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import pytest

from companion.deploy.config import load_config

pytestmark = pytest.mark.slow
SPEEDUP = 5.0


@pytest.fixture(scope="module")
def small_run(tmp_path_factory: pytest.TempPathFactory) -> tuple[dict[str, Any], Path]:
    from sitl.emulate.run import EmulateConfig, run_emulation

    out = tmp_path_factory.mktemp("small") / "em"
    # 07:45: the earliest Paradise perimeter SMALL nearly covers; 40 s of survey needs no battery
    # check. 5x, not 20x: the SITL cancels an upload stalled 8 fleet s, 0.4 s of wall time at 20x,
    # less than a busy shared host's stalls (the serial SD's upload goes through a pty).
    report = run_emulation(
        EmulateConfig(
            fire="paradise",
            at="07:45",
            fleet="small",
            duration_s=40.0,
            max_time_s=100.0,  # fleet s from launch: the survey's 40 s, its climb, and slack
            speedup=SPEEDUP,
            ignore_energy=True,
            serial_sd=1,
            out=str(out),
        )
    )
    return report, out


def test_a_short_small_fleet_emulation_reports_every_request(
    small_run: tuple[dict[str, Any], Path],
) -> None:
    report, out = small_run
    on_disk = json.loads((out / "report.json").read_text())
    assert on_disk["requests"] == report["requests"]
    req = report["requests"]
    # 10 SDs x one frame per 2 s x 40 s at p(person) 0.8 -> 0.74: around 150 requests.
    assert report["sd"]["frames"] >= 10 * 15
    assert req["total"] > 20
    assert req["lost"] == 0
    assert req["pending"] + req["active"] + req["processed"] == req["total"]
    assert req["pending"] == req["no_route"]
    lat = report["latency_ms"]
    for k in ("end_to_end", "route", "pending_wait", "active_wait", "store_write"):
        assert lat[k]["n"] == req["total"], k
        assert 0.0 <= lat[k]["p50"] <= lat[k]["p99"] <= lat[k]["max"]
    assert lat["end_to_end"]["p50"] >= lat["route"]["p50"]
    # The base station's coordinator (fallback routing when no CD answers) reports too.
    assert set(report["per_cd"]) == {"cd0", "cd1", "cd2", "bs"}
    det = report["detections"]
    assert det["made"] == det["acknowledged"] + det["in_outboxes"] and det["lost"] == 0
    assert sum(c["requests"] for c in report["per_cd"].values()) == req["total"]
    assert report["detector"]["names"] == ["label-replay"]
    assert report["config"]["fleet"] == "small" and report["config"]["speedup"] == SPEEDUP
    # outcomes: the fleet's (from the store) and the two baselines replayed on the same people
    oc = report["outcomes"]
    assert set(oc["policies"]) == {"aeroresq", "paper", "no_drones"}
    for o in oc["policies"].values():
        assert o["evacuees"] == oc["evacuees"]
        assert o["reached"] + o["overtaken"] + o["en_route"] + o["no_route"] == o["evacuees"]
    live = oc["policies"]["aeroresq"]
    assert live["evacuees"] == req["total"] and live["reached"] == req["processed"]
    for fig in ("fig_latency.png", "fig_store.png", "fig_map.png"):
        assert (out / fig).stat().st_size > 10_000


def test_a_small_fleet_runs_from_drone_files_with_one_sd_on_serial(
    small_run: tuple[dict[str, Any], Path],
) -> None:
    report, out = small_run
    files = sorted((out / "drones").glob("*.toml"))
    assert [f.stem for f in files] == sorted(
        [f"cd{i}" for i in range(3)] + [f"sd{i}" for i in range(10)]
    )
    cfgs = {f.stem: load_config(f) for f in files}  # every file the emulation wrote is valid
    assert cfgs["sd0"].mavlink is not None
    assert cfgs["sd0"].mavlink.url == f"serial:{out / 'status' / 'tty-sd0'}:921600"
    assert all(cfgs[f"sd{i}"].mavlink.url.startswith("tcp:") for i in range(1, 10))  # type: ignore[union-attr]
    assert (
        cfgs["cd0"].role == "cd"
        and cfgs["cd0"].store_uri == f"sqlite:{out / 'store' / 'cd0.sqlite'}"
    )
    # The processes were started from those files, nothing else.
    for log in ("cd0", "sdp0"):
        assert (out / "logs" / f"{log}.log").exists()
    stats = json.loads((out / "status" / "sdp0.stats.json").read_text())
    # The serial SD flew its mission and surveyed like the others (20 frames in 40 s).
    assert stats["sd0"]["frames"] >= 10 and stats["sd0"]["no_fix"] == 0
    assert report["requests"]["lost"] == 0 and report["requests"]["total"] > 10
