"""An asyncio MAVLink 2 link to one vehicle.

A reader task decodes the byte stream with pymavlink (robust parsing, so a
corrupt packet is counted and skipped, never fatal), feeds every accepted
message to the :class:`~missions.mavlink.telemetry.VehicleState` tracker
and to whoever subscribed. A ticker task sends our HEARTBEAT at 1 Hz and
watches liveness.

Liveness counts *any* message from the vehicle, on the injected
:class:`~missions.clock.Clock`. TCP EOF is not trusted as a loss signal (a
pymavlink client of a dead ArduPilot SITL spins on EOF); silence for
``link_timeout_s`` of clock time is, and it fails every waiter with
:class:`~missions.mavlink.errors.LinkLost`.

Waits never sleep on the clock (a ``VirtualClock`` would jump ahead): they
poll the event loop in short real-time slices and compare deadlines with
``clock.monotonic()``.
"""

from __future__ import annotations

import asyncio
import collections
import contextlib
import logging
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from types import TracebackType
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from missions.clock import Clock, SystemClock
from missions.mavlink.errors import LinkLost, NoVehicle
from missions.mavlink.modes import Autopilot
from missions.mavlink.signing import SigningPolicy
from missions.mavlink.telemetry import (
    MAV_TYPE_GCS,
    MAV_TYPE_ONBOARD_CONTROLLER,
    Telemetry,
    VehicleState,
    is_vehicle_heartbeat,
)
from missions.mavlink.transport import Transport, open_transport

log = logging.getLogger(__name__)

MAV_COMP_ID_MISSIONPLANNER = 190
MAV_COMP_ID_ONBOARD_COMPUTER = 191
MAV_CMD_SET_MESSAGE_INTERVAL = 511
MAV_CMD_REQUEST_MESSAGE = 512
MSG_ID_AUTOPILOT_VERSION = 148

# What a ground station needs; ArduPilot sends almost nothing unless asked.
_STREAM_MESSAGES = {
    "GLOBAL_POSITION_INT": 33,
    "SYS_STATUS": 1,
    "MISSION_CURRENT": 42,
    "GPS_RAW_INT": 24,
    "BATTERY_STATUS": 147,
}
_HOME_POSITION_ID = 242
_MAV_DATA_STREAM_ALL = 0


@dataclass(frozen=True)
class LinkConfig:
    """How a link identifies itself and how patient it is (times are clock seconds).

    Parameters
    ----------
    system_id, component_id
        Our identity (255/190 is a ground station; the companion uses its own).
    mav_type
        HEARTBEAT.type we send: ``MAV_TYPE_GCS`` (6) or ``MAV_TYPE_ONBOARD_CONTROLLER`` (18).
    heartbeat_period_s
        Our HEARTBEAT period (1 Hz, as the MAVLink heartbeat service asks).
    link_timeout_s
        Silence after which the link is lost (any message from the vehicle counts).
    connect_timeout_s
        How long :func:`connect` waits for the vehicle's first HEARTBEAT.
    stream_rate_hz
        Telemetry rate requested from the vehicle (0: request nothing).
    target_system
        Talk to this system id only (default: the first autopilot heard).
    tick_s
        Real-time granularity of the heartbeat/liveness ticker and of waits.
    share_vehicle_sysid
        Take the vehicle's system id once it is heard (a companion computer is a
        component of its vehicle's system in MAVLink).
    all_streams
        Also ask for every stream group (``REQUEST_DATA_STREAM`` ALL, as MAVProxy
        does); off asks only for the messages the state tracker uses.
    """

    system_id: int = 255
    component_id: int = MAV_COMP_ID_MISSIONPLANNER
    mav_type: int = MAV_TYPE_GCS
    heartbeat_period_s: float = 1.0
    link_timeout_s: float = 5.0
    connect_timeout_s: float = 30.0
    stream_rate_hz: float = 10.0
    target_system: int | None = None
    tick_s: float = 0.05
    share_vehicle_sysid: bool = False
    all_streams: bool = True


GCS_CONFIG = LinkConfig()
# A companion reads only what the state tracker keeps: asking for every stream group made
# the autopilot encode, and the companion decode, three times the messages (ATTITUDE,
# VFR_HUD, RC_CHANNELS...) that nobody read.
COMPANION_CONFIG = LinkConfig(
    system_id=1,
    component_id=MAV_COMP_ID_ONBOARD_COMPUTER,
    mav_type=MAV_TYPE_ONBOARD_CONTROLLER,
    share_vehicle_sysid=True,
    all_streams=False,
)


class _Writer:
    """The file-like object pymavlink's ``MAVLink.send`` writes packets to."""

    def __init__(self, transport: Transport) -> None:
        self._t = transport

    def write(self, buf: bytes) -> None:
        self._t.write(bytes(buf))


class Subscription:
    """Messages of some types, queued for one consumer (use as a context manager)."""

    def __init__(
        self,
        link: MavLink,
        types: frozenset[str] | None,
        predicate: Callable[[Any], bool] | None,
        maxsize: int,
        drop_oldest: bool,
    ) -> None:
        self._link = link
        self.types = types
        self._pred = predicate
        self._maxsize = maxsize
        self._drop_oldest = drop_oldest
        self._q: collections.deque[Any] = collections.deque()
        self._event = asyncio.Event()
        self.dropped = 0

    def _offer(self, msg: Any) -> None:
        if self._pred is not None and not self._pred(msg):
            return
        if self._maxsize and len(self._q) >= self._maxsize:
            if not self._drop_oldest:
                self.dropped += 1
                return
            self._q.popleft()
            self.dropped += 1
        self._q.append(msg)
        self._event.set()

    def _wake(self) -> None:
        self._event.set()

    def pending(self) -> int:
        return len(self._q)

    def drain(self) -> list[Any]:
        out = list(self._q)
        self._q.clear()
        return out

    async def next(self, timeout_s: float | None = None) -> Any:
        """The next message; ``TimeoutError`` after ``timeout_s`` clock seconds, or ``LinkLost``."""
        clock = self._link.clock
        deadline = None if timeout_s is None else clock.monotonic() + timeout_s
        while True:
            if self._q:
                return self._q.popleft()
            self._link.raise_if_lost()
            if self._link.closed:
                raise LinkLost(self._link.url, 0.0, self._link.config.link_timeout_s)
            if deadline is not None:
                remaining = deadline - clock.monotonic()
                if remaining <= 0:
                    raise TimeoutError
                slice_s = self._link.real_slice(remaining)
            else:
                slice_s = self._link.config.tick_s * 10
            self._event.clear()
            with contextlib.suppress(TimeoutError):
                await asyncio.wait_for(self._event.wait(), slice_s)

    def close(self) -> None:
        self._link._unsubscribe(self)

    def __enter__(self) -> Subscription:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class MavLink:
    """A MAVLink 2 connection to one vehicle. Create with :func:`connect`."""

    def __init__(
        self,
        transport: Transport,
        *,
        clock: Clock | None = None,
        config: LinkConfig = GCS_CONFIG,
        signing: SigningPolicy | None = None,
    ) -> None:
        self.transport = transport
        self.url = transport.url
        self.clock: Clock = clock if clock is not None else SystemClock()
        self.config = config
        self.signing = signing
        self.mav = mavlink2.MAVLink(
            _Writer(transport), srcSystem=config.system_id, srcComponent=config.component_id
        )
        self.mav.robust_parsing = True
        if signing is not None:
            signing.apply(self.mav, wall_s=self.clock.wall())
        self.state = VehicleState()
        self.telemetry = Telemetry(self)
        self.target_system: int | None = config.target_system
        self.target_component: int = 1
        self._subs_by_type: dict[str, list[Subscription]] = collections.defaultdict(list)
        self._subs_all: list[Subscription] = []
        self._tasks: list[asyncio.Task[None]] = []
        self._lost: LinkLost | None = None
        self._lost_callbacks: list[Callable[[LinkLost], None]] = []
        self._vehicle_seen = asyncio.Event()
        self.closed = False
        self.rx_messages = 0
        self.rx_bad = 0
        self.tx_messages = 0
        self._t_start = 0.0
        self._next_hb = 0.0
        self._next_streams: float | None = None
        self._streams_asked = 0
        self._version_asked = 0
        self._speedup = float(getattr(self.clock, "speedup", 0.0) or 0.0)

    # -- lifecycle ---------------------------------------------------------
    async def start(self) -> None:
        await self.transport.open()
        self._t_start = self.clock.monotonic()
        self._next_hb = self._t_start
        self._tasks = [
            asyncio.create_task(self._reader(), name=f"mavlink reader {self.url}"),
            asyncio.create_task(self._ticker(), name=f"mavlink ticker {self.url}"),
        ]

    async def close(self) -> None:
        if self.closed:
            return
        self.closed = True
        for t in self._tasks:
            t.cancel()
        for t in self._tasks:
            with contextlib.suppress(asyncio.CancelledError, Exception):
                await t
        await self.transport.close()
        for s in self._all_subs():
            s._wake()

    async def __aenter__(self) -> MavLink:
        return self

    async def __aexit__(
        self, et: type[BaseException] | None, e: BaseException | None, tb: TracebackType | None
    ) -> None:
        await self.close()

    async def wait_vehicle(self, timeout_s: float | None = None) -> VehicleState:
        """Wait for the first autopilot HEARTBEAT; raise :class:`NoVehicle` if none comes."""
        t = self.config.connect_timeout_s if timeout_s is None else timeout_s
        deadline = self.clock.monotonic() + t
        while not self._vehicle_seen.is_set():
            remaining = deadline - self.clock.monotonic()
            if remaining <= 0 or self.closed:
                raise NoVehicle(f"no autopilot HEARTBEAT on {self.url} within {t:.0f} s")
            with contextlib.suppress(TimeoutError):
                await asyncio.wait_for(self._vehicle_seen.wait(), self.real_slice(remaining))
        return self.state

    # -- time --------------------------------------------------------------
    def real_slice(self, remaining_clock_s: float) -> float:
        """Real seconds to wait before looking at the clock again."""
        if self._speedup > 0:
            return max(0.0005, min(remaining_clock_s / self._speedup, 0.5))
        return self.config.tick_s

    # -- sending -----------------------------------------------------------
    def send(self, msg: Any) -> None:
        """Encode and queue one message (signed when signing is on)."""
        if self.closed:
            return
        self.mav.send(msg)
        self.tx_messages += 1

    @property
    def target(self) -> tuple[int, int]:
        if self.target_system is None:
            raise NoVehicle(f"no vehicle identified on {self.url} yet")
        return self.target_system, self.target_component

    def send_command_long(
        self, command: int, params: Iterable[float] = (), *, confirmation: int = 0
    ) -> None:
        p = [*list(params), 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0][:7]
        ts, tc = self.target
        self.send(self.mav.command_long_encode(ts, tc, command, confirmation, *p))

    def request_streams(self, rate_hz: float | None = None) -> None:
        """Ask for telemetry the way MAVProxy and QGC do (both methods, no ACK awaited)."""
        rate = self.config.stream_rate_hz if rate_hz is None else rate_hz
        if rate <= 0 or self.target_system is None:
            return
        ts, tc = self.target
        if self.config.all_streams:
            self.send(
                self.mav.request_data_stream_encode(
                    ts, tc, _MAV_DATA_STREAM_ALL, max(1, round(rate)), 1
                )
            )
        interval_us = 1e6 / rate
        for msg_id in _STREAM_MESSAGES.values():
            self.send_command_long(MAV_CMD_SET_MESSAGE_INTERVAL, (msg_id, interval_us))
        self.send_command_long(MAV_CMD_SET_MESSAGE_INTERVAL, (_HOME_POSITION_ID, 1e6))

    # -- receiving ---------------------------------------------------------
    def subscribe(
        self,
        types: Iterable[str] | None = None,
        *,
        predicate: Callable[[Any], bool] | None = None,
        maxsize: int = 0,
        drop_oldest: bool = False,
    ) -> Subscription:
        """Queue the vehicle's messages of ``types`` (all if None) for one consumer."""
        tset = None if types is None else frozenset(types)
        sub = Subscription(self, tset, predicate, maxsize, drop_oldest)
        if tset is None:
            self._subs_all.append(sub)
        else:
            for t in tset:
                self._subs_by_type[t].append(sub)
        return sub

    def _unsubscribe(self, sub: Subscription) -> None:
        if sub.types is None:
            with contextlib.suppress(ValueError):
                self._subs_all.remove(sub)
            return
        for t in sub.types:
            with contextlib.suppress(ValueError):
                self._subs_by_type[t].remove(sub)

    def _all_subs(self) -> list[Subscription]:
        return [*self._subs_all, *(s for v in self._subs_by_type.values() for s in v)]

    async def recv_match(
        self,
        types: Iterable[str],
        *,
        timeout_s: float,
        predicate: Callable[[Any], bool] | None = None,
    ) -> Any:
        """The next message of ``types`` (matching ``predicate``) within ``timeout_s``."""
        with self.subscribe(types, predicate=predicate) as sub:
            return await sub.next(timeout_s)

    def feed(self, data: bytes) -> int:
        """Decode bytes as if read from the transport; returns messages accepted."""
        msgs = self.mav.parse_buffer(data)
        if not msgs:
            return 0
        n = 0
        for m in msgs:
            if self._accept(m):
                n += 1
        return n

    def _accept(self, m: Any) -> bool:
        if m.get_type() == "BAD_DATA":
            self.rx_bad += 1
            return False
        src = m.get_srcSystem()
        if self.target_system is None:
            if not is_vehicle_heartbeat(m):
                return False
            self.target_system, self.target_component = src, m.get_srcComponent()
        elif src != self.target_system:
            return False
        now = self.clock.monotonic()
        self.rx_messages += 1
        self.state.update(m, now)
        if self.state.system_id is None and m.get_type() == "HEARTBEAT" and is_vehicle_heartbeat(m):
            self.state.system_id, self.state.component_id = src, m.get_srcComponent()
            self._vehicle_seen.set()
            self._on_vehicle_found()
        if self._lost is not None:
            log.info("link %s: vehicle heard again", self.url)
            self._lost = None
        mtype = m.get_type()
        for s in self._subs_by_type.get(mtype, ()):
            s._offer(m)
        for s in self._subs_all:
            s._offer(m)
        return True

    def _on_vehicle_found(self) -> None:
        if self.config.share_vehicle_sysid and self.target_system is not None:
            self.mav.srcSystem = self.target_system
        self.request_autopilot_version()
        self.request_streams()
        self._next_streams = self.clock.monotonic() + 5.0

    def request_autopilot_version(self) -> None:
        self._version_asked += 1
        self.send_command_long(MAV_CMD_REQUEST_MESSAGE, (MSG_ID_AUTOPILOT_VERSION,))

    async def _reader(self) -> None:
        while not self.closed:
            data = await self.transport.read()
            if not data:
                # EOF: stop reading, let the liveness watchdog decide (see module doc).
                log.info("link %s: transport closed", self.url)
                return
            self.feed(data)

    # -- heartbeat and liveness ---------------------------------------------
    def _send_heartbeat(self) -> None:
        self.send(self.mav.heartbeat_encode(self.config.mav_type, 8, 0, 0, 4))  # INVALID, ACTIVE

    async def _ticker(self) -> None:
        while not self.closed:
            now = self.clock.monotonic()
            if now >= self._next_hb:
                self._send_heartbeat()
                self._next_hb = now + self.config.heartbeat_period_s
            self._check_liveness(now)
            if self._next_streams is not None and now >= self._next_streams and self._lost is None:
                # Under loss the first requests may be gone: ask again until data flows.
                if self.state.position is None and self._streams_asked < 5:
                    self._streams_asked += 1
                    self.request_streams()
                if self.state.capabilities == 0 and self._version_asked < 4:
                    self.request_autopilot_version()
                self._next_streams = now + 5.0
            await asyncio.sleep(self._ticker_sleep_s(now))

    def _ticker_sleep_s(self, now: float) -> float:
        """Real seconds until the ticker has work: our next HEARTBEAT, a stream re-ask or the
        moment the vehicle's silence would pass the link timeout (never below ``tick_s``).

        Sleeping to the next due instant, not one ``tick_s``, keeps an idle link near zero CPU:
        48 drone links on 2 cores woke 20 times a second each for nothing.
        """
        if self._speedup <= 0:  # a virtual clock: time moves only when a test advances it
            return self.config.tick_s
        due = self._next_hb
        if self._next_streams is not None:
            due = min(due, self._next_streams)
        if self._lost is None and (last := self.state.last_rx_mono_s) is not None:
            due = min(due, last + self.config.link_timeout_s)
        return max(self.config.tick_s, self.real_slice(due - now))

    def _check_liveness(self, now: float) -> None:
        if self._lost is not None:
            return
        last = self.state.last_rx_mono_s
        since = self._t_start if last is None else last
        silent = now - since
        if last is not None and silent > self.config.link_timeout_s:
            pending = getattr(self.transport, "pending", None)
            if pending is not None and pending() > 0:
                return  # bytes are waiting: our reader is behind, the vehicle is not silent
            self._lost = LinkLost(self.url, silent, self.config.link_timeout_s)
            log.warning("%s", self._lost)
            for s in self._all_subs():
                s._wake()
            for cb in list(self._lost_callbacks):
                cb(self._lost)

    def on_lost(self, callback: Callable[[LinkLost], None]) -> None:
        """Call ``callback(LinkLost)`` when the watchdog declares the link lost."""
        self._lost_callbacks.append(callback)

    @property
    def lost(self) -> LinkLost | None:
        return self._lost

    def raise_if_lost(self) -> None:
        if self._lost is not None:
            raise self._lost

    @property
    def autopilot(self) -> Autopilot:
        return self.state.autopilot

    async def sleep(self, seconds: float) -> None:
        """Let ``seconds`` of clock time pass (polling; never advances a virtual clock)."""
        deadline = self.clock.monotonic() + seconds
        while (remaining := deadline - self.clock.monotonic()) > 0:
            await asyncio.sleep(self.real_slice(remaining))

    async def wait_lost(self, timeout_s: float) -> LinkLost:
        """Wait until the watchdog declares loss (for tests and supervisors)."""
        deadline = self.clock.monotonic() + timeout_s
        while self._lost is None:
            if self.clock.monotonic() >= deadline:
                raise TimeoutError
            await asyncio.sleep(self.real_slice(deadline - self.clock.monotonic()))
        return self._lost


async def connect(
    url: str,
    *,
    clock: Clock | None = None,
    config: LinkConfig = GCS_CONFIG,
    signing: SigningPolicy | None = None,
    transport: Transport | None = None,
    wait_vehicle: bool = True,
) -> MavLink:
    """Open a link to ``url`` and (by default) wait for the vehicle's HEARTBEAT.

    Parameters
    ----------
    url
        ``tcp:HOST:PORT``, ``udpin:HOST:PORT``, ``udpout:HOST:PORT`` or ``serial:DEV:BAUD``.
    clock
        Time for liveness and timeouts (default ``SystemClock()``).
    config
        Identity and patience; :data:`GCS_CONFIG` or :data:`COMPANION_CONFIG`.
    signing
        A :class:`~missions.mavlink.signing.SigningPolicy` to sign and verify with.
    transport
        Bytes from somewhere else (an in-memory pair in tests); ``url`` then only names it.
    """
    link = MavLink(
        transport if transport is not None else open_transport(url),
        clock=clock,
        config=config,
        signing=signing,
    )
    await link.start()
    if wait_vehicle:
        try:
            await link.wait_vehicle()
        except BaseException:
            await link.close()
            raise
    return link
