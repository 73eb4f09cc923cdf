"""Slow SDs must not hold back a CD's heartbeats (the runner's own threads, real time)."""

from __future__ import annotations

import time
from collections.abc import Callable

from companion.fleet.election import Role
from companion.fleet.grpc_adapter import HeartbeatRunner
from companion.fleet.heartbeat import Beat, BeatReply, HeartbeatConfig, SdBeat, SdBeatReply
from companion.fleet.local import LocalFleet
from companion.fleet.membership import SdMonitor
from missions.clock import SystemClock

# 1 fleet s beats at speedup 10: 0.1 s of wall time per interval, lost after 3 silent ones.
CFG = HeartbeatConfig(interval_s=1.0, miss_count=3)


def test_stalled_sd_beats_do_not_delay_the_cd_heartbeats() -> None:
    clock = SystemClock(speedup=10.0)
    fleet = LocalFleet(cd_ids=["cd0", "cd1"], clock=clock, config=CFG)
    heard: list[float] = []
    inner = fleet.network.cd_handlers["cd1"]

    def counting(beat: Beat) -> BeatReply:
        heard.append(time.monotonic())
        return inner(beat)

    fleet.network.register_cd("cd1", counting)

    def starved(sd: str) -> Callable[[SdBeat], SdBeatReply]:
        def answer(beat: SdBeat) -> SdBeatReply:
            time.sleep(0.4)  # 4 intervals: an SD process starved of CPU answers this late
            return SdBeatReply(sender_id=sd, position=(39.7, -121.6))

        return answer

    sds = ["sd0", "sd1", "sd2", "sd3"]
    for sd in sds:
        fleet.network.register_sd(sd, starved(sd))
    runners = [
        HeartbeatRunner(
            node=node,
            clock=clock,
            sd_ids=lambda: sds,
            sd_monitor=SdMonitor(
                cd_id=cd, clock=clock, config=CFG, transport=fleet.network.endpoint(cd)
            ),
        )
        for cd, node in fleet.nodes.items()
    ]
    for r in runners:
        r.start()
    try:
        time.sleep(1.5)  # 15 intervals; one SD round takes 8 of them on cd0's 2 SDs
    finally:
        for r in runners:
            r.stop()
    # The client beat its server every interval while its SD round was stalled.
    assert len(heard) >= 10, f"cd1 heard the client {len(heard)} times in 15 intervals"
    assert fleet.losses == []
    assert fleet.nodes["cd0"].role is Role.CLIENT and fleet.nodes["cd1"].role is Role.SERVER
