"""A thinned load list keeps its meaning on the wire: what a beat leaves out is not a zero."""

from __future__ import annotations

from companion.fleet.grpc_adapter import beat_from_pb, beat_to_pb
from companion.fleet.heartbeat import Beat
from companion.fleet.loadlist import LoadListThinner
from missions.proto import aeroresq_pb2 as pb
from missions.proto.rpc import merged_loads


def _wire(beat: Beat) -> pb.HeartbeatRequest:
    return pb.HeartbeatRequest.FromString(beat_to_pb(beat, seq=1).SerializeToString())


def test_a_thinned_beat_carries_its_members_but_not_the_loads_it_left_out() -> None:
    thinner = LoadListThinner(tol_m=50.0, full_every=10)
    loads = {"cd0": 900.0, "cd1": 400.0, "cd2": 1200.0}
    thinner.outgoing("cd1", loads)
    thinner.acked("cd1")
    thinned = thinner.outgoing("cd1", {**loads, "cd2": 1500.0})
    assert thinned == {"cd2": 1500.0}
    beat = Beat(
        sender_id="cd0",
        term=2,
        members=("cd0", "cd1", "cd2"),
        loads_m=thinned,
        t_wall_s=1.7e9,
    )
    got = beat_from_pb(_wire(beat))
    assert got.members == ("cd0", "cd1", "cd2")
    assert got.loads_m == {"cd2": 1500.0}  # not cd0 = cd1 = 0.0


def test_the_service_keeps_the_loads_a_beat_omitted_and_drops_members_that_left() -> None:
    full = _wire(
        Beat("cd0", 2, ("cd0", "cd1", "cd2"), {"cd0": 900.0, "cd1": 400.0, "cd2": 1.0}, 1.7e9)
    )
    last = merged_loads({}, full.loads)
    thin = _wire(Beat("cd0", 2, ("cd0", "cd1"), {"cd1": 450.0}, 1.7e9 + 30))
    now = merged_loads(last, thin.loads)
    assert {c: ld.load_m for c, ld in now.items()} == {"cd0": 900.0, "cd1": 450.0}
