"""The emulation's record for the live map, and the map process with ``--map``.

Every emulation appends the SITL fleet's telemetry (position, heading, altitude, mode,
battery, mission item of every vehicle) at ``rate_hz`` to ``OUT/events/telemetry.jsonl``;
a drone on real ArduCopter (``--autopilot``) gets the firmware's own instead
(:class:`sitl.vehicle.realtelemetry.RealTelemetry`, a 10th column ``"arducopter"``)
(a ``start`` line first: the clock, fire and store URIs) and the base station's replans to
``OUT/events/replans.jsonl``. That is all this process does for the map: the map itself
(``aeroresq gs map --follow OUT``) runs as a process of its own, spawned here with
``--map``, so serving browsers never takes CPU or the GIL from the SITL fleet's thread.
"""

from __future__ import annotations

import json
import logging
import os
import secrets
import threading
import time
from collections.abc import Collection
from pathlib import Path
from typing import IO, Any

from groundstation.livemap.outdir import TELEMETRY_NAME, telemetry_row
from sitl.emulate.procs import cli_args

log = logging.getLogger(__name__)


class EmulationFeed:
    """Appends telemetry and replans of one emulation on a daemon thread.

    Parameters
    ----------
    emu : the running :class:`sitl.emulate.run.Emulation` (its SITL fleet, out folder,
        config, store URIs and wiring are read, never changed).
    anchor_wall_s, speedup : the fleet clock's anchor and speedup.
    ids : drone id of each SITL vehicle, in the fleet's order.
    real_ids : the drones on real firmware (``--autopilot``): their rows come from
        ``emu.real`` once it is up, never from their idle stand-ins.
    """

    def __init__(
        self,
        emu: Any,
        *,
        anchor_wall_s: float,
        speedup: float,
        ids: list[str],
        real_ids: Collection[str] = (),
        rate_hz: float = 2.0,
    ) -> None:
        self.emu = emu
        self.real_ids = frozenset(real_ids)
        self.out = Path(emu.out)
        self.ids = ids
        self.period_s = 1.0 / rate_hz
        self._fh: IO[str] = open(  # noqa: SIM115 - closed in stop()
            self.out / "events" / TELEMETRY_NAME, "w", buffering=1
        )
        cfg = emu.cfg
        self._fh.write(
            json.dumps(
                {
                    "kind": "start",
                    "t_wall_s": time.time(),
                    "speedup": speedup,
                    "anchor_wall_s": anchor_wall_s,
                    "ids": ids,
                    "fire": cfg.fire,
                    "at": cfg.at,
                    "mtls": cfg.mtls,
                    "store_uris": {c: emu.store_uri(c) for c in ids if c.startswith("cd")},
                }
            )
            + "\n"
        )
        self._replans = 0
        self._rp: IO[str] | None = None
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="emulate-telemetry", daemon=True)

    def start(self) -> EmulationFeed:
        self._thread.start()
        return self

    def _run(self) -> None:
        while not self._stop.wait(self.period_s):
            try:
                self._tick()
            except Exception:
                log.exception("telemetry record failed")

    def _tick(self) -> None:
        sitl = self.emu.sitl
        if sitl is None:
            return
        rows = [telemetry_row(i, s) for i, s in zip(self.ids, sitl.states(), strict=False)]
        if self.real_ids:  # drones on real firmware: its telemetry, never the idle stand-in
            real = self.emu.real
            fw = real.telemetry_rows() if real is not None else {}
            rows = [
                row
                for r in rows
                if (row := fw.get(r[0]) if r[0] in self.real_ids else r) is not None
            ]
        self._fh.write(
            json.dumps({"kind": "tel", "t_wall_s": time.time(), "d": rows}, separators=(",", ":"))
            + "\n"
        )
        self._replan_lines()

    def _replan_lines(self) -> None:
        responder = getattr(self.emu.wiring.fault_run, "responder", None)
        results = list(getattr(responder, "results", None) or [])
        for res in results[self._replans :]:
            lost = ",".join(getattr(res, "lost", []))
            if hasattr(res, "parts"):
                up = list(getattr(res, "uploaded", []))
                rec: dict[str, Any] = {
                    "kind": "replan",
                    "text": f"re-partition after {lost}: {res.n_unsurveyed} waypoints over "
                    f"{len(res.parts)} SDs in {res.plan_ms:.0f} ms; uploaded to {len(up)} SDs "
                    f"in {res.upload_ms:.0f} ms",
                    "count": len(up),
                    "parts": {sd: [list(p) for p in pts] for sd, pts in res.parts.items()},
                }
            else:
                rec = {
                    "kind": "replan",
                    "text": f"hover points recomputed after {lost}: sent to "
                    f"{len(getattr(res, 'sent', []))} CDs",
                }
            if self._rp is None:
                self._rp = open(self.out / "events" / "replans.jsonl", "a", buffering=1)  # noqa: SIM115
            self._rp.write(json.dumps({**rec, "t_wall_s": time.time()}) + "\n")
        self._replans = len(results)

    def stop(self) -> None:
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(5.0)
        self._fh.close()
        if self._rp is not None:
            self._rp.close()


def map_process_args(out: Path, *, listen: str, token: str | None) -> list[str]:
    """``gs map --follow OUT`` arguments; a token goes through a 0600 file, not the command line."""
    host, _, port = listen.rpartition(":")
    listen = f"{host or '127.0.0.1'}:{port or listen}"
    args = ["gs", "map", "--follow", str(out), "--map", listen]
    args += ["--port-file", str(out / "status" / "map.port")]
    if token is None and not host.startswith("127.") and host not in ("", "localhost"):
        token = secrets.token_urlsafe(18)
    if token:
        p = out / "status" / "map.token"
        fd = os.open(p, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
        with os.fdopen(fd, "w") as fh:
            fh.write(token + "\n")
        args += ["--token-file", str(p)]
    return args


def start_feed(
    emu: Any, *, anchor_wall_s: float, ids: list[str], real_ids: Collection[str] = ()
) -> EmulationFeed:
    """The hook ``Emulation.run`` calls once the SITL fleet is up (and spawns the map)."""
    feed = EmulationFeed(
        emu, anchor_wall_s=anchor_wall_s, speedup=emu.cfg.speedup, ids=ids, real_ids=real_ids
    ).start()
    listen = emu.cfg.extra.get("map")
    token = emu.cfg.extra.pop("map_token", None)  # a secret: kept out of report.json
    if listen is not None:
        emu.spawn("map", cli_args(*map_process_args(emu.out, listen=str(listen), token=token)))
    return feed
