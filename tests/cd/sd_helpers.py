"""Shared by the SD outbox and base-station fallback tests: an SD with a durable outbox."""

from __future__ import annotations

import socket
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from companion.cd.coordinator import Coordinator
from companion.cd.service import CoordinatorService
from companion.mavlink.flight import Telemetry
from companion.sd.drone import CoordinatorPeer, ServiceDrone
from companion.sd.labelled import LabelledFrames, LabelReplayDetector, load_labelled_folder
from companion.sd.outbox import Outbox
from missions.clock import VirtualClock
from missions.items import MissionItem
from missions.proto import aeroresq_pb2_grpc as pbg
from missions.proto.rpc import bind, make_server

REPO = Path(__file__).resolve().parents[2]
IMAGES = REPO / "sitl/emulate/images"
PERSON = (39.7596, -121.6219)  # inside the 2 km graph


class _Parked:
    """A drone on the ground without a fix: the outbox does not need one to resend."""

    def fly(
        self, items: Sequence[MissionItem], *, speed_mps: float, preloaded: bool = False
    ) -> None: ...

    def telemetry(self) -> Telemetry | None:
        return None

    def finished(self) -> bool:
        return False

    def close(self) -> None: ...


def dead_target() -> str:
    s = socket.socket()
    s.bind(("127.0.0.1", 0))
    port = int(s.getsockname()[1])
    s.close()
    return f"127.0.0.1:{port}"


def make_sd(
    outbox: Outbox,
    peers: list[CoordinatorPeer],
    clock: VirtualClock,
    *,
    base_station: str | None = None,
) -> ServiceDrone:
    frames = LabelledFrames(images=load_labelled_folder(IMAGES), clock=clock, duration_s=10.0)
    return ServiceDrone(
        sd_id="sd0",
        flight=_Parked(),
        frames=frames,
        detector=LabelReplayDetector(),
        clock=clock,
        coordinators=peers,
        submit_timeout_s=2.0,
        outbox=outbox,
        base_station=base_station,
    )


def serve_cd(cd: Coordinator, *, workers: int = 2) -> tuple[Any, str]:
    """``cd`` behind a started gRPC server on loopback: (server, target)."""
    server = make_server(max_workers=workers)
    pbg.add_CoordinatorServicer_to_server(CoordinatorService(cd), server)
    target = f"127.0.0.1:{bind(server, '127.0.0.1:0')}"
    server.start()
    return server, target
