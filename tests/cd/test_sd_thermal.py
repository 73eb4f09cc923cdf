"""Two service drones run the real thermal model on one real HIT-UAV frame.

Real parts: the thermal ONNX through ONNX Runtime, the ServiceDrone frame loop with
ground projection, gRPC on loopback, the Coordinator with the fast planner on the
Paradise 2 km graph and SQLite. The drones hover (a fixed fix and heading stands in
for the autopilot): what is under test is where the requests land, not the flying.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import pytest

from companion.cd.coordinator import Coordinator
from companion.cd.service import CoordinatorService
from companion.escape import SafeZone
from companion.mavlink.flight import Telemetry
from companion.perception.detectors import MODELS, models_dir
from companion.sd.drone import CoordinatorPeer, ServiceDrone
from companion.sd.runtime import make_detector
from companion.sd.thermal_frames import ThermalFrames, load_thermal_folder
from companion.store import open_store
from missions.clock import SystemClock
from missions.geodesy import destination_deg, haversine_m
from missions.items import MissionItem
from missions.proto import aeroresq_pb2_grpc as pbg
from missions.proto.rpc import bind, make_server

REPO = Path(__file__).resolve().parents[2]
FRAMES = REPO / "sitl" / "emulate" / "images_thermal"
FRAME = "0_60_50_0_01706.jpg"  # day, 60 m, camera 50 deg below the horizon, 12 people
HOME = (39.7596, -121.6219)


class Hover:
    """A drone holding position: a fixed fix (60 m above ground) and heading."""

    def __init__(self, lat_deg: float, lon_deg: float, *, alt_m: float, heading_deg: float):
        self.tel = Telemetry(
            lat_deg=lat_deg, lon_deg=lon_deg, alt_m=alt_m, t_wall_s=0.0, heading_deg=heading_deg
        )

    def fly(
        self, items: Sequence[MissionItem], *, speed_mps: float, preloaded: bool = False
    ) -> None:
        pass

    def telemetry(self) -> Telemetry | None:
        return self.tel

    def finished(self) -> bool:
        return False

    def close(self) -> None:
        pass


def test_thermal_requests_are_at_the_people_and_two_drones_merge(
    planner_and_zones: tuple[Any, list[SafeZone]], tmp_path: Path
) -> None:
    if not (models_dir() / MODELS["thermal"].onnx).exists():
        pytest.skip(f"thermal model not built ({MODELS['thermal'].rebuild})")
    planner, zones = planner_and_zones
    clock = SystemClock()
    store = open_store(f"sqlite:{tmp_path / 'cd0.sqlite'}")
    cd = Coordinator(c_id="cd0", planner=planner, store=store, clock=clock, safe_zones=zones)
    server = make_server(max_workers=4)
    pbg.add_CoordinatorServicer_to_server(CoordinatorService(cd), server)
    port = bind(server, "127.0.0.1:0")
    server.start()
    cd.start(tracker=False)
    images = [im for im in load_thermal_folder(FRAMES) if im.name == FRAME]
    frames = ThermalFrames(
        images=images + [im for im in load_thermal_folder(FRAMES) if not im.has_person][:1],
        clock=clock,
        duration_s=60.0,
        p_start=1.0,
        p_end=1.0,
    )
    frame = frames.next_frame()
    assert frame.source.endswith(FRAME) and frame.view is not None
    detector = make_detector("onnx", camera="thermal")
    peer = CoordinatorPeer("cd0", f"127.0.0.1:{port}", *HOME)
    # sd1 hovers 1 m east of sd0: the same people land < 5 m apart (the CD's dedup radius).
    second = destination_deg(*HOME, bearing_deg=90.0, distance_m=1.0)
    drones = [
        ServiceDrone(
            sd_id=f"sd{i}",
            flight=Hover(*pos, alt_m=60.0, heading_deg=0.0),
            frames=frames,
            detector=detector,
            clock=clock,
            coordinators=[peer],
        )
        for i, pos in enumerate([HOME, second])
    ]
    try:
        first = drones[0].process_frame(frame)
        assert first, "the thermal model found nobody in a frame with 12 people"
        # People standing within the dedup radius (5 m) of each other are one request.
        new = {r.r_id for r in first}
        assert 0 < len(new) <= len(first)
        again = drones[1].process_frame(frame)
        assert len(again) == len(first) and all(r.duplicate for r in again)
        assert {r.r_id for r in again} <= new
        t0 = time.monotonic()
        while not cd.idle() and time.monotonic() - t0 < 20:
            time.sleep(0.05)
        reqs = [store.get(r_id) for r_id in new]
        # Camera 50 deg down at 60 m: the frame's ground footprint starts ~ 20 m and ends
        # ~ 100 m ahead (north); every person is there, none at the drone.
        for r in reqs:
            assert r is not None
            d = haversine_m(*HOME, *r.lambda_d)
            assert 15.0 < d < 150.0, d
            assert r.lambda_d[0] > HOME[0]  # north of the drone
        assert len(store.list()) == len(new)
    finally:
        for d in drones:
            d.close()
        cd.stop()
        server.stop(0)
        store.close()
