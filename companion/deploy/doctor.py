"""``aeroresq companion doctor``: is this drone ready to fly? One line per check, non-zero exit on failure.

Checks: the autopilot's HEARTBEAT and firmware version (AUTOPILOT_VERSION), GPS fix and
time sync (SYSTEM_TIME), camera frames arriving, the model loading with one timed
inference, the stores reachable, the certificates valid (and days to expiry), the peers
reachable, free disk. Run it before ``companion run`` (the autopilot's port serves one
companion at a time); the running drone reports the checks that need no second link
(:func:`live_checks`) in its heartbeat.
"""

from __future__ import annotations

import asyncio
import datetime as dt
import json
import shutil
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from companion.deploy.config import DroneConfig
from companion.perception.base import Frame
from companion.perception.camera import LatestFrameCamera
from companion.store import open_store
from missions.errors import AeroResQError

OK, WARN, FAIL = "ok", "warn", "fail"
CERT_WARN_DAYS = 30
MIN_FREE_GB = 1.0
TIME_SYNC_MAX_S = 2.0


@dataclass(frozen=True)
class Check:
    name: str
    status: str  # ok | warn | fail
    detail: str
    value: float | None = None  # the number behind it (ms, days, GB, s), when there is one

    @property
    def ok(self) -> bool:
        return self.status != FAIL


# ---------------------------------------------------------------------- autopilot
async def _probe_autopilot(cfg: DroneConfig, timeout_s: float) -> tuple[Any, float | None]:
    """Connect as the companion; returns (VehicleState, SYSTEM_TIME offset in s or None)."""
    # deferred: loads pymavlink, shapely only when needed
    from companion.deploy.links import link_config, link_options, signing_policy
    from missions.mavlink.link import COMPANION_CONFIG, connect

    assert cfg.mavlink is not None
    opts = link_options(cfg.mavlink)
    lc = replace(link_config(opts, base=COMPANION_CONFIG), connect_timeout_s=timeout_s)
    link = await connect(cfg.mavlink.url, config=lc, signing=signing_policy(opts))
    try:
        offset: float | None = None
        deadline = time.monotonic() + timeout_s
        with link.subscribe(["SYSTEM_TIME"]) as sub:
            link.send_command_long(512, (2,))  # MAV_CMD_REQUEST_MESSAGE SYSTEM_TIME
            while time.monotonic() < deadline:
                st = link.state
                # A GPS gets its 3D fix some seconds after boot: wait for it (up to the timeout).
                if st.flight_sw_version and st.gps_fix_type >= 3 and offset is not None:
                    break
                try:
                    m = await sub.next(0.2)
                    usec = int(getattr(m, "time_unix_usec", 0))
                    offset = (usec / 1e6 - time.time()) if usec else float("nan")
                except TimeoutError:
                    pass
        return link.state, offset
    finally:
        await link.close()


def _autopilot_checks(cfg: DroneConfig, timeout_s: float) -> list[Check]:
    if cfg.mavlink is None:
        return [Check("autopilot", OK, "no [mavlink] in this file (a CD without a vehicle)")]
    url = cfg.mavlink.url
    try:
        st, offset = asyncio.run(_probe_autopilot(cfg, timeout_s))
    except (AeroResQError, OSError) as exc:
        return [
            Check("autopilot", FAIL, f"no autopilot HEARTBEAT on {url}: {exc}"),
            Check("gps", FAIL, "no autopilot, no GPS"),
            Check("time_sync", FAIL, "no autopilot, no SYSTEM_TIME"),
        ]
    out = []
    ver = st.flight_sw_version
    if ver:
        major, minor, patch = (ver >> 24) & 0xFF, (ver >> 16) & 0xFF, (ver >> 8) & 0xFF
        out.append(
            Check(
                "autopilot",
                OK,
                f"{st.autopilot.name if hasattr(st.autopilot, 'name') else st.autopilot} "
                f"sysid {st.system_id} firmware {major}.{minor}.{patch} on {url}",
            )
        )
    else:
        out.append(Check("autopilot", FAIL, f"HEARTBEAT on {url} but no AUTOPILOT_VERSION reply"))
    fix, sats = st.gps_fix_type, st.satellites
    out.append(
        Check(
            "gps",
            OK if fix >= 3 else FAIL,
            f"fix type {fix} ({'3D' if fix >= 3 else 'no 3D fix'}), {sats} satellites",
            float(fix),
        )
    )
    if offset is None:
        out.append(Check("time_sync", FAIL, "no SYSTEM_TIME from the autopilot"))
    elif offset != offset:  # NaN: SYSTEM_TIME without UNIX time
        out.append(Check("time_sync", WARN, "SYSTEM_TIME carries no UNIX time (no GPS time yet)"))
    else:
        good = abs(offset) <= TIME_SYNC_MAX_S
        out.append(
            Check(
                "time_sync",
                OK if good else FAIL,
                f"autopilot clock {offset:+.2f} s from this computer's"
                + ("" if good else f" (more than {TIME_SYNC_MAX_S:g} s: fix NTP/chrony)"),
                offset,
            )
        )
    return out


# ---------------------------------------------------------------------- camera, model
def _camera_frame(cfg: DroneConfig, timeout_s: float) -> tuple[Check, Any]:
    cam = cfg.camera
    if cam is None:
        return Check("camera", OK, "no camera on a coordinator"), None
    if cam.source == "labelled":
        # deferred: loads PIL only when needed
        from companion.sd.labelled import load_labelled_folder

        try:
            images = load_labelled_folder(cam.target)
        except AeroResQError as exc:
            return Check("camera", FAIL, str(exc)), None
        return Check(
            "camera", OK, f"labelled frame folder {cam.target}: {len(images)} images (emulation)"
        ), images[0].image

    c = LatestFrameCamera(
        source=cam.source, target=cam.target, fps=cam.fps, spectrum=cam.spectrum, name=cfg.id
    )
    t0 = time.monotonic()
    try:
        c.start()
        f = c.read(timeout_s=timeout_s)
        if f is None:
            return Check("camera", FAIL, f"{cam.source}:{cam.target} gave no frame"), None
        dt_s = time.monotonic() - t0
        h, w = f.image.shape[:2]
        return Check(
            "camera",
            OK,
            f"{cam.source} {cam.spectrum} {w}x{h}, first frame after {dt_s * 1000:.0f} ms",
            dt_s,
        ), f.image
    except AeroResQError as exc:
        return Check("camera", FAIL, str(exc)), None
    finally:
        c.close()


def _model_check(cfg: DroneConfig, image: Any) -> Check:
    if cfg.role != "sd":
        return Check("model", OK, "no detector on a coordinator")
    # deferred: loads PIL, cryptography, grpc, ... only when needed
    from companion.sd.runtime import make_detector

    t0 = time.monotonic()
    try:
        det = make_detector(cfg.model.backend, folder=cfg.model.dir)
    except AeroResQError as exc:
        return Check("model", FAIL, f"{cfg.model.backend}: {exc}")
    load_s = time.monotonic() - t0
    img = image if image is not None else np.zeros((480, 640, 3), dtype=np.uint8)
    frame = Frame(image=img, t_mono_s=time.monotonic(), t_wall_s=time.time(), source="doctor")
    t1 = time.monotonic()
    try:
        det.detect(frame)
    except Exception as exc:
        return Check(
            "model", FAIL, f"{getattr(det, 'name', cfg.model.backend)}: inference failed: {exc}"
        )
    ms = (time.monotonic() - t1) * 1000.0
    return Check(
        "model",
        OK,
        f"{getattr(det, 'name', cfg.model.backend)} loaded in {load_s:.1f} s, one inference {ms:.0f} ms",
        ms,
    )


# ---------------------------------------------------------------------- stores, certs, peers, disk
def _store_check(cfg: DroneConfig) -> Check:
    if not cfg.store_uri:
        return Check("store", OK, "no store on a service drone")

    t0 = time.monotonic()
    try:
        store = open_store(cfg.store_uri, iotdb_retry_s=3.0)
        try:
            n = len(store.list(c_id_p=cfg.id))
        finally:
            store.close()
    except Exception as exc:
        return Check("store", FAIL, f"{cfg.store_uri}: {exc}")
    ms = (time.monotonic() - t0) * 1000.0
    return Check(
        "store", OK, f"{cfg.store_uri}: reachable, {n} requests of {cfg.id}, {ms:.0f} ms", ms
    )


def cert_checks(cfg: DroneConfig, *, now: dt.datetime | None = None) -> list[Check]:
    return certs_dir_checks(cfg.certs_dir, cfg.id, now=now)


def certs_dir_checks(
    certs_dir: str | None, drone_id: str, *, now: dt.datetime | None = None
) -> list[Check]:
    """The fleet CA and this drone's certificate: valid now, days to expiry, signed by the CA."""
    if not certs_dir:
        return [Check("certs", WARN, "no [tls] certs_dir: gRPC runs in plaintext")]
    # deferred: loads cryptography only when needed
    from cryptography import x509

    now = now or dt.datetime.now(dt.UTC)
    d = Path(certs_dir)
    out = []
    try:
        ca = x509.load_pem_x509_certificate((d / "ca.pem").read_bytes())
        mine = x509.load_pem_x509_certificate((d / f"{drone_id}.pem").read_bytes())
    except (OSError, ValueError) as exc:
        return [Check("certs", FAIL, f"{d}: {exc}")]
    for label, cert in (("ca", ca), (drone_id, mine)):
        left = (cert.not_valid_after_utc - now).total_seconds() / 86400.0
        if cert.not_valid_before_utc > now:
            out.append(
                Check(
                    f"cert_{label}",
                    FAIL,
                    f"{label} not valid before {cert.not_valid_before_utc:%Y-%m-%d}",
                    left,
                )
            )
        elif left <= 0:
            out.append(
                Check(
                    f"cert_{label}",
                    FAIL,
                    f"{label} EXPIRED on {cert.not_valid_after_utc:%Y-%m-%d} "
                    f"(reissue: aeroresq gs certs init)",
                    left,
                )
            )
        else:
            st = WARN if left < CERT_WARN_DAYS else OK
            out.append(
                Check(f"cert_{label}", st, f"{label} valid, {left:.0f} days to expiry", left)
            )
    try:
        mine.verify_directly_issued_by(ca)
    except (ValueError, TypeError, Exception) as exc:
        out.append(Check("cert_chain", FAIL, f"{drone_id}.pem is not signed by ca.pem: {exc}"))
    return out


def _peer_targets(cfg: DroneConfig) -> dict[str, str]:
    out: dict[str, str] = {}
    if cfg.base_station:
        out["base station"] = cfg.base_station
    for c in cfg.coordinators:
        out[c.c_id] = c.target
    for path in (cfg.coordinators_file, cfg.peers_file):
        if path and Path(path).is_file():
            try:
                data = json.loads(Path(path).read_text())
            except ValueError:
                continue
            if isinstance(data, list):
                out.update({str(c["c_id"]): str(c["target"]) for c in data if isinstance(c, dict)})
            elif isinstance(data, dict):
                out.update({k: str(v) for k, v in (data.get("cds") or {}).items() if k != cfg.id})
    return out


def _peer_checks(cfg: DroneConfig, timeout_s: float) -> list[Check]:
    # deferred: loads cryptography, grpc only when needed
    import grpc

    from missions.proto.rpc import FleetTLS, make_channel

    targets = _peer_targets(cfg)
    if not targets:
        return [
            Check(
                "peers", WARN, "no peers configured (static list, coordinators_file or peers_file)"
            )
        ]
    tls = None
    if cfg.certs_dir:
        try:
            tls = FleetTLS.load(cfg.certs_dir, cfg.id)
        except AeroResQError:
            tls = None
    out = []
    for name, target in targets.items():
        ch = make_channel(target, tls=tls)
        t0 = time.monotonic()
        try:
            grpc.channel_ready_future(ch).result(timeout=min(timeout_s, 5.0))
            ms = (time.monotonic() - t0) * 1000
            out.append(Check(f"peer {name}", OK, f"{target} reachable ({ms:.0f} ms)", ms))
        except grpc.FutureTimeoutError:
            out.append(Check(f"peer {name}", FAIL, f"{target} not reachable"))
        finally:
            ch.close()
    return out


def disk_check(cfg: DroneConfig) -> Check:
    return disk_free_check(cfg.log_dir)


def disk_free_check(log_dir: str | None) -> Check:
    p = Path(log_dir or ".")
    while not p.exists() and p != p.parent:
        p = p.parent
    free_gb = shutil.disk_usage(p).free / 1e9
    good = free_gb >= MIN_FREE_GB
    return Check(
        "disk",
        OK if good else FAIL,
        f"{free_gb:.1f} GB free on {p}" + ("" if good else f" (less than {MIN_FREE_GB:g} GB)"),
        free_gb,
    )


# ---------------------------------------------------------------------- all together
def run_checks(
    cfg: DroneConfig, *, timeout_s: float = 10.0, skip: set[str] | None = None
) -> list[Check]:
    """Every check, in the order an operator reads them."""
    skip = skip or set()
    out: list[Check] = []
    if "autopilot" not in skip:
        out += _autopilot_checks(cfg, timeout_s)
    image = None
    if "camera" not in skip:
        cam, image = _camera_frame(cfg, timeout_s)
        out.append(cam)
    steps: list[tuple[str, Callable[[], list[Check]]]] = [
        ("model", lambda: [_model_check(cfg, image)]),
        ("store", lambda: [_store_check(cfg)]),
        ("certs", lambda: cert_checks(cfg)),
        ("peers", lambda: _peer_checks(cfg, timeout_s)),
        ("disk", lambda: [disk_check(cfg)]),
    ]
    for name, fn in steps:
        if name not in skip:
            out += fn()
    return out


def print_report(checks: list[Check], *, json_out: bool = False) -> None:
    if json_out:
        print(json.dumps([asdict(c) for c in checks], indent=1))
        return
    for c in checks:
        print(f"{c.status.upper():>4}  {c.name:<16} {c.detail}")
    bad = [c.name for c in checks if not c.ok]
    print("ready to fly" if not bad else f"NOT READY: {', '.join(bad)} failed")
