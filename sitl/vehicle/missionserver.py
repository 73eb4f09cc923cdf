"""The vehicle side of the MAVLink mission protocol for MISSION, FENCE and RALLY.

It answers the way ArduCopter V4.8 does (held to recorded traces by
``tests/sitl/test_sitl_conformance.py``):

- ``MISSION_COUNT`` is answered with ``MISSION_REQUEST`` (not ``_INT``); items
  are taken as ``MISSION_ITEM_INT`` or ``MISSION_ITEM``;
- an item out of order (a duplicate too) gets ``MISSION_ACK`` INVALID_SEQUENCE and
  the upload goes on; one from another system gets DENIED;
- a request is repeated after 1 s without the item, and a stalled upload is
  cancelled after 8 s (``MISSION_ACK`` OPERATION_CANCELLED), as ArduPilot's
  ``MissionItemProtocol`` does;
- the upload ends with ``MISSION_ACK`` ACCEPTED and, for a mission,
  ``STATUSTEXT`` "Flight plan received";
- item 0 of a mission is home: whatever is uploaded there is replaced, and it
  reads back as home (0, 0, 0 before home is set);
- downloads give frames without the ``_INT`` suffix (stored as ArduPilot does).

Unknown commands are refused with ``MAV_MISSION_UNSUPPORTED``, and each item keeps only
the fields ArduPilot stores for its command (:mod:`missions.mavlink.stored_fields`).

One deliberate difference: a rejected upload leaves the previous plan intact
(ArduPilot overwrites items as they arrive).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from typing import Any

from missions.items import GLOBAL_FRAMES, INT_TO_PLAIN_FRAME, MissionItem, MissionType
from missions.mavlink.mission_protocol import item_from_msg
from missions.mavlink.stored_fields import ARDUPILOT, INT

# MAV_MISSION_RESULT
ACCEPTED = 0
ERROR = 1
UNSUPPORTED_FRAME = 2
UNSUPPORTED = 3
NO_SPACE = 4
INVALID_PARAM5_X = 10
INVALID_PARAM6_Y = 11
INVALID_SEQUENCE = 13
DENIED = 14
OPERATION_CANCELLED = 15

KNOWN_FRAMES = frozenset(
    {0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12, 13, 14, 15, 16, 17, 18, 19, 20, 21}
)
FENCE_COMMANDS = frozenset({5000, 5001, 5002, 5003, 5004})
RALLY_COMMANDS = frozenset({5100})
# The commands ArduCopter's mission storage takes (AP_Mission::mavlink_int_to_mission_cmd);
# any other is refused with MAV_MISSION_UNSUPPORTED, as the real one does (31337, say).
MISSION_COMMANDS = frozenset(
    {16, 17, 18, 19, 20, 21, 22, 30, 31, 82, 83, 84, 85, 92, 93, 94, 112, 113, 114, 115}
    | {159, 176, 177, 178, 179, 180, 181, 182, 183, 184, 185, 189, 191, 193, 195, 196, 197}
    | {200, 201, 202, 203, 204, 205, 206, 207, 208, 210, 211, 212, 213, 214, 215, 216, 217}
    | {218, 220, 222, 223, 2000, 2001, 2800, 3000, 4501, 42006, 42600, 42702, 42703}
    | set(range(31000, 31015))
)

REREQUEST_S = 1.0
UPLOAD_TIMEOUT_S = 8.0


@dataclass
class _Upload:
    count: int
    items: list[MissionItem]
    sender: tuple[int, int]
    channel: Any
    last_receive_t: float
    last_request_t: float


@dataclass
class MissionStore:
    """Stored plans by type, plus what the protocol engine needs to talk."""

    capacity: dict[MissionType, int]
    plans: dict[MissionType, list[MissionItem]] = field(
        default_factory=lambda: {t: [] for t in MissionType}
    )
    uploads: dict[MissionType, _Upload] = field(default_factory=dict)


class MissionServer:
    """Mission protocol engine of one vehicle.

    ``send(msg, channel)`` sends a pymavlink message; ``statustext(text, severity)``
    sends a STATUSTEXT; ``home()`` returns home as ``(lat_e7, lon_e7, alt_amsl_m)``
    or ``None``; ``on_change(mission_type)`` is told when a plan was replaced or cleared.
    """

    def __init__(
        self,
        *,
        mav: Any,
        capacity: dict[MissionType, int],
        send: Callable[[Any, Any], None],
        statustext: Callable[[str, int], None],
        home: Callable[[], tuple[int, int, float] | None],
        on_change: Callable[[MissionType], None],
    ) -> None:
        self.mav = mav
        self.store = MissionStore(capacity=dict(capacity))
        self._send = send
        self._statustext = statustext
        self._home = home
        self._on_change = on_change

    # --- queries -------------------------------------------------------------
    def plan(self, mission_type: MissionType = MissionType.MISSION) -> list[MissionItem]:
        return self.store.plans[mission_type]

    def item(self, mission_type: MissionType, seq: int) -> MissionItem:
        """Item ``seq`` as stored; a mission's item 0 is home."""
        it = self.store.plans[mission_type][seq]
        if mission_type is MissionType.MISSION and seq == 0:
            h = self._home()
            lat, lon, alt = h if h is not None else (0, 0, 0.0)
            it = MissionItem(seq=0, command=16, frame=0, x=lat, y=lon, z=alt)
        return it

    # --- protocol ------------------------------------------------------------
    def _ack(self, sender: tuple[int, int], chan: Any, mtype: int, result: int) -> None:
        self._send(self.mav.mission_ack_encode(sender[0], sender[1], result, mtype), chan)

    def _request(self, up: _Upload, mtype: int, now: float) -> None:
        seq = len(up.items)
        up.last_request_t = now
        self._send(
            self.mav.mission_request_encode(up.sender[0], up.sender[1], seq, mtype), up.channel
        )

    def handle_count(self, msg: Any, chan: Any, now: float) -> None:
        mtype = _mtype(msg)
        sender = (msg.get_srcSystem(), msg.get_srcComponent())
        if mtype is None:
            self._ack(sender, chan, getattr(msg, "mission_type", 0), UNSUPPORTED)
            return
        count = int(msg.count)
        cap = self.store.capacity[mtype]
        if count > cap:
            self._ack(sender, chan, mtype, NO_SPACE)
            self._statustext(f"Only {cap} items are supported", 4)
            return
        self.store.uploads.pop(mtype, None)
        if count == 0:
            self._replace(mtype, [])
            self._ack(sender, chan, mtype, ACCEPTED)
            return
        up = _Upload(
            count=count,
            items=[],
            sender=sender,
            channel=chan,
            last_receive_t=now,
            last_request_t=now,
        )
        self.store.uploads[mtype] = up
        self._request(up, mtype, now)

    def handle_item(self, msg: Any, chan: Any, now: float) -> None:
        mtype = _mtype(msg)
        sender = (msg.get_srcSystem(), msg.get_srcComponent())
        up = self.store.uploads.get(mtype) if mtype is not None else None
        if up is None or mtype is None:
            # not uploading: ArduPilot answers with an error ack
            self._ack(sender, chan, getattr(msg, "mission_type", 0), ERROR)
            return
        seq = int(msg.seq)
        if seq != len(up.items):
            # as ArduPilot, even for a duplicate sent after a repeated request
            self._ack(sender, chan, mtype, INVALID_SEQUENCE)
            return
        if sender != up.sender:
            self._ack(sender, chan, mtype, DENIED)
            return
        item, err = _to_item(msg, mtype)
        if err != ACCEPTED or item is None:
            self.store.uploads.pop(mtype, None)
            self._ack(sender, chan, mtype, err)
            return
        up.items.append(item)
        up.last_receive_t = now
        if len(up.items) < up.count:
            self._request(up, mtype, now)
            return
        del self.store.uploads[mtype]
        self._replace(mtype, up.items)
        self._ack(sender, chan, mtype, ACCEPTED)
        if mtype is MissionType.MISSION:
            self._statustext("Flight plan received", 6)

    def handle_request_list(self, msg: Any, chan: Any) -> None:
        mtype = _mtype(msg)
        sender = (msg.get_srcSystem(), msg.get_srcComponent())
        if mtype is None:
            self._ack(sender, chan, getattr(msg, "mission_type", 0), UNSUPPORTED)
            return
        n = len(self.store.plans[mtype])
        self._send(self.mav.mission_count_encode(sender[0], sender[1], n, mtype), chan)

    def handle_request(self, msg: Any, chan: Any, *, as_int: bool) -> None:
        mtype = _mtype(msg)
        sender = (msg.get_srcSystem(), msg.get_srcComponent())
        if mtype is None:
            self._ack(sender, chan, getattr(msg, "mission_type", 0), UNSUPPORTED)
            return
        seq = int(msg.seq)
        if not (0 <= seq < len(self.store.plans[mtype])):
            self._ack(sender, chan, mtype, INVALID_SEQUENCE)
            return
        it = self.item(mtype, seq)
        frame = INT_TO_PLAIN_FRAME.get(it.frame, it.frame)
        # MISSION_ITEM_INT carries 1e-7 degree integers; MISSION_ITEM degrees as floats.
        encode: Any
        x: float
        y: float
        if as_int:
            encode, x, y = self.mav.mission_item_int_encode, it.x, it.y
        else:
            glob = it.frame in GLOBAL_FRAMES
            encode = self.mav.mission_item_encode
            x = it.x / 1e7 if glob else float(it.x)
            y = it.y / 1e7 if glob else float(it.y)
        m = encode(
            sender[0],
            sender[1],
            seq,
            frame,
            it.command,
            it.current,
            it.autocontinue,
            it.param1,
            it.param2,
            it.param3,
            it.param4,
            x,
            y,
            it.z,
            mtype,
        )
        self._send(m, chan)

    def handle_clear_all(self, msg: Any, chan: Any) -> None:
        raw = int(getattr(msg, "mission_type", 0))
        sender = (msg.get_srcSystem(), msg.get_srcComponent())
        types = list(MissionType) if raw == 255 else [t for t in MissionType if t == raw]
        if not types:
            self._ack(sender, chan, raw, UNSUPPORTED)
            return
        for t in types:
            self.store.uploads.pop(t, None)
            self._replace(t, [])
        self._ack(sender, chan, raw, ACCEPTED)

    def update(self, now: float) -> None:
        """Repeat lost requests; cancel stalled uploads."""
        if not self.store.uploads:
            return  # called every tick for every vehicle
        for mtype, up in list(self.store.uploads.items()):
            if now - up.last_receive_t > UPLOAD_TIMEOUT_S:
                del self.store.uploads[mtype]
                self._ack(up.sender, up.channel, mtype, OPERATION_CANCELLED)
            elif now - up.last_request_t > REREQUEST_S:
                self._request(up, mtype, now)

    def forget_channel(self, chan: Any) -> None:
        """A client left: its uploads cannot finish."""
        for mtype, up in list(self.store.uploads.items()):
            if up.channel is chan:
                del self.store.uploads[mtype]

    def _replace(self, mtype: MissionType, items: list[MissionItem]) -> None:
        self.store.plans[mtype] = [it.with_seq(i) for i, it in enumerate(items)]
        self._on_change(mtype)


def _mtype(msg: Any) -> MissionType | None:
    try:
        return MissionType(int(getattr(msg, "mission_type", 0)))
    except ValueError:
        return None


def _to_item(msg: Any, mtype: MissionType) -> tuple[MissionItem | None, int]:
    frame = int(msg.frame)
    cmd = int(msg.command)
    if frame not in KNOWN_FRAMES:
        return None, UNSUPPORTED_FRAME
    if mtype is MissionType.FENCE and cmd not in FENCE_COMMANDS:
        return None, UNSUPPORTED
    if mtype is MissionType.RALLY and cmd not in RALLY_COMMANDS:
        return None, UNSUPPORTED
    if mtype is MissionType.MISSION and cmd not in MISSION_COMMANDS and int(msg.seq) != 0:
        return None, UNSUPPORTED
    item = item_from_msg(msg, mtype)
    if frame in GLOBAL_FRAMES and not (mtype is MissionType.MISSION and item.seq == 0):
        if not -900_000_000 <= item.x <= 900_000_000:
            return None, INVALID_PARAM5_X
        if not -1_800_000_000 <= item.y <= 1_800_000_000:
            return None, INVALID_PARAM6_Y
    return as_stored(item), ACCEPTED


def as_stored(it: MissionItem) -> MissionItem:
    """Keep only the fields ArduPilot stores for this command (``stored_fields.ARDUPILOT``):
    an unused param reads back 0, an integer one truncated, a command without a position
    reads back in frame 0 at 0, 0, 0, a rally altitude in whole metres."""
    keeps = ARDUPILOT.get(it.command)
    if keeps is None:
        return it
    p = []
    for rule, v in zip(keeps.params, (it.param1, it.param2, it.param3, it.param4), strict=True):
        if rule is None or (rule == INT and not math.isfinite(v)):
            p.append(0.0)
        elif rule == INT:
            p.append(float(math.trunc(v)))
        else:
            p.append(v)
    if keeps.location:
        frame, x, y = it.frame, it.x, it.y
        z = float(math.trunc(it.z)) if it.mission_type is MissionType.RALLY else it.z
    else:
        frame, x, y, z = 0, 0, 0, 0.0
    return replace(
        it, param1=p[0], param2=p[1], param3=p[2], param4=p[3], frame=frame, x=x, y=y, z=z
    )
