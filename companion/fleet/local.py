"""An in-process heartbeat network: the transport seam's stand-in for tests and benchmarks.

It delivers beats by calling the receiving node's handler directly, and can
*kill* a node (nothing it sends or is sent arrives, as after ``kill -9``) or
*partition* the fleet into groups that cannot hear each other (messages are
dropped silently, like a radio out of range), and heal it again.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import TypeVar

from companion.fleet.election import Role
from companion.fleet.heartbeat import (
    Beat,
    BeatReply,
    HeartbeatConfig,
    PeerUnreachable,
    SdBeat,
    SdBeatReply,
)
from companion.fleet.membership import CdLoss, CoordinatorNode
from missions.clock import Clock, VirtualClock

T = TypeVar("T")
R = TypeVar("R")


@dataclass
class LocalNetwork:
    """Routes beats between registered handlers, honouring kills and partitions."""

    cd_handlers: dict[str, Callable[[Beat], BeatReply]] = field(default_factory=dict)
    sd_handlers: dict[str, Callable[[SdBeat], SdBeatReply]] = field(default_factory=dict)
    dead: set[str] = field(default_factory=set)
    groups: list[set[str]] = field(default_factory=list)
    delivered: int = 0
    dropped: int = 0

    def register_cd(self, cd_id: str, handler: Callable[[Beat], BeatReply]) -> None:
        self.cd_handlers[cd_id] = handler

    def register_sd(self, sd_id: str, handler: Callable[[SdBeat], SdBeatReply]) -> None:
        self.sd_handlers[sd_id] = handler

    def kill(self, node_id: str) -> None:
        self.dead.add(node_id)

    def partition(self, *groups: Iterable[str]) -> None:
        """Split into ``groups``; a node in no group can talk only to others in no group."""
        self.groups = [set(g) for g in groups]

    def heal(self) -> None:
        self.groups = []

    def _group_of(self, node_id: str) -> int:
        for i, g in enumerate(self.groups):
            if node_id in g:
                return i
        return -1

    def can_talk(self, a: str, b: str) -> bool:
        if a in self.dead or b in self.dead:
            return False
        return self._group_of(a) == self._group_of(b)

    def endpoint(self, node_id: str) -> LocalEndpoint:
        """The transport object a node with id ``node_id`` sends through."""
        return LocalEndpoint(network=self, node_id=node_id)


@dataclass
class LocalEndpoint:
    """One node's sending side of a :class:`LocalNetwork` (meets both transport protocols)."""

    network: LocalNetwork
    node_id: str

    def _route(self, handlers: Mapping[str, Callable[[T], R]], peer_id: str) -> Callable[[T], R]:
        net = self.network
        handler = handlers.get(peer_id)
        if handler is None or not net.can_talk(self.node_id, peer_id):
            net.dropped += 1
            raise PeerUnreachable(peer_id, "no route")
        net.delivered += 1
        return handler

    def send_beat(self, peer_id: str, beat: Beat, *, timeout_s: float) -> BeatReply:
        return self._route(self.network.cd_handlers, peer_id)(beat)

    def send_sd_beat(self, sd_id: str, beat: SdBeat, *, timeout_s: float) -> SdBeatReply:
        return self._route(self.network.sd_handlers, sd_id)(beat)


class LocalFleet:
    """N coordinators on one :class:`LocalNetwork`, stepped together on one clock.

    Each :meth:`step` advances the clock by one interval (when it is a
    ``VirtualClock``) and ticks every node that is not killed, in id order.
    ``witness`` adds the base station's node (:mod:`companion.fleet.witness`);
    ``group_size`` makes the heartbeats hierarchical (:mod:`companion.fleet.hierarchy`).
    """

    def __init__(
        self,
        *,
        cd_ids: Sequence[str],
        clock: Clock,
        config: HeartbeatConfig | None = None,
        load_fns: Mapping[str, Callable[[], float]] | None = None,
        on_lost: Callable[[CdLoss], None] | None = None,
        witness: str | None = None,
        group_size: int | None = None,
    ) -> None:
        self.clock = clock
        self.config = config or HeartbeatConfig()
        self.network = LocalNetwork()
        self.nodes: dict[str, CoordinatorNode] = {}
        self.losses: list[CdLoss] = []
        self.witness = witness
        for cd in [*cd_ids, *([witness] if witness else [])]:
            fn = (load_fns or {}).get(cd, lambda: 0.0)
            node = CoordinatorNode(
                cd_id=cd,
                members=list(cd_ids),
                clock=clock,
                transport=self.network.endpoint(cd),
                load_fn=fn,
                config=self.config,
                on_lost=self._lost if on_lost is None else on_lost,
                witness=witness,
                group_size=group_size,
            )
            self.nodes[cd] = node
            self.network.register_cd(cd, node.handle_beat)

    def _lost(self, loss: CdLoss) -> None:
        self.losses.append(loss)

    def kill(self, cd_id: str) -> None:
        self.network.kill(cd_id)

    def alive(self) -> list[CoordinatorNode]:
        return [n for cd, n in sorted(self.nodes.items()) if cd not in self.network.dead]

    def step(self, n: int = 1) -> None:
        for _ in range(n):
            if isinstance(self.clock, VirtualClock):
                self.clock.advance(self.config.interval_s)
            for node in self.alive():
                node.tick()

    def clients(self, *, acting: bool = False) -> list[str]:
        """Live nodes in the client role (``acting``: and holding a majority lease)."""
        return [
            n.cd_id for n in self.alive() if n.role is Role.CLIENT and (not acting or n.has_lease())
        ]
