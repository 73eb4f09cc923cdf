"""The fleet layer over gRPC: heartbeat transports, the Heartbeat servicer, Reassign calls, the runner.

* :class:`GrpcHeartbeatTransport` meets :class:`~companion.fleet.heartbeat.HeartbeatTransport`
  and :class:`~companion.fleet.heartbeat.SdHeartbeatTransport` over the ``Coordinator`` and
  ``ServiceDrone`` services (missions/proto/aeroresq.proto);
* :func:`heartbeat_handler` answers ``Coordinator.Heartbeat`` through a
  :class:`~companion.fleet.membership.CoordinatorNode`; :class:`FleetHeartbeatServicer` serves
  only that, :func:`fleet_coordinator_service` wraps the CD's full ``CoordinatorService``;
* :class:`GrpcReassignNotifier` is the ``notify`` of :func:`~companion.fleet.recovery.recover_lost_cd`;
* :class:`HeartbeatRunner` ticks a node (and its SD monitor and recovery sweep) every interval.

On the wire the load list doubles as the committed view (one ``CdLoad`` per member),
the ``term`` is the election's fencing term, and ``evicted`` lists the CDs declared lost.
"""

from __future__ import annotations

import itertools
import threading
from collections.abc import Callable, Mapping
from dataclasses import replace
from typing import Any

import grpc

from companion.fleet.heartbeat import (
    Beat,
    BeatReply,
    PeerUnreachable,
    SdBeat,
    SdBeatReply,
)
from companion.fleet.hierarchy import MAX_GROUP_SIZE, MIN_GROUP_SIZE
from companion.fleet.loadlist import LoadListThinner
from companion.fleet.membership import CoordinatorNode, SdMonitor, assign_sds
from companion.fleet.recovery import RecoveryService
from missions.clock import Clock
from missions.proto import aeroresq_pb2 as pb
from missions.proto import aeroresq_pb2_grpc as pbg
from missions.proto.rpc import (
    FleetTLS,
    abort_invalid,
    abort_status,
    make_channel,
    merged_loads,
    require_text,
)


def beat_to_pb(beat: Beat, *, seq: int = 0) -> pb.HeartbeatRequest:
    return pb.HeartbeatRequest(
        sender_id=beat.sender_id,
        seq=seq,
        t_wall_s=beat.t_wall_s,
        client_id=beat.sender_id,
        term=beat.term,
        evicted=list(beat.evicted),
        group_size=beat.group_size,
        loads=[
            pb.CdLoad(
                c_id=m,
                load_m=float(beat.loads_m.get(m, 0.0)),
                t_wall_s=beat.t_wall_s,
                omitted=m not in beat.loads_m,
            )
            for m in beat.members
        ],
    )


def beat_from_pb(req: pb.HeartbeatRequest) -> Beat:
    return Beat(
        sender_id=req.sender_id,
        term=int(req.term),
        members=tuple(ld.c_id for ld in req.loads),
        loads_m={ld.c_id: ld.load_m for ld in req.loads if not ld.omitted},
        t_wall_s=req.t_wall_s,
        evicted=tuple(req.evicted),
        group_size=int(req.group_size),
    )


def reply_to_pb(
    reply: BeatReply, *, seq: int, t_wall_s: float, client_id: str | None
) -> pb.HeartbeatReply:
    return pb.HeartbeatReply(
        responder_id=reply.sender_id,
        seq=seq,
        t_wall_s=t_wall_s,
        load=pb.CdLoad(c_id=reply.sender_id, load_m=reply.load_m, t_wall_s=t_wall_s),
        client_id=client_id or "",
        term=reply.term,
        accepted=reply.accepted,
        reason=reply.reason,
        sender_evicted=reply.evicted,
        leaving=reply.leaving,
        relayed=[
            reply_to_pb(r, seq=seq, t_wall_s=t_wall_s, client_id=client_id) for r in reply.relayed
        ],
    )


def reply_from_pb(msg: pb.HeartbeatReply) -> BeatReply:
    return BeatReply(
        sender_id=msg.responder_id,
        term=int(msg.term),
        accepted=msg.accepted,
        load_m=msg.load.load_m,
        evicted=msg.sender_evicted,
        reason=msg.reason,
        leaving=msg.leaving,
        # One level only: a member's answer never carries relayed ones of its own.
        relayed=tuple(replace(reply_from_pb(r), relayed=()) for r in msg.relayed),
    )


# A beat may claim at most this many terms above the receiver's: a CD cut off from the fleet
# stands once per timeout (about a term every few seconds, weeks of candidacy), while a term
# near 2**64 would overflow every fencing epoch (term * EPOCH_STRIDE) and fence out the fleet.
MAX_TERM_LEAP = 1_000_000


def beat_refusal(node: CoordinatorNode, request: pb.HeartbeatRequest) -> str | None:
    """Why a beat is refused before it reaches the election (None: hand it on).

    Holds in plaintext mode too, where ``sender_id`` is only what the sender says: the
    sender must be a CD this node knows (in its view, or declared lost) and its term
    within :data:`MAX_TERM_LEAP` of this node's.
    """
    known = set(node.members) | set(node.evicted)
    if request.sender_id not in known:
        return f"sender_id: {request.sender_id!r} is not a coordinator of this fleet"
    if request.term > node.term + MAX_TERM_LEAP:
        return (
            f"term: {request.term} is more than {MAX_TERM_LEAP} terms past this node's "
            f"term {node.term}"
        )
    return None


def heartbeat_handler(
    node: CoordinatorNode,
) -> Callable[[pb.HeartbeatRequest, grpc.ServicerContext], pb.HeartbeatReply]:
    """``Coordinator.Heartbeat`` answered by ``node`` (bad fields are INVALID_ARGUMENT)."""

    def handle(request: pb.HeartbeatRequest, context: grpc.ServicerContext) -> pb.HeartbeatReply:
        require_text(context, "sender_id", request.sender_id)
        for i, load in enumerate(request.loads):
            if not load.c_id:
                abort_invalid(context, f"loads[{i}].c_id", "must not be empty")
            if not load.load_m >= 0:
                abort_invalid(context, f"loads[{i}].load_m", f"{load.load_m} is not a load >= 0")
        if request.term < 1:
            abort_invalid(context, "term", f"{request.term} is not an election term (>= 1)")
        if request.group_size and not (
            MIN_GROUP_SIZE <= request.group_size <= min(MAX_GROUP_SIZE, len(request.loads))
        ):
            abort_invalid(
                context,
                "group_size",
                f"{request.group_size} is not in [{MIN_GROUP_SIZE}, the view's size]",
            )
        refused = beat_refusal(node, request)
        if refused is not None:
            abort_status(context, grpc.StatusCode.PERMISSION_DENIED, refused)
        reply = node.handle_beat(beat_from_pb(request))
        return reply_to_pb(
            reply, seq=request.seq, t_wall_s=node.clock.wall(), client_id=node.client_id
        )

    return handle


class FleetHeartbeatServicer(pbg.CoordinatorServicer):
    """A Coordinator service that answers only Heartbeat (the rest: UNIMPLEMENTED)."""

    def __init__(self, node: CoordinatorNode) -> None:
        self._handle = heartbeat_handler(node)

    def Heartbeat(
        self, request: pb.HeartbeatRequest, context: grpc.ServicerContext
    ) -> pb.HeartbeatReply:
        return self._handle(request, context)


def fleet_coordinator_service(service: Any, node: CoordinatorNode) -> Any:
    """Make a CD's ``CoordinatorService`` answer heartbeats through ``node`` (returns it).

    Its own Heartbeat hook (``on_heartbeat``) still sees every beat, and ``last_loads``
    stays current.
    """
    handle = heartbeat_handler(node)
    hook = getattr(service, "on_heartbeat", None)

    def heartbeat(request: pb.HeartbeatRequest, context: grpc.ServicerContext) -> pb.HeartbeatReply:
        reply = handle(request, context)
        if request.loads:  # a group leader's forwarded beat carries none: keep the last list
            service.last_loads = merged_loads(service.last_loads, request.loads)
        if hook is not None:
            hook(request)
        return reply

    service.Heartbeat = heartbeat
    return service


# A beat's gRPC deadline never drops below this much wall time, however fast the clock runs.
MIN_DEADLINE_WALL_S = 0.05


def wall_timeout_s(timeout_s: float, clock: Clock | None) -> float:
    """A timeout in ``clock`` seconds as the wall seconds a gRPC deadline takes.

    gRPC deadlines run on real time; the heartbeat rule runs on the fleet clock, which an
    emulation speeds up ``speedup`` times (``SystemClock(speedup=K)``).

    >>> from missions.clock import SystemClock
    >>> wall_timeout_s(5.0, SystemClock(speedup=10.0))
    0.5
    """
    speedup = float(getattr(clock, "speedup", 1.0) or 1.0)
    return max(timeout_s / speedup, MIN_DEADLINE_WALL_S)


class GrpcHeartbeatTransport:
    """Beats over gRPC to ``cd_targets`` / ``sd_targets`` (id -> ``host:port``).

    The ``timeout_s`` of each send is in seconds of ``clock`` (the heartbeat rule's time);
    it becomes a gRPC deadline in wall seconds (:func:`wall_timeout_s`). Without the
    conversion a sped-up fleet waited ``speedup`` times too long on a silent peer: a beat
    stalled by a network cut was still in flight when the cut healed, got its late answer,
    and the cut CD was never declared lost.

    ``thinner`` keeps each CD beat's load list to what the peer has not heard
    (:mod:`companion.fleet.loadlist`); None sends the whole list every beat.
    """

    def __init__(
        self,
        *,
        cd_targets: Mapping[str, str] | None = None,
        sd_targets: Mapping[str, str] | None = None,
        tls: FleetTLS | None = None,
        clock: Clock | None = None,
        thinner: LoadListThinner | None = None,
    ) -> None:
        self.thinner = thinner
        self.tls = tls
        self.clock = clock
        self.cd_targets = dict(cd_targets or {})
        self.sd_targets = dict(sd_targets or {})
        self._channels: dict[str, grpc.Channel] = {}
        self._cd_stubs: dict[str, Any] = {}
        self._sd_stubs: dict[str, Any] = {}
        self._seq = itertools.count(1)
        self._lock = threading.Lock()

    def _channel(self, target: str) -> grpc.Channel:
        with self._lock:
            ch = self._channels.get(target)
            if ch is None:
                ch = self._channels[target] = make_channel(target, tls=self.tls)
            return ch

    def send_beat(self, peer_id: str, beat: Beat, *, timeout_s: float) -> BeatReply:
        target = self.cd_targets.get(peer_id)
        if target is None:
            raise PeerUnreachable(peer_id, "no address known")
        stub = self._cd_stubs.get(peer_id)
        if stub is None:
            stub = self._cd_stubs[peer_id] = pbg.CoordinatorStub(self._channel(target))
        try:
            msg = stub.Heartbeat(
                self._beat_pb(peer_id, beat), timeout=wall_timeout_s(timeout_s, self.clock)
            )
        except grpc.RpcError as exc:
            self._answered(peer_id, False)
            raise PeerUnreachable(peer_id, f"{exc.code().name}") from exc
        self._answered(peer_id, True)
        return reply_from_pb(msg)

    def _beat_pb(self, peer_id: str, beat: Beat) -> pb.HeartbeatRequest:
        if self.thinner is not None:
            beat = replace(beat, loads_m=self.thinner.outgoing(peer_id, beat.loads_m))
        return beat_to_pb(beat, seq=next(self._seq))

    def _answered(self, peer_id: str, ok: bool) -> None:
        if self.thinner is not None:
            if ok:
                self.thinner.acked(peer_id)
            else:
                self.thinner.forget(peer_id)

    def send_beats(
        self, peers: list[str], beat: Beat, *, timeout_s: float
    ) -> dict[str, BeatReply | PeerUnreachable]:
        """One beat to each peer, all in flight together (gRPC futures)."""
        futures: dict[str, Any] = {}
        out: dict[str, BeatReply | PeerUnreachable] = {}
        for p in peers:
            target = self.cd_targets.get(p)
            if target is None:
                out[p] = PeerUnreachable(p, "no address known")
                continue
            stub = self._cd_stubs.get(p)
            if stub is None:
                stub = self._cd_stubs[p] = pbg.CoordinatorStub(self._channel(target))
            futures[p] = stub.Heartbeat.future(
                self._beat_pb(p, beat), timeout=wall_timeout_s(timeout_s, self.clock)
            )
        for p, fut in futures.items():
            try:
                out[p] = reply_from_pb(fut.result())
                self._answered(p, True)
            except grpc.RpcError as exc:
                self._answered(p, False)
                out[p] = PeerUnreachable(p, f"{exc.code().name}")
        return out

    def send_sd_beat(self, sd_id: str, beat: SdBeat, *, timeout_s: float) -> SdBeatReply:
        target = self.sd_targets.get(sd_id)
        if target is None:
            raise PeerUnreachable(sd_id, "no address known")
        stub = self._sd_stubs.get(sd_id)
        if stub is None:
            stub = self._sd_stubs[sd_id] = pbg.ServiceDroneStub(self._channel(target))
        try:
            msg = stub.Heartbeat(
                pb.SdHeartbeatRequest(
                    sender_id=beat.sender_id, seq=next(self._seq), t_wall_s=beat.t_wall_s
                ),
                timeout=wall_timeout_s(timeout_s, self.clock),
            )
        except grpc.RpcError as exc:
            raise PeerUnreachable(sd_id, f"{exc.code().name}") from exc
        pos = (msg.position.lat_deg, msg.position.lon_deg) if msg.HasField("position") else None
        return SdBeatReply(
            sender_id=msg.sd_id or sd_id, position=pos, mission_seq=int(msg.mission_seq)
        )

    def close(self) -> None:
        with self._lock:
            for ch in self._channels.values():
                ch.close()
            self._channels.clear()
            self._cd_stubs.clear()
            self._sd_stubs.clear()


class GrpcReassignNotifier:
    """``notify`` for recovery: a ``Coordinator.Reassign`` call to each new owner."""

    def __init__(
        self,
        *,
        issued_by: str,
        transport: GrpcHeartbeatTransport,
        clock: Clock,
        timeout_s: float = 5.0,
    ) -> None:
        self.issued_by = issued_by
        self.transport = transport
        self.clock = clock
        self.timeout_s = timeout_s
        self.failures: dict[str, str] = {}

    def __call__(self, cd_id: str, r_ids: list[str], epoch: int, lost_cd: str) -> None:
        target = self.transport.cd_targets.get(cd_id)
        if target is None:
            self.failures[cd_id] = "no address known"
            return
        stub = pbg.CoordinatorStub(self.transport._channel(target))
        try:
            stub.Reassign(
                pb.ReassignRequest(
                    from_c_id=lost_cd,
                    to_c_id=cd_id,
                    r_ids=r_ids,
                    epoch=epoch,
                    issued_by=self.issued_by,
                    t_wall_s=self.clock.wall(),
                ),
                timeout=self.timeout_s,
            )
        except grpc.RpcError as exc:
            # The store already says who owns what; the owner also picks them up on its next scan.
            self.failures[cd_id] = f"{exc.code().name}"


class HeartbeatRunner:
    """Ticks a :class:`CoordinatorNode` every interval on ``clock``, in a thread.

    The SD monitor (with the SDs :func:`assign_sds` gives this CD in the current view, via
    ``sd_ids``; only while :meth:`CoordinatorNode.in_contact`) runs every interval on a
    second thread: its beats go one SD after another, each up to half an interval, so a few
    starved SDs held the CD beats back past the peers' timeouts. :meth:`step` runs both
    in turn (tests stepping a virtual clock), and, when given, the recovery sweep.
    """

    def __init__(
        self,
        *,
        node: CoordinatorNode,
        clock: Clock,
        recovery: RecoveryService | None = None,
        sd_monitor: SdMonitor | None = None,
        sd_ids: Callable[[], list[str]] | None = None,
    ) -> None:
        self.node = node
        self.clock = clock
        self.recovery = recovery
        self.sd_monitor = sd_monitor
        self.sd_ids = sd_ids
        if sd_monitor is not None and sd_monitor.contact_s is None:
            sd_monitor.contact_s = node.last_contact_s
        self._stop = threading.Event()
        self._threads: list[threading.Thread] = []
        self.errors: list[str] = []

    def step(self) -> None:
        self.step_cds()
        self.step_sds()

    def step_cds(self) -> None:
        """One CD heartbeat round (and the recovery sweep, when this runner was given one)."""
        self.node.tick()
        if self.recovery is not None:
            self.recovery.sweep()

    def step_sds(self) -> None:
        """One round of SD beats and verdicts."""
        if self.sd_monitor is not None:
            if not self.node.in_contact():
                # Cut off (or between clients): no SD verdicts from here; each SD gets a fresh
                # window once this CD is back in contact.
                self.sd_monitor.set_watched([])
                return
            if self.sd_ids is not None:
                mine = assign_sds(sd_ids=self.sd_ids(), cd_ids=self.node.members).get(
                    self.node.cd_id, []
                )
                self.sd_monitor.set_watched(mine)
            self.sd_monitor.tick()

    def _loop(self, round_fn: Callable[[], None]) -> None:
        interval = self.node.config.interval_s
        next_t = self.clock.monotonic()
        while not self._stop.is_set():
            try:
                round_fn()
            except Exception as exc:  # keep beating; the report shows what failed
                self.errors.append(f"{type(exc).__name__}: {exc}")
            # A round that overran starts the next at once, not in a burst of missed ones.
            next_t = max(next_t + interval, self.clock.monotonic())
            while not self._stop.is_set():
                left = next_t - self.clock.monotonic()
                if left <= 0:
                    break
                self.clock.sleep(min(left, interval / 4))

    def start(self) -> HeartbeatRunner:
        if not self._threads:
            rounds = [("heartbeat", self.step_cds)]
            if self.sd_monitor is not None:
                rounds.append(("sd-beats", self.step_sds))
            for name, fn in rounds:
                t = threading.Thread(
                    target=self._loop, args=(fn,), name=f"{name}-{self.node.cd_id}", daemon=True
                )
                self._threads.append(t)
                t.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        for t in self._threads:
            t.join(timeout=5)
