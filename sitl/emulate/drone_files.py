"""The emulation's drones start from drone files, exactly as a Jetson does (companion.deploy).

One TOML file per drone under ``OUT/drones/``; ``aeroresq companion run --config`` starts
a CD from its file and an SD process from the files of the SDs it hosts (up to
``sds_per_process``). Only the ``[emulation]`` table (shared sped-up clock, workload) and the
labelled frame folder standing in for a camera differ from a real drone's file.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from companion.deploy.tomlwrite import dump_config

HEADER = "Written by `aeroresq emulate`: one drone of the emulated fleet (see deploy/*.toml)."


# Wall seconds of MAVLink silence before a companion gives its link up. A Jetson on a UART
# hears its autopilot every 0.1 s (5 s is its default); the emulation's vehicles share two
# loaded cores with 50 processes, where a LARGE fleet's SITL loop can stall for seconds.
EMU_LINK_TIMEOUT_S = 30.0


def _emulation(common: dict[str, Any]) -> dict[str, Any]:
    return {
        "speedup": common["speedup"],
        "anchor_wall_s": common["anchor_wall_s"],
        "p_start": common.get("p_start"),
        "p_end": common.get("p_end"),
        "seed": common.get("seed"),
        "walk_interval_s": common.get("walk_interval_s"),
    }


def _mission(fire: str, at: str | None) -> dict[str, Any]:
    return {"fire": fire, "at": at}


def write_cd_file(
    out: Path,
    *,
    cd: str,
    mavlink_url: str,
    system_id: int,
    store_uri: str,
    groundmap: str,
    safe_zones: str,
    fire: str,
    at: str | None,
    planner: str,
    car_share: float,
    hover: tuple[float, float],
    base_station: str,
    peers_file: str,
    heartbeat_interval_s: float,
    certs_dir: str | None,
    status_dir: Path,
    events: str,
    common: dict[str, Any],
    hover_preloaded: bool = False,
) -> Path:
    """``OUT/drones/<cd>.toml``; returns its path (``hover_preloaded``: the base station
    uploaded its hover mission, the CD reads it back)."""
    text = dump_config(
        {
            "drone": {"id": cd, "role": "cd"},
            "mavlink": {
                "url": mavlink_url,
                "system_id": system_id,
                "link_timeout_s": EMU_LINK_TIMEOUT_S,
            },
            "store": {"uri": store_uri},
            "mission": {
                **_mission(fire, at),
                "groundmap": groundmap,
                "safe_zones": safe_zones,
                "planner": planner,
                "car_share": car_share,
                "hover": list(hover),
                **({"hover_preloaded": True} if hover_preloaded else {}),
            },
            "fleet": {
                "base_station": base_station,
                "listen": "127.0.0.1:0",
                "peers_file": peers_file,
                "heartbeat_interval_s": heartbeat_interval_s,
            },
            "tls": {"certs_dir": certs_dir},
            "logging": {
                "status_file": str(status_dir / f"{cd}.json"),
                "port_file": str(status_dir / f"{cd}.port"),
                "events": events,
            },
            "emulation": _emulation(common),
        },
        header=HEADER,
    )
    return _write(out, cd, text)


def write_sd_files(
    out: Path,
    *,
    name: str,
    sd_ids: list[str],
    mavlink_urls: dict[str, str],
    system_ids: dict[str, int],
    frames_dir: str,
    detector: str,
    duration_s: float,
    fire: str,
    at: str | None,
    base_station: str,
    coordinators_file: str,
    certs_dir: str | None,
    status_dir: Path,
    common: dict[str, Any],
    state_dir: str | None = None,
    camera: str = "rgb",
    frame_interval_s: float = 2.0,
    car_share: float | None = None,
) -> list[Path]:
    """One file per SD of process ``name``; the first names the process's status files."""
    paths = []
    for i, sd in enumerate(sd_ids):
        first = i == 0
        text = dump_config(
            {
                "drone": {"id": sd, "role": "sd"},
                "mavlink": {
                    "url": mavlink_urls[sd],
                    "system_id": system_ids[sd],
                    "link_timeout_s": EMU_LINK_TIMEOUT_S,
                },
                "camera": {
                    "source": "labelled",
                    "path": frames_dir,
                    "spectrum": camera,
                    "fps": 1.0 / frame_interval_s,
                },
                "model": {"backend": detector},
                "mission": {
                    **_mission(fire, at),
                    "duration_s": duration_s,
                    "wait_s": 600.0,
                    "car_share": car_share,  # the SDs send each request's mode (the CDs' draw)
                },
                "fleet": {"base_station": base_station, "coordinators_file": coordinators_file},
                "tls": {"certs_dir": certs_dir},
                "logging": {
                    "status_file": str(status_dir / f"{name}.json") if first else None,
                    "port_file": str(status_dir / f"{name}.port") if first else None,
                    "stats_file": str(status_dir / f"{name}.stats.json") if first else None,
                    "state_dir": state_dir,  # the SDs' durable outboxes
                },
                "emulation": _emulation(common),
            },
            header=HEADER,
        )
        paths.append(_write(out, sd, text))
    return paths


def _write(out: Path, drone: str, text: str) -> Path:
    d = out / "drones"
    d.mkdir(parents=True, exist_ok=True)
    p = d / f"{drone}.toml"
    p.write_text(text)
    return p


def run_args(paths: list[Path]) -> list[str]:
    """``companion run --config A --config B ...``"""
    out = ["companion", "run"]
    for p in paths:
        out += ["--config", str(p)]
    return out
