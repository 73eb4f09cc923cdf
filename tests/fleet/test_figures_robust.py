"""The fault report's maps: awkward inputs still draw, and a figure that fails is skipped
and named instead of taking the rest of the report with it.

The LARGE run's "Invalid bounding box" (docs/datastore.md) was the lock's ``timeout``
SIGTERM arriving during a draw: ``run_emulation`` raises KeyboardInterrupt for it, and an
exception inside matplotlib's C++ conversion of the clip box comes out as that ValueError.
``test_an_interrupted_draw_...`` reproduces it exactly (the interrupt raised inside the
conversion, where the signal landed) and checks the next figure is still drawn.
"""

from __future__ import annotations

import math
import traceback
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import matplotlib.transforms as mtransforms
import pytest

from groundstation.replan.sd_loss import SdReplan
from missions.fires import load_fire
from sitl.emulate.fault_report import _figures
from sitl.scenarios.plots import plot_repartition_map

A = [(39.76, -121.62), (39.77, -121.61), (39.75, -121.60)]
NAN = (math.nan, math.nan)
AWKWARD: dict[str, dict[str, Any]] = {
    "nothing at all": {"before": {}, "after": {}, "lost": []},
    "empty parts": {"before": {"sd0": []}, "after": {"sd1": []}, "lost": ["sd0"]},
    "one point": {"before": {"sd0": [A[0]]}, "after": {"sd1": [A[0]]}, "lost": ["sd0"]},
    "identical points": {"before": {"sd0": [A[0]] * 5}, "after": {"sd1": [A[0]] * 5}, "lost": []},
    "all NaN": {"before": {"sd0": [NAN]}, "after": {"sd1": [NAN, NAN]}, "lost": ["sd0"]},
    "some infinite": {"before": {"sd0": [*A, (math.inf, 0.0)]}, "after": {"sd1": A}, "lost": []},
    "lost SD with no waypoints": {
        "before": {"sd0": [], "sd1": A},
        "after": {"sd1": A},
        "lost": ["sd0"],
        "positions": {"sd0": A[0], "sd1": NAN},
    },
    "huge extent": {"before": {"sd0": [(0.0, 0.0), *A]}, "after": {"sd1": A}, "lost": ["sd0"]},
}


@pytest.mark.parametrize("case", sorted(AWKWARD))
def test_the_repartition_map_draws_awkward_inputs(case: str, tmp_path: Path) -> None:
    out = plot_repartition_map(path=tmp_path / "map.png", **AWKWARD[case])
    assert out.stat().st_size > 1000


def _replan(lost: list[str]) -> SdReplan:
    return SdReplan(
        lost=lost, parts={"sd1": A}, before={"sd0": A, "sd1": A}, missions={}, uploaded=["sd1"]
    )


def test_an_interrupted_draw_skips_that_figure_names_it_and_draws_the_next(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    real_array = mtransforms.BboxBase.__array__
    fired: list[bool] = []

    def interrupted(self: Any, *a: Any, **k: Any) -> Any:
        # the SIGTERM handler's KeyboardInterrupt, once, while a line reads its clip box
        if not fired and any(f.filename.endswith("lines.py") for f in traceback.extract_stack()):
            fired.append(True)
            raise KeyboardInterrupt("signal 15")
        return real_array(self, *a, **k)

    monkeypatch.setattr(mtransforms.BboxBase, "__array__", interrupted)
    run = SimpleNamespace(
        responder=SimpleNamespace(results=[_replan(["sd0"]), _replan(["sd2"])]),
        perimeter=load_fire("paradise", at="08:30"),
    )
    paths, skipped = _figures(run, tmp_path)  # type: ignore[arg-type]
    assert fired
    assert len(skipped) == 1 and skipped[0].startswith("fig_repartition_1_sd0.png: ValueError")
    assert "Invalid bounding box" in skipped[0]  # what the LARGE run's log showed
    assert paths == [str(tmp_path / "fig_repartition_2_sd2.png")]
    assert Path(paths[0]).stat().st_size > 1000
