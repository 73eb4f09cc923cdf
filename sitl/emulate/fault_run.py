"""Failure scenarios in the emulation: ``--fault`` / ``--scenario``, the loss responder, ``failures``.

With faults the launcher changes four things (:class:`FaultRun`):

- the base station runs *in the launcher* (:class:`BaseStationService` with
  ``on_lost_drone=LossResponder``), so a lost-drone report from a CD replans at once:
  SD loss -> the unsurveyed waypoints are re-partitioned among the survivors and
  uploaded through ``AssignMission`` (SD companion -> MAVLink); CD loss -> new
  hover points (§4.2);
- every CD gets its own fleet file, and with ``cut`` faults every peer address
  (CD -> CD, CD -> SD, CD -> base station, SD process -> CD) goes through a
  :class:`~sitl.scenarios.netcut.CutFabric` proxy, so a cut is silence, not a close;
- SQLite runs share one store file (the stand-in for the replicated IoTDB), so
  the new heartbeat client can read the lost CD's requests;
- :func:`~sitl.fault_schedule.schedule_faults` fires the faults on the fleet clock:
  ``kill -9`` of the drone's process group and its SITL vehicle, cuts, battery
  failure, ``IoTDBCluster.stop_datanode``.

The report gains ``failures`` (one entry per fault, :meth:`FaultSchedule.entries`,
filled with the detection the base station saw and the recovery the new heartbeat
client measured), ``failover`` (integrity checks and latency during failover) and
the hover / re-partition maps.
"""

from __future__ import annotations

import contextlib
import json
import logging
import statistics
import threading
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

from missions.clock import Clock
from missions.perimeter import Perimeter
from sitl.emulate.report import _events, _open_store, summary
from sitl.fault_schedule import FaultSchedule, schedule_faults
from sitl.fault_spec import FaultSpec
from sitl.scenarios.actions import emulation_actions
from sitl.scenarios.netcut import CutFabric

log = logging.getLogger(__name__)

LatLon = tuple[float, float]
# Fleet-time heartbeats for a short run: lost after 3 x 3 s of silence (the paper: 30 s x several),
# but never under 1 s of wall time a beat: a loaded 2-core host must not miss beats by itself.
EMULATION_HEARTBEAT_S = 3.0
MIN_BEAT_WALL_S = 1.0


def emulation_heartbeat_s(speedup: float) -> float:
    """The emulation's default heartbeat period (fleet s) at clock ``speedup``."""
    return max(EMULATION_HEARTBEAT_S, MIN_BEAT_WALL_S * speedup)


def _stranded(request: Any, survivors: Sequence[str]) -> bool:
    """A moved request is lost if it is gone, or still open on a drone that is not alive.

    A request its owner finished (PROCESSED) before that owner died keeps the dead owner's id.
    """
    if request is None:
        return True
    return request.status.value in ("ACTIVE", "PENDING") and request.c_id_p not in survivors


def _battery(status_files: Sequence[Path]) -> dict[str, float]:
    """Each SD's battery percent from the SD processes' status files (missing: unknown)."""
    out: dict[str, float] = {}
    for p in status_files:
        with contextlib.suppress(OSError, ValueError):
            for sd, s in json.loads(p.read_text()).get("drones", {}).items():
                out[sd] = float(s.get("battery_pct", -1.0))
    return out


def drones_targeted(faults: Sequence[FaultSpec]) -> set[str]:
    """Drone ids named by the faults (aliases such as ``client`` are resolved later)."""
    return {f.target for f in faults if f.kind != "datanode" and f.target[:2] in ("cd", "sd")}


def sd_groups(sd_ids: Sequence[str], *, per_process: int, isolate: set[str]) -> list[list[str]]:
    """SD ids per companion process; each SD a fault targets gets a process of its own,
    so ``kill -9`` of that process kills that drone only."""
    alone = [[s] for s in sd_ids if s in isolate]
    rest = [s for s in sd_ids if s not in isolate]
    return [rest[i : i + per_process] for i in range(0, len(rest), per_process)] + alone


@dataclass
class HoverMoves:
    """The CD-loss replan's ``Mover``: keeps the new hover point of each surviving CD.

    The launcher holds no MAVLink link to the CDs' vehicles (each vehicle serves one
    client: its companion) and the Coordinator service has no reposition call yet, so
    the moves are recorded for the report and the hover map, not flown.
    """

    targets: dict[str, tuple[float, float, float]] = field(default_factory=dict)

    async def goto(self, drone_id: str, *, lat_deg: float, lon_deg: float, alt_m: float) -> None:
        self.targets[drone_id] = (lat_deg, lon_deg, alt_m)


@dataclass
class Detection:
    drone: str
    role: str
    reported_by: str
    t_mono_s: float  # fleet clock, when the base station got the first report


class FaultRun:
    """The fault side of one emulation (see the module docstring)."""

    def __init__(
        self,
        *,
        faults: Sequence[FaultSpec],
        out: Path,
        clock: Clock,
        perimeter: Perimeter,
        tls: Any = None,
        seed: int = 0,
        heartbeat_interval_s: float = EMULATION_HEARTBEAT_S,
    ) -> None:
        self.faults = list(faults)
        self.heartbeat_interval_s = heartbeat_interval_s
        self.out = out
        self.clock = clock
        self.perimeter = perimeter
        self.tls = tls
        self.seed = seed
        self.fabric: Any = None
        if any(f.kind == "cut" for f in self.faults):
            self.fabric = CutFabric()
        self.killed: set[str] = set()  # drones whose process is gone for good
        self.handed_off: set[str] = set()  # SDs a spare replaces (sitl.emulate.spares)
        self.sd_status_files: list[Path] = []
        self.detections: dict[str, Detection] = {}
        self.responder: Any = None
        self.schedule: FaultSchedule | None = None
        self.moves = HoverMoves()
        self._server: Any = None
        self._svc: Any = None
        self._lock = threading.Lock()
        self._early: list[Any] = []
        self.finished: Callable[[str], bool] = lambda drone: False

    # ------------------------------------------------------------------ the base station
    def start_base_station(self, *, log_path: Path, fallback: Any = None) -> str:
        """Serve BaseStation in this process (hover plans, reports, lost drones); returns host:port.

        With ``fallback`` (a ``groundstation.basestation.fallback.FallbackConfig``) it also
        routes when no CD answers and is the fleet's witness (one port for both services).
        """
        # deferred: loads cryptography, grpc, scipy only when needed
        from groundstation.basestation.server import hover_points
        from groundstation.basestation.service import BaseStationService
        from missions.proto import aeroresq_pb2_grpc as pbg
        from missions.proto.rpc import bind, make_server

        perimeter = self.perimeter

        def hover_plan(c_ids: Sequence[str]) -> dict[str, LatLon]:
            # The survivors of a CD loss ask for the responder's replan (same points as the hover map);
            # it may still be computing when the first survivor notices the loss.
            deadline = time.monotonic() + 10.0
            while time.monotonic() < deadline:
                r = self.responder
                if r is not None and set(c_ids) == set(r.hover):
                    return {c: r.hover[c] for c in c_ids}
                # Fewer CDs than the responder knows: their loss report or its replan is on the way.
                if r is None or not set(c_ids) < set(r.hover):
                    break
                time.sleep(0.1)
            return hover_points(perimeter, c_ids, seed=self.seed)

        svc = BaseStationService(
            hover_planner=hover_plan, on_lost_drone=self._on_lost, log_path=log_path
        )
        svc.state.perimeter_version = perimeter.version_id
        if fallback is not None:
            # deferred: loads cryptography, grpc, scipy only when needed
            from groundstation.basestation.firefollow import (
                attach_fire_follower,
                targets_from_fleet_file,
            )

            # Drone fire reports -> versions -> every CD and the base station's coordinator.
            attach_fire_follower(
                svc,
                start=perimeter,
                targets=lambda: targets_from_fleet_file(
                    self.out / "fleet.json",
                    own={"bs": self.bs_target} if getattr(self, "bs_target", None) else {},
                ),
                clock=self.clock,
                tls=self.tls,
                also=self._perimeter_changed,
            )
            return self._start_fallback(svc, fallback)
        server = make_server(max_workers=8)
        pbg.add_BaseStationServicer_to_server(svc, server)
        port = bind(server, "127.0.0.1:0", tls=self.tls)
        server.start()
        self._svc, self._server = svc, server
        return f"127.0.0.1:{port}"

    def _start_fallback(self, svc: Any, fallback: Any) -> str:
        # deferred: loads grpc, scipy only when needed
        from groundstation.basestation.fallback import build_fallback

        port_file = self.out / "status" / "bs.port"
        proc = build_fallback(
            svc,
            name="bs",
            listen="127.0.0.1:0",
            cfg=fallback,
            perimeter=self.perimeter,
            certs_dir=fallback.extra.get("certs_dir"),
        )
        proc.cfg = replace(proc.cfg, port_file=str(port_file))
        threading.Thread(target=proc.run, name="bs-coordinator", daemon=True).start()
        deadline = time.monotonic() + 60.0
        while not (port_file.exists() and port_file.read_text().strip()):
            if time.monotonic() > deadline:
                raise RuntimeError("the base station's coordinator did not start")
            time.sleep(0.05)
        self._svc, self._bs_proc = svc, proc
        self.bs_target = f"127.0.0.1:{proc.port}"
        return self.bs_target

    def _perimeter_changed(self, version: Perimeter) -> None:
        # SD missions follow the fire: the responder re-plans them, after any loss queued first.
        if self.responder is not None:
            self.responder.perimeter_changed(version)

    def _on_lost(self, msg: Any) -> None:
        drone, role = str(msg.drone_id), str(msg.role)
        if role == "sd" and drone not in self.killed and self.finished(drone):
            # Its process ended the survey and exited: silence, but nothing to re-partition.
            return
        if drone in self.handed_off:  # a spare already has its unflown waypoints
            return
        with self._lock:
            first = drone not in self.detections
            if first:
                self.detections[drone] = Detection(
                    drone=drone,
                    role=role,
                    reported_by=str(msg.reported_by),
                    t_mono_s=self.clock.monotonic(),
                )
            responder = self.responder
            if responder is None:
                self._early.append(msg)
        if first and self.schedule is not None:
            self.schedule.record_detection(
                drone, detected_at_mono_s=self.detections[drone].t_mono_s
            )
        if responder is not None:
            responder(msg)

    # ------------------------------------------------------------------ addresses
    def route(self, src: str, dst: str, target: str) -> str:
        """The address ``src`` dials for ``dst``: through the cut fabric when there is one."""
        if self.fabric is None:
            return target
        host, _, port = target.rpartition(":")
        return f"127.0.0.1:{self.fabric.route(src, dst, (host, int(port)))}"

    def write_fleet_file(
        self, path: Path, *, cd: str, cds: Mapping[str, str], sds: Mapping[str, str]
    ) -> None:
        """One CD's view of the fleet, each address routed from ``cd``."""
        fleet: dict[str, Any] = {
            "cds": {c: (t if c == cd else self.route(cd, c, t)) for c, t in cds.items()},
            "sds": {s: self.route(cd, s, t) for s, t in sds.items()},
        }
        bs_target = getattr(self, "bs_target", None)
        if bs_target is not None:  # the base station is the fleet's witness
            fleet["witness"] = {
                "id": "bs",
                "target": bs_target if cd == "bs" else self.route(cd, "bs", bs_target),
            }
        tmp = path.with_suffix(".tmp")
        tmp.write_text(json.dumps(fleet))
        tmp.replace(path)

    # ------------------------------------------------------------------ the faults
    def start(
        self,
        *,
        plan: Any,
        sd_targets: Mapping[str, str],
        kill_process: Callable[[str], None],
        sitl: Any,
        vehicle_index: Mapping[str, int],
        cluster: Any,
        cd_ids: Sequence[str],
        status_dir: Path,
        sd_status_files: Sequence[Path],
        speed_mps: float,
        t0_s: float,
    ) -> None:
        """Hand the responder to the base station and schedule the faults from ``t0_s`` (fleet clock)."""
        # deferred: loads cryptography, grpc, pymavlink, ... only when needed
        from groundstation.replan import GrpcMissionSink, LossResponder

        self.sd_status_files = list(sd_status_files)  # a spare's file joins when it launches

        def sd_state() -> dict[str, tuple[LatLon | None, int | None]]:
            out: dict[str, tuple[LatLon | None, int | None]] = {}
            for p in self.sd_status_files:
                with contextlib.suppress(OSError, ValueError):
                    for sd, s in json.loads(p.read_text()).get("drones", {}).items():
                        pos = s.get("position")
                        seq = s.get("mission_seq")
                        # Only what lies ahead of the current item is re-partitioned.
                        out[sd] = (
                            (float(pos[0]), float(pos[1])) if pos else None,
                            int(seq) if seq is not None and int(seq) > 0 else None,
                        )
            return out

        base = plan.base_latlon or next(iter(plan.cd_hover.values()))
        self.sink = GrpcMissionSink(dict(sd_targets), tls=self.tls, speed_mps=speed_mps)
        responder = LossResponder(
            missions={k: list(v) for k, v in plan.sd_missions.items()},
            hover=dict(plan.cd_hover),
            perimeter=self.perimeter,
            base_latlon=base,
            sd_state=sd_state,
            sink=self.sink,
            mover=self.moves,
            clock=self.clock,
            seed=self.seed,
            battery_pct=lambda: _battery(self.sd_status_files),
        )
        self.sd_missions_before = {k: list(v) for k, v in plan.sd_missions.items()}
        self.hover_before = dict(plan.cd_hover)

        def live_cds() -> list[str]:
            return [c for c in cd_ids if c not in self.killed]

        def client() -> str | None:
            votes: dict[str, int] = {}
            for c in live_cds():
                with contextlib.suppress(OSError, ValueError):
                    hc = json.loads((status_dir / f"{c}.json").read_text()).get("heartbeat_client")
                    if hc:
                        votes[hc] = votes.get(hc, 0) + 1
            live = [c for c in votes if c not in self.killed and c in cd_ids]
            if not live:  # the base station (the witness) holds the fleet: a live CD, if any
                return min(live_cds(), default=None)
            return max(live, key=lambda c: (votes[c], c))

        def servers() -> list[str]:
            c = client()
            return [s for s in live_cds() if s != c]

        def kill(drone: str) -> None:
            self.killed.add(drone)
            kill_process(drone)

        actions = emulation_actions(
            vehicle_index=vehicle_index,
            sitl=sitl,
            kill_process=kill,
            fabric=self.fabric,
            cluster=cluster,
            client=client,
            servers=servers,
        )
        self.schedule = schedule_faults(
            self.faults, clock=self.clock, actions=actions, t0_s=t0_s, start=False
        )
        with self._lock:
            self.responder = responder
            early, self._early = self._early, []
        for msg in early:
            responder(msg)
        self.schedule.start()

    def done(self) -> bool:
        """Every fault fired and every loss it caused handled by the base station."""
        if self.schedule is None or self.schedule.pending():
            return False
        if self.responder is not None:
            undetected = [
                f
                for f in self.schedule.fired
                if f.fault.kind in ("kill", "battery") and f.detected_after_s is None
            ]
            return not undetected and self.responder._q.unfinished_tasks == 0
        return True

    def stop(self) -> None:
        if self.schedule is not None:
            self.schedule.stop()
        if self.responder is not None:
            with contextlib.suppress(Exception):
                self.responder.wait_idle()
            self.responder.close()
        if self._server is not None:
            self._server.stop(grace=1.0).wait(5.0)
            self._svc.close()
        if getattr(self, "_bs_proc", None) is not None:
            self._bs_proc.stop()
            self._svc.close()
        if getattr(self, "sink", None) is not None:
            self.sink.close()
        if self.fabric is not None:
            self.fabric.close()

    # ------------------------------------------------------------------ the report
    def report(
        self,
        report: dict[str, Any],
        *,
        out: Path,
        cd_ids: Sequence[str],
        store_uris: Mapping[str, str],
    ) -> dict[str, Any]:
        """Add ``failures``, ``failover`` and the maps to ``report`` (and rewrite report.json)."""
        assert self.schedule is not None
        recoveries: list[dict[str, Any]] = []
        for cd in cd_ids:
            with contextlib.suppress(OSError, ValueError):
                st = json.loads((out / "status" / f"{cd}.json").read_text())
                recoveries.extend({**r, "by": cd} for r in st.get("recoveries", []))
        requests: dict[str, Any] = {}
        rows = 0
        for uri in dict.fromkeys(store_uris.values()):
            st = _open_store(uri)
            try:
                for r in st.list():
                    rows += 1
                    requests.setdefault(r.r_id, r)
            finally:
                st.close()
        processed_by: dict[str, set[str]] = {}
        flown: dict[
            str, list[float]
        ] = {}  # the survivors' own GUIDED repositions (their event logs)
        stored_at: list[tuple[float, float]] = []  # (wall s, end-to-end ms)
        for cd in cd_ids:
            for ev in _events(out / "events" / f"{cd}.jsonl"):
                if ev.get("kind") == "hover_moved":
                    flown[cd] = [float(ev["lat"]), float(ev["lon"])]
                elif ev.get("kind") == "processed":
                    processed_by.setdefault(ev["r_id"], set()).add(cd)
                elif ev.get("kind") == "stored" and "end_to_end" in ev.get("latency_ms", {}):
                    stored_at.append((float(ev["t_wall_s"]), float(ev["latency_ms"]["end_to_end"])))
        survivors = [c for c in cd_ids if c not in self.killed]
        k = float(getattr(self.clock, "speedup", 1.0)) or 1.0
        moved_all: set[str] = set()
        for f in self.schedule.fired:
            det = self.detections.get(f.drone)
            if det is not None and f.detected_after_s is None:
                f.detected_after_s = max(0.0, det.t_mono_s - f.t_mono_s)
            recs = [r for r in recoveries if r.get("lost_cd") == f.drone]
            if recs:
                # A later client may sweep again (a new term): the moves are the union; the time is the
                # main move's, in host ms (the CDs time it on the fleet clock, ``speedup`` x faster).
                best = max(recs, key=lambda r: int(r.get("reassigned", 0)))
                f.recovered_by = str(best.get("by")) if best.get("by") else None
                moved = set().union(*(set(r.get("r_ids", [])) for r in recs))
                f.reassigned = len(moved) if moved else int(best.get("reassigned", 0))
                f.rebalance_ms = (
                    float(best["rebalance_ms"]) / k
                    if best.get("rebalance_ms") is not None
                    else None
                )
                moved_all |= moved
                f.lost = sum(1 for rid in moved if _stranded(requests.get(rid), survivors))
                if (
                    not moved
                ):  # older CD status without r_ids: what still sits on the lost CD is lost
                    f.lost = sum(
                        1
                        for r in requests.values()
                        if r.c_id_p == f.drone and r.status.value in ("ACTIVE", "PENDING")
                    )
            elif f.drone in cd_ids and f.drone in self.killed:
                f.lost = sum(
                    1
                    for r in requests.values()
                    if r.c_id_p == f.drone and r.status.value in ("ACTIVE", "PENDING")
                )
        # Acknowledged to an SD but never stored (``requests.lost``): charged to the killed CD whose
        # log names the r_id (a kill -9 between the ack and the buffered store write).
        unstored = set(report.get("requests", {}).get("lost_r_ids", []))
        seen_by: dict[str, set[str]] = {}
        if unstored:
            for cd in self.killed & set(cd_ids):
                for ev in _events(out / "events" / f"{cd}.jsonl"):
                    if ev.get("r_id") in unstored:
                        seen_by.setdefault(cd, set()).add(str(ev["r_id"]))
        attributed = set().union(*seen_by.values()) if seen_by else set()
        for f in self.schedule.fired:
            if f.drone in seen_by:
                f.lost += len(seen_by.pop(f.drone))
        # Acked and killed before any log line: with one CD killed, it can only be that one's.
        cd_kills = [f for f in self.schedule.fired if f.fault.kind == "kill" and f.drone in cd_ids]
        unattributed = sorted(unstored - attributed)
        if len(cd_kills) == 1 and unattributed:
            cd_kills[0].lost += len(unattributed)
            unattributed = []
        entries = self.schedule.entries()
        # Failover window: each fault to its detection + 30 fleet s (event logs stamp host wall time).
        lat_failover: list[float] = []
        fired = self.schedule.fired
        now_mono, now_host = self.clock.monotonic(), time.time()

        def host(t_mono_s: float) -> float:
            return now_host - (now_mono - t_mono_s) / k

        windows = []
        for f in fired:
            det = self.detections.get(f.drone)
            end = (det.t_mono_s if det is not None else f.t_mono_s) + 30.0
            windows.append((host(f.t_mono_s), host(end)))
        lat_failover = [ms for t, ms in stored_at if any(a <= t <= b for a, b in windows)]
        replans = (
            []
            if self.responder is None
            else [
                {
                    **r.summary(),
                    **({"uploaded": sorted(r.uploaded)} if hasattr(r, "uploaded") else {}),
                }
                for r in self.responder.results
            ]
        )
        failover = {
            "acked_not_stored": sorted(unstored),
            "acked_not_stored_unattributed": unattributed,
            "store_rows": rows,
            "distinct_r_ids": len(requests),
            "duplicated_rows": rows - len(requests),
            "moved": len(moved_all),
            "moved_not_on_one_survivor": sum(
                1 for rid in moved_all if _stranded(requests.get(rid), survivors)
            ),
            "processed_by_more_than_one_cd": sum(1 for s in processed_by.values() if len(s) > 1),
            "moved_processed_by_other_than_owner": sum(
                1
                for rid in moved_all
                if rid in processed_by
                and rid in requests
                and processed_by[rid] - {requests[rid].c_id_p, *self.killed}
            ),
            "end_to_end_ms_during_failover": summary(lat_failover),
            "end_to_end_ms_p50_during_failover": (
                statistics.median(lat_failover) if lat_failover else None
            ),
            "detections": {
                d.drone: {"role": d.role, "reported_by": d.reported_by}
                for d in self.detections.values()
            },
            "recoveries": [{k: v for k, v in r.items() if k != "r_ids"} for r in recoveries],
            "replans": replans,
            "replan_errors": [] if self.responder is None else list(self.responder.errors),
            "hover_moves": {k: list(v) for k, v in self.moves.targets.items()},
            "hover_flown": flown,
            "fault_errors": [f"{f.fault}: {f.error}" for f in fired if f.error],
            "heartbeat_interval_s": self.heartbeat_interval_s,
            "heartbeat_misses": 3,
        }
        report["failures"] = entries
        report["failover"] = failover
        # Written before the figures: a plot that fails must not take the measurement with it.
        (out / "report.json").write_text(json.dumps(report, indent=1))
        figures = self._figures(out)
        report.setdefault("figures", [])
        report["figures"] = [*report["figures"], *figures]
        (out / "report.json").write_text(json.dumps(report, indent=1))
        return report

    def _figures(self, out: Path) -> list[str]:
        # deferred: loads PIL, matplotlib only when needed
        from sitl.scenarios.plots import plot_hover_map, plot_repartition_map

        paths: list[str] = []
        if self.responder is None:
            return paths
        for n, res in enumerate(self.responder.results, start=1):
            if hasattr(res, "moved_m"):
                p = plot_hover_map(
                    before=res.before,
                    after=res.after,
                    lost=res.lost,
                    perimeter=self.perimeter,
                    path=out / f"fig_hover_{n}_{'_'.join(res.lost)}.png",
                )
            else:
                p = plot_repartition_map(
                    before=res.before,
                    after=res.parts,
                    lost=res.lost,
                    perimeter=self.perimeter,
                    path=out / f"fig_repartition_{n}_{'_'.join(res.lost)}.png",
                )
            paths.append(str(p))
        return paths
