"""The wiring of a run with ``--fault`` / ``--scenario``: every hook through :class:`FaultRun`."""

from __future__ import annotations

import json
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

from sitl.emulate.fault_report import failure_report
from sitl.emulate.fault_run import FaultRun, drones_targeted, sd_groups
from sitl.emulate.prepare import Prepared
from sitl.emulate.wiring import DirectWiring

if TYPE_CHECKING:
    from collections.abc import Callable

    from sitl.emulate.launch import LaunchedFleet
    from sitl.emulate.run import Emulation


class FaultWiring(DirectWiring):
    """``--fault`` / ``--scenario``: every hook goes through :class:`FaultRun`."""

    def __init__(self, run: FaultRun) -> None:
        self.fault_run = run
        self.run = run

    @property
    def killed(self) -> set[str]:
        return self.run.killed

    def sd_groups(self, sd_ids: Sequence[str], *, per_process: int) -> list[list[str]]:
        # Each SD a fault targets gets a process of its own, so kill -9 kills that drone only.
        return sd_groups(sd_ids, per_process=per_process, isolate=drones_targeted(self.run.faults))

    def start_base_station(self, *, spawn: Callable[[], str], log_path: Path, fallback: Any) -> str:
        # The base station in this process: its loss responder replans.
        return self.run.start_base_station(log_path=log_path, fallback=fallback)

    def route(self, src: str, dst: str, target: str) -> str:
        return self.run.route(src, dst, target)

    def fleet_file(self, out: Path, cd: str) -> Path:
        return out / "status" / f"fleet-{cd}.json"

    def coordinators_file(
        self, out: Path, *, name: str, src: str, coordinators: list[dict[str, Any]]
    ) -> Path:
        # Each SD process dials the CDs through its own routes.
        path = out / "status" / f"coordinators-{name}.json"
        routed = [
            {**c, "target": self.run.route(src, str(c["c_id"]), str(c["target"]))}
            for c in coordinators
        ]
        path.write_text(json.dumps(routed))
        return path

    def write_fleet(
        self, out: Path, fleet: dict[str, Any], *, cd_ids: Sequence[str], witness: bool
    ) -> None:
        for cd in cd_ids:
            self.run.write_fleet_file(
                self.fleet_file(out, cd), cd=cd, cds=fleet["cds"], sds=fleet["sds"]
            )
        if witness:
            # The base station's own view, through the same cuts as the CDs'.
            self.run.write_fleet_file(
                out / "fleet.json", cd="bs", cds=fleet["cds"], sds=fleet["sds"]
            )
        else:
            (out / "fleet.json").write_text(json.dumps(fleet))

    def start(self, emu: Emulation, prep: Prepared, fleet: LaunchedFleet, *, t0_s: float) -> None:
        sd_proc = self.run.sd_proc = fleet.sd_process_of()  # spares are added as they start
        self.run.finished = lambda d: (
            d in sd_proc and (emu.sds_stopping or emu.procs[sd_proc[d]].poll() is not None)
        )
        n_sd = len(prep.sd_ids)
        self.run.start(
            plan=prep.plan,
            sd_targets=fleet.sd_targets(),
            kill_process=lambda d: emu.kill9(cd_name=d, sd_proc=sd_proc),
            sitl=emu.sitl,
            vehicle_index={
                **{sd: i for i, sd in enumerate(prep.sd_ids)},
                **{cd: n_sd + i for i, cd in enumerate(prep.cd_ids)},
            },
            cluster=emu.iotdb,
            cd_ids=prep.cd_ids,
            status_dir=emu.out / "status",
            sd_status_files=[emu.out / "status" / f"{p}.json" for p in fleet.sd_procs],
            speed_mps=emu.cfg.sd_speed_mps,
            t0_s=t0_s,
        )

    def done(self) -> bool:
        return self.run.done()

    def stop(self) -> None:
        self.run.stop()

    def report(
        self,
        report: dict[str, Any],
        *,
        out: Path,
        cd_ids: list[str],
        store_uris: Mapping[str, str],
    ) -> dict[str, Any]:
        return failure_report(self.run, report, out=out, cd_ids=cd_ids, store_uris=dict(store_uris))
