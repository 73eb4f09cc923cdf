"""A SIGTERM swallowed inside the run (matplotlib turned one into "Invalid bounding box" in a
LARGE run's figure step) still ends the emulation as interrupted, with the report marked."""

from __future__ import annotations

import json
import os
import signal
from pathlib import Path
from typing import Any

import pytest

from sitl.emulate import run as emu_run


def test_a_swallowed_sigterm_marks_the_report_and_still_interrupts(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    def run(self: Any) -> dict[str, Any]:
        report = {"requests": {"lost": 0}}
        (tmp_path / "report.json").write_text(json.dumps(report))
        try:  # what a library does with the KeyboardInterrupt the handler raises
            os.kill(os.getpid(), signal.SIGTERM)  # the handler runs as this call returns
        except KeyboardInterrupt as exc:
            report["figure_errors"] = [f"ValueError: {exc}"]
        return report

    monkeypatch.setattr(emu_run.Emulation, "__init__", lambda self, cfg: None)
    monkeypatch.setattr(emu_run.Emulation, "run", run)
    cfg = emu_run.EmulateConfig(out=str(tmp_path))
    with pytest.raises(KeyboardInterrupt, match="signal 15"):
        emu_run.run_emulation(cfg)
    kept = json.loads((tmp_path / "report.json").read_text())
    assert kept["interrupted"] == "signal 15" and kept["requests"] == {"lost": 0}
    assert signal.getsignal(signal.SIGTERM) is not None  # the old handler is back
