"""The spare pool in the emulation: battery watch, spare SDs launched as processes, handoffs.

With ``spares = N`` in the fleet config, N more SD vehicles wait on the pad at the base (SITL
vehicles, powered, on the ground). Every ``poll_s`` of fleet time the base station reads
the SDs' status (``battery_pct`` from the autopilot's ``BATTERY_STATUS``, position,
mission item) into :class:`~groundstation.replan.battery.BatteryWatch`. A handoff due:

* the spare's companion process is started now (its own drone file, as on a Jetson,
  surveying until the fleet's end), and given the old SD's unflown waypoints by
  ``AssignMission`` (takeoff from the base);
* the old SD flies on until the spare is due, then is sent home and charges;
* the loss responder's missions follow (the spare owns those waypoints), so a later loss
  re-partitions what is really left.

With the pool empty, the re-partition among the survivors is announced at once and
carried out when the drone must turn home. A drone whose battery *failed* (a ``battery``
fault: the autopilot reports the pack FAILED and lands) is a loss, not a handoff: the loss
responder takes it.
"""

from __future__ import annotations

import contextlib
import json
import logging
import threading
import time
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

from groundstation.replan.battery import (
    BatteryWatch,
    RepartitionAnnounced,
    Role,
    SpareHandoff,
    SparePool,
)
from groundstation.replan.handoff import HandoffExecutor
from groundstation.replan.waypoints import unflown
from missions.clock import Clock
from missions.energy import Airframe
from missions.plan_items import sd_mission_items
from sitl.emulate.drone_files import run_args, write_sd_files
from sitl.emulate.launch import IMAGES_DIR, THERMAL_IMAGES_DIR, drone_common
from sitl.emulate.procs import cli_args, wait_file

log = logging.getLogger(__name__)

LatLon = tuple[float, float]
POLL_S = 4.0  # fleet s between battery reads
# A spare's time from the decision to its takeoff (companion boot, mission upload, arming),
# on top of its transit: what the watch keeps before the old drone's reserve.
SPARE_MARGIN_S = 300.0
TIMES = ("t_s", "at_s", "arrives_at_s")  # the events' fleet-clock fields


def spare_ids(n_sd: int, spares: int) -> list[str]:
    """The pool's SD ids, after the planned SDs' (``sd{n_sd}``...)."""
    return [f"sd{n_sd + i}" for i in range(spares)]


class SpareRun:
    """The emulation's battery watch and handoffs (see the module docstring).

    Parameters
    ----------
    spares : the pool's SD ids (vehicles on the pad).
    start_spare : ``start_spare(sd_id, duration_s) -> host:port`` starts the spare's companion
        process and returns its ServiceDrone address once it serves.
    status_files : SD process status files to read (the spares' are added as they start).
    fault_run : the emulation's :class:`~sitl.emulate.fault_run.FaultRun` (its responder,
        sink, schedule and killed set).
    end_fleet_s : the fleet time (``clock.monotonic()``) the survey ends.
    """

    def __init__(
        self,
        *,
        spares: Sequence[str],
        start_spare: Callable[[str, float], str],
        status_files: list[Path],
        fault_run: Any,
        clock: Clock,
        base_latlon: LatLon,
        end_fleet_s: float,
        out: Path,
        t0_s: float = 0.0,
        airframe: Airframe | None = None,
        sd_speed_mps: float = 5.0,
        margin_s: float = SPARE_MARGIN_S,
        poll_s: float = POLL_S,
    ) -> None:
        self.spares = list(spares)
        self.start_spare = start_spare
        self.status_files = status_files  # shared: the spares' files are added as they start
        self.fr = fault_run
        self.clock = clock
        self.end_fleet_s = end_fleet_s
        self.t0_s = t0_s
        self.poll_s = poll_s
        self.watch = BatteryWatch(
            airframe=airframe or Airframe(),
            base=base_latlon,
            pool=SparePool(ready=list(spares)),
            speed_mps=sd_speed_mps,
            sd_speed_mps=sd_speed_mps,
            margin_s=margin_s,
        )
        self.launched: dict[str, float] = {}  # spare -> fleet s it started
        self.handed_off: dict[str, str] = {}  # old -> spare
        self.executor = HandoffExecutor(
            base_latlon=base_latlon,
            sink=fault_run.sink,
            clock=clock,
            launch=self._launch,
            repartition=self._repartition,
            on_moved=self._moved,
            sd_speed_mps=sd_speed_mps,
            events_path=out / "events" / "handoffs.jsonl",
        )
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._loop, name="spare-pool", daemon=True)
        self._lock = threading.Lock()
        self._replacing: list[SpareHandoff] = []  # failsafe replacements, carried out by tick()

    def start(self) -> SpareRun:
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(timeout=10)

    # ------------------------------------------------------------------ hooks of the executor
    def _launch(self, spare: str, role: Role) -> None:
        if role is not Role.SD:
            raise ValueError(f"the emulation's pool holds SDs only, not a {role.value}")
        left_s = max(60.0, self.end_fleet_s - self.clock.monotonic())
        target = self.start_spare(spare, left_s)
        self.fr.sink.targets[spare] = target
        self.launched[spare] = self.clock.monotonic()

    def _moved(self, old: str, spare: str, waypoints: Sequence[LatLon]) -> None:
        self.handed_off[old] = spare
        r = self.fr.responder
        if r is None:
            return

        base = self.executor.base_latlon
        r.missions[spare] = sd_mission_items(
            home_latlon=base, route_latlon=list(waypoints), alt_m=r.sd_alt_m, speed_mps=5.0
        )
        r.missions[old] = sd_mission_items(
            home_latlon=base, route_latlon=[], alt_m=r.sd_alt_m, speed_mps=5.0, takeoff=False
        )
        self._record(old, recovered_by=spare, moved=len(waypoints))

    def _repartition(self, old: str, role: Role) -> None:
        if self.fr.responder is not None:
            self.fr.responder.report(drone_id=old, role=role.value)
        self._record(old, recovered_by="survivors", moved=0)

    def _record(self, drone: str, *, recovered_by: str, moved: int) -> None:
        sched = self.fr.schedule
        if sched is None:
            return
        f = sched.record_detection(
            drone, detected_at_mono_s=self.clock.monotonic(), reassigned=moved
        )
        if f is not None:
            f.recovered_by = recovered_by

    def replace_failsafe(self, drone: str, role: str) -> str | None:
        """An SD whose autopilot took over: a ready spare takes its unflown waypoints, as in a
        battery handoff (launched on the pool's thread); returns the spare, None if there is
        no spare or nothing left to fly (the loss responder re-partitions then)."""
        r = self.fr.responder
        if role != "sd" or drone in self.handed_off or r is None or drone not in r.missions:
            return None
        st = self.read().get(drone, {})
        seq = st.get("mission_seq")
        waypoints = unflown(r.missions[drone], int(seq) if seq else None)
        now = self.clock.monotonic()
        if not waypoints:
            return None
        spare = self.watch.pool.take(now_s=now)
        if spare is None:
            return None
        d = SpareHandoff(
            old=drone,
            spare=spare,
            role=Role.SD,
            decided_at_s=now,
            arrives_at_s=now,
            reserve_at_s=now,
            takes_over="unflown waypoints",
            waypoints=tuple(waypoints),
            send_home=False,
        )
        self.watch.decided[drone] = d
        self.fr.handed_off.add(drone)  # the spare's from now on: not a loss to re-plan
        with self._lock:
            self._replacing.append(d)
        return spare

    # ------------------------------------------------------------------ the watch
    def _failed(self) -> set[str]:
        """Drones lost or with a failed pack: the loss responder's, not a handoff."""
        out = set(self.fr.killed)
        r = self.fr.responder
        if r is not None:
            out |= set(r.lost)
        sched = self.fr.schedule
        if sched is not None:
            out |= {f.drone for f in sched.fired if f.fault.kind in ("kill", "battery")}
        return out

    def read(self) -> dict[str, dict[str, Any]]:
        out: dict[str, dict[str, Any]] = {}
        for p in self.status_files:
            with contextlib.suppress(OSError, ValueError):
                out.update(json.loads(p.read_text()).get("drones", {}))
        return out

    def tick(self) -> None:
        now = self.clock.monotonic()
        failed = self._failed()
        self.watch.forget(d for d in list(self.watch.samples) if d in failed)
        r = self.fr.responder
        missions: Mapping[str, Any] = r.missions if r is not None else {}
        rest: dict[str, list[LatLon]] = {}
        for sd, s in self.read().items():
            if sd in failed or sd in self.handed_off or not s.get("assigned"):
                continue
            pos = s.get("position")
            self.watch.observe(
                sd,
                role=Role.SD,
                t_s=now,
                battery_pct=float(s.get("battery_pct", -1.0)),
                position=(float(pos[0]), float(pos[1])) if pos else None,
            )
            if sd in missions:
                seq = s.get("mission_seq")
                rest[sd] = unflown(missions[sd], int(seq) if seq else None)
        with self._lock:
            decisions: list[Any] = [*self._replacing]
            self._replacing.clear()
        decisions += self.watch.decide(now_s=now, unflown=rest)
        for d in decisions:
            if isinstance(d, SpareHandoff):
                self.fr.handed_off.add(d.old)  # from now on the spare's: not a loss to replan
            if isinstance(d, RepartitionAnnounced):
                log.warning(
                    "%s: no spare; its work moves to the survivors at %.0f s", d.old, d.happens_at_s
                )
        self.executor.handle(decisions)
        self.executor.due(now_s=now)

    def _loop(self) -> None:
        while not self._stop.is_set():
            t = time.monotonic()
            try:
                self.tick()
            except Exception as exc:  # the watch goes on; the report says what failed
                self.executor.errors.append(f"tick: {type(exc).__name__}: {exc}")
            spent = time.monotonic() - t
            self.clock.sleep(self.poll_s)
            if spent > 5.0:
                log.warning("battery watch tick took %.1f s", spent)

    def summary(self) -> dict[str, Any]:
        """``report.json``'s ``handoffs``."""
        return {
            "pool": self.spares,
            "launched": sorted(self.launched),
            "handed_off": dict(self.handed_off),
            "events": [  # fleet s since the survey started, as ``failures``
                {**e, **{k: round(float(e[k]) - self.t0_s, 1) for k in TIMES if k in e}}
                for e in self.executor.events
            ],
            "errors": list(self.executor.errors),
        }


def join_fleet_files(
    *, out: Path, sd: str, target: str, route: Callable[[str, str, str], str]
) -> list[Path]:
    """A spare started mid-run joins every CD's (and the base station's) fleet file, routed
    from each (``route(src, dst, target)``), so the CDs beat it and a later loss of it is
    detected (``companion.fleet.runtime.FleetFileFollower`` reads the rewrite)."""
    done = []
    for path in [*sorted((out / "status").glob("fleet-*.json")), out / "fleet.json"]:
        if not path.exists():
            continue
        cd = "bs" if path.name == "fleet.json" else path.stem.removeprefix("fleet-")
        fleet = json.loads(path.read_text())
        fleet.setdefault("sds", {})[sd] = route(cd, sd, target)
        tmp = path.with_suffix(".tmp")
        tmp.write_text(json.dumps(fleet))
        tmp.replace(path)
        done.append(path)
    return done


def pad_latlon(plan: Any) -> LatLon:
    """Where the pool waits: the base (else the first CD's hover point)."""
    base = plan.base_latlon or next(iter(plan.cd_hover.values()))
    return (float(base[0]), float(base[1]))


def start_spare_run(
    emu: Any, prep: Any, fleet: Any, *, sd_procs: list[str], t0_s: float
) -> SpareRun:
    """Start the pool's watch for the emulation ``emu`` (a :class:`sitl.emulate.run.Emulation`).

    The spares' vehicles follow every planned vehicle (:func:`sitl.emulate.launch.start_vehicles`).
    """
    cfg = emu.cfg
    fr = emu.wiring.fault_run
    n_sd, n_cd = len(prep.sd_ids), len(prep.cd_ids)
    spares = spare_ids(n_sd, cfg.spares)
    index = {sd: n_sd + n_cd + i for i, sd in enumerate(spares)}

    def start_spare(sd: str, duration_s: float) -> str:
        name = f"spare-{sd}"
        files = write_sd_files(
            emu.out,
            name=name,
            sd_ids=[sd],
            mavlink_urls={sd: emu.sitl.vehicles[index[sd]].url},
            system_ids={sd: index[sd] + 1},
            frames_dir=str(THERMAL_IMAGES_DIR if cfg.camera == "thermal" else IMAGES_DIR),
            camera=cfg.camera,
            frame_interval_s=cfg.frame_interval_s,
            detector=cfg.detector,
            duration_s=duration_s,
            fire=cfg.fire,
            at=cfg.at,
            base_station=fleet.bs_target,
            coordinators_file=str(emu.out / "coordinators.json"),
            certs_dir=str(prep.certs) if prep.certs else None,
            status_dir=emu.out / "status",
            common={**drone_common(emu), "seed": cfg.seed + 1000 + index[sd]},
            state_dir=str(emu.out / "outbox"),
        )
        proc = emu.spawn(name, cli_args(*run_args(files)))
        ports = json.loads(wait_file(emu.out / "status" / f"{name}.port", [proc], 180))
        sd_procs.append(name)
        fr.sd_proc[sd] = name  # its silence at the run's end is no loss
        fr.sd_status_files.append(emu.out / "status" / f"{name}.json")
        target = f"127.0.0.1:{ports[sd]}"
        join_fleet_files(out=emu.out, sd=sd, target=target, route=fr.route)  # the CDs beat it
        return target

    run = SpareRun(
        spares=spares,
        start_spare=start_spare,
        status_files=fr.sd_status_files,
        fault_run=fr,
        clock=fr.clock,
        base_latlon=pad_latlon(prep.plan),
        end_fleet_s=t0_s + cfg.duration_s,
        out=emu.out,
        t0_s=t0_s,
        sd_speed_mps=cfg.sd_speed_mps,
    )
    fr.replace_failsafe = run.replace_failsafe  # a failsafe'd SD gets a spare while one is ready
    return run.start()
