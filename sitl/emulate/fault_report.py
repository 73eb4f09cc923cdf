"""The failure part of an emulation's report: ``failures``, ``failover`` and the replan maps.

:func:`failure_report` reads what a :class:`~sitl.emulate.fault_run.FaultRun` saw (the
faults fired, the detections the base station got, the replans) together with the CDs'
status files, event logs and stores, and adds it to ``report.json``.
"""

from __future__ import annotations

import contextlib
import json
import logging
import statistics
import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

from sitl.emulate.failsafe_report import failsafe_events
from sitl.emulate.report import _events, _open_store, summary

if TYPE_CHECKING:
    from sitl.emulate.fault_run import FaultRun

log = logging.getLogger(__name__)


def _stranded(request: Any, survivors: Sequence[str]) -> bool:
    """A moved request is lost if it is gone, or still open on a drone that is not alive.

    A request its owner finished (PROCESSED) before that owner died keeps the dead owner's id.
    """
    if request is None:
        return True
    return request.status.value in ("ACTIVE", "PENDING") and request.c_id_p not in survivors


def failure_report(
    run: FaultRun,
    report: dict[str, Any],
    *,
    out: Path,
    cd_ids: Sequence[str],
    store_uris: Mapping[str, str],
) -> dict[str, Any]:
    """Add ``failures``, ``failover`` and the maps to ``report`` (and rewrite report.json)."""
    assert run.schedule is not None
    recoveries: list[dict[str, Any]] = []
    for cd in cd_ids:
        with contextlib.suppress(OSError, ValueError):
            st = json.loads((out / "status" / f"{cd}.json").read_text())
            recoveries.extend({**r, "by": cd} for r in st.get("recoveries", []))
    requests: dict[str, Any] = {}
    rows = 0
    for uri in dict.fromkeys(store_uris.values()):
        st = _open_store(uri)
        try:
            for r in st.list():
                rows += 1
                requests.setdefault(r.r_id, r)
        finally:
            st.close()
    processed_by: dict[str, set[str]] = {}
    flown: dict[str, list[float]] = {}  # the survivors' own GUIDED repositions (their event logs)
    stored_at: list[tuple[float, float]] = []  # (wall s, end-to-end ms)
    for cd in cd_ids:
        for ev in _events(out / "events" / f"{cd}.jsonl"):
            if ev.get("kind") == "hover_moved":
                flown[cd] = [float(ev["lat"]), float(ev["lon"])]
            elif ev.get("kind") == "processed":
                processed_by.setdefault(ev["r_id"], set()).add(cd)
            elif ev.get("kind") == "stored" and "end_to_end" in ev.get("latency_ms", {}):
                stored_at.append((float(ev["t_wall_s"]), float(ev["latency_ms"]["end_to_end"])))
    survivors = [c for c in cd_ids if c not in run.killed]
    k = float(getattr(run.clock, "speedup", 1.0)) or 1.0
    moved_all: set[str] = set()
    for f in run.schedule.fired:
        det = run.detections.get(f.drone)
        if det is not None and f.detected_after_s is None:
            f.detected_after_s = max(0.0, det.t_mono_s - f.t_mono_s)
        recs = [r for r in recoveries if r.get("lost_cd") == f.drone]
        if recs:
            # A later client may sweep again (a new term): the moves are the union; the time is the
            # main move's, in host ms (the CDs time it on the fleet clock, ``speedup`` x faster).
            best = max(recs, key=lambda r: int(r.get("reassigned", 0)))
            f.recovered_by = str(best.get("by")) if best.get("by") else None
            moved = set().union(*(set(r.get("r_ids", [])) for r in recs))
            f.reassigned = len(moved) if moved else int(best.get("reassigned", 0))
            f.rebalance_ms = (
                float(best["rebalance_ms"]) / k if best.get("rebalance_ms") is not None else None
            )
            moved_all |= moved
            f.lost = sum(1 for rid in moved if _stranded(requests.get(rid), survivors))
            if not moved:  # older CD status without r_ids: what still sits on the lost CD is lost
                f.lost = sum(
                    1
                    for r in requests.values()
                    if r.c_id_p == f.drone and r.status.value in ("ACTIVE", "PENDING")
                )
        elif f.drone in cd_ids and f.drone in run.killed:
            f.lost = sum(
                1
                for r in requests.values()
                if r.c_id_p == f.drone and r.status.value in ("ACTIVE", "PENDING")
            )
    # Acknowledged to an SD but never stored (``requests.lost``): charged to the killed CD whose
    # log names the r_id (a kill -9 between the ack and the buffered store write).
    unstored = set(report.get("requests", {}).get("lost_r_ids", []))
    seen_by: dict[str, set[str]] = {}
    if unstored:
        for cd in run.killed & set(cd_ids):
            for ev in _events(out / "events" / f"{cd}.jsonl"):
                if ev.get("r_id") in unstored:
                    seen_by.setdefault(cd, set()).add(str(ev["r_id"]))
    attributed = set().union(*seen_by.values()) if seen_by else set()
    for f in run.schedule.fired:
        if f.drone in seen_by:
            f.lost += len(seen_by.pop(f.drone))
    # Acked and killed before any log line: with one CD killed, it can only be that one's.
    cd_kills = [f for f in run.schedule.fired if f.fault.kind == "kill" and f.drone in cd_ids]
    unattributed = sorted(unstored - attributed)
    if len(cd_kills) == 1 and unattributed:
        cd_kills[0].lost += len(unattributed)
        unattributed = []
    entries = run.schedule.entries()
    # Failover window: each fault to its detection + 30 fleet s (event logs stamp host wall time).
    lat_failover: list[float] = []
    fired = run.schedule.fired
    now_mono, now_host = run.clock.monotonic(), time.time()

    def host(t_mono_s: float) -> float:
        return now_host - (now_mono - t_mono_s) / k

    windows = []
    for f in fired:
        det = run.detections.get(f.drone)
        end = (det.t_mono_s if det is not None else f.t_mono_s) + 30.0
        windows.append((host(f.t_mono_s), host(end)))
    lat_failover = [ms for t, ms in stored_at if any(a <= t <= b for a, b in windows)]
    replans = (
        []
        if run.responder is None
        else [
            {
                **r.summary(),
                **({"uploaded": sorted(r.uploaded)} if hasattr(r, "uploaded") else {}),
            }
            for r in run.responder.results
        ]
    )
    failover = {
        "acked_not_stored": sorted(unstored),
        "acked_not_stored_unattributed": unattributed,
        "store_rows": rows,
        "distinct_r_ids": len(requests),
        "duplicated_rows": rows - len(requests),
        "moved": len(moved_all),
        "moved_not_on_one_survivor": sum(
            1 for rid in moved_all if _stranded(requests.get(rid), survivors)
        ),
        "processed_by_more_than_one_cd": sum(1 for s in processed_by.values() if len(s) > 1),
        "moved_processed_by_other_than_owner": sum(
            1
            for rid in moved_all
            if rid in processed_by
            and rid in requests
            and processed_by[rid] - {requests[rid].c_id_p, *run.killed}
        ),
        "end_to_end_ms_during_failover": summary(lat_failover),
        "end_to_end_ms_p50_during_failover": (
            statistics.median(lat_failover) if lat_failover else None
        ),
        "detections": {
            d.drone: {"role": d.role, "reported_by": d.reported_by} for d in run.detections.values()
        },
        "recoveries": [{k: v for k, v in r.items() if k != "r_ids"} for r in recoveries],
        "replans": replans,
        "replan_errors": [] if run.responder is None else list(run.responder.errors),
        "hover_moves": {k: list(v) for k, v in run.moves.targets.items()},
        "hover_flown": flown,
        "fault_errors": [f"{f.fault}: {f.error}" for f in fired if f.error],
        "heartbeat_interval_s": run.heartbeat_interval_s,
        "heartbeat_misses": 3,
    }
    report["failures"] = entries
    report["failsafes"] = failsafe_events(
        out=out,
        causes={} if run.responder is None else dict(run.responder.causes),
        fired=fired,
        recoveries=recoveries,
        t0_s=run.schedule.t0_s,
    )
    report["failover"] = failover
    # Written before the figures: a plot that fails must not take the measurement with it.
    (out / "report.json").write_text(json.dumps(report, indent=1))
    figures, skipped = _figures(run, out)
    report.setdefault("figures", [])
    report["figures"] = [*report["figures"], *figures]
    report["figure_errors"] = skipped
    (out / "report.json").write_text(json.dumps(report, indent=1))
    return report


def _figures(run: FaultRun, out: Path) -> tuple[list[str], list[str]]:
    """Draw each replan's map; returns (paths drawn, ``"name: error"`` for each one skipped).

    A figure that fails is skipped and named, and the next one is drawn. The LARGE run's
    "Invalid bounding box" was the lock's ``timeout`` SIGTERM arriving during a draw: the
    KeyboardInterrupt that ``run_emulation`` raises for it, inside matplotlib's C++
    conversion of the clip box, comes out as that ValueError (docs/datastore.md).
    """
    # deferred: loads PIL, matplotlib only when needed
    from sitl.scenarios.plots import plot_hover_map, plot_repartition_map

    paths: list[str] = []
    skipped: list[str] = []
    if run.responder is None:
        return paths, skipped
    for n, res in enumerate(run.responder.results, start=1):
        hover = hasattr(res, "moved_m")
        name = f"fig_{'hover' if hover else 'repartition'}_{n}_{'_'.join(res.lost)}.png"
        try:
            if hover:
                p = plot_hover_map(
                    before=res.before,
                    after=res.after,
                    lost=res.lost,
                    perimeter=run.perimeter,
                    path=out / name,
                )
            else:
                p = plot_repartition_map(
                    before=res.before,
                    after=res.parts,
                    lost=res.lost,
                    perimeter=run.perimeter,
                    path=out / name,
                )
        except Exception as exc:  # a figure is never worth the rest of the report
            log.warning("figure %s skipped: %s: %s", name, type(exc).__name__, exc)
            skipped.append(f"{name}: {type(exc).__name__}: {exc}")
            continue
        paths.append(str(p))
    return paths, skipped
