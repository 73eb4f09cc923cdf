"""The emulation's report (``report.json``) and figures, made from the stamps and the store.

Latencies come from the stamps every stage wrote (SD ``detected`` → CD
``stored``), not from separate timers. Request counts come from the store's
final state, checked against what the SDs were told was accepted (``lost``).
"""

from __future__ import annotations

import json
import math
from collections import defaultdict
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from missions.perimeter import Perimeter

LATENCY_KEYS = ("end_to_end", "inference", "route", "pending_wait", "active_wait", "store_write")


def _events(path: Path) -> Iterable[dict[str, Any]]:
    if not path.exists():
        return
    with open(path) as fh:
        for line in fh:
            line = line.strip()
            if line:
                try:
                    yield json.loads(line)
                except ValueError:
                    continue  # a line cut by a killed process


def summary(values: Sequence[float]) -> dict[str, float | int | None]:
    if not values:
        return {"n": 0, "p50": None, "p99": None, "max": None, "mean": None}
    a = np.asarray(values, dtype=np.float64)
    return {
        "n": len(a),
        "p50": round(float(np.percentile(a, 50)), 3),
        "p99": round(float(np.percentile(a, 99)), 3),
        "max": round(float(a.max()), 3),
        "mean": round(float(a.mean()), 3),
    }


def answer_latencies(
    stored: Iterable[tuple[float, str, str, dict[str, float]]],
) -> tuple[dict[str, list[float]], list[float]]:
    """Stage latencies of each request's answer, and the late routes of no-route answers.

    ``stored`` holds every ``stored`` event, (t_wall_s, rID, status, latency_ms). The first
    one of an rID is the SD's answer: its stages are the request's latencies. A later one
    is the same request stored again (taken over by a survivor, or routed once a fire
    version opened a way out): not counted twice; where the answer had no route and this
    one has, its end-to-end (detection -> routed) is a late route.
    """
    lat: dict[str, list[float]] = defaultdict(list)
    late: list[float] = []
    first_status: dict[str, str] = {}
    for _t, r_id, status, ms in sorted(stored, key=lambda a: a[0]):
        if r_id not in first_status:
            first_status[r_id] = status
            for name, v in ms.items():
                lat[name].append(v)
        elif first_status[r_id] == "PENDING" and status == "ACTIVE" and "end_to_end" in ms:
            late.append(ms["end_to_end"])
            first_status[r_id] = "ACTIVE"
    return lat, late


def _open_store(uri: str) -> Any:
    # deferred: loads cryptography, grpc, scipy only when needed
    from companion.cd.runtime import open_request_store

    return open_request_store(uri)


def build_report(
    *,
    out: Path,
    cfg: dict[str, Any],
    cd_ids: list[str],
    sd_ids: list[str],
    store_uris: dict[str, str],
    plan: Any,
    perimeter: Perimeter,
    wall_s: float,
) -> dict[str, Any]:
    """Write ``out/report.json`` and the figures; return the report."""
    answers: list[tuple[float, str, str, dict[str, float]]] = []  # (t_wall_s, rID, status, ms)
    per_cd: dict[str, dict[str, Any]] = {}
    rounds: dict[str, list[dict[str, Any]]] = {}
    stored_t: dict[str, list[float]] = {}
    no_route = 0
    duplicates = 0
    for cd in cd_ids:
        n_stored = n_proc = 0
        lens: list[float] = []
        rounds[cd] = []
        stored_t[cd] = []
        stats: dict[str, Any] = {}
        for ev in _events(out / "events" / f"{cd}.jsonl"):
            k = ev.get("kind")
            if k == "stored":
                n_stored += 1
                stored_t[cd].append(ev["t_wall_s"])
                answers.append(
                    (
                        ev["t_wall_s"],
                        ev.get("r_id", ""),
                        ev.get("status", ""),
                        ev.get("latency_ms", {}),
                    )
                )
                if ev.get("status") == "ACTIVE":
                    lens.append(ev.get("len_m", 0.0))
            elif k == "processed":
                n_proc += 1
            elif k == "walk_round":
                rounds[cd].append(ev)
            elif k == "no_route":
                no_route += 1
            elif k == "duplicate":
                duplicates += 1
            elif k == "stats":
                stats = ev
        per_cd[cd] = {
            "requests": n_stored,
            "processed": n_proc,
            "routed_length_m": round(sum(lens), 1),
            "max_active": max((r["active"] for r in rounds[cd]), default=0),
            "received": stats.get("received"),
            "store_retries": stats.get("store_retries"),
        }
    lat, late_route_ms = answer_latencies(answers)
    # Final state from the store(s).
    requests: dict[str, Any] = {}
    seen = set()
    for uri in dict.fromkeys(store_uris.values()):
        st = _open_store(uri)
        try:
            for r in st.list():
                if r.r_id not in seen:
                    seen.add(r.r_id)
                    requests[r.r_id] = r
        finally:
            st.close()
    for cd in cd_ids:
        mine = [r for r in requests.values() if r.c_id_p == cd]
        per_cd[cd]["load_m_final"] = round(
            sum(r.len_m for r in mine if r.status.value == "ACTIVE"), 1
        )
        per_cd[cd]["stored_rows"] = len(mine)
    acked: set[str] = set()
    sd_stats: dict[str, Any] = {}
    for p in sorted((out / "status").glob("sdp*.stats.json")):
        data = json.loads(p.read_text())
        for sd, s in data.items():
            acked.update(s.pop("acked_r_ids", []))
            sd_stats[sd] = s
    counts = {"PENDING": 0, "ACTIVE": 0, "PROCESSED": 0}
    for r in requests.values():
        counts[r.status.value] += 1
    lengths = [r.len_m for r in requests.values() if r.lambda_esc]
    lost = sorted(acked - set(requests))
    detector = sorted({s.get("detector", "?") for s in sd_stats.values()})
    report = {
        "requests": {
            "total": len(set(requests) | acked),
            "pending": counts["PENDING"],
            "active": counts["ACTIVE"],
            "processed": counts["PROCESSED"],
            "lost": len(lost),
            "no_route": no_route,
            "duplicates_merged": duplicates,
            "lost_r_ids": lost[:50],
        },
        "latency_ms": {
            **{k: summary(lat.get(k, [])) for k in (*LATENCY_KEYS, "network")},
            # detection -> routed, for requests first answered with no route (routed by a later
            # fire version or a survivor): not an answer's latency, counted here instead
            "late_route": summary(late_route_ms),
        },
        "per_cd": per_cd,
        "routes": {
            "length_m": summary(lengths),
            "waypoints": summary([len(r.lambda_esc) for r in requests.values() if r.lambda_esc]),
        },
        "sd": {
            "drones": len(sd_stats),
            "frames": sum(s.get("frames", 0) for s in sd_stats.values()),
            "person_frames": sum(s.get("persons", 0) for s in sd_stats.values()),
            "requests_sent": sum(s.get("requests_sent", 0) for s in sd_stats.values()),
            "submit_failures": sum(s.get("submit_failures", 0) for s in sd_stats.values()),
            "fires_reported": sum(s.get("fires_reported", 0) for s in sd_stats.values()),
            "detect_ms_p50": summary(
                [
                    s["detect_ms_p50"]
                    for s in sd_stats.values()
                    if s.get("detect_ms_p50") is not None
                ]
            )["p50"],
        },
        "detector": {
            "names": detector,
            "note": (
                "label-replay returns the labels attached to the emulation's frames; it is not a "
                "detector, so end-to-end latency here excludes any DNN"
            )
            if detector == ["label-replay"]
            else (
                "real models on every frame; end-to-end latency starts at the frame's capture "
                "and includes inference (latency_ms.inference: capture -> detected)"
            ),
        },
        "config": {
            **cfg,
            "plan": plan.planner,
            "perimeter_version": perimeter.version_id,
            "cd_ids": cd_ids,
            "sd_ids": sd_ids,
            "store_uris": store_uris,
        },
        "wall_s": round(wall_s, 1),
    }
    # deferred: loads scipy only when needed
    from sitl.evacuate.emulated import emulation_outcomes

    report["outcomes"] = emulation_outcomes(
        requests.values(), cfg=cfg, perimeter=perimeter, out_dir=out
    )
    (out / "report.json").write_text(json.dumps(report, indent=1))
    figures(
        out=out,
        lat=lat,
        rounds=rounds,
        stored_t=stored_t,
        requests=list(requests.values()),
        plan=plan,
        perimeter=perimeter,
    )
    return report


def figures(
    *,
    out: Path,
    lat: dict[str, list[float]],
    rounds: dict[str, list[dict[str, Any]]],
    stored_t: dict[str, list[float]],
    requests: list[Any],
    plan: Any,
    perimeter: Perimeter,
) -> None:
    # deferred: loads PIL, matplotlib only when needed
    import matplotlib

    matplotlib.use("Agg")
    # deferred: loads PIL, matplotlib only when needed
    import matplotlib.pyplot as plt

    # Latency box plots, as the paper's overhead figure.
    fig, ax = plt.subplots(figsize=(7, 4))
    keys = [
        k
        for k in (
            "inference",
            "network",
            "pending_wait",
            "route",
            "active_wait",
            "store_write",
            "end_to_end",
        )
        if lat.get(k)
    ]
    if keys:
        ax.boxplot([lat[k] for k in keys], showfliers=False)
        ax.set_xticks(range(1, len(keys) + 1), keys)
    ax.set_ylabel("ms")
    ax.set_title(
        "Per-request latency by stage (frame capture → stored, with inference)"
        if lat.get("inference")
        else "Per-request latency by stage (SD detection → stored; no DNN)"
    )
    fig.tight_layout()
    fig.savefig(out / "fig_latency.png", dpi=120)
    plt.close(fig)

    # Store rows and guided-walk updates over time (the paper's Fig. of IoTDB updates).
    fig, ax1 = plt.subplots(figsize=(7, 4))
    t0 = min((min(v) for v in stored_t.values() if v), default=0.0)
    ax2 = ax1.twinx()
    for cd, ts in stored_t.items():
        if ts:
            ax1.plot(np.asarray(sorted(ts)) - t0, np.arange(1, len(ts) + 1), label=f"{cd} rows")
    for rs in rounds.values():
        if rs:
            ax2.plot([r["t_wall_s"] - t0 for r in rs], [r["updated"] for r in rs], ls=":", lw=0.8)
    ax1.set_xlabel("wall time since first request (s)")
    ax1.set_ylabel("rows in the store (solid)")
    ax2.set_ylabel("rows updated per walk round (dotted)")
    if any(stored_t.values()) and len(stored_t) <= 8:
        ax1.legend(fontsize=7, loc="upper left")
    fig.tight_layout()
    fig.savefig(out / "fig_store.png", dpi=120)
    plt.close(fig)

    # Map: perimeter, SD tracks (planned routes), CD hover points, escape routes.
    fig, ax = plt.subplots(figsize=(7, 7))
    for ring in perimeter.exterior_rings_latlon():
        a = np.asarray(ring)
        ax.fill(a[:, 1], a[:, 0], color="orangered", alpha=0.25, lw=0)
    for _sd, route in plan.sd_routes.items():
        a = np.asarray(route)
        ax.plot(a[:, 1], a[:, 0], lw=1.2)
    for cd, (la, lo) in plan.cd_hover.items():
        ax.plot(lo, la, "k^", ms=8)
        ax.annotate(cd, (lo, la), fontsize=7)
    step = max(1, len(requests) // 300)
    for r in requests[::step]:
        if r.lambda_esc:
            a = np.asarray(r.lambda_esc)
            ax.plot(a[:, 1], a[:, 0], color="purple", lw=0.5, alpha=0.5)
            ax.plot(a[-1, 1], a[-1, 0], "gs", ms=4)
    ax.set_aspect(1.0 / math.cos(math.radians(perimeter.centroid_latlon[0])))
    ax.set_xlabel("lon")
    ax.set_ylabel("lat")
    ax.set_title(
        f"{perimeter.fire} {perimeter.version_id}: SD tracks, CD hovers ▲, routes (purple) → zones ■",
        fontsize=9,
    )
    fig.tight_layout()
    fig.savefig(out / "fig_map.png", dpi=120)
    plt.close(fig)
