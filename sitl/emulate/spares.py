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

With ``cd_spares = M`` (``--cd-spares``) the pool holds M CD vehicles on the pad as well, and
the watch reads the CDs' status too (``battery_pct``, position, from their autopilots). A CD
handoff due:

* the spare CD's companion process is started (its own drone file, the old CD's hover point,
  the shared store), takes off from the pad and flies there;
* the old CD's open requests move to it at once by the failover's ownership move (one batch
  under a fencing epoch above theirs: a late write of the old CD is refused);
* once the spare is due there, the base station switches the old CD's vehicle to RTL over its
  own link: the old CD's companion sees a mode change it did not command and leaves the fleet
  (``companion.fleet.failsafe``), which the base station takes as the handoff it planned, not
  a loss.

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
from groundstation.replan.handoff import HandoffExecutor, home_items
from groundstation.replan.waypoints import unflown
from missions.clock import Clock
from missions.energy import Airframe
from missions.geodesy import haversine_m
from missions.plan_items import CD_SPEED_MPS, sd_mission_items
from sitl.emulate.cd_spares import cd_handoffs, start_cd_process, swap_coordinator
from sitl.emulate.drone_files import run_args, write_sd_files
from sitl.emulate.launch import IMAGES_DIR, THERMAL_IMAGES_DIR, drone_common
from sitl.emulate.procs import cli_args, wait_file

log = logging.getLogger(__name__)

LatLon = tuple[float, float]
POLL_S = 4.0  # fleet s between battery reads
# A spare's time from the decision to its takeoff (companion boot, mission upload, arming),
# on top of its transit: what the watch keeps before the old drone's reserve.
SPARE_MARGIN_S = 300.0
TIMES = ("t_s", "at_s", "arrives_at_s")
ON_STATION_M = (
    30.0  # a CD this close to its hover point is on station  # the events' fleet-clock fields
)


def spare_ids(n_sd: int, spares: int) -> list[str]:
    """The pool's SD ids, after the planned SDs' (``sd{n_sd}``...)."""
    return [f"sd{n_sd + i}" for i in range(spares)]


def cd_spare_ids(n_cd: int, cd_spares: int) -> list[str]:
    """The pool's CD ids, after the planned CDs' (``cd{n_cd}``...)."""
    return [f"cd{n_cd + i}" for i in range(cd_spares)]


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
    cd_spares : the pool's CD ids (vehicles on the pad).
    start_cd_spare : ``start_cd_spare(cd_id, old_cd, hover_latlon)`` starts a spare CD's
        companion process (flying to ``hover_latlon``) in ``old_cd``'s place and returns once
        it serves.
    cd_status_files : CD -> its status file (position, ``battery_pct``).
    hover : CD -> hover point (the plan's).
    store : the request store the CDs share (a CD handoff moves rows in it).
    rtl : ``rtl(cd_id)`` switches that CD's vehicle to RTL (the base station's own link).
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
        cd_spares: Sequence[str] = (),
        start_cd_spare: Callable[[str, str, LatLon], None] | None = None,
        cd_status_files: Mapping[str, Path] | None = None,
        hover: Mapping[str, LatLon] | None = None,
        store: Any = None,
        rtl: Callable[[str], None] | None = None,
    ) -> None:
        self.spares = list(spares)
        self.cd_spares = list(cd_spares)
        self.start_cd_spare = start_cd_spare
        self.cd_status_files = dict(cd_status_files or {})
        self.rtl = rtl
        self._cd_seen: dict[str, float] = {}  # CD -> its status's t_fleet_s last observed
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
            pool=SparePool(
                ready=[*spares, *cd_spares],
                roles={**dict.fromkeys(spares, Role.SD), **dict.fromkeys(cd_spares, Role.CD)},
            ),
            speed_mps=sd_speed_mps,
            sd_speed_mps=sd_speed_mps,
            cd_speed_mps=CD_SPEED_MPS,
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
            store=store,
            hover=dict(hover or {}),
            home=self._home,
            spare_cd_flies_itself=True,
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
        if self.executor.store is not None:
            self.executor.store.close()

    # ------------------------------------------------------------------ hooks of the executor
    def _launch(self, spare: str, role: Role) -> None:
        if role is Role.CD:
            old = next(
                d.old
                for d in self.watch.decided.values()
                if isinstance(d, SpareHandoff) and d.spare == spare
            )
            if self.start_cd_spare is None:
                raise ValueError(f"{spare}: this run cannot start a spare CD")
            self.start_cd_spare(spare, old, self.executor.hover[old])
            self.launched[spare] = self.clock.monotonic()
            self.handed_off[old] = spare
            r = self.fr.responder
            if r is not None and old in r.hover:  # a later CD loss re-plans with the spare
                r.hover[spare] = r.hover.pop(old)
            return
        left_s = max(60.0, self.end_fleet_s - self.clock.monotonic())
        target = self.start_spare(spare, left_s)
        self.fr.sink.targets[spare] = target
        self.launched[spare] = self.clock.monotonic()

    def started_cds(self) -> list[str]:
        """The pool's CDs started so far."""
        return [cd for cd in self.cd_spares if cd in self.launched]

    def _home(self, drone: str) -> None:
        """Send ``drone`` home: a CD over the base station's own link (RTL), an SD by its
        companion (home, speed, RTL)."""
        if drone in self.cd_status_files:
            if self.rtl is None:
                raise ValueError(f"{drone}: this run cannot send a CD home")
            self.rtl(drone)
            return
        ex = self.executor
        items = home_items(base_latlon=ex.base_latlon, alt_m=ex.sd_alt_m, speed_mps=ex.sd_speed_mps)
        ex.run(self.fr.sink.upload_and_start(drone, items))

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
        spare = self.watch.pool.take(now_s=now, role=Role.SD)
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

    def _observe_cds(self, *, now: float, failed: set[str]) -> None:
        """The CDs' batteries, from their status files (their autopilots' BATTERY_STATUS)."""
        for cd, path in list(self.cd_status_files.items()):
            if cd in failed or cd in self.handed_off:
                continue
            try:
                s = json.loads(path.read_text())
            except (OSError, ValueError):
                continue
            pos = s.get("position")
            point = self.executor.hover.get(cd)
            written = s.get("t_fleet_s")
            if not pos or point is None or written is None or self._cd_seen.get(cd) == written:
                continue
            # Each new status once, at the time it was written: the CD writes it once a wall
            # second (40 fleet s at 40x), and a stale value read again would fake a steep drain.
            self._cd_seen[cd] = written
            t_s = now - max(0.0, self.clock.wall() - float(written))
            lat, lon, alt_m = (float(x) for x in pos[:3])
            self.watch.observe(
                cd,
                role=Role.CD,
                t_s=t_s,
                battery_pct=float(s.get("battery_pct", -1.0)),
                position=(lat, lon),
                # over its point and up at the hover altitude: the climb is not the hover drain
                on_station=haversine_m(lat, lon, *point) < ON_STATION_M
                and alt_m >= self.executor.cd_alt_m - ON_STATION_M / 6,
            )

    def tick(self) -> None:
        now = self.clock.monotonic()
        failed = self._failed()
        self._observe_cds(now=now, failed=failed)
        self.watch.forget(d for d in list(self.watch.samples) if d in failed)
        r = self.fr.responder
        missions: Mapping[str, Any] = r.missions if r is not None else {}
        rest: dict[str, list[LatLon]] = {}
        # The SDs are watched while the pool has SD spares (as the CDs while it has CD ones).
        for sd, s in self.read().items() if self.spares else ():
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

    def _from_hover_m(self, spare: str, old: str) -> float | None:
        """How far the spare CD last was from the hover point it took over (m)."""
        pos = self.watch.where.get(spare)
        point = self.executor.hover.get(spare)
        if pos is None or point is None:
            return None
        return round(haversine_m(*pos, *point), 1)

    def summary(self) -> dict[str, Any]:
        """``report.json``'s ``handoffs``."""
        events = [  # fleet s since the survey started, as ``failures``
            {**e, **{k: round(float(e[k]) - self.t0_s, 1) for k in TIMES if k in e}}
            for e in self.executor.events
        ]
        return {
            "pool": self.spares,
            "cd_pool": self.cd_spares,
            "cds": [
                {**h, "spare_from_hover_m": self._from_hover_m(h["spare"], h["old"])}
                for h in cd_handoffs(events)
            ],
            "launched": sorted(self.launched),
            "handed_off": dict(self.handed_off),
            "events": events,
            "errors": list(self.executor.errors),
        }


def join_fleet_files(
    *,
    out: Path,
    drone: str,
    target: str,
    route: Callable[[str, str, str], str],
    role: Role = Role.SD,
) -> list[Path]:
    """A spare started mid-run joins every other CD's (and the base station's) fleet file,
    routed from each (``route(src, dst, target)``), so the CDs beat it and a later loss of it
    is detected (``companion.fleet.runtime.FleetFileFollower`` reads the rewrite): an SD in
    ``sds``, a CD in ``cds`` (the view: it votes and may be elected)."""
    done = []
    key = "cds" if role is Role.CD else "sds"
    for path in [*sorted((out / "status").glob("fleet-*.json")), out / "fleet.json"]:
        if not path.exists():
            continue
        cd = "bs" if path.name == "fleet.json" else path.stem.removeprefix("fleet-")
        if cd == drone:
            continue
        fleet = json.loads(path.read_text())
        fleet.setdefault(key, {})[drone] = route(cd, drone, target)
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
        join_fleet_files(out=emu.out, drone=sd, target=target, route=fr.route)  # the CDs beat it
        return target

    cd_spares = cd_spare_ids(n_cd, cfg.cd_spares)
    cd_index = {cd: n_sd + n_cd + len(spares) + i for i, cd in enumerate(cd_spares)}
    index_of = {
        **{cd: n_sd + i for i, cd in enumerate(prep.cd_ids)},
        **cd_index,
    }
    store = None
    if cd_spares:
        # deferred: the store's driver loads only with a CD spare
        from companion.store import open_store

        store = open_store(emu.store_uri("bs"))  # the CDs' shared store (see Emulation.store_uri)

    def start_cd_spare(cd: str, old: str, hover: LatLon) -> None:
        target = start_cd_process(emu, prep, fleet, cd=cd, hover=hover, vehicle=cd_index[cd])
        # Every CD's view (and the witness's) takes it in: beaten, voting, electable.
        join_fleet_files(out=emu.out, drone=cd, target=target, route=fr.route, role=Role.CD)
        # The SDs send to the spare from now on, not to the CD it replaces (same point).
        swap_coordinator(out=emu.out, old=old, new=cd, target=target, route=fr.route)

    run = SpareRun(
        spares=spares,
        cd_spares=cd_spares,
        start_cd_spare=start_cd_spare,
        cd_status_files={  # the CDs are watched only while the pool holds a CD
            cd: emu.out / "status" / f"{cd}.json" for cd in [*prep.cd_ids, *cd_spares] if cd_spares
        },
        hover=dict(prep.plan.cd_hover),
        store=store,
        rtl=lambda cd: emu.sitl.rtl(index_of[cd]),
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
