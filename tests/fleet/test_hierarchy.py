"""Hierarchical heartbeats: leaders forward the client's beat; grants, losses and the
split-proof rule stay those of the flat fleet."""

from __future__ import annotations

from collections import Counter
from collections.abc import Callable

import pytest

from companion.fleet.election import Role
from companion.fleet.grpc_adapter import beat_from_pb, beat_to_pb, reply_from_pb, reply_to_pb
from companion.fleet.heartbeat import Beat, BeatReply, ConfigError, HeartbeatConfig
from companion.fleet.hierarchy import plan_groups
from companion.fleet.local import LocalEndpoint, LocalFleet
from missions.clock import VirtualClock

CFG = HeartbeatConfig(interval_s=2.0, miss_count=3)


def fleet(n: int, *, group_size: int | None = 4, witness: str | None = None) -> LocalFleet:
    return LocalFleet(
        cd_ids=[f"cd{i:02d}" for i in range(n)],
        clock=VirtualClock(),
        config=CFG,
        group_size=group_size,
        witness=witness,
    )


def count_sends(f: LocalFleet) -> Counter[tuple[str, str]]:
    """(sender, receiver) of every beat delivered from now on."""
    sent: Counter[tuple[str, str]] = Counter()
    for cd, node in f.nodes.items():
        inner = node.transport
        assert isinstance(inner, LocalEndpoint)

        def send(
            peer: str, beat: Beat, *, timeout_s: float, _i: LocalEndpoint = inner, _cd: str = cd
        ) -> BeatReply:
            reply = _i.send_beat(peer, beat, timeout_s=timeout_s)
            sent[(_cd, peer)] += 1
            return reply

        node.transport = type("Counting", (), {"send_beat": staticmethod(send)})()
    return sent


def assert_no_split(f: LocalFleet) -> None:
    acting = f.clients(acting=True)
    assert len(acting) <= 1, f"two acting clients: {acting}"
    terms: dict[int, str] = {}
    for n in f.nodes.values():
        for rc in n.role_log:
            if rc.role is Role.CLIENT:
                assert terms.setdefault(rc.term, rc.cd_id) == rc.cd_id


def test_the_client_beats_only_the_leaders_and_every_cd_grants_it() -> None:
    f = fleet(20)
    sent = count_sends(f)
    f.step(4)
    client = f.nodes["cd00"]
    assert client.role is Role.CLIENT and client.has_lease()
    assert all(n.in_contact() and n.client_id == "cd00" for n in f.alive())
    leaders = plan_groups(view=client.members, client="cd00", group_size=4)
    assert len(leaders) == 5
    by_client = {peer for (src, peer) in sent if src == "cd00"}
    assert by_client == set(leaders), "the client beat group members directly"
    # Every member heard the client through its leader, once per interval.
    for leader, members in leaders.items():
        for m in members:
            assert sent[(leader, m)] == 4
    assert not f.losses
    # The load list still reaches the client from every CD (through the relayed answers).
    assert set(client.loads_m) == set(client.members)


def test_flat_and_hierarchical_fleets_agree_on_the_loss_of_a_server() -> None:
    for group_size in (None, 4):
        f = fleet(20, group_size=group_size)
        f.step(2)
        f.kill("cd07")  # a member of the second group (cd05 leads cd05..cd08)
        f.step(6)
        assert [lo.cd_id for lo in f.losses] == ["cd07"], group_size
        # The smaller view reached every CD, through the leaders (who forward it as it changed).
        assert all(n.members == f.nodes["cd00"].members for n in f.alive()), group_size
        assert "cd07" not in f.nodes["cd00"].members


def test_a_dead_leader_is_lost_alone_and_its_group_is_beaten_directly() -> None:
    f = fleet(20)
    f.step(2)
    sent = count_sends(f)
    f.kill("cd01")  # leads cd01..cd04
    f.step(6)
    assert [lo.cd_id for lo in f.losses] == ["cd01"]
    assert all(n.client_id == "cd00" and n.in_contact() for n in f.alive())
    assert all(n.role is not Role.CANDIDATE for n in f.alive())
    # While cd01 was silent but not yet lost, the client reached cd02..cd04 itself.
    assert all(sent[("cd00", m)] >= 1 for m in ("cd02", "cd03", "cd04"))


def test_a_member_cut_from_its_leader_only_is_not_lost() -> None:
    f = fleet(20)
    f.step(2)
    sent = count_sends(f)
    base: Callable[[str, str], bool] = f.network.can_talk

    def cut(a: str, b: str) -> bool:  # the radio link cd05 <-> cd06 only
        return base(a, b) and {a, b} != {"cd05", "cd06"}

    f.network.can_talk = cut  # type: ignore[method-assign]
    f.step(10)
    assert not f.losses
    assert f.nodes["cd06"].in_contact()
    assert sent[("cd00", "cd06")] == 10  # the second opinion, every interval


def test_the_client_dies_and_the_survivors_elect_one_and_go_on_hierarchically() -> None:
    f = fleet(20)
    f.step(2)
    f.kill("cd00")
    for _ in range(12):
        f.step()
        assert_no_split(f)
    assert f.clients(acting=True) == ["cd01"]
    assert [lo.cd_id for lo in f.losses] == ["cd00"]
    sent = count_sends(f)
    f.step()
    leaders = plan_groups(view=f.nodes["cd01"].members, client="cd01", group_size=4)
    assert {peer for (src, peer) in sent if src == "cd01"} == set(leaders)


@pytest.mark.parametrize("minority", [{"cd00", "cd01", "cd02", "cd03"}, {"cd05", "cd06", "cd07"}])
def test_a_partition_with_the_witness_elects_one_client_and_heals_without_split(
    minority: set[str],
) -> None:
    f = fleet(10, group_size=3, witness="bs")
    f.step(3)
    rest = {n for n in f.nodes if n not in minority}
    f.network.partition(minority, rest)
    for _ in range(20):
        f.step()
        assert_no_split(f)
    lost = {lo.cd_id for lo in f.losses}
    assert lost == minority
    f.network.heal()
    for _ in range(10):
        f.step()
        assert_no_split(f)
    assert {lo.cd_id for lo in f.losses} == lost, "healing made a second loss"
    assert len(f.clients(acting=True)) == 1


def test_a_bad_group_size_is_refused() -> None:
    with pytest.raises(ConfigError, match="group_size"):
        fleet(5, group_size=1)


def test_group_size_and_relayed_answers_survive_the_wire() -> None:
    beat = Beat(
        sender_id="cd00",
        term=3,
        members=("cd00", "cd01", "cd02"),
        loads_m={"cd00": 5.0, "cd01": 7.0, "cd02": 0.0},
        t_wall_s=1.7e9,
        group_size=2,
    )
    assert beat_from_pb(beat_to_pb(beat, seq=1)) == beat
    member = BeatReply("cd02", 3, True, 120.0)
    leader = BeatReply("cd01", 3, True, 7.0, relayed=(member,))
    got = reply_from_pb(reply_to_pb(leader, seq=1, t_wall_s=1.7e9, client_id="cd00"))
    assert got == leader
