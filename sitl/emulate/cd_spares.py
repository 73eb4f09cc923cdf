"""The spare pool's CDs in the emulation (``--cd-spares``): the spare CD's process, its place in
the SDs' coordinators files, and the ``handoffs.cds`` summary (see :mod:`sitl.emulate.spares`)."""

from __future__ import annotations

import json
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

from groundstation.replan.battery import Role
from sitl.emulate.drone_files import run_args
from sitl.emulate.launch import cd_drone_file
from sitl.emulate.procs import cli_args, wait_file

LatLon = tuple[float, float]


def start_cd_process(
    emu: Any, prep: Any, fleet: Any, *, cd: str, hover: LatLon, vehicle: int
) -> str:
    """Start spare CD ``cd``'s companion process from its drone file, as the planned CDs'
    (:func:`sitl.emulate.launch.start_cds`), on SITL vehicle ``vehicle``; it takes off from
    the pad and flies to ``hover``. Returns its Coordinator address once it serves."""
    fr = emu.wiring.fault_run
    peers = emu.wiring.fleet_file(emu.out, cd)
    # The fleet as it is (the CDs serving now, itself, the SDs, the witness), as a joiner:
    # it waits for the client's beat (the others add it once it serves: join_fleet_files).
    cds = {
        str(c["c_id"]): str(c["target"])
        for c in json.loads((emu.out / "coordinators.json").read_text())
    }
    fr.write_fleet_file(peers, cd=cd, cds={**cds, cd: "127.0.0.1:0"}, sds=dict(fr.sink.targets))
    view = json.loads(peers.read_text())
    peers.write_text(json.dumps({**view, "joining": True}))
    cd_file = cd_drone_file(
        emu,
        prep,
        cd=cd,
        mavlink_url=emu.sitl.vehicles[vehicle].url,
        system_id=vehicle + 1,
        hover=hover,
        bs_target=fleet.bs_target,
    )
    proc = emu.spawn(cd, cli_args(*run_args([cd_file])))
    port = wait_file(emu.out / "status" / f"{cd}.port", [proc], 180).strip()
    return f"127.0.0.1:{port}"


def swap_coordinator(
    *, out: Path, old: str, new: str, target: str, route: Callable[[str, str, str], str]
) -> list[Path]:
    """CD ``new`` takes ``old``'s place (its hover point) in every SD process's coordinators
    file, routed from each (``route(src, dst, target)``); the SD processes follow the rewrite
    (``companion.sd.runtime.CoordinatorsFollower``) and send to ``new`` from then on."""
    done = []
    for path in [out / "coordinators.json", *sorted((out / "status").glob("coordinators-*.json"))]:
        if not path.exists():
            continue
        src = path.stem.removeprefix("coordinators-")
        peers = json.loads(path.read_text())
        at = next((c for c in peers if c["c_id"] == old), None)
        if at is None:
            continue
        dst = route(src, new, target) if path.name != "coordinators.json" else target
        peers = [c for c in peers if c["c_id"] not in (old, new)]
        peers.append({**at, "c_id": new, "target": dst})
        tmp = path.with_suffix(".tmp")
        tmp.write_text(json.dumps(peers))
        tmp.replace(path)
        done.append(path)
    return done


def cd_handoffs(events: Sequence[Mapping[str, Any]]) -> list[dict[str, Any]]:
    """One entry per CD handoff of ``events``: who replaced whom, when it was decided
    (fleet s), how many open requests moved and how long from the decision to the move
    (the spare's process start included), and when the old CD was sent home."""
    out = []
    for e in events:
        if e["event"] != "handoff" or e.get("role") != Role.CD.value:
            continue
        old, spare = e["drone"], e["spare"]
        on = next(
            (x for x in events if x["event"] == "spare_on_station" and x.get("replaces") == old),
            None,
        )
        home = next((x for x in events if x["event"] == "home" and x["drone"] == old), None)
        out.append(
            {
                "old": old,
                "spare": spare,
                "decided_at_s": e["t_s"],
                "requests_moved": None if on is None else on["requests_moved"],
                "lost": None if on is None else on["lost"],
                "moved_after_s": None if on is None else round(on["t_s"] - e["t_s"], 1),
                "move_ms": None if on is None else on.get("move_ms"),
                "old_sent_home_at_s": None if home is None else home["t_s"],
            }
        )
    return out
