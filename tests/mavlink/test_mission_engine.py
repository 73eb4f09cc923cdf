"""Mission-protocol engine: conventions and the retry policy, on scripted misbehaviour.

The peer (tests/mavlink/mavlink_peer.py) answers like ArduPilot but can lose chosen
packets, which a SITL with random loss cannot do on purpose.
"""

from __future__ import annotations

import asyncio
from collections.abc import AsyncIterator, Awaitable, Callable
from contextlib import asynccontextmanager
from typing import Any

import pytest
from mavlink_peer import Peer, Script

from missions.clock import SystemClock
from missions.items import MissionItem, MissionType
from missions.mavlink import (
    Autopilot,
    LinkConfig,
    LossyTransport,
    MissionUploadError,
    Vehicle,
    memory_pair,
)
from missions.mavlink.verify import compare_items
from missions.plan_items import home_item

SPEEDUP = 20.0


def _items(n: int) -> list[MissionItem]:
    """Home, then ``n`` waypoints (the ``missions`` convention: items[0] is home)."""
    return [home_item(lat_deg=39.7596, lon_deg=-121.6219, alt_m=100.0)] + [
        MissionItem.waypoint(
            seq=i, lat_deg=39.76 + 1e-4 * i, lon_deg=-121.62 - 1e-4 * (i % 7), alt_m=30.0 + i % 5
        )
        for i in range(1, n + 1)
    ]


@asynccontextmanager
async def _pair(
    *, px4: bool = False, script: Script | None = None, loss_pct: float = 0.0, **peer_kw: Any
) -> AsyncIterator[tuple[Vehicle, Peer]]:
    clock = SystemClock(speedup=SPEEDUP)
    a, b = memory_pair()
    ta: Any = LossyTransport(a, loss_pct=loss_pct, seed=1) if loss_pct else a
    tb: Any = LossyTransport(b, loss_pct=loss_pct, seed=2) if loss_pct else b
    peer = Peer(tb, clock, px4=px4, script=script, **peer_kw)
    await peer.start()
    cfg = LinkConfig(stream_rate_hz=0, link_timeout_s=30.0)
    v = await Vehicle.connect("memory", clock=clock, config=cfg, transport=ta)
    try:
        yield v, peer
    finally:
        await v.close()
        await peer.stop()


def run(coro: Callable[[], Awaitable[None]]) -> None:
    asyncio.run(asyncio.wait_for(coro(), 60))


def test_ardupilot_mission_gets_home_at_seq0_and_download_splits_it_off() -> None:
    async def go() -> None:
        async with _pair() as (v, peer):
            assert v.autopilot is Autopilot.ARDUPILOT and v.mission_seq_offset == 0
            items = _items(5)
            await v.upload_mission(items)
            got = peer.lists[0]
            assert len(got) == 6 and [m.x for m in got] == [it.x for it in items]
            peer.home = (39.70, -121.60, 120.0)  # the vehicle's own home wins at seq 0
            d = await v.download_mission()
            assert d.home is not None and d.home.lat_deg == pytest.approx(39.70)
            assert [it.x for it in d.items[1:]] == [it.x for it in items[1:]]

    run(go)


def test_px4_mission_has_no_home_item() -> None:
    async def go() -> None:
        async with _pair(px4=True) as (v, peer):
            assert v.autopilot is Autopilot.PX4 and v.mission_seq_offset == -1
            items = _items(4)
            await v.upload_mission(items, verify=True)
            # PX4: no home item, the first waypoint is seq 0.
            assert [m.seq for m in peer.lists[0]] == [0, 1, 2, 3]
            assert [m.x for m in peer.lists[0]] == [it.x for it in items[1:]]
            d = await v.download_mission()
            assert d.home is None and len(d.items) == 5 and d.items[0].x == 0
            assert [it.x for it in d.items[1:]] == [it.x for it in items[1:]]

    run(go)


def test_fence_and_rally_have_no_home_item_on_either_autopilot() -> None:
    async def go() -> None:
        async with _pair() as (v, peer):
            fence = [
                MissionItem(
                    seq=i,
                    command=5001,
                    frame=5,
                    param1=4,
                    x=397600000 + i * 1000,
                    y=-1216200000 - (i % 2) * 1000,
                    mission_type=MissionType.FENCE,
                )
                for i in range(4)
            ]
            rally = [
                MissionItem(
                    seq=0,
                    command=5100,
                    x=397610000,
                    y=-1216210000,
                    z=25.0,
                    mission_type=MissionType.RALLY,
                )
            ]
            await v.upload_items(fence, mission_type=MissionType.FENCE, verify=True)
            await v.upload_items(rally, mission_type=MissionType.RALLY, verify=True)
            assert len(peer.lists[1]) == 4 and len(peer.lists[2]) == 1 and peer.lists[0] == []
            await v.clear(mission_type=MissionType.FENCE)
            assert peer.lists[1] == []

    run(go)


def test_lost_mission_requests_and_items_are_recovered() -> None:
    async def go() -> None:
        script = Script(drop_requests={0, 3, 7}, drop_items_rx={2, 5})
        async with _pair(script=script) as (v, _peer):
            seen: list[tuple[int, int]] = []
            sent = await v.upload_mission(_items(10), progress=lambda d, n: seen.append((d, n)))
            assert v.missions.retries >= 3
            compare_items(sent, await v.missions.download(), skip_seq0=True)
            assert seen[-1] == (11, 11) and [d for d, _ in seen] == sorted(d for d, _ in seen)
            assert not script.drop_requests and not script.drop_items_rx

    run(go)


def test_unanswered_mission_count_is_resent() -> None:
    async def go() -> None:
        async with _pair(script=Script(ignore_counts=2)) as (v, peer):
            await v.upload_mission(_items(3))
            assert len(peer.lists[0]) == 4 and v.missions.retries >= 2

    run(go)


def test_lost_final_ack_is_settled_by_the_error_to_a_resend() -> None:
    async def go() -> None:
        async with _pair(script=Script(drop_final_ack=True)) as (v, peer):
            await v.upload_mission(_items(3))
            assert len(peer.lists[0]) == 4
            # It ended on the vehicle's MAV_MISSION_ERROR to our resent last item, not a read-back.
            assert not [m for m in peer.rx if m.get_type() == "MISSION_REQUEST_LIST"]

    run(go)


def test_lost_final_ack_from_a_vehicle_silent_to_strays_is_settled_by_read_back() -> None:
    async def go() -> None:
        async with _pair(script=Script(drop_final_ack=True, stray_item_silent=True)) as (v, peer):
            await v.upload_mission(_items(3))
            assert len(peer.lists[0]) == 4
            assert [m for m in peer.rx if m.get_type() == "MISSION_REQUEST_LIST"]

    run(go)


def test_same_length_old_mission_does_not_pass_for_an_unfinished_upload() -> None:
    async def go() -> None:
        async with _pair() as (v, peer):
            await v.upload_mission(_items(5))
            new = [
                it if i < 5 else MissionItem.waypoint(seq=i, lat_deg=39.8, lon_deg=-121.7, alt_m=40)
                for i, it in enumerate(_items(5))
            ]
            peer.script.freeze_at = 3  # the vehicle hangs in the middle of the new upload
            with pytest.raises(MissionUploadError) as ei:
                await v.upload_mission(new)
            # We sent everything ahead of requests, and the old mission has the same count,
            # but the read-back of the last item shows the new upload never finished.
            assert ei.value.result == "NO_RESPONSE" and ei.value.seq == 3
            assert [m for m in peer.rx if m.get_type() == "MISSION_REQUEST_LIST"]

    run(go)


def test_rejection_raises_with_the_mission_result_and_seq() -> None:
    async def go() -> None:
        async with _pair(script=Script(reject_at=(2, 4))) as (v, _):
            with pytest.raises(MissionUploadError) as ei:
                await v.upload_mission(_items(5))
            assert ei.value.result == "MAV_MISSION_NO_SPACE" and ei.value.seq == 2

    run(go)


def test_a_silent_vehicle_fails_with_no_response_after_the_retries() -> None:
    async def go() -> None:
        async with _pair() as (v, peer):
            peer.script.silent = True
            with pytest.raises(MissionUploadError) as ei:
                await v.upload_mission(_items(3))
            assert ei.value.result == "NO_RESPONSE" and ei.value.seq == 0
            sent_counts = [m for m in peer.rx if m.get_type() == "MISSION_COUNT"]
            assert len(sent_counts) == v.missions.policy.max_retries + 1

    run(go)


def test_download_rerequests_lost_items() -> None:
    async def go() -> None:
        async with _pair(px4=True, script=Script(drop_item_replies={0, 4})) as (v, _):
            items = _items(6)
            sent = await v.upload_mission(items)
            got = await v.missions.download()
            compare_items(sent, got, skip_seq0=False)
            assert v.missions.retries >= 2

    run(go)


def test_verify_catches_a_vehicle_that_altered_an_item() -> None:
    async def go() -> None:
        async with _pair() as (v, peer):
            sent = await v.upload_mission(_items(4))
            m = peer.lists[0][2]
            m.x += 10
            from missions.mavlink import MissionVerifyError

            with pytest.raises(MissionVerifyError) as ei:
                compare_items(sent, await v.missions.download(), skip_seq0=True)
            assert ei.value.seq == 2 and "position" in ei.value.detail

    run(go)


def test_upload_and_verify_through_20_percent_loss_both_ways() -> None:
    async def go() -> None:
        async with _pair(loss_pct=20.0) as (v, peer):
            items = _items(120)
            await v.upload_mission(items, verify=True)
            assert [m.x for m in peer.lists[0][1:]] == [it.x for it in items[1:]]

    run(go)
