"""Outcomes of an emulation (``report.json``'s ``outcomes``), with the baselines on the same people.

``aeroresq`` is what the emulated fleet did, read from the store's final state:
PROCESSED = reached (time to safety = t_f − t_d), ACTIVE = en route, or overtaken
when the last known position λ_f lies in the fire version in force at the end
(the emulation does not log every position, so a person who passed through the
fire and came out is not caught here; the bench checks every step), PENDING
(no route) = no_route, or overtaken likewise at λ_d.

``paper`` and ``no_drones`` replay the same requests (found at t_d, at λ_d, same
mode drawn from the rID) through :mod:`sitl.evacuate.sim` over the same fleet
time; ``replay_aeroresq`` is the same replay of the fleet's policy, a check on
how far the coordinator-level replay stands from the emulation.
"""

from __future__ import annotations

import json
from collections.abc import Iterable
from pathlib import Path
from typing import Any

from companion.escape import load_groundmap, load_safe_zones
from companion.escape.blocked import FireCheck
from companion.escape.modes import request_mode
from missions.errors import AeroResQError
from missions.fires import fire_versions, safe_zones_path
from missions.perimeter import Perimeter
from sitl.evacuate.outcomes import Outcome, summarize
from sitl.evacuate.population import Evacuee
from sitl.evacuate.sim import SimConfig, simulate


def _timeline(cfg: dict[str, Any], start: Perimeter) -> tuple[list[Perimeter], list[float]]:
    """The versions from ``start`` on (one when the fire did not move), seconds after ``start``."""
    if not (cfg.get("extra") or {}).get("timeline") or start.time_utc is None:
        return [start], [0.0]
    vs = [v for v in fire_versions(str(cfg.get("fire", "paradise"))) if v.time_utc]
    vs = [v for v in vs if v.time_utc is not None and v.time_utc >= start.time_utc] or [start]
    t0 = vs[0].time_utc
    assert t0 is not None
    return vs, [((v.time_utc or t0) - t0).total_seconds() for v in vs]


def emulation_outcomes(
    requests: Iterable[Any],
    *,
    cfg: dict[str, Any],
    perimeter: Perimeter,
    baselines: bool = True,
    out_dir: Path | None = None,
) -> dict[str, Any]:
    """The ``outcomes`` section: ``{"policies": {...}, "evacuees": N, ...}`` (the bench's shape).

    With ``out_dir``, every evacuee's live outcome (mode, found, routes, end) goes to
    ``out_dir/outcomes.json``.
    """
    reqs = list(requests)
    share = float(cfg.get("car_share", 0.0))
    t0_wall = (cfg.get("extra") or {}).get("t0_wall_s")
    if t0_wall is None:
        t0_wall = min((r.t_d_s for r in reqs), default=0.0)
    versions, version_s = _timeline(cfg, perimeter)
    kinds = _zone_kinds(str(cfg.get("fire", "paradise")))
    t_end = max(
        [(r.t_f_s or r.t_d_s) - t0_wall for r in reqs] + [float(cfg.get("duration_s", 0.0))]
    )
    k_end = max(i for i, s in enumerate(version_s) if s <= max(t_end, 0.0))
    check = FireCheck(versions[k_end], margin_m=0.0)
    live: list[Outcome] = []
    for r in reqs:
        mode = request_mode(r.r_id, car_share=share)
        o = Outcome(r.r_id, mode, r.t_d_s - t0_wall, (float(r.lambda_d[0]), float(r.lambda_d[1])))
        st = r.status.value
        o.zone_id = r.safe_zone_id
        o.kind = kinds.get(r.safe_zone_id or "")
        if r.lambda_esc:
            o.routes.append({"zone_id": r.safe_zone_id, "length_m": round(r.len_m, 1)})
            o.routes.extend({"rerouted": True} for _ in range(int(r.reroutes)))
        here = r.lambda_f if r.lambda_f is not None else r.lambda_d
        if st == "PROCESSED":
            o.state, o.end_s, o.end_at = "reached", (r.t_f_s or r.t_d_s) - t0_wall, here
        elif check.blocked([tuple(here)]):
            o.state, o.end_s, o.end_at = "overtaken", t_end, here
        else:
            o.state = "en_route" if st == "ACTIVE" else "no_route"
            o.end_at = here
        live.append(o)
    out: dict[str, Any] = {
        "evacuees": len(live),
        "car_share": share,
        "policies": {"aeroresq": summarize(live)},
        "timeline": [v.version_id for v in versions],
        "fleet_s": round(t_end, 1),
        "overtaken_rule": "aeroresq: last known position inside the version in force at the end; "
        "baselines: every 15 s step (sitl.evacuate.sim)",
    }
    out["sources"] = {"aeroresq": "the emulated fleet (store final state)"}
    if out_dir is not None:
        p = Path(out_dir) / "outcomes.json"
        p.write_text(json.dumps({"evacuees": [o.to_json() for o in live]}))
        out["evacuees_file"] = str(p)
    if baselines and reqs:
        rep = _replays(
            reqs,
            cfg=cfg,
            versions=versions,
            version_s=version_s,
            t0=t0_wall,
            end=t_end,
            share=share,
        )
        out["policies"].update(rep["replayed"])
        out["sources"].update(
            {k: "coordinator-level replay (sitl.evacuate.sim)" for k in rep["replayed"]}
        )
        out["replay_aeroresq"] = rep["replay_aeroresq"]
    return out


def _zone_kinds(fire: str) -> dict[str, str]:
    try:
        return {z.id: z.kind for z in load_safe_zones(safe_zones_path(fire))}
    except AeroResQError:
        return {}


def _replays(
    reqs: list[Any],
    *,
    cfg: dict[str, Any],
    versions: list[Perimeter],
    version_s: list[float],
    t0: float,
    end: float,
    share: float,
) -> dict[str, Any]:
    # deferred: loads networkx only when needed
    from groundstation.groundmap.cache import ensure_groundmap

    fire = str(cfg.get("fire", "paradise"))
    gm = load_groundmap(ensure_groundmap(fire, progress=False)).warm()
    zones = load_safe_zones(safe_zones_path(fire))
    evs = [
        Evacuee(
            r.r_id,
            float(r.lambda_d[0]),
            float(r.lambda_d[1]),
            request_mode(r.r_id, car_share=share),
            max(0.0, r.t_d_s - t0),
        )
        for r in reqs
    ]
    sim_cfg = SimConfig(end_s=max(end, 60.0), buffer_m=0.0)
    got = {
        name: summarize(
            simulate(
                name,
                evs,
                groundmap=gm,
                zones=zones,
                versions=versions,
                version_s=version_s,
                cfg=sim_cfg,
            )
        )
        for name in ("paper", "no_drones", "aeroresq")
    }
    return {
        "replayed": {"paper": got["paper"], "no_drones": got["no_drones"]},
        "replay_aeroresq": got["aeroresq"],
    }
