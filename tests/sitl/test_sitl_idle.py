"""A disarmed vehicle on the ground steps its battery at 10 Hz (``IDLE_BATTERY_STEP_S``):
the same telemetry, charge and failsafes as stepping it every tick, and it arms and takes
off at once.

The reference is the same vehicle with ``IDLE_BATTERY_STEP_S = 0``: the battery is then
stepped on every sub-step, as before the idle path existed.
"""

from __future__ import annotations

from typing import Any

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from sitl.fault_spec import FaultKind
from sitl.vehicle import autopilot, telemetry
from sitl.vehicle.autopilot import Vehicle
from sitl.vehicle.config import VehicleConfig

L = mavlink2
GUIDED = 4
TICK_S = 0.02  # the fleet's 10 ms tick at speedup 2
STREAMS = (
    L.MAVLINK_MSG_ID_SYS_STATUS,
    L.MAVLINK_MSG_ID_BATTERY_STATUS,
    L.MAVLINK_MSG_ID_GLOBAL_POSITION_INT,
)
DRAIN_AT_S = 20.02  # just after a 1 Hz sample: the failsafe lands between two samples
ARM_AT_S = 30.56  # mid-way through an idle battery window: charge owed at the idle power


def _fly(*, idle_step_s: float | None, monkeypatch: pytest.MonkeyPatch) -> dict[str, Any]:
    """Boot, sit disarmed (one slow tick, a drain fault), arm, take off; what came out."""
    gcs = L.MAVLink(None, srcSystem=255, srcComponent=190)

    def cmd(v: Vehicle, t: float, command: int, *p: float) -> None:
        args = list(p) + [0.0] * (7 - len(p))
        buf = bytearray(gcs.command_long_encode(1, 1, command, 0, *args).pack(gcs))
        v.handle(gcs.decode(buf), None, t)

    frames: list[tuple[float, str, dict[str, Any]]] = []
    decoder = L.MAVLink(None)
    with monkeypatch.context() as m:
        if idle_step_s is not None:
            m.setattr(autopilot, "IDLE_BATTERY_STEP_S", idle_step_s)
        v = Vehicle(config=VehicleConfig(sysid=1, ekf_settle_s=4.0), index=0, t0_s=0.0)
        for mid in STREAMS:
            telemetry.set_interval(v, mid, 1.0, 0.0)
        t = 0.0
        while t < 34.0 - 1e-9:
            t = round(t + (0.5 if abs(t - 12.0) < 1e-9 else TICK_S), 6)  # one slow tick at 12 s
            if abs(t - DRAIN_AT_S) < 1e-9:
                v.apply_fault(FaultKind.DRAIN, {"remaining_pct": 15.0}, t)
            if abs(t - ARM_AT_S) < 1e-9:
                owed_s = v._idle_dt  # idle time not yet drawn when it arms
                cmd(v, t, L.MAV_CMD_DO_SET_MODE, 1, GUIDED)
                cmd(v, t, L.MAV_CMD_COMPONENT_ARM_DISARM, 1, 2989)  # forced: the pack is low
                armed_at = (t, v.armed)
            if abs(t - 32.0) < 1e-9:
                cmd(v, t, L.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 10.0)
            v.update(t)
            if abs(t - 32.02) < 1e-9:
                climbing_at = (t, v.landed, v.u)
            for _, buf in v.outbox:
                msg = decoder.decode(bytearray(buf))
                d = msg.to_dict()
                frames.append((t, d.pop("mavpackettype"), d))
            v.outbox.clear()
    return {
        "frames": frames,
        "used_wh": v.used_wh,
        "used_mah": v.used_mah,
        "alt_m": v.u,
        "armed_at": armed_at,
        "owed_s": owed_s,
        "climbing_at": climbing_at,
    }


def test_an_idle_vehicle_sends_and_draws_as_one_stepped_every_tick(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    ref = _fly(idle_step_s=0.0, monkeypatch=monkeypatch)
    new = _fly(idle_step_s=None, monkeypatch=monkeypatch)
    assert pytest.approx(0.1) == autopilot.IDLE_BATTERY_STEP_S

    def texts(r: dict[str, Any]) -> list[tuple[float, str]]:
        return [(t, d["text"]) for t, k, d in r["frames"] if k == "STATUSTEXT"]

    def rest(r: dict[str, Any]) -> list[tuple[float, str, dict[str, Any]]]:
        return [f for f in r["frames"] if f[1] != "STATUSTEXT"]

    # every stream sample and heartbeat, at the same instant with the same fields
    assert rest(new) == rest(ref)
    assert sum(k == "HEARTBEAT" for _, k, _ in new["frames"]) >= 33
    assert sum(k == "BATTERY_STATUS" for _, k, _ in new["frames"]) >= 33
    # the same messages; the drain's failsafe seen at most one idle battery step later
    assert [s for _, s in texts(new)] == [s for _, s in texts(ref)]
    low = [(a[0], b[0]) for a, b in zip(texts(ref), texts(new), strict=True) if "low" in a[1]]
    assert low, "the drain to 15 % must raise the low-battery failsafe while disarmed"
    for t_ref, t_new in low:
        assert DRAIN_AT_S <= t_ref <= t_new <= t_ref + 0.1 + 1e-9
    # the same charge after idling, arming mid-window and flying
    assert new["owed_s"] > 0.0 and ref["owed_s"] == 0.0
    assert new["used_wh"] == pytest.approx(ref["used_wh"], rel=1e-12, abs=1e-12)
    assert new["used_mah"] == pytest.approx(ref["used_mah"], rel=1e-12, abs=1e-12)
    # arms on the command, climbs on the next tick after the takeoff
    assert new["armed_at"] == (ARM_AT_S, True)
    _, landed, alt_m = new["climbing_at"]
    assert not landed and alt_m > 0.0
    assert new["climbing_at"] == ref["climbing_at"]
    assert new["alt_m"] == pytest.approx(ref["alt_m"]) and new["alt_m"] > 1.0
