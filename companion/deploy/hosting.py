"""Several SD drone files in one process: the SD runtime's config for all of them."""

from __future__ import annotations

from typing import Any

from companion.deploy.config import DroneConfig
from companion.deploy.fields import ConfigError, FieldProblem


def hosted_together(configs: list[DroneConfig]) -> Any:
    """The :class:`companion.sd.runtime.SdConfig` for several SD files in one process.

    Per-drone fields (id, MAVLink link, camera) come from each file; the rest is
    process-wide and must agree, or :class:`ConfigError` names the fields that differ.
    """
    # deferred: loads PIL, cryptography, grpc, ... only when needed
    from companion.deploy.links import link_options
    from companion.sd.drone import CoordinatorPeer
    from companion.sd.runtime import SdConfig, load_coordinators

    first = configs[0]
    problems = []
    shared = (
        "base_station",
        "coordinators",
        "coordinators_file",
        "certs_dir",
        "fire",
        "at",
        "perimeter",
        "duration_s",
        "mission_wait_s",
        "model",
        "speedup",
        "anchor_wall_s",
        "p_start",
        "p_end",
        "seed",
        "state_dir",
        "peers_mode",
        "car_share",
    )
    for c in configs:
        if c.role != "sd":
            problems.append(
                FieldProblem(f"{c.path}: drone.role", c.role, "'sd' (only SDs share a process)")
            )
        for name in shared:
            if getattr(c, name) != getattr(first, name):
                problems.append(
                    FieldProblem(
                        f"{c.path}: {name}",
                        getattr(c, name),
                        f"the same as in {first.path} ({getattr(first, name)!r}): SDs in one process share it",
                    )
                )
    ids = [c.id for c in configs]
    if len(set(ids)) != len(ids):
        problems.append(FieldProblem("drone.id", ids, "a different id in each file"))
    if problems:
        raise ConfigError(", ".join(c.path for c in configs), problems)
    for c in configs:
        c.make_dirs()
    coords = (
        load_coordinators(first.coordinators_file)
        if first.coordinators_file
        else [
            CoordinatorPeer(c_id=c.c_id, target=c.target, lat_deg=c.lat_deg, lon_deg=c.lon_deg)
            for c in first.coordinators
        ]
    )
    cams = {c.id: c.camera for c in configs if c.camera is not None}
    labelled = [c.camera.target for c in configs if c.camera and c.camera.source == "labelled"]
    sd = SdConfig(
        sd_ids=ids,
        mavlink_urls={c.id: c.mavlink.url for c in configs if c.mavlink},
        coordinators=coords,
        coordinators_file=first.coordinators_file,
        frames_dir=labelled[0] if labelled else "",
        # The camera's spectrum picks the model (thermal or RGB); its rate paces the frames.
        camera=first.camera.spectrum if first.camera else "rgb",
        frame_interval_s=1.0 / first.camera.fps if first.camera else 2.0,
        duration_s=first.duration_s,
        mission_timeout_s=first.mission_wait_s,
        base_station=first.base_station,
        listen_host=first.listen.rpartition(":")[0] or "127.0.0.1",
        perimeter=first._perimeter(),
        detector=first.model.backend,
        certs_dir=first.certs_dir,
        speedup=first.speedup,
        anchor_wall_s=first.anchor_wall_s,
        port_file=first.port_file,
        status_file=first.status_file,
        stats_file=first.stats_file,
        p_start=first.p_start,
        p_end=first.p_end,
        seed=first.seed,
        car_share=first.car_share,
        extra={
            "link_options": {c.id: link_options(c.mavlink) for c in configs if c.mavlink},
            "cameras": {k: v for k, v in cams.items() if v.source != "labelled"},
            "models_dir": first.model.dir,
            "health": True,
            "log_dir": first.log_dir,
        },
    )
    # The SD's durable outbox (companion/sd/outbox.py, SdConfig.outbox_dir) lives in the
    # state folder: one <id>.outbox.sqlite per drone, replayed by a restarted process.
    if first.state_dir and hasattr(sd, "outbox_dir"):
        sd.outbox_dir = first.state_dir
    return sd
