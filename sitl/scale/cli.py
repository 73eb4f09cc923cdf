"""``aeroresq bench scale``: CPU, store path, heartbeat traffic and failover at 48 → 480 drones.

Runs :func:`sitl.scale.fleet.run_size` at each size on a fresh SQLite file (or the IoTDB
cluster with ``--store iotdb``), with flat and hierarchical heartbeats (``--heartbeats``),
prints one line per size and mode and the fitted growth exponent of each cost (1 = linear in
drones, 2 = quadratic), and plots them (``OUT/fig_scale.png``).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import uuid
from pathlib import Path
from typing import Any

from tqdm import tqdm

from companion.store import open_store
from missions.cliutil import any_int, positive_float
from missions.errors import InputError
from sitl.scale.fleet import SIZES, ScaleRow, growth, run_size
from sitl.scale.store_cli import iotdb_cluster_urls

MODES = ("flat", "hierarchical")
COSTS = (
    ("cpu_ms_per_drone_min", "CPU per drone (ms per fleet min)"),
    ("cd_beat_msgs_per_s", "CD heartbeat messages / fleet s"),
    ("cd_beat_bytes_per_s", "CD heartbeat bytes / fleet s"),
    ("busiest_cd_bytes_per_s", "  through the busiest CD, bytes / s"),
    ("busiest_cd_msgs_per_s", "  through the busiest CD, msgs / s"),
    ("store_p50_ms", "store path p50 (ms)"),
    ("store_p99_ms", "store path p99 (ms)"),
    ("cd_beat_bytes_per_interval", "CD heartbeat bytes / interval"),
    ("cd_beat_full_bytes_per_interval", "  same, whole load list every beat"),
    ("sd_beat_bytes_per_interval", "SD heartbeat bytes / interval"),
    ("rebalance_ms", "failover rebalance (ms)"),
    ("pack_ms", "failover packing (ms)"),
    ("failover_s", "failover: detection + rebalance (s)"),
)


def _modes(text: str) -> list[str]:
    out = [m.strip() for m in text.split(",") if m.strip()]
    bad = [m for m in out if m not in MODES]
    if bad or not out:
        raise InputError(f"bad --heartbeats {text!r}: a comma list of {', '.join(MODES)}")
    return out


def _sizes(text: str | None) -> list[tuple[int, int]]:
    if not text:
        return list(SIZES)
    out = []
    for part in text.split(","):
        cd, plus, sd = part.strip().partition("+")
        if not plus or not cd.isdigit() or not sd.isdigit():
            raise InputError(f"bad --sizes entry {part!r}: expected CDs+SDs, e.g. 8+40")
        out.append((int(cd), int(sd)))
    return out


def plot(rows: list[ScaleRow], path: Path) -> Path:
    """Six panels against drones: CPU per drone, store path, heartbeat messages and bytes
    (flat vs hierarchical, in all and through the busiest CD), failover."""
    # deferred: loads PIL, matplotlib only when needed
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(2, 3, figsize=(15, 8))
    styles = {"flat": "o-", "hierarchical": "^--"}
    for mode in MODES:
        rs = [r for r in rows if r.mode == mode]
        if not rs:
            continue
        x = [r.drones for r in rs]
        st = styles[mode]
        axes[0][0].plot(x, [r.cpu_ms_per_drone_min for r in rs], st, label=mode)
        axes[0][1].plot(x, [r.store_p50_ms for r in rs], st, label=f"p50, {mode}")
        axes[0][1].plot(x, [r.store_p99_ms for r in rs], st, alpha=0.5, label=f"p99, {mode}")
        axes[0][2].plot(x, [r.cd_beat_msgs_per_s for r in rs], st, label=f"all, {mode}")
        axes[0][2].plot(
            x, [r.busiest_cd_msgs_per_s for r in rs], st, alpha=0.5, label=f"busiest CD, {mode}"
        )
        axes[1][0].plot(x, [r.cd_beat_bytes_per_s / 1e3 for r in rs], st, label=f"all, {mode}")
        axes[1][0].plot(
            x,
            [r.busiest_cd_bytes_per_s / 1e3 for r in rs],
            st,
            alpha=0.5,
            label=f"busiest CD, {mode}",
        )
        if mode == "flat":
            axes[1][0].plot(
                x,
                [r.cd_beat_full_bytes_per_interval / 1e3 / 30.0 for r in rs],
                ":",
                label="flat, whole load list every beat",
            )
            axes[1][0].plot(
                x, [r.sd_beat_bytes_per_interval / 1e3 / 30.0 for r in rs], "s:", label="CD-SD"
            )
        axes[1][1].plot(x, [r.failover_s or 0 for r in rs], st, label=mode)
        axes[1][2].plot(x, [r.rebalance_ms or 0 for r in rs], st, label=f"rebalance, {mode}")
        axes[1][2].plot(x, [r.pack_ms or 0 for r in rs], st, alpha=0.5, label=f"packing, {mode}")
    titles = (
        "CPU per drone (ms per fleet minute)",
        "store path of intake per request (ms)",
        "CD heartbeat messages per fleet s",
        "CD heartbeat kB per fleet s",
        "client killed: detection + rebalance (s)",
        "CD loss: work after detection (ms)",
    )
    for a, title in zip(axes.flat, titles, strict=True):
        a.set_title(title)
        a.set_xlabel("drones (CDs + SDs)")
        a.grid(alpha=0.3)
        a.legend(fontsize=7)
    fig.suptitle(f"growth with fleet size (load average {os.getloadavg()[0]:.1f})")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def _bench(args: argparse.Namespace) -> int:
    sizes = _sizes(args.sizes)
    modes = _modes(args.heartbeats)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    rows: list[ScaleRow] = []
    print(f"load average {', '.join(f'{v:.1f}' for v in os.getloadavg())}")
    with tempfile.TemporaryDirectory() as tmp:
        runs = [(n_cd, n_sd, mode) for n_cd, n_sd in sizes for mode in modes]
        for n_cd, n_sd, mode in tqdm(
            runs, desc="bench scale", file=sys.stderr, disable=args.no_progress
        ):
            if args.store == "sqlite":
                spec = f"sqlite:{Path(tmp) / f'scale-{n_cd}-{n_sd}-{mode}.sqlite'}"
            elif args.store == "iotdb":
                spec = f"iotdb:{','.join(iotdb_cluster_urls())}/scale_{uuid.uuid4().hex[:10]}"
            else:
                raise InputError(f"unknown --store {args.store!r}: sqlite or iotdb")
            store = open_store(spec)
            try:
                rows.append(
                    run_size(
                        n_cd=n_cd,
                        n_sd=n_sd,
                        store=store,
                        duration_s=args.duration,
                        kill_at_s=args.kill_at,
                        seed=args.seed,
                        hierarchical=mode == "hierarchical",
                    )
                )
            finally:
                drop = getattr(store, "drop_database", None)
                if drop is not None:
                    drop()
                store.close()
            r = rows[-1]
            print(
                f"{r.drones:>4} drones ({r.n_cd:>2}+{r.n_sd:>3}) {r.mode:<12} g={r.group_size:<2}: "
                f"CD beats {r.cd_beat_msgs_per_s:6.2f} msg/s {r.cd_beat_bytes_per_s / 1e3:6.2f} kB/s"
                f" (busiest CD {r.busiest_cd_msgs_per_s:5.2f} msg/s "
                f"{r.busiest_cd_bytes_per_s / 1e3:6.2f} kB/s) | requests {r.requests:>5} lost "
                f"{r.lost} dup {r.duplicated} | CPU {r.cpu_ms_per_drone_min:7.1f} ms/drone/min | "
                f"store p50 {r.store_p50_ms:6.2f} p99 {r.store_p99_ms:7.2f} ms | beats CD "
                f"{r.cd_beat_bytes_per_interval / 1e3:6.1f} (whole lists "
                f"{r.cd_beat_full_bytes_per_interval / 1e3:6.1f}) kB SD {r.sd_beat_bytes_per_interval / 1e3:5.1f}"
                f" kB /interval | detected {r.detected_after_s} s, moved {r.reassigned} in "
                f"{(r.rebalance_ms or 0):6.1f} ms (query {(r.query_ms or 0):.1f}, pack "
                f"{(r.pack_ms or 0):.1f}, write {(r.write_ms or 0):.1f}) | wall {r.wall_s:5.1f} s"
            )
    print("growth exponent k (cost ~ drones^k; 1 linear, 2 quadratic):")
    print(f"  {'':<40} " + " ".join(f"{m:>12}" for m in modes))
    for attr, label in COSTS:
        ks = [growth([r for r in rows if r.mode == m], attr) for m in modes]
        print(f"  {label:<40} " + " ".join(f"{'-' if k is None else f'{k:.2f}':>12}" for k in ks))
    fig = plot(rows, out / "fig_scale.png")
    (out / "scale.json").write_text(
        json.dumps(
            {"loadavg": list(os.getloadavg()), "rows": [r.as_dict() for r in rows]}, indent=1
        )
    )
    print(json.dumps({"figure": str(fig), "json": str(out / "scale.json")}))
    return 0


def register(subparsers: Any) -> None:
    p = subparsers.add_parser(
        "scale",
        help="costs at 48, 120, 240, 480 drones: CPU, store path, heartbeats, failover (plotted)",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("--sizes", default=None, help="CDs+SDs,... (default 8+40,20+100,40+200,80+400)")
    p.add_argument("--store", default="sqlite", help="sqlite (a temp file per size) or iotdb")
    p.add_argument(
        "--duration", type=positive_float, default=600.0, help="fleet seconds per size (600)"
    )
    p.add_argument(
        "--kill-at", type=positive_float, default=240.0, help="the client dies here (fleet s)"
    )
    p.add_argument("--seed", type=any_int, default=0)
    p.add_argument(
        "--heartbeats",
        default="flat,hierarchical",
        help="flat, hierarchical or both (default: both, side by side)",
    )
    p.add_argument("--out", default="out/scale", help="figure and scale.json go here")
    p.add_argument("--no-progress", action="store_true")
    p.set_defaults(func=_bench)
