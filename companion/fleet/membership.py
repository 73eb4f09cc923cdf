"""A coordinator's view of the fleet: heartbeat roles, the load list, losses of CDs and SDs.

:class:`CoordinatorNode` is one CD's membership engine. It is transport- and
clock-agnostic: the owner calls :meth:`CoordinatorNode.tick` once per heartbeat
interval (see :func:`run_ticks` or the CD service's loop) and routes inbound
beats to :meth:`CoordinatorNode.handle_beat`. Losses come out as :class:`CdLoss`
events (to the ``on_lost`` callback and as :meth:`tick`'s return value); the
heartbeat client hands them to :func:`companion.fleet.recovery.recover_lost_cd`.

:class:`SdMonitor` (:mod:`companion.fleet.sdmonitor`) is the CD→SD heartbeat: each CD beats the SDs
:func:`assign_sds` gives it in the current view and reports silent ones.
"""

from __future__ import annotations

import threading
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, replace

from companion.fleet import hierarchy
from companion.fleet.election import ElectionState, Role, fencing_epoch, initial_client, majority
from companion.fleet.heartbeat import (
    Beat,
    BeatReply,
    ConfigError,
    HeartbeatConfig,
    HeartbeatTransport,
    LivenessTracker,
    PeerUnreachable,
)
from companion.fleet.sdmonitor import SdLoss, SdMonitor, assign_sds
from companion.fleet.witness import witness_client_step
from missions.clock import Clock

__all__ = [
    "CdLoss",
    "CoordinatorNode",
    "RoleChange",
    "SdLoss",
    "SdMonitor",
    "assign_sds",
]


@dataclass(frozen=True)
class CdLoss:
    """A CD the heartbeat client declared lost; ``epoch`` fences its reassignment."""

    cd_id: str
    detected_by: str
    term: int
    epoch: int
    detected_at_s: float
    last_seen_s: float
    was_client: bool
    survivors: tuple[str, ...]
    loads_m: dict[str, float]
    leaving: bool = False  # it said its autopilot took over (failsafe), not silence

    @property
    def silent_for_s(self) -> float:
        return self.detected_at_s - self.last_seen_s


@dataclass(frozen=True)
class RoleChange:
    cd_id: str
    role: Role
    term: int
    at_s: float


class CoordinatorNode:
    """One CD's heartbeat role, election state, committed view and load list.

    Parameters
    ----------
    cd_id : this coordinator's id.
    members : every CD of the fleet at start (ids sort into the standing order).
    clock : monotonic time for liveness.
    transport : delivers beats to other CDs.
    load_fn : this CD's load now: sum of its ACTIVE route lengths (m).
    config : interval and miss count.
    backoff_s : delay between successive ranks standing for election; defaults to
        one interval.
    on_lost, on_role : callbacks for losses (on the client) and role changes.
    witness : the base station's id: a voter that owns no requests, never stands while
        two or more CDs are in the view, and takes over from the last one
        (see :mod:`companion.fleet.witness`). With it, the fleet stays live down to one CD.
    group_size : when set, the client beats group leaders that forward to their groups
        (:mod:`companion.fleet.hierarchy`) once the view has more than that many other CDs;
        None beats every CD directly. Any node forwards when a beat asks it to.
    joining : a CD started mid-run (a spare) joins a running fleet: a server that follows no
        client and never stands until the client's first beat (its own election timer would
        start a term the fleet's client then loses to). The others add it by :meth:`join`.
    """

    def __init__(
        self,
        *,
        cd_id: str,
        members: Sequence[str],
        clock: Clock,
        transport: HeartbeatTransport,
        load_fn: Callable[[], float],
        config: HeartbeatConfig | None = None,
        backoff_s: float | None = None,
        on_lost: Callable[[CdLoss], None] | None = None,
        on_role: Callable[[RoleChange], None] | None = None,
        witness: str | None = None,
        group_size: int | None = None,
        joining: bool = False,
    ) -> None:
        if group_size is not None and not (
            hierarchy.MIN_GROUP_SIZE <= group_size <= hierarchy.MAX_GROUP_SIZE
        ):
            raise ConfigError(
                f"group_size must be in [{hierarchy.MIN_GROUP_SIZE}, "
                f"{hierarchy.MAX_GROUP_SIZE}] or None, got {group_size}"
            )
        self.group_size = group_size
        self.view_thinner = hierarchy.ViewThinner()
        if witness is not None and witness in members:
            raise ConfigError(f"the witness {witness!r} cannot also be a CD of {sorted(members)}")
        self.witness = witness
        self.is_witness = witness is not None and cd_id == witness
        if self.is_witness:
            members = [*members, cd_id]  # checked below as one of the ids, then dropped
        if cd_id not in members:
            raise ConfigError(f"{cd_id!r} is not among the fleet's CDs {sorted(members)}")
        if len(set(members)) != len(members):
            raise ConfigError(f"duplicate CD ids in {list(members)}")
        self.cd_id = cd_id
        self.clock = clock
        self.transport = transport
        self.load_fn = load_fn
        self.config = config or HeartbeatConfig()
        self.backoff_s = self.config.interval_s if backoff_s is None else backoff_s
        self.on_lost = on_lost
        self.on_role = on_role
        self.members: tuple[str, ...] = tuple(sorted(m for m in members if m != witness))
        self.configured: tuple[str, ...] = self.members  # every CD ever in the fleet
        first = initial_client(self.members)
        self.election = ElectionState(self_id=cd_id, term=1, client_id=first, granted={1: first})
        self.role = Role.CLIENT if first == cd_id else Role.SERVER
        self.joining = joining
        if joining:
            self.role = Role.SERVER
            self.election.client_id = None
            self.election.granted = {}
        self.loads_m: dict[str, float] = {m: 0.0 for m in self.members}
        self.liveness = LivenessTracker(clock=clock, timeout_s=self.config.timeout_s)
        self.liveness.watch(self.voters)
        self.handed_over_at_s: float | None = None
        self.acks_s: dict[str, float] = {}
        self.votes: set[str] = set()
        self.client_lost_at_s: float | None = None
        self.candidate_since_s: float | None = None
        self.former_client: str | None = None
        self.last_client_s: float = clock.monotonic()
        self.losses: list[CdLoss] = []
        self.leaving: str | None = None  # why this CD leaves (its autopilot took over)
        self.leaving_peers: set[str] = set()  # peers that answered "leaving"
        self.role_log: list[RoleChange] = [RoleChange(cd_id, self.role, 1, clock.monotonic())]
        self._seq = 0
        self._lock = threading.RLock()

    # -- properties -----------------------------------------------------------------
    @property
    def voters(self) -> tuple[str, ...]:
        """Who elects and grants leases: the view's CDs, and the witness as tie-breaker.

        The witness votes when the view has an even number of CDs, or one: an odd view keeps
        its own majority, so a dead base station costs it no fault tolerance.
        """
        n = len(self.members)
        if self.witness is not None and (n % 2 == 0 or n == 1):
            return (*self.members, self.witness)
        return self.members

    def _sole_survivor_rule(self) -> bool:
        """The witness acts alone only with one CD left in the view (a tie of two voters)."""
        return self.is_witness and len(self.members) <= 1

    @property
    def term(self) -> int:
        return self.election.term

    @property
    def client_id(self) -> str | None:
        return self.cd_id if self.role is Role.CLIENT else self.election.client_id

    @property
    def evicted(self) -> frozenset[str]:
        return frozenset(self.election.evicted)

    def has_lease(self) -> bool:
        """Whether a majority of the view acknowledged this client within ``lease_s``."""
        if self.role is not Role.CLIENT:
            return False
        if self.is_witness and not self.members:
            return True  # the base station holds the fleet alone: no CD left to share it
        now = self.clock.monotonic()
        voters = self.voters
        fresh = 1 + sum(
            1
            for p, t in self.acks_s.items()
            if p in voters and p != self.cd_id and now - t <= self.config.lease_s
        )
        return fresh >= majority(len(voters))

    def in_contact(self) -> bool:
        """Whether this CD hears the fleet now: a client holding its lease, or a server whose
        client beat it within the detection window (candidates and evicted CDs do not).

        A CD cut off from the fleet cannot tell a silent SD from its own silence: its SD
        losses would be false alarms (and would reach the base station late, on heal).
        """
        with self._lock:
            if self.role is Role.CLIENT:
                return self.has_lease()
            if self.role is Role.SERVER:
                return self.clock.monotonic() - self.last_client_s <= self.config.timeout_s
            return False

    def last_contact_s(self) -> float:
        """When this CD last heard the fleet: for a client, when a majority last acknowledged it;
        for a server, the client's last beat; ``-inf`` for candidates and evicted CDs.

        An SD silent only since then may be silent because this CD is (see :class:`SdMonitor`).
        """
        with self._lock:
            if self.role is Role.CLIENT:
                voters = self.voters
                need = majority(len(voters)) - 1
                if need <= 0 or (self.is_witness and not self.members):
                    return self.clock.monotonic()
                acks = sorted(
                    (t for p, t in self.acks_s.items() if p in voters and p != self.cd_id),
                    reverse=True,
                )
                return acks[need - 1] if len(acks) >= need else -float("inf")
            if self.role is Role.SERVER:
                return self.last_client_s
            return -float("inf")

    def next_epoch(self) -> int:
        """A fresh fencing epoch for one reassignment by this client."""
        with self._lock:
            self._seq += 1
            return fencing_epoch(term=self.term, seq=self._seq)

    # -- signs of life from outside the heartbeat -----------------------------------
    def observe(self, peer_id: str) -> None:
        """Any message from ``peer_id`` (a request, a MAVLink HEARTBEAT) counts as alive."""
        with self._lock:
            self.liveness.observe(peer_id)
            if peer_id == self.election.client_id:
                self.last_client_s = self.clock.monotonic()

    def link_lost(self, peer_id: str) -> None:
        """The MAVLink link to ``peer_id``'s vehicle was lost: count it as lost now."""
        with self._lock:
            self.liveness.link_lost(peer_id)
            if peer_id == self.election.client_id:
                self.last_client_s = -float("inf")

    def link_restored(self, peer_id: str) -> None:
        """The MAVLink link to ``peer_id`` is back (a lost CD stays evicted all the same)."""
        with self._lock:
            self.liveness.link_restored(peer_id)

    def join(self, peer_id: str) -> bool:
        """Add CD ``peer_id`` (started mid-run, ``joining``) to the view, with a full
        silence window from now; False when it is in the view or was declared lost."""
        with self._lock:
            if peer_id in self.members or peer_id in self.election.evicted:
                return False
            if peer_id == self.witness:
                raise ConfigError(f"the witness {peer_id!r} cannot join as a CD")
            self.members = tuple(sorted((*self.members, peer_id)))
            self.configured = tuple(sorted({*self.configured, peer_id}))
            self.loads_m.setdefault(peer_id, 0.0)
            self.liveness.since_s[peer_id] = self.clock.monotonic()
            self.liveness.last_seen_s.pop(peer_id, None)
            return True

    def leave(self, reason: str) -> None:
        """Leave the fleet for good (this CD's autopilot took over): stop beating, and answer
        every beat with ``leaving``, which makes the client drop this CD at once."""
        with self._lock:
            self.leaving = reason
            self._set_role(Role.EVICTED)

    # -- inbound ---------------------------------------------------------------------
    def handle_beat(self, beat: Beat) -> BeatReply:
        """A beat from the client or a candidate: grant, update the view and loads, answer.

        A group leader (``beat.group_size``) then forwards the beat to its group, outside
        the lock, and answers with their replies too.
        """
        with self._lock:
            reply = self._answer(beat)
            group: tuple[str, ...] = ()
            if reply.accepted and beat.group_size and beat.members:
                group = hierarchy.group_of(
                    view=beat.members,
                    client=beat.sender_id,
                    group_size=beat.group_size,
                    cd_id=self.cd_id,
                )
        if not group:
            return reply
        return replace(reply, relayed=hierarchy.forward(self, beat, group))

    def _answer(self, beat: Beat) -> BeatReply:
        with self._lock:
            now = self.clock.monotonic()
            self.liveness.observe(beat.sender_id)
            load = float(self.load_fn())
            if self.leaving is not None:
                return BeatReply(
                    self.cd_id, self.term, False, load, reason=self.leaving, leaving=True
                )
            if self.role is Role.EVICTED:
                return BeatReply(
                    self.cd_id, self.term, False, load, evicted=False, reason="I am evicted"
                )
            if beat.sender_id in self.election.evicted:
                return BeatReply(
                    self.cd_id,
                    self.term,
                    False,
                    load,
                    evicted=True,
                    reason=f"{beat.sender_id} was declared lost",
                )
            if self.cd_id in beat.evicted:
                self._set_role(Role.EVICTED)
                return BeatReply(self.cd_id, self.term, False, load, reason="I was declared lost")
            client_fresh = (self.role is Role.CLIENT and self.has_lease()) or (
                self.role is not Role.CLIENT and now - self.last_client_s <= self.config.timeout_s
            )
            if self.role is Role.CLIENT and beat.term > self.term and client_fresh:
                return BeatReply(
                    self.cd_id, self.term, False, load, reason="client holds its lease"
                )
            ok, why = self.election.consider(
                sender=beat.sender_id,
                term=beat.term,
                client_fresh=client_fresh and self.role is not Role.CLIENT,
            )
            if not ok:
                return BeatReply(self.cd_id, self.term, False, load, reason=why)
            if self.role in (Role.CLIENT, Role.CANDIDATE):
                self._set_role(Role.SERVER)
            self.last_client_s = now
            self.client_lost_at_s = None
            self.candidate_since_s = None
            self.joining = False  # a client took it: an ordinary server from now on
            self.election.evicted.update(beat.evicted)
            if beat.members and (self.cd_id in beat.members or self.is_witness):
                self.members = tuple(sorted(m for m in beat.members if m != self.witness))
            for cd, v in beat.loads_m.items():
                if cd != self.cd_id:
                    self.loads_m[cd] = float(v)
            self.loads_m[self.cd_id] = load
            for gone in [k for k in self.loads_m if k not in self.members]:
                del self.loads_m[gone]
            return BeatReply(self.cd_id, self.term, True, load)

    # -- the periodic step -----------------------------------------------------------
    def tick(self) -> list[CdLoss]:
        """One heartbeat interval's work for whatever role this node holds now."""
        with self._lock:
            if self.role is Role.EVICTED:
                return []
            if self.role is Role.SERVER:
                self._server_step()
            if self.role is Role.CANDIDATE:
                self._candidate_step()
            if self.role is Role.CLIENT:
                return self._client_step()
            return []

    def _peers(self) -> list[str]:
        """Who this node beats: the view's other CDs and the witness; a witness holding the
        fleet alone also beats every configured CD, to find one that is back."""
        peers = [m for m in self.members if m != self.cd_id]
        if self.witness is not None and not self.is_witness:
            peers.append(self.witness)  # beaten always: it must know the view to be a witness
        if self.is_witness and self.role is Role.CLIENT and not self.members:
            peers += [c for c in self.configured if c not in peers]
        return peers

    def _beat(self, *, group_size: int = 0) -> Beat:
        return Beat(
            sender_id=self.cd_id,
            term=self.term,
            members=self.members,
            loads_m=dict(self.loads_m),
            t_wall_s=self.clock.wall(),
            # The witness holding the fleet alone re-admits whoever answers (see witness.py).
            evicted=()
            if self.is_witness and self.role is Role.CLIENT and not self.members
            else tuple(sorted(self.election.evicted)),
            group_size=group_size,
        )

    def _send_all(
        self, peers: Iterable[str], *, timeout_s: float | None = None, group_size: int = 0
    ) -> dict[str, BeatReply]:
        timeout_s = self.config.beat_timeout_s if timeout_s is None else timeout_s
        return self.deliver(list(peers), self._beat(group_size=group_size), timeout_s=timeout_s)

    def deliver(self, peers: list[str], beat: Beat, *, timeout_s: float) -> dict[str, BeatReply]:
        """``beat`` to each of ``peers`` at once; the answers, a leader's relayed ones too."""
        fan_out = getattr(self.transport, "send_beats", None)
        if fan_out is not None:
            # All at once: a tick costs one beat timeout, however many peers are silent.
            got = fan_out(peers, beat, timeout_s=timeout_s)
        else:
            got = {}
            for p in peers:
                try:
                    got[p] = self.transport.send_beat(p, beat, timeout_s=timeout_s)
                except PeerUnreachable as exc:
                    got[p] = exc
        replies: dict[str, BeatReply] = {}
        for p in peers:
            r = got.get(p)
            if isinstance(r, BeatReply):
                for i, rr in enumerate((r, *r.relayed)):
                    who = p if i == 0 else rr.sender_id
                    if rr.leaving:  # an answer, but a goodbye: lost now, not after the window
                        self.liveness.link_lost(who)
                        self.leaving_peers.add(who)
                        continue
                    if i == 0:
                        replies[p] = rr
                    else:
                        replies.setdefault(who, rr)
                    self.liveness.observe(who)
        return replies

    def _handle_replies(self, replies: dict[str, BeatReply]) -> bool:
        """Process answers; False when this node had to step down or was evicted."""
        now = self.clock.monotonic()
        for p, r in replies.items():
            if r.evicted:
                self._set_role(Role.EVICTED)
                return False
            if r.term > self.term:
                self.election.term = r.term
                self.election.client_id = None
                self.last_client_s = now  # give the newer client a full window to reach us
                self._set_role(Role.SERVER)
                return False
            if r.accepted:
                self.acks_s[p] = now
                self.loads_m[p] = r.load_m
                if self.role is Role.CANDIDATE:
                    self.votes.add(p)
        return True

    def _server_step(self) -> None:
        now = self.clock.monotonic()
        client = self.election.client_id
        if self.joining or now - self.last_client_s <= self.config.timeout_s:
            return
        if self.is_witness and not self._sole_survivor_rule():
            return  # two or more CDs in the view: they elect among themselves
        if self.client_lost_at_s is None:
            self.client_lost_at_s = now
        order = [m for m in self.members if m != client and m not in self.election.evicted]
        if self.is_witness:
            order = []  # the last CD went silent: the witness stands at once
        rank = order.index(self.cd_id) if self.cd_id in order else len(order)
        if now - self.client_lost_at_s >= rank * self.backoff_s:
            if client is not None:
                self.former_client = client
            self._stand()

    def _stand(self) -> None:
        self.election.stand()
        self.votes = {self.cd_id}
        self.candidate_since_s = self.clock.monotonic()
        self._set_role(Role.CANDIDATE)

    def _candidate_step(self) -> None:
        now = self.clock.monotonic()
        replies = self._send_all(self._peers())
        if not self._handle_replies(replies):
            return
        # The witness wins the two-voter tie against a silent last CD: that CD's lease needed
        # the witness's acknowledgement, which stopped timeout_s > lease_s ago.
        voters = set(self.voters)
        if len(self.votes & voters) >= majority(len(voters)) or self._sole_survivor_rule():
            lost_client = self.former_client
            self.election.client_id = self.cd_id
            self._seq = 0
            for p in self.members:
                if p != self.cd_id and p not in self.votes and p != lost_client:
                    self.liveness.since_s[p] = now  # a full window to hear from us first
                    self.liveness.last_seen_s.pop(p, None)
            self._set_role(Role.CLIENT)
        elif (
            self.candidate_since_s is not None
            and now - self.candidate_since_s > self.config.timeout_s
        ):
            self._stand()  # no majority this term: try the next one

    def _client_step(self) -> list[CdLoss]:
        all_peers = self._peers()
        if self.group_size is not None and len(self.members) - 1 > self.group_size:
            replies = hierarchy.client_round(self, all_peers, group_size=self.group_size)
        else:
            replies = self._send_all(all_peers)
        if not self._handle_replies(replies):
            return []
        if self.is_witness:
            return self._witness_client_step(replies)
        self.loads_m[self.cd_id] = float(self.load_fn())
        if not self.has_lease():
            return []  # cut off from a majority: declare nothing, move nothing
        peers = [m for m in self.members if m != self.cd_id]  # the witness is never lost
        silent = self.liveness.silent(peers)
        if silent:
            # Verdict only after a last direct probe with a full interval's deadline: a peer
            # starved by its host's load (not dead) answers it late but answers.
            if not self._handle_replies(self._send_all(silent, timeout_s=self.config.interval_s)):
                return []
            silent = self.liveness.silent(peers)
        now = self.clock.monotonic()
        if not silent:
            return []
        survivors = tuple(m for m in self.members if m not in silent)
        witness_fresh = self.witness in self.voters and (
            now - self.acks_s.get(self.witness, -float("inf")) <= self.config.lease_s
        )
        if len(survivors) + int(witness_fresh) < majority(len(self.voters)):
            return []  # would drop below a majority of the view in one step: wait
        losses = []
        for cd in silent:
            loss = CdLoss(
                cd_id=cd,
                detected_by=self.cd_id,
                term=self.term,
                epoch=self.next_epoch(),
                detected_at_s=now,
                last_seen_s=self.liveness.last_s(cd),
                was_client=(cd == self.former_client),
                survivors=survivors,
                loads_m={m: self.loads_m.get(m, 0.0) for m in survivors},
                leaving=cd in self.leaving_peers,
            )
            losses.append(loss)
            self.election.evicted.add(cd)
            self.loads_m.pop(cd, None)
            self.acks_s.pop(cd, None)
        self.members = survivors
        # The smaller view's lease counts only acknowledgements of beats that carry it, so the
        # witness knows the view before anyone acts on it.
        self.acks_s.clear()
        self.losses.extend(losses)
        if self.on_lost is not None:
            for loss in losses:
                self.on_lost(loss)
        return losses

    def _witness_client_step(self, replies: dict[str, BeatReply]) -> list[CdLoss]:
        """The base station holds the fleet: declare the last CD lost, then admit one back."""
        return witness_client_step(self, replies)

    def _set_role(self, role: Role) -> None:
        if role is self.role:
            return
        self.role = role
        change = RoleChange(self.cd_id, role, self.term, self.clock.monotonic())
        self.role_log.append(change)
        if self.on_role is not None:
            self.on_role(change)
