"""Start N real ArduCopter SITL processes, each in its own directory on its own ports.

The binary is not part of the project: :func:`find_binary` takes ``--binary``, else
``$ARDUPILOT_SITL``, else ``../shared/tools/ardupilot/arducopter`` beside the checkout
(``docs/mavlink.md`` says how to build one). Each instance gets:

- a fresh working directory (its ``eeprom.bin``, logs, ``streams.parm``), removed on stop;
- instance number ``-I N``: MAVLink on TCP ``5760 + 10·N`` (serial 0), ``+2``/``+3`` for
  serials 1 and 2; :class:`ArduCopterFleet` picks N whose three ports are free;
- ``--defaults copter.parm,streams.parm[,extra.parm]``: ArduPilot's autotest defaults, the
  ``MAVn_*`` stream rates (0 by default on this version, so a client would get only
  HEARTBEAT), and any parameters the caller adds (``BATT_*``, ``FS_*``, ``FENCE_*``...);
- ``--sysid``, ``--home LAT,LON,ALT,0``, ``--speedup K``, ``-w`` (wiped storage).

This process is the supervising parent: ArduPilot SITL exits when its parent does. Each
child is stopped by its PID (SIGTERM, then SIGKILL after ``stop_timeout_s``).
"""

from __future__ import annotations

import contextlib
import logging
import os
import shutil
import signal
import socket
import subprocess
import tempfile
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

from missions.errors import AeroResQError
from missions.geodesy import destination_deg

log = logging.getLogger(__name__)

BASE_PORT = 5760
PORT_STEP = 10
DEFAULT_STREAM_HZ = {
    "RAW_SENS": 0,
    "EXT_STAT": 2,
    "RC_CHAN": 0,
    "RAW_CTRL": 0,
    "POSITION": 4,
    "EXTRA1": 4,
    "EXTRA2": 4,
    "EXTRA3": 2,
    "PARAMS": 0,
    "ADSB": 0,
}
MAX_INSTANCE = 400  # TCP 5760 + 10·400 stays below 9800


class ArduCopterError(AeroResQError):
    """A real ArduCopter SITL could not be found, started or stopped; the message says why."""


def _repo_root() -> Path:
    return Path(__file__).resolve().parents[2]


def find_binary(explicit: str | os.PathLike[str] | None = None) -> Path:
    """The ``arducopter`` SITL binary: ``explicit``, ``$ARDUPILOT_SITL`` or the shared one."""
    cands: list[tuple[str, Path]] = []
    if explicit:
        cands.append(("--binary", Path(explicit)))
    elif os.environ.get("ARDUPILOT_SITL"):
        cands.append(("ARDUPILOT_SITL", Path(os.environ["ARDUPILOT_SITL"])))
    else:
        cands.append(("default", _repo_root().parent / "shared/tools/ardupilot/arducopter"))
    src, path = cands[0]
    if not path.is_file() or not os.access(path, os.X_OK):
        raise ArduCopterError(
            f"no ArduCopter SITL binary at {path} (from {src}); build one "
            "(./waf configure --board sitl && ./waf copter, see docs/mavlink.md) and pass "
            "--binary PATH or set ARDUPILOT_SITL=PATH"
        )
    return path.resolve()


def find_defaults(binary: Path) -> Path:
    """ArduPilot's ``copter.parm`` (autotest defaults): beside the binary, or in the source
    tree it was built in (``build/sitl/bin/arducopter`` -> ``Tools/autotest/default_params``)."""
    for p in (
        binary.parent / "copter.parm",
        binary.parents[3] / "Tools/autotest/default_params/copter.parm"
        if len(binary.parents) > 3
        else binary.parent / "copter.parm",
    ):
        if p.is_file():
            return p
    raise ArduCopterError(
        f"no copter.parm beside {binary} nor in its ArduPilot tree "
        "(Tools/autotest/default_params/copter.parm): copy it next to the binary"
    )


def _ports_free(instance: int) -> bool:
    for off in (0, 2, 3):
        with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
            try:
                s.bind(("127.0.0.1", BASE_PORT + PORT_STEP * instance + off))
            except OSError:
                return False
    return True


@dataclass
class Instance:
    """One running ArduCopter: its instance number, ids, directory and process."""

    index: int
    instance: int
    sysid: int
    home: tuple[float, float]
    workdir: Path
    proc: subprocess.Popen[bytes]
    t_start_s: float = field(default_factory=time.monotonic)  # host monotonic, at spawn

    @property
    def port(self) -> int:
        return BASE_PORT + PORT_STEP * self.instance

    @property
    def url(self) -> str:
        return f"tcp:127.0.0.1:{self.port}"

    @property
    def gcs_url(self) -> str:
        """Serial 1 (MAVLink too): a second link, as a ground station's telemetry radio."""
        return f"tcp:127.0.0.1:{self.port + 2}"

    @property
    def pid(self) -> int:
        return self.proc.pid

    def alive(self) -> bool:
        return self.proc.poll() is None


class ArduCopterFleet:
    """N ArduCopter SITL processes under this process (see the module doc).

    Parameters
    ----------
    instances
        How many.
    home
        ``(lat_deg, lon_deg)`` of instance 0; the others sit ``spacing_m`` apart going east.
    speedup
        ``--speedup`` (simulated seconds per wall second).
    binary
        The ``arducopter`` binary (see :func:`find_binary`).
    sysid_base
        ``SYSID_THISMAV`` of instance 0 (then +1 each).
    params
        Extra parameters for every instance, written to ``extra.parm``.
    stream_hz
        ``MAVn_*`` stream rates by group name (:data:`DEFAULT_STREAM_HZ`).
    first_instance
        Lowest ``-I`` number tried; ones whose ports are busy are skipped.
    homes
        One ``(lat, lon)`` per instance, instead of ``home`` + spacing.
    sysids
        One system id per instance, instead of ``sysid_base`` + i.
    instance_params
        One parameter mapping per instance, added to (and overriding) ``params``.
    """

    def __init__(
        self,
        *,
        instances: int,
        home: tuple[float, float] = (39.7596, -121.6219),
        home_alt_m: float = 100.0,
        speedup: float = 1.0,
        binary: str | os.PathLike[str] | None = None,
        sysid_base: int = 1,
        params: Mapping[str, float] | None = None,
        stream_hz: Mapping[str, float] | None = None,
        first_instance: int = 20,
        spacing_m: float = 20.0,
        homes: Sequence[tuple[float, float]] | None = None,
        stop_timeout_s: float = 5.0,
        sysids: Sequence[int] | None = None,
        instance_params: Sequence[Mapping[str, float]] | None = None,
    ) -> None:
        if not 1 <= instances <= 254:
            raise ArduCopterError(f"--instances must be 1..254, got {instances}")
        if not 0.1 <= speedup <= 100:
            raise ArduCopterError(f"--speedup must be in [0.1, 100], got {speedup}")
        if homes is not None and len(homes) != instances:
            raise ArduCopterError(f"{len(homes)} homes for {instances} instances")
        if not 1 <= sysid_base <= 255 - instances:
            raise ArduCopterError(f"sysid_base {sysid_base} leaves no room for {instances}")
        if sysids is not None and (
            len(sysids) != instances
            or len(set(sysids)) != instances
            or not all(1 <= s <= 254 for s in sysids)
        ):
            raise ArduCopterError(f"need {instances} distinct system ids in 1..254, got {sysids}")
        if instance_params is not None and len(instance_params) != instances:
            raise ArduCopterError(
                f"{len(instance_params)} parameter sets for {instances} instances"
            )
        self.sysids = (
            list(sysids) if sysids is not None else [sysid_base + i for i in range(instances)]
        )
        self.instance_params = [dict(p) for p in instance_params or [{}] * instances]
        self.n = instances
        self.home = home
        self.home_alt_m = home_alt_m
        self.speedup = speedup
        self.binary = find_binary(binary)
        self.defaults = find_defaults(self.binary)
        self.sysid_base = sysid_base
        self.params = dict(params or {})
        self.stream_hz = dict(DEFAULT_STREAM_HZ if stream_hz is None else stream_hz)
        self.first_instance = first_instance
        self.spacing_m = spacing_m
        self.homes = list(homes) if homes is not None else None
        self.stop_timeout_s = stop_timeout_s
        self.instances: list[Instance] = []

    # -- lifecycle -----------------------------------------------------------------
    def _home_of(self, i: int) -> tuple[float, float]:
        if self.homes is not None:
            return self.homes[i]
        lat, lon = destination_deg(
            self.home[0], self.home[1], bearing_deg=90.0, distance_m=self.spacing_m * i
        )
        return float(lat), float(lon)

    def _write_parms(self, wd: Path, i: int) -> list[str]:
        lines = [
            f"MAV{ch}_{g} {hz:g}" for ch in (1, 2, 3) for g, hz in sorted(self.stream_hz.items())
        ]
        (wd / "streams.parm").write_text("\n".join(lines) + "\n")
        files = [str(self.defaults), "streams.parm"]
        params = {**self.params, **self.instance_params[i]}
        if params:
            (wd / "extra.parm").write_text(
                "".join(f"{k} {v:g}\n" for k, v in sorted(params.items()))
            )
            files.append("extra.parm")
        return files

    def start(self) -> ArduCopterFleet:
        """Start every instance; wait until each listens on its serial-0 port."""
        try:
            nxt = self.first_instance
            for i in range(self.n):
                while nxt <= MAX_INSTANCE and not _ports_free(nxt):
                    nxt += 1
                if nxt > MAX_INSTANCE:
                    raise ArduCopterError("no free TCP ports for another instance")
                self.instances.append(self._spawn(i, nxt))
                nxt += 1
            for inst in self.instances:
                self._wait_listening(inst)
        except BaseException:
            self.stop()
            raise
        return self

    def _spawn(self, i: int, instance: int) -> Instance:
        wd = Path(tempfile.mkdtemp(prefix=f"arducopter-{instance}-"))
        defaults = self._write_parms(wd, i)
        lat, lon = self._home_of(i)
        cmd = [
            str(self.binary),
            "-w",
            "--model",
            "+",
            "--speedup",
            f"{self.speedup:g}",
            "--defaults",
            ",".join(defaults),
            "-I",
            str(instance),
            "--sysid",
            str(self.sysids[i]),
            "--home",
            f"{lat:.7f},{lon:.7f},{self.home_alt_m:g},0",
        ]
        out = (wd / "arducopter.log").open("wb")
        try:
            proc = subprocess.Popen(
                cmd, cwd=wd, stdin=subprocess.DEVNULL, stdout=out, stderr=subprocess.STDOUT
            )
        except OSError as exc:
            shutil.rmtree(wd, ignore_errors=True)
            raise ArduCopterError(f"could not start {self.binary}: {exc}") from exc
        finally:
            out.close()
        log.info("arducopter -I%d pid %d in %s", instance, proc.pid, wd)
        return Instance(i, instance, self.sysids[i], (lat, lon), wd, proc)

    def _wait_listening(self, inst: Instance, timeout_s: float = 20.0) -> None:
        t_end = time.monotonic() + timeout_s
        logf = inst.workdir / "arducopter.log"
        while time.monotonic() < t_end:
            if not inst.alive():
                raise ArduCopterError(
                    f"arducopter -I{inst.instance} exited ({inst.proc.returncode}): "
                    + logf.read_text(errors="replace")[-500:]
                )
            if b"Waiting for connection" in logf.read_bytes():
                return
            time.sleep(0.05)
        raise ArduCopterError(f"arducopter -I{inst.instance} did not listen in {timeout_s:.0f} s")

    def stop(self) -> None:
        """Stop every instance by its PID and remove its directory."""
        for inst in self.instances:
            if inst.alive():
                with contextlib.suppress(ProcessLookupError):
                    os.kill(inst.pid, signal.SIGTERM)
        t_end = time.monotonic() + self.stop_timeout_s
        for inst in self.instances:
            try:
                inst.proc.wait(timeout=max(0.0, t_end - time.monotonic()))
            except subprocess.TimeoutExpired:
                with contextlib.suppress(ProcessLookupError):
                    os.kill(inst.pid, signal.SIGKILL)
                inst.proc.wait()
            shutil.rmtree(inst.workdir, ignore_errors=True)
        self.instances = []

    def __enter__(self) -> ArduCopterFleet:
        return self.start() if not self.instances else self

    def __exit__(self, *exc: object) -> None:
        self.stop()

    # -- measurement -----------------------------------------------------------------
    def cpu_seconds(self) -> list[float]:
        """User + system CPU seconds each instance has used so far (from ``/proc``)."""
        tick = os.sysconf("SC_CLK_TCK")
        out = []
        for inst in self.instances:
            try:
                fields = Path(f"/proc/{inst.pid}/stat").read_text().rsplit(")", 1)[1].split()
                out.append((int(fields[11]) + int(fields[12])) / tick)
            except (OSError, IndexError, ValueError):
                out.append(float("nan"))
        return out
