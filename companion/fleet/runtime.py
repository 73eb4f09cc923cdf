"""One call to make a coordinator process a fleet member: heartbeats, election, recovery, reports.

A CD process (``companion.cd.runtime``) does::

    member = FleetMember.build(cd_id="cd3", peers={"cd0": "127.0.0.1:50051", ...},
                               sd_targets={"sd0": "127.0.0.1:50151", ...}, store=store,
                               clock=clock, load_fn=lambda: cd.load()[0],
                               base_station="127.0.0.1:50000")
    member.attach(service)   # its CoordinatorService answers Heartbeat through the node
    member.start()           # beats every interval; the client recovers lost CDs
    ...
    member.stop()

Losses go to the base station as ``BaseStation.ReportLostDrone`` (the SD re-partition
and the hover-point replan start there), and to ``on_cd_lost`` / ``on_sd_lost``.
"""

from __future__ import annotations

import json
import logging
import threading
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import grpc

from companion.fleet.grpc_adapter import (
    GrpcHeartbeatTransport,
    GrpcReassignNotifier,
    HeartbeatRunner,
    fleet_coordinator_service,
)
from companion.fleet.heartbeat import HeartbeatConfig
from companion.fleet.hierarchy import auto_group_size
from companion.fleet.loadlist import LoadListThinner
from companion.fleet.membership import CdLoss, CoordinatorNode, RoleChange, SdLoss, SdMonitor
from companion.fleet.recovery import RecoveryService
from companion.fleet.recovery_worker import RecoveryWorker
from companion.store.base import RequestStore
from missions.clock import Clock
from missions.proto import aeroresq_pb2 as pb
from missions.proto import aeroresq_pb2_grpc as pbg
from missions.proto.rpc import FleetTLS, make_channel

log = logging.getLogger(__name__)

# From this many CDs on a member beats hierarchically by default (the XL fleet's 80 do; a
# LARGE fleet's 8 gain nothing from it).
HIERARCHY_FROM_CDS = 16


@dataclass
class LossReporter:
    """Reports lost drones to the base station (``ReportLostDrone``); keeps what failed."""

    target: str
    reporter_id: str
    clock: Clock
    tls: FleetTLS | None = None
    timeout_s: float = 5.0
    failures: list[str] = field(default_factory=list)

    def __post_init__(self) -> None:
        self._channel = make_channel(self.target, tls=self.tls)
        self._stub = pbg.BaseStationStub(self._channel)
        self._lock = threading.Lock()

    def _send(self, msg: pb.LostDrone) -> None:
        try:
            self._stub.ReportLostDrone(msg, timeout=self.timeout_s)
        except grpc.RpcError as exc:
            with self._lock:
                self.failures.append(f"{msg.drone_id}: {exc.code().name}")

    def cd_lost(self, loss: CdLoss) -> None:
        self._send(
            pb.LostDrone(
                drone_id=loss.cd_id,
                role="cd",
                reported_by=self.reporter_id,
                last_seen_wall_s=self.clock.wall() - (loss.detected_at_s - loss.last_seen_s),
                reason=(
                    f"left the fleet: its autopilot took over (term {loss.term})"
                    if loss.leaving
                    else f"missed heartbeats for {loss.silent_for_s:.1f} s (term {loss.term})"
                ),
                cause=(
                    pb.LOSS_CAUSE_AUTOPILOT_FAILSAFE
                    if loss.leaving
                    else pb.LOSS_CAUSE_MISSED_HEARTBEATS
                ),
            )
        )

    def sd_lost(self, loss: SdLoss) -> None:
        self._send(
            pb.LostDrone(
                drone_id=loss.sd_id,
                role="sd",
                reported_by=self.reporter_id,
                last_seen_wall_s=self.clock.wall() - (loss.detected_at_s - loss.last_seen_s),
                reason=f"missed heartbeats for {loss.detected_at_s - loss.last_seen_s:.1f} s",
                cause=pb.LOSS_CAUSE_MISSED_HEARTBEATS,
            )
        )

    def close(self) -> None:
        self._channel.close()


@dataclass
class FleetMember:
    """A CD's fleet layer, assembled; see the module docstring."""

    node: CoordinatorNode
    runner: HeartbeatRunner
    recovery: RecoveryService
    transport: GrpcHeartbeatTransport
    sd_monitor: SdMonitor
    reporter: LossReporter | None = None
    worker: RecoveryWorker | None = None

    @classmethod
    def build(
        cls,
        *,
        cd_id: str,
        peers: Mapping[str, str],
        store: RequestStore,
        clock: Clock,
        load_fn: Callable[[], float],
        sd_targets: Mapping[str, str] | None = None,
        config: HeartbeatConfig | None = None,
        tls: FleetTLS | None = None,
        base_station: str | None = None,
        on_cd_lost: Callable[[CdLoss], None] | None = None,
        on_sd_lost: Callable[[SdLoss], None] | None = None,
        on_role: Callable[[RoleChange], None] | None = None,
        witness: tuple[str, str] | None = None,
        group_size: int | None = None,
        joining: bool = False,
    ) -> FleetMember:
        """Wire node, transport, recovery, SD monitor and runner for ``cd_id``.

        ``group_size``: hierarchical heartbeats (:mod:`companion.fleet.hierarchy`); None
        picks ``⌈√n⌉`` from :data:`HIERARCHY_FROM_CDS` CDs on, flat below.

        ``peers`` maps every CD id (this one included or not) to its ``host:port``.
        ``witness`` is the base station's ``(id, host:port)`` (:mod:`companion.fleet.witness`);
        with ``cd_id`` equal to its id, this member is the witness itself. ``joining``: a CD
        started mid-run (see :class:`CoordinatorNode`).
        """
        cfg = config or HeartbeatConfig()
        is_witness = witness is not None and cd_id == witness[0]
        members = sorted(
            (set(peers) | ({cd_id} if not is_witness else set())) - {w[0] for w in [witness] if w}
        )
        if group_size is None and len(members) >= HIERARCHY_FROM_CDS:
            group_size = auto_group_size(len(members))
        targets = {k: v for k, v in peers.items() if k != cd_id}
        if witness is not None:
            # The witness is beaten like a peer; it reaches itself to adopt what it takes over.
            targets[witness[0]] = witness[1]
        transport = GrpcHeartbeatTransport(
            cd_targets=targets,
            sd_targets=sd_targets,
            tls=tls,
            clock=clock,
            thinner=LoadListThinner(),
        )
        reporter = (
            LossReporter(target=base_station, reporter_id=cd_id, clock=clock, tls=tls)
            if base_station
            else None
        )
        holder: dict[str, RecoveryWorker] = {}

        def after_loss(loss: CdLoss) -> None:
            if reporter is not None and loss.cd_id != cd_id:  # not the witness's own hand-over
                reporter.cd_lost(loss)
            if on_cd_lost is not None:
                on_cd_lost(loss)

        def lost(loss: CdLoss) -> None:
            # On the heartbeat thread: queue the store work, keep beating.
            holder["w"].submit(loss)

        def sd_lost(loss: SdLoss) -> None:
            if reporter is not None:
                reporter.sd_lost(loss)
            if on_sd_lost is not None:
                on_sd_lost(loss)

        node = CoordinatorNode(
            cd_id=cd_id,
            members=members,
            clock=clock,
            transport=transport,
            load_fn=load_fn,
            config=cfg,
            on_lost=lost,
            on_role=on_role,
            witness=None if witness is None else witness[0],
            group_size=group_size,
            joining=joining,
        )
        notifier = GrpcReassignNotifier(issued_by=cd_id, transport=transport, clock=clock)
        recovery = RecoveryService(node=node, store=store, clock=clock, notify=notifier)
        worker = RecoveryWorker(
            recovery=recovery, clock=clock, interval_s=cfg.interval_s, after_loss=after_loss
        )
        holder["w"] = worker
        monitor = SdMonitor(
            cd_id=cd_id, clock=clock, transport=transport, config=cfg, on_lost=sd_lost
        )
        # The runner only beats; the recovery sweep runs on the worker's thread. The SDs are
        # the transport's (watch_sds adds those a registry lists later).
        runner = HeartbeatRunner(
            node=node,
            clock=clock,
            sd_monitor=None if is_witness else monitor,
            sd_ids=lambda: sorted(transport.sd_targets),
        )
        return cls(
            node=node,
            runner=runner,
            recovery=recovery,
            transport=transport,
            sd_monitor=monitor,
            reporter=reporter,
            worker=worker,
        )

    def attach(self, service: Any) -> Any:
        """Make a ``CoordinatorService`` answer Heartbeat through this member's node."""
        return fleet_coordinator_service(service, self.node)

    def watch_sds(self, sd_targets: Mapping[str, str]) -> list[str]:
        """Beat these SDs too (id -> ``host:port``), e.g. ones that joined later; returns the new ids."""
        old = self.transport.sd_targets
        new = sorted(k for k, v in sd_targets.items() if old.get(k) != v)
        if new:
            # Replaced, not changed in place: the runner's thread iterates the old dict.
            self.transport.sd_targets = {**old, **sd_targets}
            for k in new:
                self.transport._sd_stubs.pop(k, None)  # a moved SD: a new channel
        return new

    def watch_cds(self, cd_targets: Mapping[str, str]) -> list[str]:
        """Add these CDs (id -> ``host:port``) to the view when new (a spare CD started
        mid-run, :meth:`CoordinatorNode.join`); returns the ids added."""
        old = self.transport.cd_targets
        new = sorted(k for k in cd_targets if k != self.node.cd_id and k not in old)
        if not new:
            return []
        # Replaced, not changed in place: the runner's thread iterates the old dict.
        self.transport.cd_targets = {**old, **{k: cd_targets[k] for k in new}}
        return [k for k in new if self.node.join(k)]

    def start(self) -> FleetMember:
        if self.worker is not None:
            self.worker.start()
        self.runner.start()
        return self

    def stop(self) -> None:
        self.runner.stop()
        if self.worker is not None:
            self.worker.stop()
        self.transport.close()
        if self.reporter is not None:
            self.reporter.close()


@dataclass
class FleetFileFollower:
    """Beats the SDs and CDs a rewritten fleet file adds (``{"sds": {id: host:port}, "cds":
    ...}``): a spare the emulation starts mid-run, so a later loss of it is detected like any
    drone's.

    Call :meth:`poll` every turn of the CD's main loop; it reads the file only when its
    modification time changed.
    """

    path: Path
    member: FleetMember
    mtime_ns: int | None = None  # the version already read (None: the file as it is now)

    def __post_init__(self) -> None:
        if self.mtime_ns is None:
            try:
                self.mtime_ns = self.path.stat().st_mtime_ns
            except OSError:
                self.mtime_ns = 0

    def poll(self) -> list[str]:
        """The SD and CD ids newly beaten (none when the file is unchanged, half-written or gone)."""
        try:
            mtime = self.path.stat().st_mtime_ns
            if mtime == self.mtime_ns:
                return []
            fleet = json.loads(self.path.read_text())
        except (OSError, ValueError) as exc:  # read it again next turn
            log.debug("fleet file %s: %s", self.path, exc)
            return []
        self.mtime_ns = mtime
        if not isinstance(fleet, dict):
            return []
        return [
            *self.member.watch_sds(fleet.get("sds") or {}),
            *self.member.watch_cds(fleet.get("cds") or {}),
        ]
