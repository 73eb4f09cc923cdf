"""Fault specs as the emulation writes them: parse, print back, reject bad ones by name."""

from __future__ import annotations

import pytest

from sitl.fault_spec import FaultError, FaultKind, FaultSpec, check_params, parse_faults


@pytest.mark.parametrize(
    "text, kind, target, at, dur, params",
    [
        ("kill:cd0@240", FaultKind.KILL, "cd0", 240.0, None, {}),
        ("battery:sd3@120", FaultKind.BATTERY, "sd3", 120.0, None, {}),
        ("link:sd1@300+60", FaultKind.LINK, "sd1", 300.0, 60.0, {}),
        ("gps:sd0@90.5+20", FaultKind.GPS, "sd0", 90.5, 20.0, {}),
        ("loss:sd2@0=20", FaultKind.LOSS, "sd2", 0.0, None, {"pct": 20.0}),
        ("latency:cd1@50+30=250", FaultKind.LATENCY, "cd1", 50.0, 30.0, {"ms": 250.0}),
    ],
)
def test_parse_and_round_trip(
    text: str, kind: FaultKind, target: str, at: float, dur: float | None, params: dict[str, float]
) -> None:
    f = FaultSpec.parse(text)
    assert (f.kind, f.target, f.at_s, f.duration_s, f.params) == (kind, target, at, dur, params)
    assert FaultSpec.parse(str(f)) == f


def test_vehicle_index_and_end() -> None:
    f = FaultSpec.parse("link:sd12@300+60")
    assert f.vehicle_index == 12
    assert f.end_s == 360.0
    assert FaultSpec.parse("kill:cd0@1").end_s is None


@pytest.mark.parametrize(
    "text, words",
    [
        ("explode:sd0@1", "unknown fault kind"),
        ("kill:sd0", "cannot parse"),
        ("kill:sd0@10+5", "permanent"),
        ("loss:sd0@10", "needs a value"),
        ("loss:sd0@10=150", "outside"),
        ("link:sd0@10=5", "takes no =VALUE"),
        ("link:sd0@10+0", "duration"),
    ],
)
def test_bad_specs_name_the_problem(text: str, words: str) -> None:
    with pytest.raises(FaultError, match=words):
        FaultSpec.parse(text)


def test_parse_many_sorted_by_time() -> None:
    fs = parse_faults("link:sd1@300+60, kill:cd0@240 battery:sd3@120")
    assert [f.at_s for f in fs] == [120.0, 240.0, 300.0]


def test_runtime_params_checked() -> None:
    assert check_params(FaultKind.LOSS, {"pct": "20"}) == {"pct": 20.0}
    with pytest.raises(FaultError, match="does not take"):
        check_params(FaultKind.LINK, {"pct": 5})
    with pytest.raises(FaultError, match="needs ms"):
        check_params(FaultKind.LATENCY, {})


def test_one_grammar_for_fleet_kinds_too() -> None:
    cut = FaultSpec.parse("cut:cd3@240+120")
    assert cut.kind is FaultKind.CUT and cut.end_s == 360.0
    radio = cut.for_vehicle("cd3")
    assert radio is not None and radio.kind is FaultKind.LINK and radio.duration_s == 120.0
    dn = FaultSpec.parse("datanode:1@300")
    assert dn.for_vehicle("1") is None
    drain = FaultSpec.parse("drain:sd12@360=30")
    assert drain.params == {"remaining_pct": 30.0} and str(drain) == "drain:sd12@360=30"
    for bad, words in (
        ("datanode:cdx@30", "node index"),
        ("drain:sd1@30", "needs a value"),
        ("drain:sd1@30+5=20", "permanent"),
        ("battery:sd1@30+5", "permanent"),
    ):
        with pytest.raises(FaultError, match=words):
            FaultSpec.parse(bad)


def test_the_sitl_fleet_schedules_through_the_one_scheduler_and_refuses_fleet_kinds() -> None:
    from missions.clock import VirtualClock
    from sitl.vehicle.vehicle_host import SitlFleet

    clock = VirtualClock()
    fleet = SitlFleet(instances=2, base_port=0, clock=clock)
    fleet.start()
    try:
        with pytest.raises(FaultError, match="cannot inject 'cut'"):
            fleet.schedule(FaultSpec.parse("cut:sd1@5+5"))
        fleet.schedule(FaultSpec.parse("drain:sd1@5=30"))
        fleet.inject(0, "link", duration_s=10.0)
        assert not fleet.states()[0].link_up
        fleet.step(6.0)
        assert abs(fleet.states()[1].battery_remaining_pct - 30.0) < 1.0
        fleet.step(5.0)
        assert fleet.states()[0].link_up  # cleared by the scheduler after its 10 s
    finally:
        fleet.stop()
