"""``aeroresq bench intake``: a coordinator's SubmitRequest intake under a burst and under load.

A real :class:`~companion.cd.service.CoordinatorService` on a real SQLite store
(its planner finds no route, so each request is one PENDING write: only intake is
measured; routing is ``bench routing``) behind the fleet's
server (:func:`missions.proto.rpc.make_server`, with its load shedding), in its
own process as on a drone (so the clients do not share its interpreter).

* **burst**: ``--burst`` submits sent at once, each with a ``--timeout-s``
  deadline; counts of every status, and whether shed calls carried a retry hint.
* **sustained**: ``--clients`` closed-loop clients for ``--duration-s``, each
  retrying a shed call after the server's hint; accepted requests per second.
"""

from __future__ import annotations

import argparse
import collections
import json
import signal
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

import grpc

from companion.store.sqlite import SQLiteRequestStore
from missions.cliutil import number, positive_int
from missions.clock import SystemClock
from missions.proto import aeroresq_pb2 as pb
from missions.proto import aeroresq_pb2_grpc as pbg
from missions.proto.rpc import (
    bind,
    make_channel,
    make_server,
    pushback_s,
    retry_after_s,
    write_atomic_text,
)


def _msg(i: int, *, lane: int) -> pb.SubmitRequestRequest:
    # Points 50 m apart, each sender in its own lane: distinct people, none merged as duplicates.
    m = pb.SubmitRequestRequest(
        s_id="sd0",
        t_d_s=1.7e9 + i,
        location=pb.LatLon(
            lat_deg=39.70 + 0.00045 * (i % 2000),
            lon_deg=-121.6 - 0.05 * lane - 0.0006 * (i // 2000),
        ),
        detection_id=f"{lane}-{i}",
        conf=0.9,
        detector="bench",
    )
    m.stamps.mono_s["detected"] = time.monotonic()
    return m


class _NotRouting:
    """The bench's planner: every request is answered "no route" at once (intake only)."""

    name = "not-routing"

    def route(self, lat_deg: float, lon_deg: float) -> Any:
        # deferred: loads scipy, shapely only when needed
        from companion.escape.route import NoEscapeRoute

        raise NoEscapeRoute((lat_deg, lon_deg), [], "bench intake does not route")


def serve(*, port_file: str, store_path: str, workers: int) -> None:
    """The coordinator under test: serve until killed, after writing the bound port."""
    # deferred: loads scipy, shapely only when needed
    from companion.cd.coordinator import Coordinator
    from companion.cd.service import CoordinatorService

    store = SQLiteRequestStore(store_path)
    cd = Coordinator(c_id="cd0", planner=_NotRouting(), store=store, clock=SystemClock())
    server = make_server(max_workers=workers)
    pbg.add_CoordinatorServicer_to_server(CoordinatorService(cd), server)
    port = bind(server, "127.0.0.1:0")
    server.start()
    write_atomic_text(port_file, f"{port}\n")
    done = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: done.set())
    done.wait()
    server.stop(0)
    store.close()


def run_intake_bench(
    *, burst: int, clients: int, duration_s: float, timeout_s: float, workers: int
) -> dict[str, Any]:
    """Run both phases against a fresh coordinator process; returns the numbers."""
    with tempfile.TemporaryDirectory() as tmp:
        port_file, store_path = Path(tmp) / "port", Path(tmp) / "cd0.sqlite"
        proc = subprocess.Popen(
            [
                sys.executable,
                "-m",
                "companion.cd.intake_bench",
                str(port_file),
                str(store_path),
                str(workers),
            ]
        )
        try:
            deadline = time.monotonic() + 60
            while not port_file.exists():
                if proc.poll() is not None or time.monotonic() > deadline:
                    raise RuntimeError("the coordinator under test did not start")
                time.sleep(0.1)
            res = _phases(
                f"127.0.0.1:{port_file.read_text().strip()}",
                burst=burst,
                clients=clients,
                duration_s=duration_s,
                timeout_s=timeout_s,
            )
        finally:
            proc.terminate()
            proc.wait(timeout=30)
        store = SQLiteRequestStore(store_path)
        res["stored_requests"] = len(store.list())
        store.close()
    res["server_workers"] = workers
    return res


def _phases(
    target: str, *, burst: int, clients: int, duration_s: float, timeout_s: float
) -> dict[str, Any]:
    ch = make_channel(target)
    stub = pbg.CoordinatorStub(ch)
    try:
        stub.SubmitRequest(_msg(0, lane=0), timeout=30)
        # -- burst
        t0 = time.monotonic()
        futs = [stub.SubmitRequest.future(_msg(i, lane=1), timeout=timeout_s) for i in range(burst)]
        codes: collections.Counter[str] = collections.Counter()
        hinted = 0
        for f in futs:
            try:
                f.result()
                codes["OK"] += 1
            except grpc.RpcError as exc:
                codes[exc.code().name] += 1
                hinted += int(pushback_s(exc) is not None)
        burst_s = time.monotonic() - t0
        # -- sustained, closed loop with the server's retry hint
        stop = time.monotonic() + duration_s
        ok = [0] * clients
        shed = [0] * clients
        other = [0] * clients

        def client(k: int) -> None:
            i = 0
            while time.monotonic() < stop:
                try:
                    stub.SubmitRequest(_msg(i, lane=2 + k), timeout=timeout_s)
                    ok[k] += 1
                    i += 1
                except grpc.RpcError as exc:
                    wait = retry_after_s(exc)
                    if wait is None:
                        other[k] += 1
                        i += 1
                    else:
                        shed[k] += 1
                        time.sleep(wait)

        threads = [threading.Thread(target=client, args=(k,)) for k in range(clients)]
        t1 = time.monotonic()
        for t in threads:
            t.start()
        for t in threads:
            t.join()
        sustained_s = time.monotonic() - t1
    finally:
        ch.close()
    return {
        "burst": {
            "sent": burst,
            "codes": dict(codes),
            "shed_with_retry_hint": hinted,
            "wall_s": round(burst_s, 2),
        },
        "sustained": {
            "clients": clients,
            "accepted_per_s": round(sum(ok) / sustained_s, 1),
            "shed": sum(shed),
            "failed_other": sum(other),
            "wall_s": round(sustained_s, 2),
        },
    }


def _run(args: argparse.Namespace) -> int:
    res = run_intake_bench(
        burst=args.burst,
        clients=args.clients,
        duration_s=args.duration_s,
        timeout_s=args.timeout_s,
        workers=args.workers,
    )
    if args.json:
        print(json.dumps(res, indent=1))
        return 0
    b, s = res["burst"], res["sustained"]
    print(
        f"burst of {b['sent']} SubmitRequests in {b['wall_s']} s: {b['codes']}; "
        f"{b['shed_with_retry_hint']} shed with a retry hint"
    )
    print(
        f"sustained, {s['clients']} clients for {s['wall_s']} s: {s['accepted_per_s']} accepted/s, "
        f"{s['shed']} shed and retried, {s['failed_other']} other failures; "
        f"{res['stored_requests']} requests stored"
    )
    return 0


def register(subparsers: Any) -> None:
    p = subparsers.add_parser(
        "intake",
        help="a coordinator's SubmitRequest intake: a burst, then sustained load",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("--burst", type=number(lo=1, hi=100_000, integer=True), default=10_000)
    p.add_argument("--clients", type=number(lo=1, hi=256, integer=True), default=16)
    p.add_argument("--duration-s", type=number(lo=0, lo_open=True, hi=3600), default=10.0)
    p.add_argument("--timeout-s", type=number(lo=0, lo_open=True, hi=600), default=5.0)
    p.add_argument("--workers", type=positive_int, default=8, help="server worker threads")
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=_run)


if __name__ == "__main__":
    import sys

    serve(port_file=sys.argv[1], store_path=sys.argv[2], workers=int(sys.argv[3]))
