"""How the emulated fleet's processes reach each other: directly, or through the fault run.

:class:`DirectWiring` is a run without ``--fault`` / ``--scenario``: the base station is its
own process, every peer dials every other directly, and nothing is scheduled.
:class:`~sitl.emulate.fault_wiring.FaultWiring` hands each of these steps to :class:`~sitl.emulate.fault_run.FaultRun`
(the base station in the launcher, per-drone fleet files, cut-fabric routes, the faults);
it lives in :mod:`sitl.emulate.fault_wiring`, loaded only when a run has faults.
The launcher calls the same hooks either way.
"""

from __future__ import annotations

import json
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

from missions.clock import Clock
from sitl.emulate.prepare import Prepared
from sitl.fault_spec import parse_faults

if TYPE_CHECKING:
    from sitl.emulate.fault_run import FaultRun
    from sitl.emulate.launch import LaunchedFleet
    from sitl.emulate.run import EmulateConfig, Emulation


def bs_tls(certs: Path | None) -> Any:
    """The base station's mTLS credentials (None without ``--mtls``)."""
    # deferred: loads cryptography, grpc only when needed
    from missions.proto.rpc import FleetTLS

    return FleetTLS.load(certs, "bs") if certs else None


class DirectWiring:
    """No faults: direct addresses, one fleet file, the base station in its own process."""

    fault_run: FaultRun | None = None

    @property
    def killed(self) -> set[str]:
        """Drones whose process is gone for good (none without faults)."""
        return set()

    def sd_groups(self, sd_ids: Sequence[str], *, per_process: int) -> list[list[str]]:
        """SD ids per companion process, ``per_process`` at a time."""
        return [list(sd_ids[i : i + per_process]) for i in range(0, len(sd_ids), per_process)]

    def start_base_station(self, *, spawn: Callable[[], str], log_path: Path, fallback: Any) -> str:
        """The base station's host:port: ``spawn`` starts its process and waits for its port."""
        return spawn()

    def route(self, src: str, dst: str, target: str) -> str:
        """The address ``src`` dials for ``dst``."""
        return target

    def fleet_file(self, out: Path, cd: str) -> Path:
        """The fleet file CD ``cd`` reads its peers from."""
        return out / "fleet.json"

    def coordinators_file(
        self, out: Path, *, name: str, src: str, coordinators: list[dict[str, Any]]
    ) -> Path:
        """The coordinators file SD process ``name`` (dialing as ``src``) reads."""
        return out / "coordinators.json"

    def write_fleet(
        self, out: Path, fleet: dict[str, Any], *, cd_ids: Sequence[str], witness: bool
    ) -> None:
        """Publish ``fleet`` (CDs, SDs, witness) to the CDs and the base station."""
        (out / "fleet.json").write_text(json.dumps(fleet))

    def start(self, emu: Emulation, prep: Prepared, fleet: LaunchedFleet, *, t0_s: float) -> None:
        """Schedule the faults from ``t0_s`` (fleet clock): nothing to schedule."""

    def done(self) -> bool:
        """Whether every scheduled fault has fired and recovered."""
        return True

    def stop(self) -> None:
        """Stop what :meth:`start` began."""

    def report(
        self,
        report: dict[str, Any],
        *,
        out: Path,
        cd_ids: list[str],
        store_uris: Mapping[str, str],
    ) -> dict[str, Any]:
        """``report`` with the fault run's sections added (none without faults)."""
        return report


def wiring_for(cfg: EmulateConfig, prep: Prepared, *, out: Path, clock: Clock) -> DirectWiring:
    """The wiring of a run of ``cfg``: a ``FaultWiring`` when it has faults."""
    # the spare pool needs the in-process base station too
    if not cfg.faults and not cfg.spares and not cfg.cd_spares:
        return DirectWiring()
    # deferred: the fault machinery (cut fabric, responder) loads only with faults, and
    # fault_wiring imports this module (a cycle at the top)
    from sitl.emulate.fault_run import FaultRun
    from sitl.emulate.fault_wiring import FaultWiring

    return FaultWiring(
        FaultRun(
            faults=parse_faults(cfg.faults),
            out=out,
            clock=clock,
            perimeter=prep.perimeter,
            seed=cfg.seed,
            heartbeat_interval_s=cfg.heartbeat_interval_s,
            tls=bs_tls(prep.certs),
        )
    )
