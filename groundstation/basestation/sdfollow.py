"""``gs serve``: the SDs' missions follow the perimeter, over the registry and the SDs' heartbeats.

The emulation's base station re-plans the airborne SDs on every confirmed perimeter
version (:meth:`groundstation.replan.responder.LossResponder.follow`: the new version's
unsurveyed part, the first plan's energy check, uploads to every SD at once). A real base
station does the same with the same responder; only where its inputs come from differs:

- **the missions** the SDs were given: the plan folder ``gs plan --out DIR`` wrote
  (:func:`load_sd_plan`), then whatever each re-plan uploaded;
- **which SDs are live and where they are**: the drone registry's SD entries (an SD that
  stopped renewing has expired) that answer ``ServiceDrone.Heartbeat`` now with an
  autopilot that does not fail its health check (:class:`RegistrySds`); the reply
  carries position, battery and the current mission item;
- **the uploads**: ``ServiceDrone.AssignMission`` to each SD's registered address
  (:class:`~groundstation.replan.vehicles.GrpcMissionSink`), checked against the safe
  envelope with the plan's ceiling before it is sent, and again by the SD's own link.

Each re-plan is written to the base station's ``--log`` as an ``sd_replan`` line (who got
how many waypoints, which ones, what failed).
"""

from __future__ import annotations

import json
import logging
from concurrent.futures import Future
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import grpc

from groundstation.basestation.registry import PeerRegistry
from groundstation.replan.cd_loss import HoverReplan
from groundstation.replan.errors import ReplanError
from groundstation.replan.perimeter_follow import PerimeterReplan
from groundstation.replan.responder import LossResponder
from groundstation.replan.sd_loss import SdReplan
from groundstation.replan.vehicles import GrpcMissionSink
from missions.clock import Clock
from missions.items import MAV_CMD_NAV_WAYPOINT, MissionItem
from missions.mavlink.envelope import Envelope
from missions.missionfiles import read_plan
from missions.perimeter import Perimeter
from missions.planfolder import PlanFolderError, read_manifest
from missions.proto import aeroresq_pb2 as pb
from missions.proto import aeroresq_pb2_grpc as pbg
from missions.proto.rpc import FleetTLS, make_channel

log = logging.getLogger(__name__)

LatLon = tuple[float, float]
HEARTBEAT_TIMEOUT_S = 3.0  # an SD that does not answer within this is left out of the re-plan


@dataclass(frozen=True)
class SdPlan:
    """The SD side of a plan folder: what each SD was given to fly."""

    missions: dict[str, list[MissionItem]]
    hover: dict[str, LatLon]  # the CDs' hover points
    base_latlon: LatLon
    alt_m: float  # survey altitude above home
    speed_mps: float
    max_alt_m: float | None  # the plan's ceiling (its fence), for the envelope check
    perimeter_version: str


def load_sd_plan(folder: str | Path) -> SdPlan:
    """Read ``gs plan --out DIR``: the SDs' ``.plan`` files its manifest names, and ``plan.json``.

    Raises
    ------
    PlanFolderError
        No manifest or ``plan.json``, or no SD in it; the message names the file.
    """
    d = Path(folder)
    manifest = read_manifest(d)
    if manifest is None:
        raise PlanFolderError(f"{d}: no MANIFEST.json; give the folder `gs plan --out` wrote")
    try:
        doc = json.loads((d / "plan.json").read_text())
    except (OSError, ValueError) as exc:
        raise PlanFolderError(f"{d / 'plan.json'}: unreadable ({exc})") from exc
    files = {str(e.get("id")): e.get("plan") for e in manifest["drones"] if isinstance(e, dict)}
    missions: dict[str, list[MissionItem]] = {}
    ceiling: float | None = None
    for sd in doc.get("service_drones", []):
        sd_id = str(sd["id"])
        rel = files.get(sd_id)
        if not isinstance(rel, str):
            raise PlanFolderError(f"{d / 'MANIFEST.json'}: names no .plan for {sd_id}")
        m = read_plan(d / rel)
        missions[sd_id] = list(m.items)
        if m.fence is not None and m.fence.max_alt_m is not None:
            ceiling = m.fence.max_alt_m if ceiling is None else min(ceiling, m.fence.max_alt_m)
    if not missions:
        raise PlanFolderError(f"{d / 'plan.json'}: plans no service drone")
    alts = [  # items[0] is home, whose altitude is not a flight altitude
        it.alt_m
        for items in missions.values()
        for it in items[1:]
        if it.command == MAV_CMD_NAV_WAYPOINT
    ]
    base = doc["base"]
    return SdPlan(
        missions=missions,
        hover={
            str(c["id"]): (float(c["hover_lat_deg"]), float(c["hover_lon_deg"]))
            for c in doc.get("coordinator_drones", [])
        },
        base_latlon=(float(base["lat_deg"]), float(base["lon_deg"])),
        alt_m=float(alts[0]) if alts else 40.0,
        speed_mps=float(doc.get("energy", {}).get("speed_mps", 5.0)),
        max_alt_m=ceiling,
        perimeter_version=str(doc.get("perimeter_version", "")),
    )


@dataclass(frozen=True)
class SdBeat:
    """One SD's answer to the base station's heartbeat."""

    position: LatLon | None
    mission_seq: int | None  # the current mission item; None before it flies item 1
    battery_pct: float  # -1: unknown
    autopilot_ok: bool  # its own health check of the autopilot link does not fail


def beat_from_pb(reply: pb.SdHeartbeatReply) -> SdBeat:
    fails = {c.name for c in reply.health.checks if c.status == "fail"}
    return SdBeat(
        position=(
            (reply.position.lat_deg, reply.position.lon_deg) if reply.HasField("position") else None
        ),
        # Only what lies ahead of the current item is re-planned (as the emulation's SD state).
        mission_seq=int(reply.mission_seq) if reply.mission_seq > 0 else None,
        battery_pct=float(reply.battery_pct),
        autopilot_ok="autopilot" not in fails,
    )


class RegistrySds:
    """The live SDs: registry entries that answer ``ServiceDrone.Heartbeat`` (module docstring).

    :meth:`poll` beats every registered SD at once and points ``sink`` at their addresses;
    :meth:`sd_state`, :meth:`battery_pct` and :meth:`live` are the responder's seams.
    """

    def __init__(
        self,
        registry: PeerRegistry,
        *,
        sender_id: str,
        sink: GrpcMissionSink,
        tls: FleetTLS | None = None,
        timeout_s: float = HEARTBEAT_TIMEOUT_S,
    ) -> None:
        self.registry = registry
        self.sender_id = sender_id
        self.sink = sink
        self.tls = tls
        self.timeout_s = timeout_s
        self.last: dict[str, SdBeat] = {}
        # Every SD's last answer ever: a lost SD's unflown part starts where it last said it was.
        self.last_known: dict[str, SdBeat] = {}
        self.silent: dict[str, str] = {}  # registered SDs that did not answer: why
        self._channels: dict[str, tuple[str, grpc.Channel]] = {}
        self._seq = 0

    def _stub(self, sd: str, address: str) -> Any:
        have = self._channels.get(sd)
        if have is None or have[0] != address:  # a restarted SD may serve elsewhere
            if have is not None:
                have[1].close()
            have = self._channels[sd] = (address, make_channel(address, tls=self.tls))
        return pbg.ServiceDroneStub(have[1])

    def poll(self) -> dict[str, SdBeat]:
        """Beat every registered SD now; the ones that answer, by id."""
        entries = {e.drone_id: e.address for e in self.registry.entries(role="sd")}
        self._seq += 1
        calls: dict[str, Future[Any]] = {}
        for sd, address in entries.items():
            req = pb.SdHeartbeatRequest(sender_id=self.sender_id, seq=self._seq)
            calls[sd] = self._stub(sd, address).Heartbeat.future(req, timeout=self.timeout_s)
        beats, silent = {}, {}
        for sd, call in calls.items():
            try:
                beats[sd] = beat_from_pb(call.result())
            except grpc.RpcError as exc:
                silent[sd] = f"{exc.code().name}: {exc.details()}"
        self.last, self.silent = beats, silent
        self.last_known.update(beats)
        if silent:  # left out of the re-plan: say why (PERMISSION_DENIED: its role table)
            log.warning("registered SDs that did not answer the heartbeat: %s", silent)
        self.sink.retarget({sd: entries[sd] for sd in beats})
        return beats

    def sd_state(self) -> dict[str, tuple[LatLon | None, int | None]]:
        """Position and mission item of every SD: now where it answers, else its last answer."""
        self.poll()
        return {sd: (b.position, b.mission_seq) for sd, b in self.last_known.items()}

    def new_mission(self, sd: str) -> None:
        """``sd`` took a new mission: the item it last reported was one of the old mission's."""
        beat = self.last_known.get(sd)
        if beat is not None:
            self.last_known[sd] = replace(beat, mission_seq=None)

    def battery_pct(self) -> dict[str, float]:
        return {sd: b.battery_pct for sd, b in self.last.items()}

    def live(self) -> set[str]:
        return {sd for sd, b in self.last.items() if b.autopilot_ok}

    def close(self) -> None:
        for _, ch in self._channels.values():
            ch.close()
        self._channels.clear()


class _NoMover:
    """``gs serve`` re-plans SD missions; CDs take new hover points with ``HoverPlan``."""

    async def goto(self, drone_id: str, *, lat_deg: float, lon_deg: float, alt_m: float) -> None:
        raise ReplanError(f"gs serve does not reposition {drone_id}: CDs ask HoverPlan")


def replan_record(res: SdReplan | HoverReplan | PerimeterReplan) -> dict[str, Any]:
    """The ``--log`` line of one re-plan: its summary and each uploaded SD's waypoints."""
    if not isinstance(res, SdReplan):
        return {"hover": {c: list(p) for c, p in res.after.items()}}
    return {
        **res.summary(),
        "uploaded": sorted(res.uploaded),
        "waypoints": {sd: [list(p) for p in res.parts[sd]] for sd in sorted(res.uploaded)},
    }


@dataclass
class SdFollower:
    """What :func:`attach_sd_follower` built; ``perimeter_changed`` goes to the fire follower."""

    responder: LossResponder
    sds: RegistrySds
    sink: GrpcMissionSink

    def perimeter_changed(self, version: Perimeter) -> None:
        self.responder.perimeter_changed(version)

    def lost_drone(self, msg: pb.LostDrone) -> None:
        """``BaseStationService.on_lost_drone``: a lost SD's unflown waypoints go to the live
        SDs (the responder's re-partition, uploaded); a lost CD's survivors ask ``HoverPlan``
        for their new hover points themselves, so nothing is flown from here."""
        if msg.role == "sd":
            self.responder(msg)

    def close(self) -> None:
        self.responder.close()
        self.sds.close()
        self.sink.close()


def attach_sd_follower(
    *,
    registry: PeerRegistry,
    plan: SdPlan,
    perimeter: Perimeter,
    sender_id: str,
    clock: Clock,
    record: Any = None,
    tls: FleetTLS | None = None,
    seed: int = 0,
) -> SdFollower:
    """A responder that re-plans the registry's live SDs on each perimeter version.

    ``record(kind, data)``: where each re-plan is written (the service's ``--log``).
    """
    sink = GrpcMissionSink(
        {}, tls=tls, speed_mps=plan.speed_mps, envelope=Envelope(max_alt_m=plan.max_alt_m)
    )
    sds = RegistrySds(registry, sender_id=sender_id, sink=sink, tls=tls)

    def on_result(res: SdReplan | HoverReplan | PerimeterReplan) -> None:
        for sd in getattr(res, "uploaded", ()):
            sds.new_mission(sd)
        data = replan_record(res)
        log.info("SD re-plan: %s", {k: v for k, v in data.items() if k != "waypoints"})
        if record is not None:
            record("sd_replan", {**data, "silent": dict(sds.silent)})

    responder = LossResponder(
        missions={sd: list(items) for sd, items in plan.missions.items()},
        hover=dict(plan.hover),
        perimeter=perimeter,
        base_latlon=plan.base_latlon,
        sd_state=sds.sd_state,
        sink=sink,
        mover=_NoMover(),
        clock=clock,
        sd_alt_m=plan.alt_m,
        seed=seed,
        battery_pct=sds.battery_pct,
        live_sds=sds.live,
        on_result=on_result,
    )
    return SdFollower(responder=responder, sds=sds, sink=sink)
