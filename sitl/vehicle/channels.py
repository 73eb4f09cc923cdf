"""The ways into a SITL vehicle: its TCP client or its UDP output, each with its own MAVLink parser.

A channel parses what arrives (signed or not, replay-protected across connections) and
holds what waits to be sent; :class:`~sitl.vehicle.vehicle_host.SitlFleet`'s loop moves
the bytes.
"""

from __future__ import annotations

import socket
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from missions.mavlink.signing import signing_timestamp

# Frames a signing vehicle accepts unsigned, as ArduPilot (a radio's own RADIO_STATUS).
UNSIGNED_OK = frozenset({mavlink2.MAVLINK_MSG_ID_RADIO_STATUS})
MAX_TCP_BACKLOG_BYTES = 512 * 1024  # a stalled client gets drops, like a full UART buffer


class Channel:
    """One way in and out of a vehicle: its TCP client or its UDP output."""

    kind = "?"

    def __init__(
        self,
        signing_key: bytes | None = None,
        streams: dict[tuple[int, int, int], int] | None = None,
    ) -> None:
        self.parser = mavlink2.MAVLink(None)
        self.parser.robust_parsing = True
        self.pending: list[bytes] = []
        self.rejected = 0
        self.signed = signing_key is not None
        if signing_key is not None:
            self.parser.signing.secret_key = signing_key
            self.parser.signing.timestamp = signing_timestamp()
            self.parser.signing.allow_unsigned_callback = lambda _mav, msgid: msgid in UNSIGNED_OK
            if streams is not None:
                # The vehicle's last timestamp per (link id, system, component), shared by all
                # its channels and kept across connections: a frame captured on one connection
                # and replayed on the next is as old as it was (MAVLink 2 signing, replay).
                self.parser.signing.stream_timestamps = streams

    def parse(self, data: bytes) -> list[Any]:
        """The good messages in ``data``; signature failures are counted in ``rejected``."""
        if self.signed:
            # "now" for a new stream's one-minute window follows the wall clock
            sg = self.parser.signing
            sg.timestamp = max(sg.timestamp, signing_timestamp())
        try:
            msgs = self.parser.parse_buffer(data)
        except Exception:  # pymavlink raises on some corrupt frames even when robust
            return []
        if not msgs:
            return []
        out = []
        for m in msgs:
            if m.get_type() != "BAD_DATA":
                out.append(m)
            elif "signature" in str(getattr(m, "reason", "")):
                self.rejected += 1
        return out


class TcpChannel(Channel):
    """A vehicle's TCP client (one at a time, as on ArduPilot's serial 0)."""

    kind = "tcp"

    def __init__(
        self,
        sock: socket.socket,
        signing_key: bytes | None = None,
        streams: dict[tuple[int, int, int], int] | None = None,
    ) -> None:
        super().__init__(signing_key, streams)
        self.sock = sock
        self.outbuf = bytearray()
        self.want_write = False


class UdpChannel(Channel):
    """A vehicle's UDP output (``udp_out``), which also takes replies."""

    kind = "udp"

    def __init__(
        self,
        sock: socket.socket,
        dest: tuple[str, int],
        signing_key: bytes | None = None,
        streams: dict[tuple[int, int, int], int] | None = None,
    ) -> None:
        super().__init__(signing_key, streams)
        self.sock = sock
        self.dest = dest
