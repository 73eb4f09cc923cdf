"""The emulation's first phase: check the options, clear the run's scratch, plan the fleet."""

from __future__ import annotations

import json
import shutil
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

from companion.sd import CAMERAS, DETECTORS
from missions.errors import InputError
from missions.fires import resolve_perimeter, safe_zones_path
from missions.perimeter import Perimeter, write_perimeter_geojson

if TYPE_CHECKING:
    from sitl.emulate.plan import FleetPlan
    from sitl.emulate.run import EmulateConfig


@dataclass(frozen=True)
class Prepared:
    """What every later phase reads: the fire, its maps, the drones and their plan."""

    perimeter: Perimeter
    groundmap_path: str
    safe_zones_path: str
    cd_ids: list[str]
    sd_ids: list[str]
    plan: FleetPlan
    certs: Path | None  # the fleet's mTLS certificates (--mtls)


def check_config(cfg: EmulateConfig) -> tuple[int, int]:
    """(CDs, SDs) of ``cfg``; :class:`InputError` names a bad detector, camera or interval."""
    n_cd, n_sd = cfg.fleet_size()
    if cfg.detector not in DETECTORS:
        raise InputError(f"detector {cfg.detector!r}: choose one of {', '.join(DETECTORS)}")
    if cfg.camera not in CAMERAS:
        raise InputError(f"camera {cfg.camera!r}: choose one of {', '.join(CAMERAS)}")
    if cfg.frame_interval_s <= 0:
        raise InputError(f"frame interval {cfg.frame_interval_s} s must be > 0")
    return n_cd, n_sd


def clear_scratch(out: Path) -> None:
    """Empty the run's scratch folders under ``out``."""
    for sub in ("logs", "status", "store", "events"):
        # A run's scratch: a stale port file from an earlier run into the same --out would
        # send the SDs to dead ports, and stale events or rows would enter this report.
        shutil.rmtree(out / sub, ignore_errors=True)
        (out / sub).mkdir(parents=True, exist_ok=True)
    (out / "fleet.json").unlink(missing_ok=True)  # read by every CD once it appears


def prepare(cfg: EmulateConfig, *, out: Path) -> Prepared:
    """Check ``cfg``, clear ``out``'s scratch, write the perimeter and plan, make certificates."""
    # deferred: loads networkx, scipy only when needed
    from groundstation.groundmap import ensure_groundmap

    # deferred: loads scipy only when needed
    from sitl.emulate.plan import plan_emulation

    n_cd, n_sd = check_config(cfg)
    clear_scratch(out)
    perimeter = resolve_perimeter(fire=cfg.fire, perimeter_path=None, at=cfg.at)
    write_perimeter_geojson([perimeter], out / "perimeter.geojson")
    gm_path = ensure_groundmap(cfg.fire)
    zones_path = str(cfg.extra.get("safe_zones") or safe_zones_path(cfg.fire))
    cd_ids = [f"cd{i}" for i in range(n_cd)]
    sd_ids = [f"sd{i}" for i in range(n_sd)]
    plan = plan_emulation(
        perimeter,
        sd_ids=sd_ids,
        cd_ids=cd_ids,
        duration_s=cfg.duration_s,
        speed_mps=cfg.sd_speed_mps,
        seed=cfg.seed,
        check_energy=not cfg.ignore_energy,
    )
    (out / "plan.json").write_text(
        json.dumps(
            {"planner": plan.planner, "cd_hover": plan.cd_hover, "sd_routes": plan.sd_routes}
        )
    )
    certs = None
    if cfg.mtls:
        # deferred: loads cryptography only when needed
        from groundstation.certs import init_fleet

        certs = out / "certs"
        init_fleet(certs, [*cd_ids, *sd_ids, "bs"])
    return Prepared(
        perimeter=perimeter,
        groundmap_path=str(gm_path),
        safe_zones_path=zones_path,
        cd_ids=cd_ids,
        sd_ids=sd_ids,
        plan=plan,
        certs=certs,
    )
