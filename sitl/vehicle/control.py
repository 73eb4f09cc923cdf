"""The SITL fleet's control channel: line-JSON requests that inject faults and read state.

:class:`ControlPort` serves the port on the fleet's selector; :func:`answer` answers one
request; :func:`control_call` is the client (``aeroresq sitl fault``).
"""

from __future__ import annotations

import contextlib
import json
import selectors
import socket
from collections.abc import Callable
from dataclasses import asdict
from typing import TYPE_CHECKING, Any

from missions.errors import AeroResQError
from sitl.fault_spec import FaultError, FaultSpec
from sitl.vehicle.autopilot import VehicleState
from sitl.vehicle.errors import SitlError

if TYPE_CHECKING:
    from sitl.vehicle.vehicle_host import SitlFleet


class ControlPort:
    """The control channel's listener and clients, served on the fleet loop's selector."""

    def __init__(
        self,
        listener: socket.socket,
        sel: selectors.BaseSelector,
        answer: Callable[[str], dict[str, Any]],
    ) -> None:
        self._control_listener = listener
        self._sel = sel
        self._answer = answer
        self._control_clients: dict[socket.socket, bytearray] = {}
        self.port: int = listener.getsockname()[1]
        self._sel.register(listener, selectors.EVENT_READ, ("control_listen", None))

    def sockets(self) -> list[socket.socket]:
        """Every socket of the channel (clients, then the listener), for closing."""
        return [*self._control_clients, self._control_listener]

    def accept(self) -> None:
        """Take a new client."""
        try:
            s, _ = self._control_listener.accept()
        except OSError:
            return
        s.setblocking(False)
        self._control_clients[s] = bytearray()
        self._sel.register(s, selectors.EVENT_READ, ("control", None))

    def read(self, s: socket.socket) -> None:
        """Answer each whole line client ``s`` sent."""
        try:
            data = s.recv(65536)
        except (BlockingIOError, InterruptedError):
            return
        except OSError:
            data = b""
        if not data:
            self.close(s)
            return
        buf = self._control_clients[s]
        buf += data
        while b"\n" in buf:
            line, _, rest = bytes(buf).partition(b"\n")
            buf[:] = rest
            if line.strip():
                reply = self._answer(line.decode("utf-8", "replace"))
                try:
                    s.setblocking(True)
                    s.sendall((json.dumps(reply) + "\n").encode())
                    s.setblocking(False)
                except OSError:
                    self.close(s)
                    return

    def close(self, s: socket.socket) -> None:
        """Drop client ``s``."""
        with contextlib.suppress(Exception):
            self._sel.unregister(s)
        self._control_clients.pop(s, None)
        with contextlib.suppress(OSError):
            s.close()


def answer(fleet: SitlFleet, line: str) -> dict[str, Any]:
    """Answer one control-channel request (a JSON object on one line).

    ``{"op": "inject", "vehicle": 0, "kind": "link", "duration_s": 30}``,
    ``{"op": "clear", "vehicle": 0, "kind": "link"}``,
    ``{"op": "schedule", "spec": "kill:sd0@240"}``,
    ``{"op": "state", "vehicle": 0}`` or ``{"op": "list"}``.
    Replies ``{"ok": true, ...}`` or ``{"ok": false, "error": "..."}``.
    """
    try:
        req = json.loads(line)
        if not isinstance(req, dict):
            raise FaultError("a control request is a JSON object")
        op = req.get("op")
        if op == "inject":
            params = {k: v for k, v in req.items() if k not in ("op", "vehicle", "kind")}
            fleet.inject(int(req["vehicle"]), str(req["kind"]), **params)
            return {"ok": True}
        if op == "clear":
            fleet.clear(int(req["vehicle"]), str(req["kind"]))
            return {"ok": True}
        if op == "schedule":
            spec = FaultSpec.parse(str(req["spec"]))
            idx = req.get("vehicle")
            fleet.schedule(spec, index=None if idx is None else int(idx))
            return {"ok": True}
        if op == "state":
            st = fleet.vehicle_at(int(req["vehicle"])).vehicle.state(fleet.clock.monotonic())
            return {"ok": True, "state": state_dict(st)}
        if op == "list":
            return {
                "ok": True,
                "vehicles": [
                    {"index": sv.index, "sysid": sv.sysid, "url": sv.url} for sv in fleet.vehicles
                ],
            }
        raise FaultError(f"unknown op {op!r}; expected inject, clear, schedule, state or list")
    except (AeroResQError, KeyError, ValueError, TypeError) as exc:
        msg = f"missing field {exc}" if isinstance(exc, KeyError) else str(exc)
        return {"ok": False, "error": msg}


def state_dict(st: VehicleState) -> dict[str, Any]:
    """A vehicle state as JSON-able values."""
    d = asdict(st)
    d["mission_reached"] = list(st.mission_reached)
    d["mission_log"] = [list(x) for x in st.mission_log]
    return d


def control_call(
    address: tuple[str, int], request: dict[str, Any], *, timeout_s: float = 5.0
) -> dict[str, Any]:
    """Send one request to a fleet's control port and return the reply."""
    with socket.create_connection(address, timeout=timeout_s) as s:
        s.sendall((json.dumps(request) + "\n").encode())
        buf = b""
        while b"\n" not in buf:
            chunk = s.recv(65536)
            if not chunk:
                raise SitlError(f"control port {address[0]}:{address[1]} closed without a reply")
            buf += chunk
    reply: dict[str, Any] = json.loads(buf.split(b"\n", 1)[0])
    return reply
