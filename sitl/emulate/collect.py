"""The emulation's last phase: build report.json from the stores, events and status files."""

from __future__ import annotations

import json
from dataclasses import asdict
from typing import TYPE_CHECKING, Any

from sitl.emulate.outbox_report import detections
from sitl.emulate.prepare import Prepared
from sitl.emulate.report import build_report

if TYPE_CHECKING:
    from sitl.emulate.run import Emulation


def collect_report(emu: Emulation, prep: Prepared, *, wall_s: float) -> dict[str, Any]:
    """Write ``emu.out``/report.json (and the fault run's sections and maps); returns it."""
    cfg = emu.cfg
    cd_ids = emu.cd_ids(prep)  # a spare CD started mid-run owns requests too
    if cfg.extra.get("bs_fallback", True):
        cd_ids.append("bs")  # the base station's coordinator owns requests too
    store_uris = {cd: emu.store_uri(cd) for cd in cd_ids}
    report = build_report(
        out=emu.out,
        cfg={**asdict(cfg), "iotdb_database": emu.iotdb_database},
        cd_ids=cd_ids,
        sd_ids=prep.sd_ids,
        store_uris=store_uris,
        plan=prep.plan,
        perimeter=prep.perimeter,
        wall_s=wall_s,
    )
    report["detections"] = detections(emu.out, report)
    if emu.drain is not None:
        report["drain"] = emu.drain
    if emu.timeline is not None:
        report["moving_fire"] = emu.timeline.summary()
    if emu.spare_run is not None:
        report["handoffs"] = emu.spare_run.summary()
    (emu.out / "report.json").write_text(json.dumps(report, indent=1))
    return emu.wiring.report(report, out=emu.out, cd_ids=cd_ids, store_uris=store_uris)
