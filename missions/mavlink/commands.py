"""COMMAND_LONG / COMMAND_INT with COMMAND_ACK handling and retries.

Policy (:class:`CommandPolicy`, clock seconds): send, wait ``ack_timeout_s``
for a ``COMMAND_ACK`` of that command; on silence resend with the
``confirmation`` field incremented (as the MAVLink command protocol asks,
so the vehicle can tell a retry from a new command), at most
``max_attempts`` sends, then :class:`CommandTimeout`. ``IN_PROGRESS`` acks
extend the wait up to ``in_progress_timeout_s``. Any result but ACCEPTED
raises :class:`CommandDenied` with the vehicle's STATUSTEXT that explains it
(ArduPilot sends "Arm: Need Position Estimate" right after the ack).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

from missions.mavlink.errors import CommandDenied, CommandTimeout, enum_name
from missions.mavlink.link import MavLink

MAV_RESULT_ACCEPTED = 0
MAV_RESULT_IN_PROGRESS = 5
MAV_CMD_NAV_RETURN_TO_LAUNCH = 20
MAV_CMD_NAV_LAND = 21
MAV_CMD_NAV_TAKEOFF = 22
MAV_CMD_DO_SET_MODE = 176
MAV_CMD_DO_CHANGE_SPEED = 178
MAV_CMD_DO_REPOSITION = 192
MAV_CMD_MISSION_START = 300
MAV_CMD_COMPONENT_ARM_DISARM = 400


def result_name(result: int) -> str:
    return enum_name("MAV_RESULT", result)


def command_name(command: int) -> str:
    return enum_name("MAV_CMD", command)


@dataclass(frozen=True)
class CommandPolicy:
    ack_timeout_s: float = 1.5
    max_attempts: int = 5
    in_progress_timeout_s: float = 30.0
    statustext_wait_s: float = 0.2
    # How long an accepted command may take to show in the telemetry (armed, mode): one or
    # two HEARTBEATs at 1 Hz of the vehicle's time, longer when it runs behind the clock.
    confirm_timeout_s: float = 5.0


async def send_command(
    link: MavLink,
    command: int,
    params: Sequence[float] = (),
    *,
    policy: CommandPolicy | None = None,
    use_int: bool = False,
    frame: int = 6,
    x: int = 0,
    y: int = 0,
    z: float = 0.0,
) -> Any:
    """Send a command until it is acknowledged; return the ACCEPTED ``COMMAND_ACK``.

    ``use_int`` sends ``COMMAND_INT`` (positions as degE7 ``x``, ``y`` and ``z``
    metres in ``frame``), which has no confirmation field.
    """
    pol = policy or CommandPolicy()
    clock = link.clock
    name = command_name(command)
    t0 = clock.monotonic()
    p = [*list(params), 0.0, 0.0, 0.0, 0.0][:4] if use_int else list(params)
    with (
        link.subscribe({"COMMAND_ACK"}, predicate=lambda m: int(m.command) == command) as acks,
        link.subscribe({"STATUSTEXT"}) as texts,
    ):
        for attempt in range(pol.max_attempts):
            texts.drain()
            if use_int:
                ts, tc = link.target
                link.send(link.mav.command_int_encode(ts, tc, frame, command, 0, 0, *p, x, y, z))
            else:
                link.send_command_long(command, p, confirmation=min(attempt, 255))
            deadline = clock.monotonic() + pol.ack_timeout_s
            while True:
                remaining = deadline - clock.monotonic()
                try:
                    ack = await acks.next(max(remaining, 0.0))
                except TimeoutError:
                    break
                if ack.result == MAV_RESULT_IN_PROGRESS:
                    deadline = clock.monotonic() + pol.in_progress_timeout_s
                    continue
                if ack.result == MAV_RESULT_ACCEPTED:
                    return ack
                text = await _explanation(link, texts, pol.statustext_wait_s)
                raise CommandDenied(name, result_name(int(ack.result)), text)
    raise CommandTimeout(name, pol.max_attempts, clock.monotonic() - t0)


async def _explanation(link: MavLink, texts: Any, wait_s: float) -> str:
    got = [m for m in texts.drain()]
    if not got:
        try:
            got.append(await texts.next(wait_s))
            got.extend(texts.drain())
        except TimeoutError:
            return ""

    def _s(m: Any) -> str:
        t = m.text
        return (t.decode("utf-8", "replace") if isinstance(t, bytes) else str(t)).rstrip("\x00")

    return " / ".join(_s(m) for m in got)
