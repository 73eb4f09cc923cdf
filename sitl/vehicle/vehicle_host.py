"""Many simulated vehicles in one process, served on one thread with a selector loop.

Each vehicle listens on its own TCP port (``base_port + 10·i``, as ArduPilot
SITL's serial 0) and serves one client at a time: a second client waits in the
listen backlog until the first leaves, as on ArduPilot. An optional UDP output
sends every vehicle's stream to one ``HOST:PORT`` and takes replies from it.

Differences from ArduPilot SITL, on purpose:

- the simulation starts at once; ArduPilot waits for the first client on serial 0;
- all channels of a vehicle share one set of stream rates;
- packet loss and latency (``loss_pct``, ``latency_ms``) apply per MAVLink
  message in both directions, and latency is in the vehicle's (simulated) time.

The loop ticks every ``tick_s`` of wall time; each tick reads the clock (an
injectable :class:`missions.clock.Clock`, ``SystemClock(speedup=K)`` by
default), steps every vehicle, and writes what is due with one ``send`` per
socket. Messages are packed once per emission and sent to every channel.
"""

from __future__ import annotations

import collections
import contextlib
import random
import selectors
import socket
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import replace
from typing import Any

from missions.clock import Clock, SystemClock
from missions.energy import Airframe
from missions.geodesy import destination_deg
from sitl.fault_schedule import FaultActions, FaultSchedule
from sitl.fault_spec import (
    VEHICLE_KINDS,
    FaultError,
    FaultKind,
    FaultSpec,
    check_params,
    parse_kind,
)
from sitl.vehicle.autopilot import Vehicle, VehicleState
from sitl.vehicle.channels import MAX_TCP_BACKLOG_BYTES, Channel, TcpChannel, UdpChannel
from sitl.vehicle.config import VehicleConfig
from sitl.vehicle.control import ControlPort, answer
from sitl.vehicle.errors import SitlError
from sitl.vehicle.modes import RTL


class SitlVehicle:
    """A handle on one simulated vehicle of a :class:`SitlFleet`."""

    def __init__(
        self, fleet: SitlFleet, index: int, vehicle: Vehicle, listener: socket.socket
    ) -> None:
        self._fleet = fleet
        self.index = index
        self.vehicle = vehicle
        self.listener = listener
        self.tcp_port: int = listener.getsockname()[1]
        self.host: str = fleet.host
        self.client: TcpChannel | None = None
        self.udp: UdpChannel | None = None
        self.delayed_out: collections.deque[tuple[float, Any, bytes]] = collections.deque()
        self.delayed_in: collections.deque[tuple[float, Any, Any]] = collections.deque()
        self.rng = random.Random(vehicle.cfg.seed * 1000 + index)

    @property
    def sysid(self) -> int:
        return self.vehicle.sysid

    @property
    def url(self) -> str:
        """``tcp:HOST:PORT`` as pymavlink, MAVProxy and our link take it."""
        host = "127.0.0.1" if self.host in ("", "0.0.0.0") else self.host
        return f"tcp:{host}:{self.tcp_port}"

    @property
    def state(self) -> VehicleState:
        with self._fleet._lock:
            return self.vehicle.state(self._fleet.clock.monotonic())

    def inject(self, kind: FaultKind | str, **params: float) -> None:
        self._fleet.inject(self.index, kind, **params)


class SitlFleet:
    """N ArduCopter-like vehicles on one background thread.

    Parameters
    ----------
    instances
        How many vehicles.
    home
        ``(lat_deg, lon_deg)`` of vehicle 0; others stand ``spacing_m`` apart to the east.
    speedup
        Simulated seconds per wall second (ignored when ``clock`` is given).
    base_port
        TCP port of vehicle 0; vehicle i uses ``base_port + 10·i``. 0 picks free ports.
    loss_pct, latency_ms
        Link impairments for every vehicle (changeable per vehicle with :meth:`inject`).
    udp_out
        ``(host, port)``: also stream every vehicle there over UDP (and take input back).
    control_port
        Serve the line-JSON fault/state control channel on this TCP port (0: any free port).
    sysid_base
        System id of vehicle 0.
    clock
        The simulation clock; defaults to ``SystemClock(speedup=speedup)``.
    configs
        Full per-vehicle configs instead of the shared keyword ones.
    signing_key
        32-byte MAVLink 2 signing key for every vehicle (one key per fleet).
    """

    def __init__(
        self,
        *,
        instances: int = 1,
        home: tuple[float, float] = (39.7596, -121.6219),
        speedup: float = 1.0,
        base_port: int = 5760,
        loss_pct: float = 0.0,
        latency_ms: float = 0.0,
        udp_out: tuple[str, int] | None = None,
        control_port: int | None = None,
        sysid_base: int = 1,
        clock: Clock | None = None,
        host: str = "127.0.0.1",
        spacing_m: float = 0.0,
        home_alt_m: float = 100.0,
        ekf_settle_s: float = 30.0,
        stream_hz: float = 0.0,
        airframe: Airframe | None = None,
        configs: Sequence[VehicleConfig] | None = None,
        tick_s: float = 0.01,
        seed: int = 0,
        signing_key: bytes | None = None,
    ) -> None:
        if configs is None:
            if instances < 1:
                raise SitlError(f"instances must be >= 1, got {instances}")
            if not (sysid_base >= 1 and sysid_base + instances - 1 <= 255):
                raise SitlError(
                    f"system ids {sysid_base}..{sysid_base + instances - 1} are outside 1..255"
                )
            configs = []
            for i in range(instances):
                lat, lon = (
                    home
                    if spacing_m == 0
                    else destination_deg(
                        home[0], home[1], bearing_deg=90.0, distance_m=spacing_m * i
                    )
                )
                configs.append(
                    VehicleConfig(
                        sysid=sysid_base + i,
                        home=(lat, lon),
                        home_alt_m=home_alt_m,
                        airframe=airframe or Airframe(),
                        ekf_settle_s=ekf_settle_s,
                        stream_hz=stream_hz,
                        seed=seed,
                        signing_key=signing_key,
                    )
                )
        if not (0.0 <= loss_pct <= 100.0):
            raise SitlError(f"loss_pct must be in [0, 100], got {loss_pct}")
        if latency_ms < 0:
            raise SitlError(f"latency_ms must be >= 0, got {latency_ms}")
        self.configs = list(configs)
        self.clock: Clock = clock if clock is not None else SystemClock(speedup=speedup)
        self.host = host
        self.base_port = base_port
        self.udp_out = udp_out
        self.control_port_req = control_port
        self.control_port: int | None = None
        self.tick_s = tick_s
        self._loss_pct = loss_pct
        self._latency_ms = latency_ms
        self._lock = threading.RLock()
        self._sel = selectors.DefaultSelector()
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self._wake_r, self._wake_w = socket.socketpair()
        self._wake_w.setblocking(False)
        self.vehicles: list[SitlVehicle] = []
        # The one fault scheduler, on this fleet's clock: faults due later and their clearing.
        self._faults = FaultSchedule(
            [],
            clock=self.clock,
            actions=FaultActions(vehicle_fault=self._apply, vehicle_clear=self._clear_spec),
        )
        self._control: ControlPort | None = None
        self.t_start = 0.0
        # load figures for benchmarks
        self.frames_sent = 0
        self.bytes_sent = 0
        self.frames_dropped = 0
        self.ticks = 0
        self.max_tick_s = 0.0
        self.loop_cpu_s = 0.0
        self.error: BaseException | None = None

    # ------------------------------------------------------------------ lifecycle
    def __enter__(self) -> SitlFleet:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()

    def start(self) -> SitlFleet:
        """Open the ports and start the loop thread."""
        if self._thread is not None:
            return self
        now = self.clock.monotonic()
        self.t_start = now
        self._faults.t0_s = now  # specs' times count from the fleet start
        try:
            for i, cfg in enumerate(self.configs):
                port = 0 if self.base_port == 0 else self.base_port + 10 * i
                ls = self._listen(port, f"vehicle {i} (sysid {cfg.sysid})")
                v = Vehicle(config=cfg, index=i, t0_s=now)
                v.loss_pct = self._loss_pct
                v.latency_ms = self._latency_ms
                sv = SitlVehicle(self, i, v, ls)
                self.vehicles.append(sv)
                self._sel.register(ls, selectors.EVENT_READ, ("listen", sv))
                if self.udp_out is not None:
                    us = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
                    us.bind((self.host if self.host != "0.0.0.0" else "", 0))
                    us.setblocking(False)
                    sv.udp = UdpChannel(us, self.udp_out, cfg.signing_key, v.signing_streams)
                    self._sel.register(us, selectors.EVENT_READ, ("udp", sv))
            if self.control_port_req is not None:
                cs = self._listen(self.control_port_req, "the control channel")
                self._control = ControlPort(cs, self._sel, self.control_request)
                self.control_port = self._control.port
        except BaseException:
            self._close_all()
            raise
        self._wake_r.setblocking(False)
        self._sel.register(self._wake_r, selectors.EVENT_READ, ("wake", None))
        self._stop.clear()
        self._thread = threading.Thread(target=self._run, name="sitl-fleet", daemon=True)
        self._thread.start()
        return self

    def _listen(self, port: int, what: str) -> socket.socket:
        ls = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        ls.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            ls.bind((self.host, port))
        except OSError as exc:
            ls.close()
            raise SitlError(
                f"cannot listen on {self.host}:{port} for {what}: {exc.strerror}"
            ) from None
        ls.listen(4)
        ls.setblocking(False)
        return ls

    def stop(self) -> None:
        """Stop the loop and close every socket."""
        if self._thread is None:
            return
        self._stop.set()
        with contextlib.suppress(OSError):
            self._wake_w.send(b"x")
        self._thread.join(timeout=5.0)
        self._thread = None
        self._close_all()

    def _close_all(self) -> None:
        socks: list[socket.socket] = []
        for sv in self.vehicles:
            socks.append(sv.listener)
            if sv.client is not None:
                socks.append(sv.client.sock)
            if sv.udp is not None:
                socks.append(sv.udp.sock)
        if self._control is not None:
            socks.extend(self._control.sockets())
        for s in socks:
            with contextlib.suppress(Exception):
                self._sel.unregister(s)
            with contextlib.suppress(OSError):
                s.close()
        with contextlib.suppress(Exception):
            self._sel.unregister(self._wake_r)

    # ------------------------------------------------------------------ public API
    def now_s(self) -> float:
        """Seconds of simulated time since the fleet started."""
        return self.clock.monotonic() - self.t_start

    def states(self) -> list[VehicleState]:
        with self._lock:
            now = self.clock.monotonic()
            return [sv.vehicle.state(now) for sv in self.vehicles]

    def inject(self, index: int, kind: FaultKind | str, **params: float) -> None:
        """Inject a fault now on vehicle ``index``.

        ``params``: ``pct`` (loss), ``ms`` (latency), ``remaining_pct`` (battery),
        ``duration_s`` (any but kill: the fault clears after that much simulated time).
        """
        k = kind if isinstance(kind, FaultKind) else parse_kind(kind)
        p = check_params(k, params)
        self.vehicle_at(index)
        dur = p.pop("duration_s", None)
        with self._lock:
            # Through the scheduler, due now: it fires at once and clears it after ``dur``.
            at_s = self._faults.elapsed_s()
            self._faults.add(
                FaultSpec(kind=k, target=str(index), at_s=at_s, duration_s=dur, params=p)
            )
            self._faults.run_due()

    def clear(self, index: int, kind: FaultKind | str) -> None:
        """End a fault (link, loss, latency, gps) on vehicle ``index``."""
        k = kind if isinstance(kind, FaultKind) else parse_kind(kind)
        self.vehicle_at(index)
        with self._lock:
            self.vehicles[index].vehicle.clear_fault(k)

    def schedule(self, spec: FaultSpec, *, index: int | None = None) -> None:
        """Schedule ``spec`` (its ``at_s`` counts from the fleet start) on ``index``
        (default: the trailing number of ``spec.target``)."""
        i = spec.vehicle_index if index is None else index
        self.vehicle_at(i)
        if spec.kind not in VEHICLE_KINDS:
            raise FaultError(f"a SITL vehicle cannot inject {spec.kind.value!r} (fault {spec})")
        with self._lock:
            self._faults.add(replace(spec, target=str(i)))

    def wake(self) -> None:
        """Make the loop tick now (after a ``VirtualClock`` advance, say)."""
        with contextlib.suppress(OSError):
            self._wake_w.send(b"x")

    def step(self, seconds: float, *, timeout_s: float = 10.0) -> None:
        """Advance a ``VirtualClock`` by ``seconds`` and wait until the loop has simulated it.

        Lock-step driving for tests: every simulated instant is stepped and streamed,
        however busy the machine is.
        """
        advance = getattr(self.clock, "advance", None)
        if advance is None:
            raise SitlError("step() needs a clock with advance(), e.g. missions.clock.VirtualClock")
        target = self.ticks + 2  # a tick already running may have read the old time
        advance(seconds)
        self.wake()
        end = time.monotonic() + timeout_s
        while self.ticks < target:
            if self.error is not None or time.monotonic() > end:
                raise SitlError(
                    f"the loop did not tick within {timeout_s} s (error: {self.error!r})"
                )
            time.sleep(0.0005)
            self.wake()

    def wait_until(
        self, predicate: Callable[[], bool], *, timeout_s: float, poll_s: float = 0.02
    ) -> bool:
        """Poll ``predicate`` (wall time) until true or ``timeout_s`` passes; returns whether it held."""
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            if predicate():
                return True
            time.sleep(poll_s)
        return predicate()

    def rtl(self, index: int) -> None:
        """Switch vehicle ``index`` to RTL now: the base station's command over its own
        telemetry link (its companion sees a mode change it did not command)."""
        sv = self.vehicle_at(index)
        with self._lock:
            sv.vehicle.set_mode(RTL, self.clock.monotonic())
        self.wake()

    def vehicle_at(self, index: int) -> SitlVehicle:
        """Vehicle ``index``; :class:`FaultError` names the valid range."""
        if not (0 <= index < len(self.vehicles)):
            raise FaultError(
                f"no vehicle {index}: this fleet has {len(self.vehicles)} (0..{len(self.vehicles) - 1})"
            )
        return self.vehicles[index]

    # ------------------------------------------------------------------ loop
    def _run(self) -> None:
        cpu0 = time.thread_time()
        next_step = time.monotonic() + self.tick_s  # first tick after a client may connect
        try:
            while not self._stop.is_set():
                events = self._sel.select(timeout=max(0.0, next_step - time.monotonic()))
                with self._lock:
                    now = self.clock.monotonic()
                    for key, mask in events:
                        self._dispatch(key, mask, now)
                    t_wall = time.monotonic()
                    woken = any(k.data[0] == "wake" for k, _ in events)  # wake(): tick now
                    if t_wall < next_step and not woken:
                        # Input between ticks: answer it now, step the fleet on the tick. Stepping
                        # every vehicle on each packet stepped 48 vehicles ~2x as often as ticks.
                        for sv in {
                            id(k.data[1]): k.data[1] for k, _ in events if k.data[1]
                        }.values():
                            self._flush(sv, now)
                        continue
                    self._faults.run_due()
                    for sv in self.vehicles:
                        self._deliver_delayed_in(sv, now)
                        sv.vehicle.update(now)
                        self._flush(sv, now)
                    self.ticks += 1
                    self.loop_cpu_s = time.thread_time() - cpu0
                self.max_tick_s = max(self.max_tick_s, t_wall - next_step)
                next_step = max(next_step + self.tick_s, t_wall)
        except BaseException as exc:  # surfaced to tests and the CLI rather than lost
            self.error = exc
            raise

    # The scheduler's actions (called with the lock held: from the loop, inject or run_due).
    def _apply(self, target: str, spec: FaultSpec) -> None:
        self.vehicles[int(target)].vehicle.apply_fault(
            spec.kind, dict(spec.params), self.clock.monotonic()
        )

    def _clear_spec(self, target: str, spec: FaultSpec) -> None:
        self.vehicles[int(target)].vehicle.clear_fault(spec.kind)

    def _dispatch(self, key: selectors.SelectorKey, mask: int, now: float) -> None:
        what, sv = key.data
        if what == "listen":
            self._accept(sv)
        elif what == "tcp":
            if mask & selectors.EVENT_READ:
                self._read_tcp(sv, now)
            if mask & selectors.EVENT_WRITE and sv.client is not None:
                self._write_tcp(sv, sv.client)
        elif what == "udp":
            self._read_udp(sv, now)
        elif what == "control_listen" and self._control is not None:
            self._control.accept()
        elif what == "control" and self._control is not None:
            self._control.read(key.fileobj)  # type: ignore[arg-type]
        elif what == "wake":
            with contextlib.suppress(OSError):
                self._wake_r.recv(4096)

    def _accept(self, sv: SitlVehicle) -> None:
        try:
            s, _ = sv.listener.accept()
        except OSError:
            return
        s.setblocking(False)
        s.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        sv.client = TcpChannel(s, sv.vehicle.cfg.signing_key, sv.vehicle.signing_streams)
        sv.vehicle.client_connected = True
        self._sel.unregister(sv.listener)  # one client at a time; others wait in the backlog
        self._sel.register(s, selectors.EVENT_READ, ("tcp", sv))

    def _drop_client(self, sv: SitlVehicle) -> None:
        c = sv.client
        if c is None:
            return
        with contextlib.suppress(Exception):
            self._sel.unregister(c.sock)
        with contextlib.suppress(OSError):
            c.sock.close()
        sv.client = None
        sv.vehicle.client_connected = False
        sv.vehicle.missions.forget_channel(c)
        sv.vehicle._param_queue = [(ch, i) for ch, i in sv.vehicle._param_queue if ch is not c]
        self._sel.register(sv.listener, selectors.EVENT_READ, ("listen", sv))

    def _read_tcp(self, sv: SitlVehicle, now: float) -> None:
        c = sv.client
        if c is None:
            return
        try:
            data = c.sock.recv(65536)
        except (BlockingIOError, InterruptedError):
            return
        except OSError:
            data = b""
        if not data:
            self._drop_client(sv)
            return
        self._incoming(sv, c, data, now)

    def _read_udp(self, sv: SitlVehicle, now: float) -> None:
        u = sv.udp
        if u is None:
            return
        for _ in range(64):
            try:
                data, _addr = u.sock.recvfrom(65536)
            except (BlockingIOError, InterruptedError):
                return
            except OSError:
                return  # e.g. ICMP port unreachable from a closed peer
            self._incoming(sv, u, data, now)

    def _incoming(self, sv: SitlVehicle, chan: Channel, data: bytes, now: float) -> None:
        v = sv.vehicle
        before = chan.rejected
        msgs = chan.parse(data)
        v.signing_rejected += chan.rejected - before
        if v.killed or not v.link_up:
            return
        for m in msgs:
            if v.loss_pct > 0 and sv.rng.random() * 100.0 < v.loss_pct:
                continue
            if v.latency_ms > 0:
                sv.delayed_in.append((now + v.latency_ms / 1000.0, chan, m))
            else:
                v.handle(m, chan, now)

    def _deliver_delayed_in(self, sv: SitlVehicle, now: float) -> None:
        q = sv.delayed_in
        while q and q[0][0] <= now:
            _, chan, m = q.popleft()
            if chan is sv.client or chan is sv.udp:
                sv.vehicle.handle(m, chan, now)

    def _flush(self, sv: SitlVehicle, now: float) -> None:
        v = sv.vehicle
        out = v.outbox
        if not out and not sv.delayed_out:
            return
        v.outbox = []
        if v.killed or not v.link_up:
            self.frames_dropped += len(out)
            sv.delayed_out.clear()
            return
        ready: list[tuple[Any, bytes]] = []
        loss = v.loss_pct
        lat = v.latency_ms / 1000.0
        for chan, buf in out:
            if loss > 0 and sv.rng.random() * 100.0 < loss:
                self.frames_dropped += 1
                continue
            if lat > 0:
                sv.delayed_out.append((now + lat, chan, buf))
            else:
                ready.append((chan, buf))
        q = sv.delayed_out
        while q and q[0][0] <= now:
            _, chan, buf = q.popleft()
            ready.append((chan, buf))
        if not ready:
            return
        chans: list[Channel] = [c for c in (sv.client, sv.udp) if c is not None]
        for c in chans:
            c.pending = [buf for ch, buf in ready if ch is None or ch is c]
        for c in chans:
            if not c.pending:
                continue
            data = b"".join(c.pending)
            self.frames_sent += len(c.pending)
            self.bytes_sent += len(data)
            c.pending = []
            if isinstance(c, TcpChannel):
                if len(c.outbuf) > MAX_TCP_BACKLOG_BYTES:
                    self.frames_dropped += 1
                    continue
                c.outbuf += data
                self._write_tcp(sv, c)
            elif isinstance(c, UdpChannel):
                with contextlib.suppress(OSError):
                    c.sock.sendto(data, c.dest) if len(data) < 60000 else self._udp_split(c, ready)

    def _udp_split(self, c: UdpChannel, ready: list[tuple[Any, bytes]]) -> None:
        for ch, buf in ready:
            if ch is None or ch is c:
                with contextlib.suppress(OSError):
                    c.sock.sendto(buf, c.dest)

    def _write_tcp(self, sv: SitlVehicle, c: TcpChannel) -> None:
        if c.outbuf:
            try:
                n = c.sock.send(c.outbuf)
                del c.outbuf[:n]
            except (BlockingIOError, InterruptedError):
                pass
            except OSError:
                self._drop_client(sv)
                return
        want = bool(c.outbuf)
        if want != c.want_write:
            c.want_write = want
            ev = selectors.EVENT_READ | (selectors.EVENT_WRITE if want else 0)
            self._sel.modify(c.sock, ev, ("tcp", sv))

    # ------------------------------------------------------------------ control channel
    def control_request(self, line: str) -> dict[str, Any]:
        """Answer one control-channel request (see :func:`sitl.vehicle.control.answer`)."""
        return answer(self, line)


__all__ = ["SitlFleet", "SitlVehicle"]
