"""``report.json``'s ``failsafes``: every drone whose autopilot took over, and what the fleet did.

One entry per drone the base station heard of with cause ``autopilot failsafe`` (the drone's
own report, or its CD client's on the ``leaving`` beat): when (fleet s since the survey
started), the mode and the autopilot's text (from the drone's status file), what the fleet
did (the loss responder's replan; for a CD, the requests moved and by whom) and how long it
took (the fault to the report, the report to the replan done).
"""

from __future__ import annotations

import contextlib
import json
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

AUTOPILOT_FAILSAFE = "autopilot failsafe"  # groundstation.replan.responder.CAUSES' value


def _statuses(out: Path) -> tuple[dict[str, dict[str, Any]], dict[str, dict[str, Any]]]:
    """(drone -> its ``takeover``, CD -> its ``left_fleet``) from the status files."""
    sds: dict[str, dict[str, Any]] = {}
    cds: dict[str, dict[str, Any]] = {}
    for p in sorted((out / "status").glob("*.json")):
        with contextlib.suppress(OSError, ValueError):
            st = json.loads(p.read_text())
            if not isinstance(st, dict):
                continue
            for sd, s in (st.get("drones") or {}).items():
                if isinstance(s, dict) and s.get("takeover"):
                    sds[sd] = s["takeover"]
            if st.get("left_fleet"):
                cds[str(st.get("c_id"))] = st["left_fleet"]
            if st.get("takeover") and st.get("c_id"):  # a CD's own autopilot
                sds[str(st["c_id"])] = st["takeover"]
    return sds, cds


def failsafe_events(
    *,
    out: Path,
    causes: Mapping[str, Mapping[str, Any]],
    fired: Sequence[Any],
    recoveries: Sequence[Mapping[str, Any]],
    t0_s: float,
) -> list[dict[str, Any]]:
    """The ``failsafes`` list (see the module docstring).

    ``causes``: ``LossResponder.causes``; ``fired``: the schedule's fired faults (``drone``,
    ``t_mono_s``, ``fault``); ``recoveries``: the CDs' status ``recoveries`` (with ``by``).
    """
    takeovers, left = _statuses(out)
    rows = []
    for drone, c in sorted(causes.items(), key=lambda kv: float(kv[1].get("reported_s", 0.0))):
        if c.get("cause") != AUTOPILOT_FAILSAFE:
            continue
        fault = next((f for f in fired if f.drone == drone), None)
        reported = float(c["reported_s"])
        row: dict[str, Any] = {
            "drone": drone,
            "role": c.get("role"),
            "t_s": round(reported - t0_s, 1),
            "reason": c.get("reason"),
            "fault": None if fault is None else str(fault.fault),
            "detected_after_s": None
            if fault is None
            else round(max(0.0, reported - fault.t_mono_s), 1),
            "replanned_after_s": None
            if c.get("done_s") is None
            else round(float(c["done_s"]) - reported, 1),
            "fleet_did": c.get("did"),
        }
        tk = takeovers.get(drone)
        if tk is not None:
            row["mode"], row["text"], row["armed"] = tk.get("mode"), tk.get("text"), tk.get("armed")
        lf = left.get(drone)
        if lf is not None:
            # A client that leaves moves its own at once (listed in its own recoveries).
            moves = [r for r in recoveries if r.get("lost_cd") == drone]
            row["requests_moved"] = sum(int(r.get("reassigned", 0)) for r in moves)
            row["moved_by"] = sorted({str(r.get("by")) for r in moves if r.get("reassigned")})
            row["moved_to"] = lf.get("moved_to") or {}
            row["was_client"] = lf.get("was_client")
        rows.append(row)
    return rows


def failsafe_lines(report: Mapping[str, Any]) -> str:
    """The headline's lines, one per failsafe."""
    out = []
    for f in report.get("failsafes") or []:
        to = ", ".join(f"{k} {v}" for k, v in (f.get("moved_to") or {}).items())
        moved = (
            f", {f['requests_moved']} requests moved by {', '.join(f['moved_by']) or '-'}"
            + (f" to {to}" if to else "")
            if "requests_moved" in f
            else ""
        )
        out.append(
            f"\nfailsafe {f['drone']} @ {f['t_s']} s ({f.get('mode') or '?'}): reported after "
            f"{f['detected_after_s']} s, {f['fleet_did']}{moved} in {f['replanned_after_s']} s"
        )
    return "".join(out)
