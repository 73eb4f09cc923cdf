"""``aeroresq emulate`` options: a ``--scenario`` brings its fleet, fire and duration; the end-of-run drain."""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any

import pytest

from missions.fires import resolve_perimeter
from sitl.emulate.bench import register as register_bench
from sitl.emulate.cli import config_from_args
from sitl.emulate.cli import register as register_emulate
from sitl.emulate.monitor import drain
from sitl.emulate.run import EmulateConfig, Emulation
from sitl.scenarios.faults import PRESETS


def parse(argv: list[str], *, bench: bool = False) -> argparse.Namespace:
    ap = argparse.ArgumentParser()
    sub = ap.add_subparsers()
    (register_bench if bench else register_emulate)(sub)
    return ap.parse_args(["emulate", *argv])


@pytest.mark.parametrize("name", sorted(PRESETS))
def test_a_scenario_alone_runs_on_its_own_fleet_fire_and_duration(name: str) -> None:
    p = PRESETS[name]
    cfg = config_from_args(parse(["--scenario", name, "--out", "x"]))
    assert (cfg.fleet, cfg.fire, cfg.duration_s) == (p.fleet, p.fire, p.duration_s)
    assert cfg.faults == [str(f) for f in p.parsed()]
    # The perimeter version must be one the fire has (palisades has no 08:30).
    assert resolve_perimeter(fire=cfg.fire, perimeter_path=None, at=cfg.at).fire.lower() == p.fire
    # Every drone the preset names exists in that fleet.
    n_cd, n_sd = cfg.fleet_size()
    fleet = {f"cd{i}" for i in range(n_cd)} | {f"sd{i}" for i in range(n_sd)}
    assert {f.target for f in p.parsed() if f.target[:2] in ("cd", "sd")} <= fleet


def test_what_the_user_typed_wins_over_the_scenario() -> None:
    cfg = config_from_args(
        parse(
            [
                "--scenario",
                "A",
                "--fleet",
                "small",
                "--fire",
                "paradise",
                "--duration",
                "300",
                "--out",
                "x",
            ]
        )
    )
    assert (cfg.fleet, cfg.fire, cfg.at, cfg.duration_s) == ("small", "paradise", "08:30", 300.0)
    cfg = config_from_args(parse(["--scenario", "A", "--duration", "300", "--out", "x"]))
    assert (cfg.fleet, cfg.fire, cfg.duration_s) == ("large", "palisades", 300.0)


def test_without_a_scenario_the_cli_adds_no_defaults_of_its_own() -> None:
    """The CLI's defaults are EmulateConfig's: one source, so they cannot drift apart."""
    cfg = config_from_args(parse(["--out", "x"]))
    base = EmulateConfig(out="x")
    for name in ("fleet", "fire", "duration_s", "speedup", "store", "detector", "faults"):
        assert getattr(cfg, name) == getattr(base, name), name
    # The fire moves by default: planned on the timeline's first version, versions pushed after.
    assert cfg.extra.get("timeline") is True and cfg.at != "08:30" and 0 < cfg.car_share < 1
    # --static-fire (or a typed --at) keeps the paper's frozen 08:30 perimeter.
    cfg = config_from_args(parse(["--static-fire", "--mode-share", "car=0.5", "--out", "x"]))
    assert (cfg.at, cfg.extra.get("timeline"), cfg.car_share) == ("08:30", None, 0.5)
    cfg = config_from_args(parse(["--at", "09:00", "--out", "x"]))
    assert (cfg.at, cfg.extra.get("timeline")) == ("09:00", None)
    # The bench runs the P preset's LARGE fleet unless told otherwise, and a scenario still wins.
    cfg = config_from_args(parse(["--scenario", "P", "--out", "x"], bench=True))
    p = PRESETS["P"]
    assert (cfg.fleet, cfg.fire, cfg.duration_s) == (p.fleet, p.fire, p.duration_s)


class Fleet:
    """Two live CD processes (they only sleep) whose status files a thread rewrites, as CDs do each second."""

    def __init__(
        self, out: Path, buffered: dict[str, int], extra: dict[str, dict[str, Any]] | None = None
    ) -> None:
        self.emu = Emulation(EmulateConfig(out=str(out)))
        (out / "status").mkdir(parents=True)
        self.buffered = dict(buffered)
        self.extra = extra or {}
        for c in buffered:
            self.emu.procs[c] = subprocess.Popen(
                [sys.executable, "-c", "import time; time.sleep(60)"]
            )
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._write, daemon=True)
        self._thread.start()

    def _write(self) -> None:
        while not self._stop.is_set():
            for c, n in list(self.buffered.items()):
                st: dict[str, Any] = {
                    "c_id": c,
                    "t_wall_s": time.time(),
                    "buffered": n,
                    "pending_q": 0,
                    "active_q": 0,
                    "idle": True,
                    **self.extra.get(c, {}),
                }
                p = self.emu.out / "status" / f"{c}.json"
                p.with_suffix(".tmp").write_text(json.dumps(st))
                p.with_suffix(".tmp").replace(p)
            self._stop.wait(0.2)

    def close(self) -> None:
        self._stop.set()
        self._thread.join(2)
        for p in self.emu.procs.values():
            p.kill()
            p.wait(5)


def test_the_drain_waits_for_buffered_writes_then_reports_its_time(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    fleet = Fleet(tmp_path / "em", {"cd0": 0, "cd1": 7})
    try:
        threading.Timer(1.5, lambda: fleet.buffered.update(cd1=0)).start()  # the store came back
        d = drain(fleet.emu, ["cd0", "cd1"], timeout_s=20.0)
    finally:
        fleet.close()
    assert d["complete"] and d["buffered_left"] == 0 and 1.5 <= d["wall_s"] < 20.0
    assert d["cds"] == ["cd0", "cd1"]
    assert "buffered 7" in capsys.readouterr().err  # the progress line


def test_the_drain_gives_up_after_its_bound_and_says_what_is_left(tmp_path: Path) -> None:
    fleet = Fleet(tmp_path / "em", {"cd0": 3, "cd1": 0})
    try:
        d = drain(fleet.emu, ["cd0", "cd1"], timeout_s=1.0)
    finally:
        fleet.close()
    assert not d["complete"] and d["buffered_left"] == 3 and d["by_cd"]["cd0"]["buffered"] == 3
    assert 1.0 <= d["wall_s"] < 5.0


def test_the_drain_does_not_wait_on_the_queue_of_an_evicted_cd(tmp_path: Path) -> None:
    # A healed, evicted CD whose queued requests were moved: the store refuses its writes for them.
    fleet = Fleet(
        tmp_path / "em",
        {"cd0": 0, "cd1": 0},
        extra={"cd1": {"fleet_role": "evicted", "active_q": 4, "idle": False}},
    )
    try:
        d = drain(fleet.emu, ["cd0", "cd1"], timeout_s=10.0)
    finally:
        fleet.close()
    assert d["complete"] and d["wall_s"] < 10.0
    assert d["evicted_queued"] == 4 and d["queued_left"] == 0 and d["by_cd"]["cd1"]["evicted"]


def test_a_relative_out_folder_is_made_absolute_for_the_drone_files(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Drone files resolve relative paths against their own folder (as on a Jetson), so the
    README's ``--out out/emulate`` must reach them absolute: a CD wrote its port file under
    OUT/drones/out/emulate/ and the launcher waited for it in vain."""
    monkeypatch.chdir(tmp_path)
    emu = Emulation(EmulateConfig(out="out/emulate"))
    assert emu.out.is_absolute() and emu.out == tmp_path / "out" / "emulate"
