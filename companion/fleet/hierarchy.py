"""Hierarchical heartbeats: the client beats group leaders, each leader forwards to its group.

With one client beating every CD, an interval costs ``n_cd - 1`` beats that each carry the
view and the load list (``n_cd`` entries): ``O(n_cd²)`` bytes, all through the client. Here
the view minus the client is cut into groups of ``group_size`` (sorted ids, the same on
every CD: :func:`plan_groups`); the client beats only the first CD of each group, the
*leader*, with the whole view and load list, and the leader forwards the same beat (same
sender, term and evicted list) to the rest of its group and puts their answers in its own
(``BeatReply.relayed``). A member judges the forwarded beat exactly as one from the client
(``CoordinatorNode.handle_beat``), so every grant, and with it the lease and the
split-proof majority rule with the base-station witness, stays the member's own.

What a member needs is the view and the evicted list, not the loads (a new client learns
the loads from its first round's replies), so a leader forwards no load list and the view
only when the member has not acknowledged it yet, and the whole view every ``full_every``
beats (:class:`ViewThinner`). An interval then costs ``n/g`` beats of ``O(n)`` and ``n``
beats of ``O(1)``: with ``g ≈ √n`` (:func:`auto_group_size`), ``O(n^1.5)`` bytes, and the
client sends ``√n`` beats instead of ``n``.

**Two opinions before a loss.** Any CD the leaders' answers leave out (a dead leader's
whole group, a member its leader could not reach) is beaten by the client directly in the
same interval, so a CD is silent, and after ``miss_count`` intervals lost, only when both
its leader and the client failed to reach it (and the client's last probe with a full
interval's deadline failed too).
"""

from __future__ import annotations

import math
import threading
from collections.abc import Sequence
from dataclasses import replace
from typing import TYPE_CHECKING

from companion.fleet.heartbeat import Beat, BeatReply

if TYPE_CHECKING:
    from companion.fleet.membership import CoordinatorNode

MIN_GROUP_SIZE = 2
MAX_GROUP_SIZE = 10_000


def auto_group_size(n_cd: int) -> int:
    """Group size for ``n_cd`` CDs: ``⌈√n⌉``, so leaders and group members are about equal.

    >>> auto_group_size(80), auto_group_size(8)
    (9, 3)
    """
    return max(MIN_GROUP_SIZE, math.ceil(math.sqrt(max(n_cd, 1))))


def plan_groups(*, view: Sequence[str], client: str, group_size: int) -> dict[str, tuple[str, ...]]:
    """Leader -> the rest of its group, over the sorted view without the client.

    >>> plan_groups(view=["c0", "c1", "c2", "c3", "c4", "c5"], client="c0", group_size=2)
    {'c1': ('c2',), 'c3': ('c4',), 'c5': ()}
    """
    if group_size < MIN_GROUP_SIZE:
        raise ValueError(f"group_size must be >= {MIN_GROUP_SIZE}, got {group_size}")
    others = sorted(m for m in set(view) if m != client)
    return {
        others[i]: tuple(others[i + 1 : i + group_size]) for i in range(0, len(others), group_size)
    }


def group_of(*, view: Sequence[str], client: str, group_size: int, cd_id: str) -> tuple[str, ...]:
    """The CDs ``cd_id`` forwards the client's beat to: its group if it leads one, else none."""
    return plan_groups(view=view, client=client, group_size=group_size).get(cd_id, ())


class ViewThinner:
    """Per member: the view it acknowledged, and beats since it last got the view.

    >>> t = ViewThinner(full_every=3)
    >>> t.needs_view("c2", ("c0", "c2")), t.acked("c2", ("c0", "c2"))
    (True, None)
    >>> t.needs_view("c2", ("c0", "c2")), t.needs_view("c2", ("c0",))
    (False, True)
    """

    def __init__(self, *, full_every: int = 10) -> None:
        if full_every < 1:
            raise ValueError(f"full_every must be >= 1, got {full_every}")
        self.full_every = full_every
        self._acked: dict[str, tuple[tuple[str, ...], int]] = {}
        self._lock = threading.Lock()

    def needs_view(self, peer_id: str, view: tuple[str, ...]) -> bool:
        with self._lock:
            got = self._acked.get(peer_id)
            if got is None or got[0] != view or got[1] + 1 >= self.full_every:
                return True
            self._acked[peer_id] = (view, got[1] + 1)
            return False

    def acked(self, peer_id: str, view: tuple[str, ...]) -> None:
        """``peer_id`` answered a beat that carried ``view``."""
        with self._lock:
            self._acked[peer_id] = (view, 0)

    def forget(self, peer_id: str) -> None:
        """No answer: send the view next time (the peer may have restarted)."""
        with self._lock:
            self._acked.pop(peer_id, None)


def client_round(
    node: CoordinatorNode, peers: Sequence[str], *, group_size: int
) -> dict[str, BeatReply]:
    """One interval's beats of client ``node``: the leaders (and the witness), then directly
    every peer their answers left out. Returns every answer, relayed ones included."""
    plan = plan_groups(view=node.members, client=node.cd_id, group_size=group_size)
    first = [p for p in peers if p in plan or p not in node.members]
    replies = node.deliver(first, node._beat(group_size=group_size), timeout_s=_lead_s(node))
    missing = [p for p in peers if p not in replies]
    if missing:
        replies.update(node._send_all(missing))
    return replies


def _lead_s(node: CoordinatorNode) -> float:
    return node.config.beat_timeout_s


def forward(node: CoordinatorNode, beat: Beat, group: Sequence[str]) -> tuple[BeatReply, ...]:
    """Leader ``node`` hands the client's ``beat`` to ``group``: no load list, and the view
    only to members that have not acknowledged it. Their answers, in ``group`` order."""
    view = tuple(beat.members)
    base = replace(beat, group_size=0, loads_m={})
    # Half the client's deadline, so the leader's own answer still arrives in time.
    timeout_s = _lead_s(node) / 2
    need = [m for m in group if node.view_thinner.needs_view(m, view)]
    rest = [m for m in group if m not in need]
    got: dict[str, BeatReply] = {}
    if need:
        got.update(node.deliver(need, replace(base, members=view), timeout_s=timeout_s))
    if rest:
        got.update(node.deliver(rest, replace(base, members=()), timeout_s=timeout_s))
    for m in group:
        if m in got and got[m].accepted:
            if m in need:
                node.view_thinner.acked(m, view)
        else:
            node.view_thinner.forget(m)
    return tuple(got[m] for m in group if m in got)
