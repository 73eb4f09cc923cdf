"""Put some of an emulation's drones on real ArduCopter SITL processes.

``aeroresq emulate --autopilot SPEC``: :func:`parse_autopilot` reads which drones (``arducopter``
all, ``arducopter:N`` the first N of CDs-then-SDs, ``arducopter:cds`` / ``:sds``, or
``arducopter:cd0,sd3`` by id); :func:`start_for_emulation` starts one
:class:`sitl.arducopter.ArduCopterFleet` instance per chosen drone, booted at that drone's home
with its own system id, at the emulation's speedup, and with ``WPNAV_SPEED`` at the speed its
mission asks (ArduCopter flies GUIDED, RTL and a resumed AUTO at ``WPNAV_SPEED``, not at the
mission's ``DO_CHANGE_SPEED``: ``sitl/vehicle/README.md``). The other drones stay on our SITL.

Every real drone's mission comes from the base station's uploader
(:func:`groundstation.upload.uploader.upload_one`: envelope check, not-ready retry, read-back
verify): a CD's hover mission over serial 0 before its companion connects (its drone file
then says ``hover_preloaded``: the CD reads the mission back and flies it, never uploads
it), an SD's survey (:func:`upload_sd_missions`) over serial 1 (a second MAVLink port, as
a telemetry radio) while its companion holds serial 0; the SD is then assigned the mission
with ``preloaded`` set, reads it back and flies it. Reports go to ``OUT/real_autopilots.json``.
The live map's telemetry for these drones comes from the firmware over serial 2
(:mod:`sitl.vehicle.realtelemetry`), not from their idle stand-ins on our SITL.
"""

from __future__ import annotations

import asyncio
import json
import time
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Any

from groundstation.upload.uploader import UploadJob, VehicleReport, upload_one
from missions.errors import InputError
from missions.geodesy import haversine_m
from missions.items import MissionItem
from missions.mavlink import GCS_CONFIG, LinkConfig, Vehicle
from missions.missionfiles import MissionFile
from missions.plan_items import CD_SPEED_MPS, cd_mission_items
from sitl.arducopter import ArduCopterFleet, Instance
from sitl.vehicle.config import VehicleConfig
from sitl.vehicle.realtelemetry import RealTelemetry

CD_ALT_M = 60.0  # CdConfig.hover_alt_m's default: the CD checks the mission against it
REPORT = "real_autopilots.json"


def spare_url(inst: Instance) -> str:
    """Serial 2 of ``inst`` (TCP ``5763+10*I``): neither the companion's nor the uploader's."""
    return f"tcp:127.0.0.1:{inst.port + 3}"


def parse_autopilot(spec: str | None, *, cd_ids: Sequence[str], sd_ids: Sequence[str]) -> list[str]:
    """The drones that go on real ArduCopter for ``--autopilot SPEC`` (``ours``: none)."""
    if spec in (None, "", "ours"):
        return []
    order = [*cd_ids, *sd_ids]
    name, colon, arg = spec.partition(":")
    if name != "arducopter" or (colon and not arg):
        raise InputError(
            "--autopilot: expected ours, arducopter, arducopter:N, arducopter:cds, "
            f"arducopter:sds or arducopter:ID,ID..., got {spec!r}"
        )
    if not arg:
        return order
    if arg == "cds":
        return list(cd_ids)
    if arg == "sds":
        return list(sd_ids)
    if arg.isdigit():
        n = int(arg)
        if not 1 <= n <= len(order):
            raise InputError(f"--autopilot arducopter:{n}: the fleet has {len(order)} drones")
        return order[:n]
    ids = [a.strip() for a in arg.split(",")]
    unknown = [d for d in ids if d not in order]
    if unknown or len(set(ids)) != len(ids):
        raise InputError(
            f"--autopilot {spec}: {', '.join(unknown) or 'a repeated id'} is not one drone of "
            f"this fleet ({order[0]}..{order[-1]})"
        )
    return ids


@dataclass
class RealAutopilots:
    """The real instances of one emulation: drone id -> instance, and the fleet to stop."""

    fleet: ArduCopterFleet
    ids: list[str]
    out: Path
    telemetry: RealTelemetry | None = None  # the live map's rows, over each serial 2

    def start_telemetry(self) -> None:
        """Open the read-only links the live map's rows come from."""
        self.telemetry = RealTelemetry(
            {d: spare_url(i) for d, i in zip(self.ids, self.fleet.instances, strict=True)}
        ).start()

    def telemetry_rows(self) -> dict[str, list[Any]]:
        """drone id -> the firmware's latest ``tel`` row (none before its first fix)."""
        return {} if self.telemetry is None else self.telemetry.rows()

    def url(self, drone: str) -> str:
        return self.fleet.instances[self.ids.index(drone)].url

    def gcs_url(self, drone: str) -> str:
        return self.fleet.instances[self.ids.index(drone)].gcs_url

    def stop(self) -> None:
        """Record where each real autopilot is (``final`` in the report), then stop them."""
        if self.telemetry is not None:  # serial 2 serves one client: the check below needs it
            self.telemetry.stop()
        try:
            self.record_final(asyncio.run(asyncio.wait_for(self._final_fixes(), 60.0)))
        except Exception as exc:  # a starved or dead instance: say so, still stop them all
            self.record_final({"error": f"{type(exc).__name__}: {exc}"})
        self.fleet.stop()

    async def _final_fixes(self) -> dict[str, object]:
        """Each instance's own view over serial 2 (a third link, so the companion and the
        base station keep theirs): mode, armed, position, height above home."""
        cfg = LinkConfig(connect_timeout_s=30.0, stream_rate_hz=2.0)

        async def one(inst: Instance) -> dict[str, object]:
            url = spare_url(inst)
            try:
                v = await Vehicle.connect(url, config=cfg)
            except Exception as exc:
                return {"error": f"{type(exc).__name__}: {exc}"}
            try:
                # simulated s per wall s now (over 2 wall s) and on average since spawn (the
                # simulation starts on the first connection, a second or two later): below
                # the speedup = behind the fleet clock
                with v.link.subscribe({"ATTITUDE"}, maxsize=1, drop_oldest=True) as sub:
                    b0, t0 = int((await sub.next(20.0)).time_boot_ms) / 1000.0, time.monotonic()
                    await asyncio.sleep(2.0)
                    boot_s, t1 = int((await sub.next(20.0)).time_boot_ms) / 1000.0, time.monotonic()
                sim_speed = (boot_s - b0) / (t1 - t0)
                sim_speed_avg = boot_s / (t1 - inst.t_start_s)
                s = await v.wait_for(lambda s: s.position is not None, timeout_s=20.0, what="fix")
                p = s.position
                assert p is not None
                home = inst.home
                return {
                    "mode": s.mode,
                    "armed": s.armed,
                    "lat_deg": p.lat_deg,
                    "lon_deg": p.lon_deg,
                    "rel_alt_m": round(p.rel_alt_m, 1),
                    "from_home_m": round(haversine_m(p.lat_deg, p.lon_deg, *home), 1),
                    "reached": list(s.reached)[-3:],
                    "sim_s": round(boot_s, 1),
                    "sim_speed": round(sim_speed, 2),
                    "sim_speed_since_spawn": round(sim_speed_avg, 2),
                }
            except Exception as exc:
                return {"error": f"{type(exc).__name__}: {exc}"}
            finally:
                await v.close()

        got = await asyncio.gather(*(one(i) for i in self.fleet.instances))
        return dict(zip(self.ids, got, strict=True))

    def record_final(self, final: Mapping[str, object]) -> None:
        path = self.out / REPORT
        data = json.loads(path.read_text()) if path.exists() else {}
        data["final"] = dict(final)
        path.write_text(json.dumps(data, indent=2))

    def record(self, key: str, reports: Sequence[VehicleReport]) -> None:
        """Add the uploads to ``OUT/real_autopilots.json``."""
        path = self.out / REPORT
        data = json.loads(path.read_text()) if path.exists() else {}
        data["drones"] = {
            d: {"url": i.url, "gcs_url": i.gcs_url, "pid": i.pid, "sysid": i.sysid}
            for d, i in zip(self.ids, self.fleet.instances, strict=True)
        }
        data[key] = [asdict(r) for r in reports]
        path.write_text(json.dumps(data, indent=2))


def upload_plans(
    urls: Mapping[str, str], missions: Mapping[str, MissionFile]
) -> list[VehicleReport]:
    """Upload each drone's mission with the base station's uploader, concurrently."""

    # Several ArduCopters booting at once starve a small host: allow long silences.
    config = replace(GCS_CONFIG, link_timeout_s=60.0, connect_timeout_s=120.0)

    async def go() -> list[VehicleReport]:
        jobs = [UploadJob(d, urls[d], missions[d], "emulation plan") for d in urls]
        return list(await asyncio.gather(*(upload_one(j, config=config) for j in jobs)))

    return asyncio.run(go())


def _check(reports: Sequence[VehicleReport]) -> None:
    bad = [r for r in reports if not r.ok]
    if bad:
        raise InputError(f"{bad[0].name}: base-station upload failed: {bad[0].error}")


def start_for_emulation(
    spec: str,
    *,
    cd_ids: Sequence[str],
    sd_ids: Sequence[str],
    configs: Sequence[VehicleConfig],
    speedup: float,
    sd_speed_mps: float,
    out: Path,
) -> tuple[RealAutopilots, dict[str, str]]:
    """The emulation's hook: start the drones ``spec`` names on real ArduCopter and upload
    the CDs' missions; returns them and each one's serial-0 URL (for its companion)."""
    by_id = dict(zip([*sd_ids, *cd_ids], configs, strict=True))
    ids = parse_autopilot(spec, cd_ids=cd_ids, sd_ids=sd_ids)
    if not ids:
        raise InputError("no drones to put on real ArduCopter")
    fleet = ArduCopterFleet(
        instances=len(ids),
        homes=[by_id[d].home for d in ids],
        sysids=[by_id[d].sysid for d in ids],
        speedup=speedup,
        instance_params=[
            {"WPNAV_SPEED": round(100 * (CD_SPEED_MPS if d in cd_ids else sd_speed_mps))}
            for d in ids
        ],
    ).start()
    real = RealAutopilots(fleet, ids, out)
    try:
        cds = [d for d in ids if d in cd_ids]
        missions = {
            d: MissionFile(
                items=cd_mission_items(
                    home_latlon=by_id[d].home,
                    hover_latlon=by_id[d].home,
                    alt_m=CD_ALT_M,
                    speed_mps=CD_SPEED_MPS,
                )
            )
            for d in cds
        }
        reports = upload_plans({d: real.url(d) for d in cds}, missions)
        real.record("uploads", reports)
        _check(reports)
        real.start_telemetry()
    except BaseException:
        fleet.stop()
        raise
    return real, {d: real.url(d) for d in ids}


def upload_sd_missions(
    real: RealAutopilots, missions: Mapping[str, Sequence[MissionItem]]
) -> set[str]:
    """Upload the real SDs' missions over serial 1 with the base station's uploader; returns
    the SDs so given theirs (assign them with ``preloaded``). Raises on a failed upload."""
    sds = [d for d in real.ids if d in missions]
    reports = upload_plans(
        {d: real.gcs_url(d) for d in sds}, {d: MissionFile(items=list(missions[d])) for d in sds}
    )
    real.record("sd_uploads", reports)
    _check(reports)
    return set(sds)
