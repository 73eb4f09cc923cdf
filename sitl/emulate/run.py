"""``aeroresq emulate``: the whole fleet on one machine, as separate processes over loopback.

Processes
---------
- this launcher: the SITL vehicles (:class:`sitl.vehicle.vehicle_host.SitlFleet`, one
  thread serving every vehicle's MAVLink port) and, on the base station's
  behalf, the fleet plan and its assignment to the SDs (``AssignMission``);
- the base station: ``aeroresq gs serve`` (fire reports, NoEscapeRoute, hover plans);
- one ``aeroresq companion run --config OUT/drones/cdN.toml`` per coordinator;
- ``aeroresq companion run --config sdA.toml --config sdB.toml ...`` processes, each hosting
  up to ``sds_per_process`` SDs (one thread, MAVLink link and gRPC server per SD), so 40 SDs
  fit 2 cores. Every drone starts from its own drone file, as on a Jetson (companion.deploy).

Every process runs a ``SystemClock(speedup=K)`` with one shared anchor, so
fleet time agrees everywhere. Latency stamps are host-monotonic real time.

Phases of :meth:`Emulation.run`, one module each: :mod:`~sitl.emulate.prepare` (options,
scratch, plan), :mod:`~sitl.emulate.wiring` (how drones reach each other: directly, or
through the fault run), :mod:`~sitl.emulate.launch` (vehicles and processes),
:mod:`~sitl.emulate.monitor` (the run loop, stopping the SDs, the drain) and
:mod:`~sitl.emulate.collect` (report.json).
"""

from __future__ import annotations

import contextlib
import json
import logging
import os
import signal
import subprocess
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from missions.clock import SystemClock
from missions.errors import InputError
from sitl.emulate.collect import collect_report
from sitl.emulate.launch import launch
from sitl.emulate.monitor import DRAIN_WALL_S, drain, monitor, stop_sds
from sitl.emulate.prepare import prepare
from sitl.emulate.procs import EmulationError
from sitl.emulate.wiring import DirectWiring, bs_tls, wiring_for
from sitl.iotdb.cluster import start_cluster
from sitl.scenarios.actions import kill_pid

log = logging.getLogger(__name__)

FLEETS: dict[str, tuple[int, int]] = {
    "small": (3, 10),
    "medium": (5, 20),
    "large": (8, 40),
    "xl": (80, 400),  # the paper's "future" fleet of 480 drones
}


@dataclass
class EmulateConfig:
    """Everything needed to rerun an emulation (it goes into report.json)."""

    fire: str = "paradise"
    at: str | None = "08:30"
    fleet: str = "small"
    duration_s: float = 1800.0  # surveillance time (fleet seconds)
    max_time_s: float | None = None  # total fleet time before giving up (default duration + 4 h)
    speedup: float = 10.0
    store: str = "sqlite"  # sqlite | iotdb
    iotdb_nodes: str | None = None  # host:port,... (default: start sitl.iotdb's cluster)
    detector: str = "replay"
    camera: str = "rgb"  # "thermal": HIT-UAV frames, the thermal model, ground projection
    planner: str = "fast"
    mtls: bool = False
    sds_per_process: int = 10
    sd_speed_mps: float = 5.0
    frame_interval_s: float = 2.0
    walk_interval_s: float = 10.0
    p_start: float = 0.8
    p_end: float = 0.2
    seed: int = 0
    ignore_energy: bool = False  # plan even where the battery model says the fleet is too small
    faults: list[str] = field(
        default_factory=list
    )  # --fault / --scenario specs (sitl.scenarios.faults)
    heartbeat_interval_s: float = 30.0  # CD heartbeat period, fleet s (3 misses lose a peer)
    spares: int = (
        0  # the fleet's spare pool: SDs on the pad for battery handoffs (sitl.emulate.spares)
    )
    cd_spares: int = 0  # CDs on the pad for battery handoffs (hover point and requests)
    car_share: float = 0.8  # requests by car (sitl.evacuate: the Camp Fire was mostly by car)
    serial_sd: int = (
        0  # this many SDs talk MAVLink over a pty serial device (sitl.emulate.serialpty)
    )
    out: str = "out/emulate"
    extra: dict[str, Any] = field(default_factory=dict)

    def fleet_size(self) -> tuple[int, int]:
        """(CDs, SDs): a named fleet, or ``"M+N"`` (M CDs, N SDs: ``--cd M --sd N``)."""
        if self.fleet in FLEETS:
            return FLEETS[self.fleet]
        cds, plus, sds = self.fleet.partition("+")
        if plus and cds.isdigit() and sds.isdigit() and int(cds) >= 1 and int(sds) >= 1:
            return int(cds), int(sds)
        raise InputError(
            f"unknown fleet {self.fleet!r}; choose one of {', '.join(FLEETS)} or CDs+SDs (e.g. 8+40)"
        )


class Emulation:
    """One emulated fleet: its processes, SITL vehicles and optional services, and its phases."""

    def __init__(self, cfg: EmulateConfig) -> None:
        self.cfg = cfg
        # Absolute: drone files resolve relative paths against their own folder, as on a Jetson.
        self.out = Path(cfg.out).resolve()
        self.procs: dict[str, subprocess.Popen[bytes]] = {}
        self._logs: list[Any] = []
        self.sitl: Any = None
        self.real: Any = None  # sitl.vehicle.realfleet's ArduCopter processes, --autopilot
        self.iotdb: Any = None
        self.timeline: Any = None  # sitl.timeline.emulate.TimelineRun with --timeline
        self.wiring: DirectWiring = DirectWiring()  # FaultWiring with --fault / --scenario
        self.feed: Any = None  # sitl.emulate.livefeed.EmulationFeed: telemetry record, --map
        self.spare_run: Any = None  # sitl.emulate.spares.SpareRun with a spare pool
        self.clock_anchor = time.time()  # the fleet clock's anchor, set again at launch
        self.iotdb_database = str(
            cfg.extra.get("iotdb_database") or f"emu_{int(time.time() * 1000):x}"
        )
        self.drain: dict[str, Any] | None = None  # report.json's "drain" (sitl.emulate.monitor)
        self.sds_stopping = False  # the run is ending: an SD going silent now is not a loss
        self.bridges: list[Any] = []  # sitl.emulate.serialpty.PtyBridge per --serial-sd drone

    def cd_ids(self, prep: Any) -> list[str]:
        """The planned CDs and the pool's CDs started so far (their stores, status, drain)."""
        started = [] if self.spare_run is None else self.spare_run.started_cds()
        return [*prep.cd_ids, *started]

    # ------------------------------------------------------------------ processes
    def spawn(self, name: str, args: list[str]) -> subprocess.Popen[bytes]:
        """Start process ``name`` in its own session, logging to OUT/logs/NAME.log."""
        logf = open(self.out / "logs" / f"{name}.log", "wb")  # noqa: SIM115 - closed in _shutdown
        self._logs.append(logf)
        env = dict(os.environ, PYTHONUNBUFFERED="1", OMP_NUM_THREADS="1", OPENBLAS_NUM_THREADS="1")
        p = subprocess.Popen(
            args, stdout=logf, stderr=subprocess.STDOUT, env=env, start_new_session=True
        )
        self.procs[name] = p
        return p

    def serial_links(self, sds: list[str], urls: dict[str, str]) -> dict[str, str]:
        """A pty bridge to each of ``sds``' autopilots; returns their serial URLs."""
        # deferred: loads pymavlink only when needed
        from sitl.emulate.serialpty import PtyBridge

        out = {}
        for sd in sds:
            bridge = PtyBridge(tcp_url=urls[sd], link_path=self.out / "status" / f"tty-{sd}")
            self.bridges.append(bridge.start())
            out[sd] = bridge.url
        return out

    def store_uri(self, c_id: str) -> str:
        """The request store coordinator ``c_id`` writes."""
        if self.cfg.store == "sqlite" and (self.cfg.faults or self.cfg.cd_spares):
            # Failover (and a CD handoff) needs the old CD's rows: all CDs share one file (the
            # replicated store's stand-in).
            return f"sqlite:{self.out / 'store' / 'fleet.sqlite'}"
        if self.cfg.store == "sqlite":
            # One file per CD: each CD hosts its own store, as each hosts a DataNode in the paper.
            return f"sqlite:{self.out / 'store' / f'{c_id}.sqlite'}"
        if self.cfg.store == "iotdb":
            assert self.cfg.iotdb_nodes
            # All CDs write one replicated database (the paper: a DataNode per CD, replication 3);
            # a fresh database per run keeps runs apart on a shared cluster.
            return f"iotdb:{self.cfg.iotdb_nodes}/{self.iotdb_database}"
        raise InputError(f"unknown store {self.cfg.store!r}: sqlite or iotdb")

    def _start_iotdb(self) -> None:
        if self.cfg.store != "iotdb" or self.cfg.iotdb_nodes:
            return

        # The paper's cluster: 3 ConfigNodes + 3 DataNodes, schema and data replication 3.
        self.iotdb = start_cluster(
            n_nodes=3, base_dir=self.out / "iotdb", replication=3, port_offset=200
        )
        self.cfg.iotdb_nodes = ",".join(self.iotdb.node_urls)

    def run(self) -> dict[str, Any]:
        """Prepare, launch, run and drain the fleet, then build its report."""
        cfg = self.cfg
        prep = prepare(cfg, out=self.out)
        try:
            self._start_iotdb()
        except BaseException:
            if self.iotdb is not None:
                self.iotdb.stop()
            raise
        self.clock_anchor = time.time()
        clock = SystemClock(speedup=cfg.speedup, anchor_wall_s=self.clock_anchor)
        self.wiring = wiring_for(cfg, prep, out=self.out, clock=clock)
        t_launch = time.monotonic()
        try:
            fleet = launch(self, prep, clock)
            t_fleet0 = clock.monotonic()
            cfg.extra["t0_wall_s"] = clock.wall()  # the fire timeline's start, for outcomes
            self.wiring.start(self, prep, fleet, t0_s=t_fleet0)
            sd_procs = fleet.sd_procs  # the pool's spares join as they launch
            if cfg.spares or cfg.cd_spares:  # battery watch and handoffs
                # deferred: loads cryptography, grpc, pymavlink, ... only when needed
                from sitl.emulate.spares import start_spare_run

                self.spare_run = start_spare_run(
                    self, prep, fleet, sd_procs=sd_procs, t0_s=t_fleet0
                )
            if cfg.extra.get("timeline"):  # the fire moves: versions pushed to every CD
                # deferred: loads cryptography, grpc only when needed
                from sitl.timeline.emulate import start_timeline

                self.timeline = start_timeline(
                    cfg.fire,
                    {str(c["c_id"]): str(c["target"]) for c in fleet.coordinators},
                    clock=clock,
                    t0_s=t_fleet0,
                    out=self.out,
                    start=prep.perimeter,
                    tls=bs_tls(prep.certs),
                )
            monitor(self, clock, t_fleet0, prep.cd_ids, sd_procs)
            if self.spare_run is not None:
                self.spare_run.stop()
            # Count nothing as lost while a live CD still holds it in a buffer or a queue.
            # Producers first: SDs still surveying (the fleet time ran out) would keep the queues busy.
            stop_sds(self, sd_procs)
            self.drain = drain(
                self,
                self.cd_ids(prep),
                timeout_s=float(cfg.extra.get("drain_wall_s", DRAIN_WALL_S)),
            )
            if self.timeline is not None:
                self.timeline.stop()
            self.wiring.stop()
        except BaseException:
            self.wiring.stop()
            self._shutdown()
            if self.iotdb is not None:
                self.iotdb.stop()
            raise
        self._shutdown()
        wall_s = time.monotonic() - t_launch
        try:
            return collect_report(self, prep, wall_s=wall_s)
        finally:
            if self.iotdb is not None:  # the report reads the store first
                self.iotdb.stop()

    def kill9(self, *, cd_name: str, sd_proc: dict[str, str]) -> None:
        """``kill -9`` the process group hosting drone ``cd_name`` (a CD, or an SD's process)."""
        name = sd_proc.get(cd_name, cd_name)
        p = self.procs.get(name)
        if p is None:
            raise EmulationError(f"no process hosts {cd_name!r}")
        kill_pid(p.pid)

    def _shutdown(self) -> None:
        for _name, p in self.procs.items():
            if p.poll() is None:
                with contextlib.suppress(ProcessLookupError):
                    os.killpg(p.pid, signal.SIGTERM)
        # CDs drain buffered store writes on SIGTERM (up to 30 s of wall time): let them.
        deadline = time.monotonic() + 45.0
        for p in self.procs.values():
            try:
                p.wait(max(0.1, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                os.killpg(p.pid, signal.SIGKILL)
                p.wait(5)
        for f in self._logs:
            f.close()
        for b in self.bridges:
            b.stop()
        if self.feed is not None:
            self.feed.stop()
        if self.sitl is not None:
            self.sitl.stop()
        if self.real is not None:
            self.real.stop()  # real ArduCopter processes, by PID


def run_emulation(cfg: EmulateConfig) -> dict[str, Any]:
    """Run the emulated fleet, write ``cfg.out``/report.json and figures; returns the report."""

    signalled: list[int] = []

    def _term(signum: int, frame: object) -> None:
        signalled.append(signum)
        raise KeyboardInterrupt(f"signal {signum}")

    # SIGTERM unwinds like Ctrl-C, so the fleet's processes are stopped, not orphaned.
    old = (
        signal.signal(signal.SIGTERM, _term)
        if threading.current_thread() is threading.main_thread()
        else None
    )
    try:
        report = Emulation(cfg).run()
        if signalled:
            # The interrupt was swallowed on the way (a library turned it into an error that
            # was caught): the report is kept, marked, and the run still ends as interrupted.
            report["interrupted"] = f"signal {signalled[0]}"
            out = Path(cfg.out) / "report.json"
            if out.exists():
                out.write_text(json.dumps(report, indent=1))
            raise KeyboardInterrupt(report["interrupted"])
        return report
    finally:
        if old is not None:
            signal.signal(signal.SIGTERM, old)
