"""The SD's durable outbox: nothing dropped when no one answers, kill -9, exactly once on resend.

Real parts: the SQLite outbox file, a real ``kill -9`` of a writer process, the Coordinator
with the fast planner on the Paradise 2 km graph and SQLite behind gRPC on loopback, the
BaseStation service with its fallback intake.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest
from sd_helpers import PERSON, dead_target, make_sd, serve_cd

from companion.cd.coordinator import Coordinator
from companion.escape import SafeZone
from companion.sd.drone import CoordinatorPeer
from companion.sd.outbox import Outbox, OutboxError, backoff_s
from companion.store import open_store
from companion.store.sqlite import SQLiteRequestStore
from missions.clock import VirtualClock

REPO = Path(__file__).resolve().parents[2]


def test_outbox_entries_survive_kill_9_of_the_writer(tmp_path: Path) -> None:
    path = tmp_path / "sd0.outbox.sqlite"
    code = (
        "import sys, time\n"
        "from companion.sd.outbox import Outbox\n"
        "from missions.clock import VirtualClock\n"
        f"o = Outbox(path={str(path)!r}, sd_id='sd0', clock=VirtualClock())\n"
        "for i in range(3):\n"
        "    o.add(t_d_s=100.0 + i, lat_deg=39.76, lon_deg=-121.62, conf=0.9, detector='x')\n"
        "print('written', flush=True)\n"
        "time.sleep(120)\n"
    )
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    proc = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, env=env)
    try:
        assert proc.stdout is not None
        assert proc.stdout.readline().strip() == b"written"
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(10)
    finally:
        if proc.poll() is None:
            proc.kill()
    box = Outbox(path=path, sd_id="sd0", clock=VirtualClock())
    assert [e.t_d_s for e in box.due()] == [100.0, 101.0, 102.0]
    assert box.counts().pending == 3 and box.counts().acked == 0
    box.close()
    with pytest.raises(OutboxError, match="sd0"):
        Outbox(path=path, sd_id="sd1", clock=VirtualClock())


def test_backoff_doubles_and_is_capped() -> None:
    assert [backoff_s(n, first_s=1.0, max_s=8.0) for n in range(6)] == [0, 1, 2, 4, 8, 8]


def test_unanswered_detection_is_kept_then_resent_exactly_once_after_a_restart(
    planner_and_zones: tuple[Any, list[SafeZone]], tmp_path: Path
) -> None:
    planner, zones = planner_and_zones
    clock = VirtualClock()
    path = tmp_path / "sd0.outbox.sqlite"
    store = open_store(f"sqlite:{tmp_path / 'cd.sqlite'}")
    cd = Coordinator(c_id="cd0", planner=planner, store=store, clock=clock, safe_zones=zones)
    server, live = serve_cd(cd)
    cd.start(tracker=False)
    try:
        # 1. No CD answers: the detections stay in the outbox with a backoff.
        sd = make_sd(
            Outbox(path=path, sd_id="sd0", clock=clock),
            [CoordinatorPeer("cdX", dead_target(), *PERSON)],
            clock,
        )
        entries = [
            sd.outbox.add(
                t_d_s=1000.0 + i,
                lat_deg=PERSON[0] + 1e-3 * i,
                lon_deg=PERSON[1],
                conf=0.9,
                detector="x",
            )
            for i in range(3)
        ]
        assert sd.flush_outbox() == 0
        assert sd.outbox.counts().pending == 3
        assert sd.outbox.due() == []  # backing off
        # 2. A send of entry 0 reached cdA, which stored it and died before answering.
        cd_a = Coordinator(c_id="cdA", planner=planner, store=store, clock=clock, safe_zones=zones)
        cd_a.submit(
            s_id="sd0",
            t_d_s=entries[0].t_d_s,
            lat_deg=entries[0].lat_deg,
            lon_deg=entries[0].lon_deg,
            detection_id=entries[0].detection_id,
            proposed_r_id=entries[0].r_id,
            attempt=1,
        )
        assert store.get(entries[0].r_id) is not None
        sd.close()  # the SD process dies here too
        # 3. Restarted with cd0 reachable: everything goes out again, and entry 0 is not doubled.
        sd = make_sd(
            Outbox(path=path, sd_id="sd0", clock=clock),
            [CoordinatorPeer("cd0", live, *PERSON)],
            clock,
        )
        assert sd.flush_outbox() == 3
        counts = sd.outbox.counts()
        assert (counts.made, counts.acked, counts.pending, counts.duplicates) == (3, 3, 0, 0)
        assert sorted(sd.outbox.acked_r_ids()) == sorted(e.r_id for e in entries)
        assert sd.flush_outbox() == 0
        stored = [r.r_id for r in store.list() if r.s_id == "sd0"]
        assert sorted(stored) == sorted(e.r_id for e in entries)  # one request per detection
        assert cd.stats.duplicates == 1  # cd0 found entry 0 stored by cdA: not re-put
        sd.close()
    finally:
        cd.stop()
        server.stop(grace=0.5)
        store.close()


class _CountingStore(SQLiteRequestStore):
    """A real SQLite store that counts the reads a resend check makes."""

    gets = 0

    def get_many(self, r_ids: Any) -> Any:
        type(self).gets += 1
        return super().get_many(r_ids)


def test_a_sure_refusal_sends_the_request_on_as_new_and_an_unanswered_one_as_a_resend(
    planner_and_zones: tuple[Any, list[SafeZone]], tmp_path: Path
) -> None:
    """Only a receiver that may have stored it makes the next one read the store first."""
    import threading

    from companion.store.buffered import BufferedStore

    planner, zones = planner_and_zones
    clock = VirtualClock()
    db = tmp_path / "fleet.sqlite"

    def serve(c_id: str, **kw: Any) -> tuple[Coordinator, Any, str]:
        store = kw.pop("store", None) or SQLiteRequestStore(db)
        cd = Coordinator(
            c_id=c_id, planner=planner, store=store, clock=clock, safe_zones=zones, **kw
        )
        server, target = serve_cd(cd, workers=4)
        return cd, server, target

    refusing, s1, t_refusing = serve("cdR")
    refusing.refuse_reason = lambda: "the fleet declared it lost"
    busy_writer = BufferedStore(SQLiteRequestStore(db), clock=clock)
    _stuck, s2, t_stuck = serve("cdS", store=busy_writer)
    live, s3, t_live = serve("cd0", check_store=_CountingStore(db))
    try:
        # Refused for sure, then nobody listening: cd0 takes it as new, with no store read.
        sd = make_sd(
            Outbox(path=tmp_path / "a.outbox", sd_id="sd0", clock=clock),
            [
                CoordinatorPeer("cdR", t_refusing, *PERSON),
                CoordinatorPeer("cdX", dead_target(), PERSON[0] + 0.01, PERSON[1]),
                CoordinatorPeer("cd0", t_live, PERSON[0] + 0.02, PERSON[1]),
            ],
            clock,
        )
        e = sd.outbox.add(
            t_d_s=1000.0, lat_deg=PERSON[0], lon_deg=PERSON[1], conf=0.9, detector="x"
        )
        assert sd.flush_outbox() == 1 and sd.stats.submit_failures == 2
        assert _CountingStore.gets == 0 and live.stats.stored == 1
        assert [r.r_id for r in live.store.list()] == [e.r_id]
        sd.close()
        # A receiver that never answers (its store write hangs): it may have stored it, so
        # cd0 checks the store before taking it.
        sd = make_sd(
            Outbox(path=tmp_path / "b.outbox", sd_id="sd1", clock=clock),
            [
                CoordinatorPeer("cdS", t_stuck, *PERSON),
                CoordinatorPeer("cd0", t_live, PERSON[0] + 0.02, PERSON[1]),
            ],
            clock,
        )
        e2 = sd.outbox.add(
            t_d_s=1001.0, lat_deg=PERSON[0] - 0.003, lon_deg=PERSON[1], conf=0.9, detector="x"
        )
        with busy_writer._lock:  # cdS's write waits behind this until the SD has given up
            assert sd.flush_outbox() == 1
        assert _CountingStore.gets == 1 and live.stats.stored == 2
        assert live.store.get(e2.r_id) is not None
        sd.close()
    finally:
        for server in (s1, s2, s3):
            server.stop(grace=0.5)
        threading.Event().wait(0.5)  # cdS's handler finishes its write after the lock
