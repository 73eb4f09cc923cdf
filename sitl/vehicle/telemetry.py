"""When the simulated ArduCopter sends what it streams: HEARTBEAT at 1 Hz, each message
at the interval its ``MAVn_*`` group or ``SET_MESSAGE_INTERVAL`` asked for, and a
parameter list in batches.

The encoders are in :mod:`sitl.vehicle.streams`; this module only schedules them.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, Any

from sitl.vehicle import streams

if TYPE_CHECKING:
    from sitl.vehicle.autopilot import Vehicle

PARAMS_PER_UPDATE = 40
CATCH_UP_MAX = 4  # samples of one stream sent at once after a slow tick, never a burst
TRANSFER_SLOWDOWN = 4.0  # ArduPilot slows streams 4x while it sends parameters or mission items


def set_group_rate(v: Vehicle, group: int, rate_hz: float, now: float) -> None:
    """Stream every message of ``MAV_DATA_STREAM`` ``group`` at ``rate_hz`` (0: stop)."""
    for mid in streams.STREAM_GROUPS.get(group, ()):
        set_interval(v, mid, 1.0 / rate_hz if rate_hz > 0 else 0.0, now)


def set_interval(v: Vehicle, msgid: int, interval_s: float, now: float) -> None:
    """Stream ``msgid`` every ``interval_s`` simulated seconds (0 or less: stop), from ``now``."""
    if interval_s <= 0:
        v._interval.pop(msgid, None)
        v._next_due.pop(msgid, None)
    else:
        v._interval[msgid] = interval_s
        v._next_due[msgid] = now
        v._earliest_due = min(v._earliest_due, now)


def param_value(v: Vehicle, i: int) -> Any:
    """``PARAM_VALUE`` for parameter index ``i``."""
    p = v.param_list[i]
    return v.mav.param_value_encode(p.name.encode(), float(p.value), p.ptype, len(v.param_list), i)


def emit_streams(v: Vehicle, now: float) -> None:
    """Queue every stream sample due at ``now`` and the next batch of queued parameters."""
    if now >= v._hb_next:
        v._hb_next = max(v._hb_next + 1.0, now - 1.0)
        v.send(streams.heartbeat(v, now))
    if now >= v._earliest_due:
        earliest = math.inf
        slow = TRANSFER_SLOWDOWN if (v._param_queue or v.missions.store.uploads) else 1.0
        for mid, iv in v._interval.items():
            iv *= slow
            due = v._next_due[mid]
            if now >= due:
                k = 0
                while now >= due and k < CATCH_UP_MAX:
                    v.send(streams.BUILDERS[mid](v, now))
                    due += iv
                    k += 1
                if now >= due:
                    due = now + iv
                v._next_due[mid] = due
            earliest = min(earliest, due)
        v._earliest_due = earliest
    if v._param_queue:
        batch, v._param_queue = (
            v._param_queue[:PARAMS_PER_UPDATE],
            v._param_queue[PARAMS_PER_UPDATE:],
        )
        for chan, i in batch:
            v.send(param_value(v, i), chan)
