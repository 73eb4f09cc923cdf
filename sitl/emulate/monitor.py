"""The emulation's run loop: watch the fleet until its work is done, then stop the SDs and drain.

Progress comes from the status files each companion rewrites every second.
"""

from __future__ import annotations

import contextlib
import logging
import os
import signal
import subprocess
import sys
import time
from typing import TYPE_CHECKING, Any

from missions.clock import SystemClock
from sitl.emulate.procs import EmulationError, read_json

if TYPE_CHECKING:
    from sitl.emulate.run import Emulation

log = logging.getLogger(__name__)

# Paradise's exits are 10-20 km walks from the 08:30 perimeter (3-4 h at 1.5 m/s).
MAX_WALK_S = 4 * 3600.0
# After the fleet time: how long (wall s) to wait for every live CD's buffered writes and queues.
DRAIN_WALL_S = 60.0


def monitor(
    emu: Emulation, clock: SystemClock, t0: float, cd_ids: list[str], sd_procs: list[str]
) -> None:
    """Print progress until the SDs are done and every live CD is idle, or the fleet time runs out."""
    cfg = emu.cfg
    max_time = cfg.max_time_s if cfg.max_time_s is not None else cfg.duration_s + MAX_WALK_S
    status_dir = emu.out / "status"
    last_print = 0.0
    tty = sys.stderr.isatty()
    while True:
        time.sleep(0.5)
        t = clock.monotonic() - t0
        killed = emu.wiring.killed
        for name, p in emu.procs.items():
            if name.startswith("cd") and name not in killed and p.poll() is not None:
                raise EmulationError(
                    f"{name} died with exit code {p.returncode}; see {emu.out}/logs/{name}.log"
                )
        cds = [read_json(status_dir / f"{c}.json") or {} for c in cd_ids if c not in killed]
        sds_done = all(emu.procs[s].poll() is not None for s in sd_procs)
        sd_stats = [read_json(status_dir / f"{s}.json") or {} for s in sd_procs]
        frames = sum(d.get("frames", 0) for s in sd_stats for d in s.get("drones", {}).values())
        received = sum(c.get("received", 0) for c in cds)
        stored = sum(c.get("stored", 0) for c in cds)
        processed = sum(c.get("processed", 0) for c in cds)
        active = sum(c.get("active", 0) for c in cds)
        queued = sum(c.get("pending_q", 0) + c.get("active_q", 0) for c in cds)
        no_route = sum(c.get("no_route", 0) for c in cds)
        buffered = sum(c.get("buffered", 0) for c in cds)
        if time.monotonic() - last_print >= 1.0:
            last_print = time.monotonic()
            line = (
                f"t={t:7.0f}s  SD frames {frames:6d}{' (done)' if sds_done else ''}  requests "
                f"{received:5d}  stored {stored:5d}  active {active:5d}  processed {processed:5d}  "
                f"no-route {no_route}  queued {queued}"
                + (f"  buffered {buffered}" if buffered else "")
            )
            print(
                ("\r" + line) if tty else line, end="" if tty else "\n", file=sys.stderr, flush=True
            )
        if (
            sds_done
            and emu.wiring.done()
            and cds
            and all(c.get("idle") for c in cds)
            and active == 0
            and buffered == 0
            and stored + sum(c.get("duplicates", 0) for c in cds) >= received
        ):
            # One more tracker round lets the last PROCESSED rows land.
            time.sleep(max(0.5, 1.5 * cfg.walk_interval_s / cfg.speedup))
            break
        if t > max_time:
            log.warning("fleet time %.0f s ran out with %d requests still active", t, active)
            break
    if tty:
        print(file=sys.stderr)


def stop_sds(emu: Emulation, names: list[str], *, timeout_s: float = 30.0) -> None:
    """SIGTERM the SD processes still running (they write their stats on the way out)."""
    emu.sds_stopping = True
    running = [emu.procs[n] for n in names if emu.procs[n].poll() is None]
    for p in running:
        with contextlib.suppress(ProcessLookupError):
            os.killpg(p.pid, signal.SIGTERM)
    deadline = time.monotonic() + timeout_s
    for p in running:
        try:
            p.wait(max(0.1, deadline - time.monotonic()))
        except subprocess.TimeoutExpired:
            log.warning("SD process %s did not stop within %.0f s", p.pid, timeout_s)


def drain(emu: Emulation, cd_ids: list[str], *, timeout_s: float) -> dict[str, Any]:
    """Wait (up to ``timeout_s`` of wall time) until every live CD reports no buffered store
    write and idle queues, in a status it wrote after the wait began; returns report.json's
    ``drain``.

    Killed CDs are left out: what they held is recovered by failover, not drained. So are
    the queues (not the buffered writes) of CDs the fleet evicted (a healed network cut):
    the requests in them were moved to survivors, whose store rows refuse the evicted CD's
    writes (``StaleOwner``); they are reported as ``evicted_queued``.
    """
    killed = emu.wiring.killed
    live = [c for c in cd_ids if c not in killed and emu.procs[c].poll() is None]
    status_dir = emu.out / "status"
    t0, t0_host = time.monotonic(), time.time()
    last_print = -1.0
    by_cd: dict[str, dict[str, Any]] = {}
    done = False
    while True:
        by_cd = {}
        for c in live:
            st = read_json(status_dir / f"{c}.json") or {}
            by_cd[c] = {
                "buffered": int(st.get("buffered", 0)),
                "queued": int(st.get("pending_q", 0)) + int(st.get("active_q", 0)),
                "idle": bool(st.get("idle")),
                "evicted": st.get("fleet_role") == "evicted",
                "fresh": float(st.get("t_wall_s", 0.0)) >= t0_host,
                "exited": emu.procs[c].poll() is not None,
            }
        done = all(
            d["exited"]
            or (
                d["fresh"]
                and d["buffered"] == 0
                and (d["evicted"] or (d["idle"] and d["queued"] == 0))
            )
            for d in by_cd.values()
        )
        elapsed = time.monotonic() - t0
        buffered = sum(d["buffered"] for d in by_cd.values())
        queued = sum(d["queued"] for d in by_cd.values())
        if (buffered or queued) and (done or elapsed - last_print >= 1.0 or elapsed >= timeout_s):
            last_print = elapsed
            print(
                f"drain {elapsed:5.1f}s/{timeout_s:.0f}s  buffered {buffered}  queued {queued}  "
                f"on {sum(1 for d in by_cd.values() if d['buffered'] or d['queued'])} of {len(live)} CDs",
                file=sys.stderr,
                flush=True,
            )
        if done or elapsed >= timeout_s:
            break
        time.sleep(0.2)
    if not done:
        log.warning(
            "drain: %d buffered writes and %d queued requests still on the CDs after %.0f s",
            buffered,
            queued,
            timeout_s,
        )
    evicted_queued = sum(d["queued"] for d in by_cd.values() if d["evicted"])
    return {
        "wall_s": round(time.monotonic() - t0, 3),
        "complete": done,
        "timeout_s": timeout_s,
        "buffered_left": buffered,
        "queued_left": queued - evicted_queued,
        "evicted_queued": evicted_queued,
        "cds": live,
        "by_cd": {
            c: {k: d[k] for k in ("buffered", "queued", "idle", "evicted")}
            for c, d in by_cd.items()
        },
    }
