"""Assemble a map server: the state, its feed and the actions (used by the CLI commands)."""

from __future__ import annotations

import argparse
import json
import logging
from pathlib import Path
from typing import Any

from groundstation.livemap.basemap import roads_geojson
from groundstation.livemap.follow import Follow
from groundstation.livemap.server import LiveMapServer, MapConfig
from groundstation.livemap.state import LiveState

log = logging.getLogger(__name__)


def add_map_args(p: argparse.ArgumentParser, *, flag: str = "--listen") -> None:
    """The serving options every map command shares (``--token``, ``--mtls``, ``--tiles``)."""
    p.add_argument(
        "--token",
        default=None,
        help="bearer token the page and API need (required off loopback; made up if not given)",
    )
    p.add_argument(
        "--mtls",
        default=None,
        metavar="CERTS_DIR",
        help="serve HTTPS with the fleet CA and require client certificates (ca.pem, NAME.pem/.key)",
    )
    p.add_argument(
        "--token-file", default=None, help="read the token from this file (kept out of `ps`)"
    )
    p.add_argument("--map-cert-name", default="bs", help="the server's certificate name in --mtls")
    p.add_argument("--tiles", default=None, help="optional online tile URL template ({z}/{x}/{y})")


def basemap_loader(groundmap: str | Path | None, fire: str | None) -> Any:
    """A callable returning the roads GeoJSON (built on first page load), or None."""

    def load() -> dict[str, Any]:
        path = groundmap
        if path is None and fire:
            # deferred: loads networkx, scipy, shapely only when needed
            from groundstation.groundmap import ensure_groundmap

            path = ensure_groundmap(fire, progress=False)
        if path is None:
            return {"type": "FeatureCollection", "features": []}
        return roads_geojson(path)

    return load


def map_config(args: argparse.Namespace, listen: str, *, port_file: str | None = None) -> MapConfig:
    token = getattr(args, "token", None)
    if getattr(args, "token_file", None):
        token = Path(args.token_file).read_text().strip() or None
    return MapConfig(
        listen=listen,
        token=token,
        certs_dir=getattr(args, "mtls", None),
        cert_name=getattr(args, "map_cert_name", "bs"),
        tiles=getattr(args, "tiles", None),
        port_file=port_file,
    )


def announce(server: LiveMapServer) -> None:
    print(
        json.dumps({"serving": "live map", "url": server.url, "mtls": server.scheme == "https"}),
        flush=True,
    )


def start_replay(
    out: str | Path,
    cfg: MapConfig,
    *,
    speed: float = 10.0,
    groundmap: str | Path | None = None,
) -> tuple[LiveMapServer, Any]:
    """Serve a replay of ``out``; returns (server, replay), both started."""
    # deferred: loads scipy, shapely only when needed
    from groundstation.livemap.replay import Replay

    state = LiveState(title=f"AeroResQ replay: {Path(out).name}")
    replay = Replay(out, state, speed=speed)
    fire = replay._feed.config.get("fire")
    server = LiveMapServer(
        state,
        cfg,
        actions={"replay": replay.control},
        basemap=basemap_loader(groundmap, fire),
    ).start()
    replay.start()
    return server, replay


def start_follow(
    out: str | Path, cfg: MapConfig, *, groundmap: str | Path | None = None
) -> tuple[LiveMapServer, Any]:
    """Serve the map of the emulation running into ``out``; returns (server, follower)."""
    # deferred: loads shapely, cryptography, grpc only when needed
    from groundstation.livemap.actions import SafeZoneActions
    from missions.proto.rpc import FleetTLS

    state = LiveState(title=f"AeroResQ emulation: {Path(out).name}")
    follow = Follow(out, state)
    conf = follow.feed.config
    certs = Path(out) / "certs"
    actions = SafeZoneActions(
        state,
        targets=follow.targets,
        tls=FleetTLS.load(certs, "bs") if conf.get("mtls") and certs.is_dir() else None,
        log_path=Path(out) / "events" / "operator.jsonl",
    )
    state.title = f"AeroResQ emulation: {conf.get('fire', '')} {conf.get('at') or ''}".strip()
    server = LiveMapServer(
        state, cfg, actions=actions.table(), basemap=basemap_loader(groundmap, conf.get("fire"))
    ).start()
    follow.start()
    return server, follow
