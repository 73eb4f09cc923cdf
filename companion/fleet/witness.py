"""The base station as witness: the fleet stays live down to its last coordinator, and past it.

Leases need a majority of the voters (:mod:`companion.fleet.election`). Without a
witness the voters are the view's CDs, so a lone survivor of two never holds a lease:
it cannot tell a dead peer from a partition, and nothing moves the dead CD's requests.
The witness is one more voter: the base station, which owns no requests while CDs
are up, grants and acknowledges like any member, and never stands while two or more
CDs are in the view. A :class:`~companion.fleet.membership.CoordinatorNode` built with
``cd_id == witness`` is the witness; CDs built with ``witness=`` count it.

Why it stays split-proof (the argument is the majority one, with one more voter)
--------------------------------------------------------------------------------
* Voters are ``view + {witness}``; every rule of the election (one grant per term,
  lease ``lease_s < timeout_s``, fencing epochs) is unchanged, only counted over them.
  Two majorities of the same voter set share a voter, so two clients cannot hold a
  lease at once; the witness is simply the shared voter when the CDs split evenly.
* A view shrinks only when ``survivors + fresh witness`` is a majority of the old
  voters, and then every acknowledgement is forgotten: the smaller view's lease counts
  only acks of beats that carry it, so the witness knows a view before it is acted on.
* **Last CD.** With one CD ``c`` left the voters are ``{c, witness}``. ``c`` holds its
  lease only while the witness acked it within ``lease_s``. The witness takes over
  (term + 1) only after ``c`` was silent to it for ``timeout_s > lease_s``, and from
  then on refuses ``c``'s old term; so ``c`` cannot act any more when the witness
  starts to. The tie of two voters goes to the witness, and only in this case: with
  two or more CDs in the view the witness never stands (a partition ``{c1, c2} | {bs}``
  leaves the CDs their majority and the base station nothing).
* **Taking over** is a :class:`~companion.fleet.membership.CdLoss` like any other,
  with the witness as the only survivor: ``recover_lost_cd`` moves the last CD's
  requests to the base station under a fencing epoch of the new term.
* **A slow last CD.** If the last CD answers the witness's first beats as client (it
  was stalled, not dead), the witness steps down the same way: it never keeps the
  client role while a CD of its view answers.
* **Handing back.** Holding the fleet alone, the witness beats every configured CD
  (its beats then name nobody evicted: no one else can act, and anything stale is
  fenced by epochs). A CD that accepts is admitted; the witness's own requests move to
  it by the same ``recover_lost_cd`` (a "loss" of the witness's ownership with the
  admitted CDs as survivors); after one beat that carries the new view the witness
  steps down and leaves the CDs ``2 * timeout_s`` to elect among themselves (the
  admitted CD stands after ``timeout_s``; the witness grants it).
* **Not covered.** Two of three voters lost within one detection window (say the
  base station and one of two CDs) leave the survivor without a majority: it waits,
  which is safe; any majority of voters alive and connected makes progress.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from companion.fleet.election import Role
from companion.fleet.heartbeat import BeatReply

if TYPE_CHECKING:
    from companion.fleet.membership import CdLoss, CoordinatorNode


def witness_client_step(node: CoordinatorNode, replies: dict[str, BeatReply]) -> list[CdLoss]:
    """One interval of the witness holding the fleet (after the last CD went silent)."""
    # deferred: breaks an import cycle with companion.fleet.membership
    from companion.fleet.membership import CdLoss

    now = node.clock.monotonic()
    out: list[CdLoss] = []
    silent = [m for m in node.liveness.silent(node.members) if m not in replies]
    if silent:
        for cd in silent:
            out.append(
                CdLoss(
                    cd_id=cd,
                    detected_by=node.cd_id,
                    term=node.term,
                    epoch=node.next_epoch(),
                    detected_at_s=now,
                    last_seen_s=node.liveness.last_s(cd),
                    was_client=(cd == node.former_client),
                    survivors=(node.cd_id,),
                    loads_m={node.cd_id: 0.0},
                )
            )
            node.election.evicted.add(cd)
            node.loads_m.pop(cd, None)
            node.acks_s.pop(cd, None)
        node.members = tuple(m for m in node.members if m not in silent)
        node.handed_over_at_s = None
    if not node.members:
        back = sorted(p for p, r in replies.items() if r.accepted and p in node.configured)
        if back:
            node.election.evicted.difference_update(back)
            node.members = tuple(back)
            for cd in back:
                node.loads_m[cd] = replies[cd].load_m
            out.append(
                CdLoss(
                    cd_id=node.cd_id,  # the witness's ownership moves to the admitted CDs
                    detected_by=node.cd_id,
                    term=node.term,
                    epoch=node.next_epoch(),
                    detected_at_s=now,
                    last_seen_s=now,
                    was_client=False,
                    survivors=tuple(back),
                    loads_m={cd: replies[cd].load_m for cd in back},
                )
            )
            node.handed_over_at_s = now
    elif (node.handed_over_at_s is not None or not out) and all(
        m in replies and replies[m].accepted for m in node.members
    ):
        # Every CD of the view acked a beat carrying it (admitted ones, or a last CD that was
        # only slow, not dead): the CDs elect a client among themselves again.
        node.handed_over_at_s = None
        node.election.client_id = None
        node.last_client_s = now + node.config.timeout_s  # the grace: they stand first
        node.client_lost_at_s = None
        node._set_role(Role.SERVER)
    node.losses.extend(out)
    if node.on_lost is not None:
        for loss in out:
            node.on_lost(loss)
    return out


def holds_fleet(node: CoordinatorNode) -> bool:
    """Whether ``node`` is the witness acting as the fleet's coordinator now."""
    return node.is_witness and node.role is Role.CLIENT
