"""The autopilot's own failsafe, as the fleet sees it: ``VehicleState.returning_on_its_own``.

Fed with the STATUSTEXTs and HEARTBEATs ArduCopter V4.7 sent in ``test_real_sitl.py``."""

from __future__ import annotations

from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from missions.mavlink.telemetry import VehicleState

L = mavlink2
MAV = L.MAVLink(None, srcSystem=1, srcComponent=1)


def _hb(custom_mode: int) -> L.MAVLink_heartbeat_message:
    return MAV.heartbeat_encode(2, 3, 0x59 | 0x80, custom_mode, 4, 3)


def _text(t: str) -> L.MAVLink_statustext_message:
    return MAV.statustext_encode(2, t.encode(), 0, 0)


def test_a_failsafe_rtl_flags_the_drone_and_an_operator_rtl_does_not() -> None:
    s = VehicleState()
    s.update(_hb(6), 1.0)  # RTL because the operator asked
    assert not s.returning_on_its_own and s.failsafe is None
    for t in ("GCS Failsafe Cleared", "Arm: Gyros inconsistent"):
        s.update(_text(t), 2.0)
    assert s.failsafe is None  # a cleared failsafe or an arming check is not one
    s.update(_hb(4), 3.0)  # GUIDED
    s.update(_text("Battery 1 is low 10.50V used 120 mAh"), 4.0)
    assert s.failsafe is not None and not s.returning_on_its_own  # not yet in RTL
    s.update(_hb(6), 5.0)
    assert s.returning_on_its_own
    assert s.snapshot()["failsafe"].startswith("Battery 1 is low")


def test_fence_gcs_and_ekf_failsafes_are_recognised() -> None:
    for text, mode in (
        ("Fence Breach", 6),
        ("GCS Failsafe", 6),
        ("EKF Failsafe: changed to LAND Mode", 9),
    ):
        s = VehicleState()
        s.update(_text(text), 1.0)
        s.update(_hb(mode), 2.0)
        assert s.returning_on_its_own, text


def test_the_companion_sees_who_took_the_drone_over() -> None:
    from companion.mavlink.takeover import TakeoverKind, detect_takeover

    armed = 0x59 | 0x80
    flying = VehicleState()
    flying.update(MAV.heartbeat_encode(2, 3, armed, 3, 4, 3), 1.0)  # AUTO
    assert detect_takeover(flying, commanded_home=False) is None
    flying.update(MAV.heartbeat_encode(2, 3, armed, 6, 4, 3), 2.0)  # RTL, no text
    t = detect_takeover(flying, commanded_home=False)
    assert t is not None and t.kind is TakeoverKind.MODE_CHANGE and t.t_mono_s == 2.0
    assert detect_takeover(flying, commanded_home=True) is None  # the companion's own RTL
    flying.update(_text("Battery 1 is critical 9.80V used 4000 mAh"), 3.0)
    flying.update(MAV.heartbeat_encode(2, 3, armed, 9, 4, 3), 4.0)  # LAND
    t = detect_takeover(flying, commanded_home=True)
    assert t is not None and t.kind is TakeoverKind.FAILSAFE and t.mode == "LAND"
    assert (
        t.describe() == "autopilot failsafe: mode LAND (Battery 1 is critical 9.80V used 4000 mAh)"
    )
    # A pack that fails on the pad: nothing flies home, but the drone cannot take off.
    pad = VehicleState()
    pad.update(MAV.heartbeat_encode(2, 3, 0x59, 5, 3, 3), 1.0)  # LOITER, disarmed
    assert detect_takeover(pad, commanded_home=False) is None
    pad.update(_text("Battery 1 is critical 3.00V used 5000 mAh"), 2.0)
    t = detect_takeover(pad, commanded_home=False)
    assert t is not None and t.kind is TakeoverKind.GROUNDED
    assert t.describe() == (
        "failsafe on the ground: mode LOITER (Battery 1 is critical 3.00V used 5000 mAh)"
    )
    # Booting into RTL (never flown by the companion) is no takeover.
    boot = VehicleState()
    boot.update(MAV.heartbeat_encode(2, 3, 0x59, 6, 3, 3), 1.0)
    assert detect_takeover(boot, commanded_home=False) is None


def test_a_failed_pack_is_seen_from_battery_status_when_the_text_was_missed() -> None:
    from companion.mavlink.takeover import TakeoverKind, detect_takeover

    def batt(charge_state: int) -> L.MAVLink_battery_status_message:
        cells = [3000] + [65535] * 9
        return MAV.battery_status_encode(
            0, 0, 0, 32767, cells, 0, 5000, 0, 0, 0, charge_state, [0, 0, 0, 0], 0, 0
        )

    pad = VehicleState()
    pad.update(MAV.heartbeat_encode(2, 3, 0x59, 0, 3, 3), 1.0)  # STABILIZE, disarmed
    pad.update(batt(L.MAV_BATTERY_CHARGE_STATE_OK), 2.0)
    assert detect_takeover(pad, commanded_home=False) is None
    sys_status = MAV.sys_status_encode(0, 0, 0, 0, 3000, -1, 0, 0, 0, 0, 0, 0, 0)
    pad.update(batt(L.MAV_BATTERY_CHARGE_STATE_FAILED), 3.0)
    pad.update(sys_status, 3.5)  # SYS_STATUS keeps the charge state BATTERY_STATUS gave
    t = detect_takeover(pad, commanded_home=False)
    assert t is not None and t.kind is TakeoverKind.GROUNDED and t.text == "battery FAILED"
    assert pad.failsafe is None  # no STATUSTEXT at all
