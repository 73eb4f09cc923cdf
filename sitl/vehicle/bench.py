"""Load of many vehicles in one process: ``python -m sitl.vehicle.bench`` (:func:`bench_load`).

The SITL side only; ``aeroresq bench mavlink`` measures uploads and telemetry from a client.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import resource
import selectors
import socket
import threading
import time
from typing import Any

from missions.cliutil import any_int, finite_float, number
from sitl.vehicle import telemetry
from sitl.vehicle.autopilot import Vehicle
from sitl.vehicle.config import VehicleConfig
from sitl.vehicle.vehicle_host import SitlFleet

GPI_MSGID = 33  # GLOBAL_POSITION_INT
# What a companion link asks for (missions/mavlink/link.py, SET_MESSAGE_INTERVAL): GPI,
# SYS_STATUS, MISSION_CURRENT, GPS_RAW_INT, BATTERY_STATUS
COMPANION_STREAMS = (33, 1, 42, 24, 147)


def _count_frames(buf: bytearray, counts: list[int]) -> None:
    """Walk MAVLink 2 frames in ``buf`` (consumed in place); counts = [frames, position frames]."""
    i = 0
    n = len(buf)
    while i < n:
        if buf[i] != 0xFD:
            j = buf.find(b"\xfd", i + 1)
            if j < 0:
                i = n
                break
            i = j
            continue
        if i + 10 > n:
            break
        flen = 12 + buf[i + 1] + (13 if buf[i + 2] & 1 else 0)
        if i + flen > n:
            break
        counts[0] += 1
        if buf[i + 7] == GPI_MSGID and buf[i + 8] == 0 and buf[i + 9] == 0:
            counts[1] += 1
        i += flen
    del buf[:i]


def bench_load(
    *,
    instances: int = 50,
    speedup: float = 10.0,
    stream_hz: float = 1.0,
    duration_s: float = 10.0,
    warmup_s: float = 1.0,
    tick_s: float = 0.01,
) -> dict[str, Any]:
    """Run ``instances`` vehicles at ``speedup`` with every stream group at ``stream_hz``
    (simulated time, as ArduPilot's ``MAVn_*``), one TCP client per vehicle, and measure.

    A client therefore receives each streamed message at ``stream_hz · speedup`` Hz of
    wall time (10 Hz for the defaults). The figures: the loop thread's CPU share, the
    whole process's CPU share (clients included), frames per second sent and received,
    the position rate each client saw against the expected one, and the worst tick
    overrun (a growing backlog would show as received < sent or as long overruns).

    Returns
    -------
    dict
        ``loop_cpu_pct``, ``process_cpu_pct``, ``frames_sent_per_s``,
        ``frames_received_per_s``, ``position_hz_per_vehicle`` (mean), ``expected_position_hz``,
        ``max_tick_overrun_ms``, ``ticks_per_s``, and the inputs.
    """
    fleet = SitlFleet(
        instances=instances,
        speedup=speedup,
        base_port=0,
        stream_hz=stream_hz,
        tick_s=tick_s,
        spacing_m=20.0,
    )
    counts = [0, 0]
    stop = threading.Event()
    socks: list[socket.socket] = []

    def reader() -> None:
        sel = selectors.DefaultSelector()
        bufs: dict[socket.socket, bytearray] = {}
        for s in socks:
            s.setblocking(False)
            sel.register(s, selectors.EVENT_READ)
            bufs[s] = bytearray()
        while not stop.is_set():
            for key, _ in sel.select(timeout=0.05):
                sk = key.fileobj
                if not isinstance(sk, socket.socket):
                    continue
                try:
                    data = sk.recv(262144)
                except BlockingIOError:
                    continue
                b = bufs[sk]
                b += data
                _count_frames(b, counts)
        sel.close()

    with fleet:
        for sv in fleet.vehicles:
            socks.append(socket.create_connection(("127.0.0.1", sv.tcp_port)))
        th = threading.Thread(target=reader, name="bench-clients", daemon=True)
        th.start()
        time.sleep(warmup_s)
        c0 = list(counts)
        f0, cpu0, ticks0 = fleet.frames_sent, fleet.loop_cpu_s, fleet.ticks
        fleet.max_tick_s = 0.0
        r0 = resource.getrusage(resource.RUSAGE_SELF)
        t0 = time.monotonic()
        time.sleep(duration_s)
        wall = time.monotonic() - t0
        r1 = resource.getrusage(resource.RUSAGE_SELF)
        f1, cpu1, ticks1 = fleet.frames_sent, fleet.loop_cpu_s, fleet.ticks
        c1 = list(counts)
        overrun = fleet.max_tick_s
        stop.set()
        th.join(timeout=2.0)
        for s in socks:
            with contextlib.suppress(OSError):
                s.close()
    proc_cpu = (r1.ru_utime + r1.ru_stime) - (r0.ru_utime + r0.ru_stime)
    return {
        "instances": instances,
        "speedup": speedup,
        "stream_hz_sim": stream_hz,
        "duration_s": round(wall, 2),
        "loop_cpu_pct": round(100.0 * (cpu1 - cpu0) / wall, 1),
        "process_cpu_pct": round(100.0 * proc_cpu / wall, 1),
        "frames_sent_per_s": round((f1 - f0) / wall),
        "frames_received_per_s": round((c1[0] - c0[0]) / wall),
        "position_hz_per_vehicle": round((c1[1] - c0[1]) / wall / instances, 2),
        "expected_position_hz": stream_hz * speedup,
        "max_tick_overrun_ms": round(1000.0 * overrun, 1),
        "ticks_per_s": round((ticks1 - ticks0) / wall, 1),
    }


def bench_update(
    *, instances: int = 48, speedup: float = 2.0, duration_s: float = 10.0, tick_s: float = 0.01
) -> dict[str, Any]:
    """``Vehicle.update`` alone (no sockets) for ``instances`` idle vehicles, as the fleet
    loop calls it: every ``tick_s`` of wall time, ``speedup`` times that in simulated time.

    Each vehicle streams what an SD's companion asks for (``COMPANION_STREAMS`` at 1 Hz
    simulated) after booting past its EKF settle time; then ``duration_s`` of wall time's
    worth of ticks is run as fast as it goes, and timed by the thread's CPU clock.

    Returns
    -------
    dict
        ``us_per_update`` (CPU per vehicle per tick) and ``cpu_pct_per_vehicle`` (of one
        core, at the fleet's tick rate), and the inputs.
    """
    vehicles = [
        Vehicle(config=VehicleConfig(sysid=i + 1), index=i, t0_s=0.0) for i in range(instances)
    ]
    t = 0.0
    for v in vehicles:
        for mid in COMPANION_STREAMS:
            telemetry.set_interval(v, mid, 1.0, t)
    while t < 40.0:  # past the EKF settle time, in 0.1 s steps
        t += 0.1
        for v in vehicles:
            v.update(t)
            v.outbox.clear()
    ticks = round(duration_s / tick_s)
    dt = tick_s * speedup
    cpu0 = time.thread_time()
    for _ in range(ticks):
        t += dt
        for v in vehicles:
            v.update(t)
            v.outbox.clear()
    per_update_s = (time.thread_time() - cpu0) / ticks / instances
    return {
        "instances": instances,
        "speedup": speedup,
        "tick_s": tick_s,
        "updates": ticks * instances,
        "us_per_update": round(1e6 * per_update_s, 2),
        "cpu_pct_per_vehicle": round(100.0 * per_update_s / tick_s, 3),
    }


def main(argv: list[str] | None = None) -> int:
    """``python -m sitl.vehicle.bench [--instances N --speedup K --stream-hz H --duration-s S]``."""
    p = argparse.ArgumentParser(prog="python -m sitl.vehicle.bench", description=bench_load.__doc__)
    p.add_argument("--instances", type=any_int, default=50)
    p.add_argument("--speedup", type=finite_float, default=10.0)
    p.add_argument(
        "--stream-hz",
        type=number(lo=0, hi=1000, lo_open=True, what="a stream rate (Hz)"),
        default=1.0,
        help="per stream group, simulated Hz",
    )
    p.add_argument("--duration-s", type=finite_float, default=10.0)
    p.add_argument(
        "--update-only",
        action="store_true",
        help="time Vehicle.update alone for idle vehicles, no sockets (bench_update)",
    )
    a = p.parse_args(argv)
    if a.update_only:
        u = bench_update(instances=a.instances, speedup=a.speedup, duration_s=a.duration_s)
        print(json.dumps(u))
        return 0
    r = bench_load(
        instances=a.instances, speedup=a.speedup, stream_hz=a.stream_hz, duration_s=a.duration_s
    )
    print(json.dumps(r))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
