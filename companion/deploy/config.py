"""One drone, one TOML file: parse, validate (every bad field named), map to the runtimes' configs.

The file describes the drone (id, role), its MAVLink link, camera, model, stores, peers,
certificates, heartbeat timing and log folder. :func:`load_config` returns a typed
:class:`DroneConfig` or raises :class:`ConfigError` listing *every* problem found, each with
the field's dotted name, what was there and what it should be. See ``deploy/sd.toml`` and
``deploy/cd.toml`` for commented examples.
"""

from __future__ import annotations

import re
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from companion.deploy.fields import MISSING, ConfigError, FieldProblem, Reader, valid_hostport

__all__ = ["ConfigError", "DroneConfig", "FieldProblem", "load_config", "parse_config"]

ROLES = ("sd", "cd")
CAMERA_SOURCES = ("v4l2", "gstreamer", "rtsp", "file", "labelled")
SPECTRA = ("rgb", "thermal")
BACKENDS = ("replay", "onnx", "torch", "tensorrt")
PLANNERS = ("fast", "paper")
PEER_MODES = ("static", "registry")
_ID_RE = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]{0,62}$")
SECTIONS = (
    "drone",
    "mavlink",
    "camera",
    "model",
    "store",
    "mission",
    "fleet",
    "tls",
    "logging",
    "emulation",
)


@dataclass(frozen=True)
class MavlinkSettings:
    url: str
    system_id: int | None = None  # None: take the vehicle's (a companion is a component of it)
    component_id: int = 191
    signing_key: str | None = None
    link_timeout_s: float = 5.0
    stream_rate_hz: float = 1.0
    reconnect: bool = True


@dataclass(frozen=True)
class CameraSettings:
    source: str
    target: str  # device path, pipeline, URL or file path
    spectrum: str = "rgb"
    fps: float = 5.0
    loop: bool = False  # files only: start again at the end (bench rigs)


@dataclass(frozen=True)
class ModelSettings:
    backend: str = "onnx"
    dir: str | None = None
    device: str = "cpu"


@dataclass(frozen=True)
class Coordinator:
    c_id: str
    target: str
    lat_deg: float
    lon_deg: float


@dataclass(frozen=True)
class DroneConfig:
    """A validated drone file (paths as written, relative ones resolved against the file)."""

    path: str
    id: str
    role: str
    mavlink: MavlinkSettings | None
    camera: CameraSettings | None = None
    model: ModelSettings = field(default_factory=ModelSettings)
    store_uri: str | None = None
    fire: str | None = None
    at: str | None = None
    perimeter: str | None = None
    groundmap: str | None = None
    safe_zones: str | None = None
    planner: str = "fast"
    # requests travelling by car (drawn from each rID), the rest on foot; an SD sends the mode
    # with each request only where its file names a share (None)
    car_share: float | None = None
    hover: tuple[float, float] | None = None
    # the base station uploads the CD's hover mission itself; the CD reads it back
    hover_preloaded: bool = False
    duration_s: float = 3600.0
    # How long an SD waits for its mission after boot: a drone is powered on long before it.
    mission_wait_s: float = 86400.0
    base_station: str | None = None
    listen: str = "127.0.0.1:0"
    coordinators: tuple[Coordinator, ...] = ()
    coordinators_file: str | None = None
    peers_file: str | None = None
    # "registry": the peer list comes from the base station's registry, not from the file.
    peers_mode: str = "static"
    register: bool = True  # register with the base station (and renew with health)
    advertise: str | None = None  # the host peers reach this drone at (default: listen's)
    heartbeat_interval_s: float = 30.0
    certs_dir: str | None = None
    log_dir: str | None = None
    state_dir: str | None = None  # durable state that survives a restart (the SD's outbox)
    status_file: str | None = None
    port_file: str | None = None
    stats_file: str | None = None
    events: str | None = None
    speedup: float = 1.0
    anchor_wall_s: float | None = None
    p_start: float = 0.8
    p_end: float = 0.2
    seed: int = 0
    walk_interval_s: float = 10.0

    # ------------------------------------------------------------------ runtimes
    @property
    def registry_fleet_file(self) -> str:
        """Where a CD with ``peers = "registry"`` keeps the registry's fleet (its peers file)."""
        folder = self.state_dir or self.log_dir
        assert folder, "validated: a registry CD has a state or log folder"
        return str(Path(folder) / f"{self.id}.registry-fleet.json")

    @property
    def register_interval_wall_s(self) -> float:
        """Seconds of wall time between registry renewals (one heartbeat interval)."""
        return self.heartbeat_interval_s / self.speedup

    def make_dirs(self) -> None:
        """Create the folders the log, status, port and stats files go into."""
        for f in (self.status_file, self.port_file, self.stats_file, self.events):
            if f:
                Path(f).parent.mkdir(parents=True, exist_ok=True)
        for d in (self.log_dir, self.state_dir):
            if d:
                Path(d).mkdir(parents=True, exist_ok=True)

    def _perimeter(self) -> Any:
        # deferred: loads shapely only when needed
        from missions.fires import resolve_perimeter

        if not (self.fire or self.perimeter):
            return None
        return resolve_perimeter(fire=self.fire, perimeter_path=self.perimeter, at=self.at)

    def to_cd_config(self) -> Any:
        """The :class:`companion.cd.runtime.CdConfig` this file describes (``companion cd``'s flags)."""
        # deferred: loads cryptography, grpc, pymavlink, ... only when needed
        from companion.cd.runtime import CdConfig
        from companion.deploy.links import link_options
        from missions.fires import safe_zones_path

        assert self.role == "cd" and self.store_uri and self.groundmap
        self.make_dirs()
        zones = self.safe_zones or str(safe_zones_path(self.fire or ""))
        return CdConfig(
            c_id=self.id,
            store_uri=self.store_uri,
            groundmap_path=self.groundmap,
            safe_zones_path=zones,
            perimeter=self._perimeter(),
            listen=self.listen,
            planner=self.planner,
            car_share=self.car_share or 0.0,
            base_station=self.base_station,
            certs_dir=self.certs_dir,
            speedup=self.speedup,
            anchor_wall_s=self.anchor_wall_s,
            walk_interval_s=self.walk_interval_s,
            events_path=self.events,
            port_file=self.port_file,
            status_file=self.status_file,
            mavlink_url=self.mavlink.url if self.mavlink else None,
            hover_latlon=self.hover,
            hover_preloaded=self.hover_preloaded,
            fleet_file=(
                self.registry_fleet_file if self.peers_mode == "registry" else self.peers_file
            ),
            heartbeat_interval_s=self.heartbeat_interval_s,
            extra={"link_options": link_options(self.mavlink)} if self.mavlink else {},
        )


# ---------------------------------------------------------------------- parsing
def _mavlink(r: Reader) -> MavlinkSettings | None:
    if "mavlink" not in r.data:
        return None
    exp = "serial:/dev/ttyTHS1:921600, udpin:HOST:PORT, udpout:HOST:PORT or tcp:HOST:PORT"
    url = r.get("mavlink", "url", str, exp, required=True)
    if url is not None:
        # deferred: loads pymavlink, shapely only when needed
        from missions.mavlink.errors import LinkUrlError
        from missions.mavlink.transport import parse_url

        try:
            ep = parse_url(url)
            if ep.kind == "serial" and ep.baud not in _BAUDS:
                r.bad("mavlink.url", url, f"a standard baud rate ({', '.join(map(str, _BAUDS))})")
        except LinkUrlError:
            r.bad("mavlink.url", url, exp)
            url = None
    sysid = r.number("mavlink", "system_id", lo=1, hi=255, default=None, integer=True)
    compid = r.number("mavlink", "component_id", lo=1, hi=255, default=191, integer=True)
    key = r.path("mavlink", "signing_key", must_exist="file")
    timeout = r.number("mavlink", "link_timeout_s", lo=0.5, hi=120.0, default=5.0)
    rate = r.number("mavlink", "stream_rate_hz", lo=0.1, hi=50.0, default=1.0)
    reconnect = r.get("mavlink", "reconnect", bool, "true or false", default=True)
    if key is not None and Path(key).is_file():
        # deferred: loads pymavlink, shapely only when needed
        from missions.mavlink.errors import SigningKeyError
        from missions.mavlink.signing import load_fleet_key

        try:
            load_fleet_key(key)
        except SigningKeyError as exc:
            r.bad("mavlink.signing_key", key, f"a fleet key file ({exc})")
    if url is None:
        return None
    return MavlinkSettings(
        url=url,
        system_id=sysid,
        component_id=compid,
        signing_key=key,
        link_timeout_s=timeout,
        stream_rate_hz=rate,
        reconnect=reconnect,
    )


_BAUDS = (
    9600,
    19200,
    38400,
    57600,
    115200,
    230400,
    460800,
    500000,
    921600,
    1000000,
    1500000,
    2000000,
)


def _camera(r: Reader) -> CameraSettings | None:
    if "camera" not in r.data:
        return None
    source = r.choice("camera", "source", CAMERA_SOURCES)
    key = {
        "v4l2": "device",
        "gstreamer": "pipeline",
        "rtsp": "url",
        "file": "path",
        "labelled": "path",
    }.get(source or "", "")
    target: str | None = None
    if key in ("device", "pipeline", "url"):
        exp = {
            "device": "a V4L2 device such as /dev/video0",
            "pipeline": "a GStreamer pipeline ending in appsink",
            "url": "rtsp://HOST[:PORT]/PATH",
        }[key]
        target = r.get("camera", key, str, exp, required=True)
        if target is not None and key == "device" and not target.startswith("/dev/video"):
            r.bad("camera.device", target, exp)
        if target is not None and key == "pipeline" and "appsink" not in target:
            r.bad("camera.pipeline", target, exp)
        if target is not None and key == "url" and not target.startswith(("rtsp://", "rtsps://")):
            r.bad("camera.url", target, exp)
    elif key == "path":
        target = r.path(
            "camera", "path", must_exist="file" if source == "file" else "dir", required=True
        )
        if source == "labelled" and target and not (Path(target) / "labels.json").is_file():
            r.bad("camera.path", target, "a labelled frame folder (with labels.json)")
    spectrum = r.choice("camera", "spectrum", SPECTRA, default="rgb")
    fps = r.number("camera", "fps", lo=0.01, hi=240.0, default=5.0)
    loop = r.get("camera", "loop", bool, "true or false", default=False)
    if source is None or target is None:
        return None
    return CameraSettings(
        source=source, target=target, spectrum=spectrum or "rgb", fps=fps, loop=loop
    )


def _model(r: Reader) -> ModelSettings:
    backend = r.choice("model", "backend", BACKENDS, default="onnx")
    d = r.path("model", "dir", must_exist="dir")
    device = r.choice("model", "device", ("cpu", "gpu"), default="cpu")
    if backend == "onnx" and device == "gpu":
        r.bad(
            "model.device",
            device,
            "'cpu' for backend 'onnx' (the ONNX runner is CPU-only; on a Jetson GPU use "
            "backend = 'tensorrt' with an engine built from the same ONNX)",
        )
    if backend == "tensorrt" and device == "cpu" and "device" in r.table("model"):
        r.bad("model.device", device, "'gpu' for backend 'tensorrt'")
    return ModelSettings(backend=backend or "onnx", dir=d, device=device or "cpu")


def _store(r: Reader, role: str | None) -> str | None:
    exp = "sqlite:PATH or iotdb:HOST:PORT[,HOST:PORT...][/DATABASE]"
    uri = r.get("store", "uri", str, exp, required=role == "cd")
    if uri is None:
        return None
    kind, _, rest = uri.partition(":")
    if kind == "sqlite" and rest:
        p = Path(rest).expanduser()
        if not p.is_absolute():
            p = r.base / p
        return f"sqlite:{p}"
    if kind == "iotdb" and rest:
        nodes = rest.partition("/")[0].split(",")
        if all(valid_hostport(n) for n in nodes):
            return str(uri)
    r.bad("store.uri", uri, exp)
    return None


def _coordinators(r: Reader) -> tuple[Coordinator, ...]:
    raw = r.table("fleet").get("coordinators", [])
    exp = "a list of {c_id = 'cd0', target = 'HOST:PORT', lat_deg = .., lon_deg = ..}"
    if not isinstance(raw, list):
        r.bad("fleet.coordinators", raw, exp)
        return ()
    out = []
    for i, c in enumerate(raw):
        name = f"fleet.coordinators[{i}]"
        try:
            lat, lon = float(c["lat_deg"]), float(c["lon_deg"])
            if not (-90 <= lat <= 90 and -180 <= lon <= 180) or not valid_hostport(
                str(c["target"])
            ):
                raise ValueError
            out.append(
                Coordinator(c_id=str(c["c_id"]), target=str(c["target"]), lat_deg=lat, lon_deg=lon)
            )
        except (KeyError, TypeError, ValueError):
            r.bad(name, c, exp)
    return tuple(out)


def parse_config(
    data: dict[str, Any], *, path: str = "<config>", base: Path | None = None
) -> DroneConfig:
    """Validate parsed TOML; raise :class:`ConfigError` listing every problem."""
    r = Reader(data, base or Path.cwd())
    for sec in data:
        if sec not in SECTIONS:
            r.bad(
                sec, "(a section)", "one of the sections " + ", ".join(f"[{s}]" for s in SECTIONS)
            )
    did = r.get("drone", "id", str, "a drone id (letters, digits, '_', '-', '.')", required=True)
    if did is not None and not _ID_RE.match(did):
        r.bad("drone.id", did, "letters, digits, '_', '-', '.' (up to 63), e.g. 'sd0'")
    role = r.choice("drone", "role", ROLES)
    mav = _mavlink(r)
    if "mavlink" not in data and role == "sd":
        r.bad(
            "mavlink", MISSING, "a [mavlink] table with url = ... (an SD flies its own autopilot)"
        )
    camera = _camera(r)
    if role == "sd" and "camera" not in data:
        r.bad(
            "camera",
            MISSING,
            "a [camera] table (source = 'v4l2' | 'gstreamer' | 'rtsp' | 'file' | 'labelled')",
        )
    if role == "cd" and "camera" in data:
        r.bad("camera", "(a table)", "no [camera] on a coordinator drone")
    model = _model(r)
    if model.backend == "replay" and role == "sd" and not (camera and camera.source == "labelled"):
        r.bad(
            "model.backend",
            "replay",
            "a real backend (onnx, torch, tensorrt): 'replay' only replays a labelled frame folder",
        )
    store = _store(r, role)
    fire = r.get("mission", "fire", str, "a known fire name (aeroresq gs fires)")
    at = r.get("mission", "at", str, "a perimeter version (HH:MM for paradise, ISO UTC otherwise)")
    perimeter = r.path("mission", "perimeter", must_exist="file")
    groundmap = r.path("mission", "groundmap", must_exist="any", required=role == "cd")
    zones = r.path("mission", "safe_zones", must_exist="file")
    planner = r.choice("mission", "planner", PLANNERS, default="fast")
    car_share = r.number("mission", "car_share", lo=0.0, hi=1.0, default=None)
    duration = r.number("mission", "duration_s", lo=1.0, hi=7 * 86400.0, default=3600.0)
    mission_wait = r.number("mission", "wait_s", lo=1.0, hi=30 * 86400.0, default=86400.0)
    if role == "cd" and not (fire or perimeter):
        r.bad(
            "mission.fire",
            MISSING,
            "mission.fire or mission.perimeter (a CD routes around a perimeter)",
        )
    if role == "cd" and not zones and not fire:
        r.bad(
            "mission.safe_zones",
            MISSING,
            "a safe-zone GeoJSON (or mission.fire for its committed one)",
        )
    hover = None
    hv = r.table("mission").get("hover")
    if hv is not None:
        if (
            isinstance(hv, list)
            and len(hv) == 2
            and all(isinstance(x, (int, float)) and not isinstance(x, bool) for x in hv)
            and -90 <= hv[0] <= 90
            and -180 <= hv[1] <= 180
        ):
            hover = (float(hv[0]), float(hv[1]))
        else:
            r.bad("mission.hover", hv, "[LAT, LON] in degrees")
    preloaded = r.get("mission", "hover_preloaded", bool, "true or false", default=False)
    if preloaded and hv is None:
        r.bad("mission.hover_preloaded", preloaded, "mission.hover set (the point it flies to)")
    bs = r.hostport("fleet", "base_station", default=None)
    listen = r.hostport("fleet", "listen", default="127.0.0.1:0")
    coords = _coordinators(r)
    coords_file = r.path("fleet", "coordinators_file")
    peers = r.path("fleet", "peers_file")
    peers_mode = r.choice("fleet", "peers", PEER_MODES, default="static") or "static"
    register = r.get("fleet", "register", bool, "true or false", default=True)
    advertise = r.get(
        "fleet", "advertise", str, "the host or IP peers reach this drone at", default=None
    )
    if advertise is not None and (not advertise.strip() or any(c.isspace() for c in advertise)):
        r.bad("fleet.advertise", advertise, "a host name or IP address, e.g. 10.42.0.10")
    hb = r.number("fleet", "heartbeat_interval_s", lo=0.1, hi=600.0, default=30.0)
    if role == "sd" and not coords and not coords_file and peers_mode != "registry":
        r.bad(
            "fleet.coordinators",
            MISSING,
            "a static list of coordinators, fleet.coordinators_file, or peers = 'registry'",
        )
    if peers_mode == "registry":
        if not bs:
            r.bad(
                "fleet.base_station",
                MISSING,
                "the base station's HOST:PORT (peers = 'registry' takes the peers from it)",
            )
        if register is False:
            r.bad("fleet.register", False, "true with peers = 'registry' (a drone must be listed)")
        static = [
            k for k in ("coordinators", "coordinators_file", "peers_file") if k in r.table("fleet")
        ]
        if static:
            r.bad(
                f"fleet.{static[0]}",
                "(set)",
                "left out with peers = 'registry' (the registry gives the peers)",
            )
        if role == "cd" and not ("state_dir" in r.table("logging") or "dir" in r.table("logging")):
            r.bad(
                "logging.state_dir",
                MISSING,
                "a folder for the registry's fleet file (logging.state_dir or logging.dir)",
            )
    certs = r.path("tls", "certs_dir", must_exist="dir")
    if certs and did and Path(certs).is_dir():
        for name in ("ca.pem", f"{did}.pem", f"{did}.key"):
            if not (Path(certs) / name).is_file():
                r.bad("tls.certs_dir", certs, f"a folder holding {name} (aeroresq gs certs init)")
    log_dir = r.path("logging", "dir")
    state_dir = r.path("logging", "state_dir")
    status_file = r.path("logging", "status_file")
    port_file = r.path("logging", "port_file")
    stats_file = r.path("logging", "stats_file")
    events = r.path("logging", "events")
    if log_dir and did:
        status_file = status_file or str(Path(log_dir) / f"{did}.status.json")
        events = events or (str(Path(log_dir) / f"{did}.events.jsonl") if role == "cd" else None)
        stats_file = stats_file or (
            str(Path(log_dir) / f"{did}.stats.json") if role == "sd" else None
        )
    speedup = r.number("emulation", "speedup", lo=0.01, hi=1000.0, default=1.0)
    anchor = r.get("emulation", "anchor_wall_s", float, "a UNIX time in seconds", default=None)
    p_start = r.number("emulation", "p_start", lo=0.0, hi=1.0, default=0.8)
    p_end = r.number("emulation", "p_end", lo=0.0, hi=1.0, default=0.2)
    seed = r.number("emulation", "seed", lo=0, hi=2**31, default=0, integer=True)
    walk = r.number("emulation", "walk_interval_s", lo=0.1, hi=600.0, default=10.0)
    if r.problems:
        raise ConfigError(path, r.problems)
    assert did is not None and role is not None
    return DroneConfig(
        path=path,
        id=did,
        role=role,
        mavlink=mav,
        camera=camera,
        model=model,
        store_uri=store,
        fire=fire,
        at=at,
        perimeter=perimeter,
        groundmap=groundmap,
        safe_zones=zones,
        planner=planner,
        car_share=car_share,
        hover=hover,
        hover_preloaded=bool(preloaded),
        duration_s=duration,
        mission_wait_s=mission_wait,
        base_station=bs,
        listen=listen,
        coordinators=coords,
        coordinators_file=coords_file,
        peers_file=peers,
        peers_mode=peers_mode,
        register=bool(register),
        advertise=advertise,
        heartbeat_interval_s=hb,
        certs_dir=certs,
        log_dir=log_dir,
        state_dir=state_dir,
        status_file=status_file,
        port_file=port_file,
        stats_file=stats_file,
        events=events,
        speedup=speedup,
        anchor_wall_s=anchor,
        p_start=p_start,
        p_end=p_end,
        seed=seed,
        walk_interval_s=walk,
    )


def load_config(path: str | Path) -> DroneConfig:
    """Read and validate one drone file; :class:`ConfigError` names every bad field."""
    p = Path(path)
    try:
        data = tomllib.loads(p.read_text())
    except OSError as exc:
        raise ConfigError(
            str(p), [FieldProblem("(file)", str(exc), "a readable TOML file")]
        ) from exc
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(str(p), [FieldProblem("(syntax)", str(exc), "valid TOML")]) from exc
    return parse_config(data, path=str(p), base=p.resolve().parent)
