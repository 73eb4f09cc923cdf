"""The companion's MAVLink link as a drone file describes it: identity, signing, a UART that comes back.

A flight controller on a Jetson UART disappears when the autopilot reboots (USB-serial
adapters even lose their device node). :class:`ReconnectingTransport` hides that from the
link engine: on EOF or an I/O error it closes the port and reopens it with a capped
backoff, for as long as the link lives. The link's own watchdog
(:class:`missions.mavlink.link.MavLink`) declares the vehicle lost after
``link_timeout_s`` of silence and found again with its next message; on every reopen the
telemetry streams are asked for again (a rebooted autopilot forgets them).
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
from collections.abc import Callable
from dataclasses import dataclass, replace

from companion.mavlink.flight import MavlinkFlight, ScaledLink
from missions.clock import Clock
from missions.mavlink.link import COMPANION_CONFIG, LinkConfig
from missions.mavlink.signing import SigningPolicy, load_fleet_key
from missions.mavlink.transport import Transport, open_transport

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class LinkOptions:
    """What a drone file says about its link beyond the URL."""

    system_id: int | None = None
    component_id: int = 191
    signing_key: str | None = None
    link_timeout_s: float = 5.0
    stream_rate_hz: float = 1.0
    reconnect: bool = True


def link_options(settings: object) -> LinkOptions:
    """:class:`LinkOptions` from :class:`companion.deploy.config.MavlinkSettings`."""
    return LinkOptions(
        system_id=getattr(settings, "system_id", None),
        component_id=int(getattr(settings, "component_id", 191)),
        signing_key=getattr(settings, "signing_key", None),
        link_timeout_s=float(getattr(settings, "link_timeout_s", 5.0)),
        stream_rate_hz=float(getattr(settings, "stream_rate_hz", 1.0)),
        reconnect=bool(getattr(settings, "reconnect", True)),
    )


def link_config(
    opts: LinkOptions, *, base: LinkConfig = COMPANION_CONFIG, time_scale: float = 1.0
) -> LinkConfig:
    """The engine's :class:`LinkConfig` for ``opts`` (timeouts stretched by ``time_scale``)."""
    return replace(
        base,
        system_id=opts.system_id or base.system_id,
        component_id=opts.component_id,
        share_vehicle_sysid=opts.system_id is None,
        link_timeout_s=opts.link_timeout_s * time_scale,
        stream_rate_hz=opts.stream_rate_hz,
    )


def signing_policy(opts: LinkOptions) -> SigningPolicy | None:
    return SigningPolicy(load_fleet_key(opts.signing_key)) if opts.signing_key else None


class ReconnectingTransport:
    """Wraps :func:`open_transport` (serial, TCP, UDP); reopens after EOF or an I/O error.

    ``read`` returns ``b""`` only after :meth:`close`. ``reopens`` counts how often the
    port came back; ``on_reopen`` callbacks run (in the loop) after each.
    """

    def __init__(
        self,
        url: str,
        *,
        backoff_s: float = 0.2,
        max_backoff_s: float = 2.0,
        factory: Callable[[str], Transport] = open_transport,
    ) -> None:
        self.url = url
        self._factory = factory
        self._inner: Transport | None = None
        self._backoff_s, self._max_backoff_s = backoff_s, max_backoff_s
        self._closed = False
        self.reopens = 0
        self.failures = 0
        self.on_reopen: list[Callable[[], None]] = []

    async def open(self) -> None:
        """The first open must succeed (a wrong device path is an error, not a wait)."""
        inner = self._factory(self.url)
        await inner.open()
        self._inner = inner

    async def _reopen(self) -> None:
        delay = self._backoff_s
        while not self._closed:
            inner = self._factory(self.url)
            try:
                await inner.open()
            except OSError as exc:
                self.failures += 1
                log.debug("link %s: reopen failed (%s); retrying in %.1f s", self.url, exc, delay)
                await asyncio.sleep(delay)
                delay = min(self._max_backoff_s, delay * 2)
                continue
            self._inner = inner
            self.reopens += 1
            log.warning("link %s: port reopened (%d)", self.url, self.reopens)
            for cb in list(self.on_reopen):
                cb()
            return

    async def read(self) -> bytes:
        while not self._closed:
            inner = self._inner
            data = b""
            if inner is not None:
                try:
                    data = await inner.read()
                except OSError:
                    data = b""
            if data:
                return data
            if self._closed:
                break
            log.warning("link %s: port went away; reopening", self.url)
            self._inner = None
            if inner is not None:
                with contextlib.suppress(Exception):
                    await inner.close()
            await self._reopen()
        return b""

    def write(self, data: bytes) -> None:
        if self._inner is not None:
            self._inner.write(data)

    def pending(self) -> int:
        fn = getattr(self._inner, "pending", None)
        return int(fn()) if fn is not None else 0

    async def close(self) -> None:
        self._closed = True
        if self._inner is not None:
            await self._inner.close()
            self._inner = None


def open_flight(url: str, opts: LinkOptions, *, clock: Clock, link: ScaledLink) -> MavlinkFlight:
    """A :class:`companion.mavlink.flight.MavlinkFlight` on ``url`` with the drone file's identity,
    signing and (by default) a transport that reopens a port that went away; ``link`` carries
    the runtime's scaled timeouts and rates."""
    transport = ReconnectingTransport(url) if opts.reconnect else None
    cfg = link_config(opts, base=link.config, time_scale=link.scale)
    return MavlinkFlight(
        url,
        clock=clock,
        link=replace(link, config=cfg),
        signing=signing_policy(opts),
        transport=transport,
    )
