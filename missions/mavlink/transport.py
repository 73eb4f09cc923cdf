"""The ``Transport`` seam: a MAVLink byte stream, wherever its bytes come from.

URLs follow pymavlink's ``mavutil`` spelling, so anything MAVProxy accepts
works here too:

- ``tcp:HOST:PORT``: connect to a TCP server (ArduPilot SITL serves 5760 + 10·i);
- ``udpin:HOST:PORT`` (or ``udp:``): listen, answer whoever talked last;
- ``udpout:HOST:PORT``: send to a fixed address, read the replies;
- ``serial:DEVICE:BAUD``, ``DEVICE:BAUD`` or ``/dev/tty...``: a serial port (pyserial);
- an in-memory pair for tests (:func:`memory_pair`), optionally lossy (:class:`LossyTransport`).

``write`` is synchronous and never blocks (it queues), so a protocol engine
can answer a request from inside the reader without a context switch.
``read`` returns at least one byte, or ``b""`` once the stream is closed.
``pending()`` (optional) counts bytes or packets received but not yet read.
"""

from __future__ import annotations

import asyncio
import contextlib
import random
import socket
import threading
from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import serial

from missions.mavlink.errors import LinkUrlError

DEFAULT_BAUD = 57600


@runtime_checkable
class Transport(Protocol):
    """A bidirectional MAVLink byte stream."""

    url: str

    async def open(self) -> None:
        """Connect or bind; raise ``OSError`` if that is impossible."""
        ...

    async def read(self) -> bytes:
        """Wait for bytes; ``b""`` means the stream is closed for good."""
        ...

    def write(self, data: bytes) -> None:
        """Queue ``data`` for sending; never blocks."""
        ...

    async def close(self) -> None: ...


@dataclass(frozen=True)
class Endpoint:
    """A parsed connection URL."""

    kind: str  # "tcp" | "udpin" | "udpout" | "serial"
    host: str = ""
    port: int = 0
    device: str = ""
    baud: int = DEFAULT_BAUD


def parse_url(url: str) -> Endpoint:
    """Parse a ``mavutil``-style URL.

    >>> parse_url("tcp:127.0.0.1:5760")
    Endpoint(kind='tcp', host='127.0.0.1', port=5760, device='', baud=57600)
    >>> parse_url("/dev/ttyACM0:115200").baud
    115200
    """
    u = url.strip()
    for scheme in ("tcp", "udpin", "udpout", "udp"):
        if u.startswith(scheme + ":"):
            rest = u[len(scheme) + 1 :]
            host, sep, port_s = rest.rpartition(":")
            if not sep or not port_s.isdigit() or not (0 < int(port_s) < 65536):
                raise LinkUrlError(f"{url!r}: expected {scheme}:HOST:PORT with a port 1..65535")
            kind = "udpin" if scheme == "udp" else scheme
            return Endpoint(kind=kind, host=host or "0.0.0.0", port=int(port_s))
    explicit = u.startswith("serial:")
    if explicit:
        u = u[len("serial:") :]
    # serial:/any/absolute/path (a udev symlink, a pty link) as well as bare /dev/... and COMn.
    if u.startswith("/dev/") or u.upper().startswith("COM") or (explicit and u.startswith("/")):
        dev, sep, baud_s = u.rpartition(":")
        if sep and baud_s.isdigit():
            return Endpoint(kind="serial", device=dev, baud=int(baud_s))
        return Endpoint(kind="serial", device=u)
    raise LinkUrlError(
        f"{url!r}: not a MAVLink URL; use tcp:HOST:PORT, udpin:HOST:PORT, udpout:HOST:PORT "
        "or serial:DEVICE:BAUD"
    )


def open_transport(url: str) -> Transport:
    """A transport for ``url`` (not yet opened)."""
    ep = parse_url(url)
    if ep.kind == "tcp":
        return TcpTransport(url, ep.host, ep.port)
    if ep.kind in ("udpin", "udpout"):
        return UdpTransport(url, ep.host, ep.port, listen=ep.kind == "udpin")
    return SerialTransport(url, ep.device, ep.baud)


class TcpTransport:
    """A TCP client (the way MAVProxy and QGC reach ArduPilot SITL)."""

    def __init__(self, url: str, host: str, port: int) -> None:
        self.url = url
        self._host, self._port = host, port
        self._reader: asyncio.StreamReader | None = None
        self._writer: asyncio.StreamWriter | None = None

    async def open(self) -> None:
        self._reader, self._writer = await asyncio.open_connection(self._host, self._port)
        sock = self._writer.get_extra_info("socket")
        if sock is not None:
            # Small request/answer packets: Nagle would add tens of ms per mission item.
            sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)

    async def read(self) -> bytes:
        if self._reader is None:
            return b""
        try:
            return await self._reader.read(65536)
        except (ConnectionError, OSError):
            return b""

    def write(self, data: bytes) -> None:
        if self._writer is not None and not self._writer.is_closing():
            self._writer.write(data)

    def pending(self) -> int:
        """Bytes received but not read yet (a busy reader is not a silent vehicle)."""
        buf = getattr(self._reader, "_buffer", None)
        return len(buf) if buf is not None else 0

    async def close(self) -> None:
        if self._writer is not None:
            self._writer.close()
            # close() flushes first; a peer that stopped reading would make that wait forever.
            with contextlib.suppress(ConnectionError, OSError, TimeoutError):
                await asyncio.wait_for(self._writer.wait_closed(), 1.0)
            self._writer.transport.abort()
            self._writer = None


class _UdpProtocol(asyncio.DatagramProtocol):
    def __init__(self, owner: UdpTransport) -> None:
        self._owner = owner

    def datagram_received(self, data: bytes, addr: tuple[str, int]) -> None:
        self._owner._received(data, addr)


class UdpTransport:
    """UDP in (listen, reply to the last sender) or out (fixed peer)."""

    def __init__(self, url: str, host: str, port: int, *, listen: bool) -> None:
        self.url = url
        self._host, self._port, self._listen = host, port, listen
        self._dg: asyncio.DatagramTransport | None = None
        self._peer: tuple[str, int] | None = None if listen else (host, port)
        self._q: asyncio.Queue[bytes] = asyncio.Queue()

    async def open(self) -> None:
        loop = asyncio.get_running_loop()
        if self._listen:
            dg, _ = await loop.create_datagram_endpoint(
                lambda: _UdpProtocol(self), local_addr=(self._host, self._port)
            )
        else:
            dg, _ = await loop.create_datagram_endpoint(
                lambda: _UdpProtocol(self), remote_addr=(self._host, self._port)
            )
        self._dg = dg

    @property
    def local_port(self) -> int:
        if self._dg is None:
            return 0
        return int(self._dg.get_extra_info("sockname")[1])

    def _received(self, data: bytes, addr: tuple[str, int]) -> None:
        if self._listen:
            self._peer = addr
        self._q.put_nowait(data)

    async def read(self) -> bytes:
        if self._dg is None:
            return b""
        return await self._q.get()

    def pending(self) -> int:
        return self._q.qsize()

    def write(self, data: bytes) -> None:
        if self._dg is None or self._peer is None:
            return  # udpin before anyone spoke: nobody to answer yet
        if self._listen:
            self._dg.sendto(data, self._peer)
        else:
            self._dg.sendto(data)

    async def close(self) -> None:
        if self._dg is not None:
            self._dg.close()
            self._dg = None
            self._q.put_nowait(b"")


class SerialTransport:
    """A serial port via pyserial; a thread does the blocking reads."""

    def __init__(self, url: str, device: str, baud: int) -> None:
        self.url = url
        self._device, self._baud = device, baud
        self._port: object | None = None
        self._q: asyncio.Queue[bytes] = asyncio.Queue()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    async def open(self) -> None:

        self._port = serial.Serial(self._device, self._baud, timeout=0.1, write_timeout=0)
        loop = asyncio.get_running_loop()

        def pump() -> None:
            port = self._port
            while not self._stop.is_set() and port is not None:
                try:
                    data = port.read(4096)  # type: ignore[attr-defined]
                except OSError:
                    break
                if data:
                    loop.call_soon_threadsafe(self._q.put_nowait, bytes(data))
            loop.call_soon_threadsafe(self._q.put_nowait, b"")

        self._thread = threading.Thread(target=pump, name=f"serial {self._device}", daemon=True)
        self._thread.start()

    async def read(self) -> bytes:
        return await self._q.get()

    def pending(self) -> int:
        return self._q.qsize()

    def write(self, data: bytes) -> None:
        if self._port is not None:
            with contextlib.suppress(OSError):
                self._port.write(data)  # type: ignore[attr-defined]

    async def close(self) -> None:
        self._stop.set()
        if self._thread is not None:
            await asyncio.to_thread(self._thread.join, 1.0)
        if self._port is not None:
            self._port.close()  # type: ignore[attr-defined]
            self._port = None


class MemoryTransport:
    """One end of an in-memory byte pipe (see :func:`memory_pair`)."""

    def __init__(self, url: str) -> None:
        self.url = url
        self._inbox: asyncio.Queue[bytes] = asyncio.Queue()
        self.peer: MemoryTransport | None = None
        self._closed = False

    async def open(self) -> None:
        return None

    async def read(self) -> bytes:
        if self._closed and self._inbox.empty():
            return b""
        return await self._inbox.get()

    def write(self, data: bytes) -> None:
        if self.peer is not None and not self._closed and not self.peer._closed:
            self.peer._inbox.put_nowait(bytes(data))

    def pending(self) -> int:
        return self._inbox.qsize()

    async def close(self) -> None:
        self._closed = True
        self._inbox.put_nowait(b"")


def memory_pair(name: str = "memory") -> tuple[MemoryTransport, MemoryTransport]:
    """Two connected in-memory ends: what one writes, the other reads."""
    a, b = MemoryTransport(f"{name}:a"), MemoryTransport(f"{name}:b")
    a.peer, b.peer = b, a
    return a, b


class LossyTransport:
    """Drops a share of the writes of ``inner`` (each write is one MAVLink packet)."""

    def __init__(self, inner: Transport, *, loss_pct: float, seed: int = 0) -> None:
        if not 0.0 <= loss_pct < 100.0:
            raise ValueError(f"loss_pct must be in [0, 100), got {loss_pct}")
        self.inner = inner
        self.url = inner.url
        self.loss_pct = loss_pct
        self._rng = random.Random(seed)
        self.dropped = 0
        self.sent = 0

    async def open(self) -> None:
        await self.inner.open()

    async def read(self) -> bytes:
        return await self.inner.read()

    def pending(self) -> int:
        fn = getattr(self.inner, "pending", None)
        return int(fn()) if fn is not None else 0

    def write(self, data: bytes) -> None:
        if self._rng.random() * 100.0 < self.loss_pct:
            self.dropped += 1
            return
        self.sent += 1
        self.inner.write(data)

    async def close(self) -> None:
        await self.inner.close()
