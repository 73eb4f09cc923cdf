"""What the live map shows for a drone on real ArduCopter: the firmware's own telemetry.

An emulation with ``--autopilot arducopter:...`` still runs one of our SITL vehicles per
drone (the fleet's order and ports stay the same), but for a real drone that one is an idle
stand-in nobody flies. :class:`RealTelemetry` holds one read-only MAVLink link per real
instance, on its serial 2 (TCP ``5763+10*I``: the companion holds serial 0, the base
station's uploader serial 1), and answers :meth:`RealTelemetry.rows` with the latest
position, heading, height above home, mode (the firmware's own names: ``STABILIZE``,
``GUIDED``, ``AUTO``, ``RTL``...), battery and mission item of each. It sends no command:
only its heartbeat and the stream-rate requests for its own port. Serial 2 serves one
client, so :meth:`RealTelemetry.stop` frees it before the end-of-run check reads it.
"""

from __future__ import annotations

import asyncio
import logging
import threading
from collections.abc import Mapping
from concurrent.futures import Future
from typing import Any

from missions.mavlink import LinkConfig, Vehicle

log = logging.getLogger(__name__)
AUTOPILOT = "arducopter"  # the ``tel`` row's 10th column: where the row came from
RETRY_WALL_S = 2.0  # between tries to connect to an instance the host has not fed yet


def firmware_row(drone_id: str, state: Any, *, autopilot: str = AUTOPILOT) -> list[Any] | None:
    """A ``tel`` row (``groundstation.livemap.outdir.apply_telemetry``) from a link's
    :class:`~missions.mavlink.telemetry.VehicleState`; None before the first fix."""
    p = state.position
    if p is None:
        return None
    batt = state.battery.remaining_pct if state.battery is not None else None
    return [
        drone_id,
        round(p.lat_deg, 7),
        round(p.lon_deg, 7),
        round(p.rel_alt_m, 1),
        round(p.heading_deg or 0.0, 1),
        state.mode or "UNKNOWN",
        -1.0 if batt is None else float(batt),
        max(state.mission_current_seq, 0),
        int(state.mission_total or 0),
        autopilot,
    ]


class RealTelemetry:
    """Read-only links to real autopilots; the latest ``tel`` row of each.

    Parameters
    ----------
    urls : drone id -> a spare MAVLink port of its instance (``tcp:127.0.0.1:PORT``).
    stream_rate_hz : the rate asked for on those ports (the map records at 2 Hz).
    connect_timeout_s : one connection try (a starved instance answers late).
    """

    def __init__(
        self,
        urls: Mapping[str, str],
        *,
        stream_rate_hz: float = 2.0,
        connect_timeout_s: float = 60.0,
    ) -> None:
        self.urls = dict(urls)
        self.config = LinkConfig(
            connect_timeout_s=connect_timeout_s,
            stream_rate_hz=stream_rate_hz,
            link_timeout_s=60.0,  # a busy host's stalls are not a lost instance
        )
        self._vehicles: dict[str, Vehicle] = {}
        self._loop = asyncio.new_event_loop()
        self._thread = threading.Thread(
            target=self._loop.run_forever, name="real-telemetry", daemon=True
        )
        self._tasks: list[Future[None]] = []

    def start(self) -> RealTelemetry:
        self._thread.start()
        for d, url in self.urls.items():
            self._tasks.append(asyncio.run_coroutine_threadsafe(self._hold(d, url), self._loop))
        return self

    async def _hold(self, drone: str, url: str) -> None:
        """Connect (again once closed) until stopped; a silent link recovers by itself."""
        while True:
            try:
                v = await Vehicle.connect(url, config=self.config)
            except Exception as exc:  # not up yet, or starved: try again
                log.debug("%s: telemetry link %s: %s", drone, url, exc)
                await asyncio.sleep(RETRY_WALL_S)
                continue
            self._vehicles[drone] = v
            try:
                while not v.link.closed:
                    await asyncio.sleep(0.5)
            finally:
                self._vehicles.pop(drone, None)
                await v.close()

    def rows(self) -> dict[str, list[Any]]:
        """drone id -> its latest ``tel`` row, for the drones with a fix."""
        out = {}
        for d, v in list(self._vehicles.items()):
            row = firmware_row(d, v.link.state)
            if row is not None:
                out[d] = row
        return out

    def stop(self) -> None:
        """Close every link (the ports are free again once this returns)."""
        if not self._thread.is_alive():
            return
        for t in self._tasks:
            t.cancel()

        async def close_all() -> None:
            await asyncio.sleep(0)  # let the cancelled holders run their finally
            for v in list(self._vehicles.values()):
                await v.close()

        try:
            asyncio.run_coroutine_threadsafe(close_all(), self._loop).result(10.0)
        except Exception as exc:  # a link that will not close: the loop still stops
            log.debug("telemetry links: close: %s", exc)
        self._loop.call_soon_threadsafe(self._loop.stop)
        self._thread.join(5.0)
