"""One mission-protocol engine for MISSION, FENCE and RALLY.

Upload, download and clear over ``MISSION_ITEM_INT`` only, the way the
MAVLink mission protocol, QGroundControl's ``PlanManager`` and MAVProxy's
``mission_item_protocol`` do it. The engine is loss-tolerant with this
policy (all times on the link's clock; :class:`RetryPolicy`):

**Upload** (the vehicle drives: it requests items, we answer).

1. Send ``MISSION_COUNT``. If no ``MISSION_REQUEST[_INT]`` comes within
   ``ack_timeout_s`` (QGC: 1.5 s), send it again, at most ``max_retries``
   times, then fail with ``NO_RESPONSE`` at seq 0.
2. Answer every request (``MISSION_REQUEST`` as real ArduCopter sends, or
   ``MISSION_REQUEST_INT``) with that item as ``MISSION_ITEM_INT``. A
   repeated request is answered again: the vehicle lost our item.
3. If no new request comes within the item timeout after item k (the
   vehicle's last request), our item or the vehicle's next requests were
   lost. Send items k .. j again in order, where j grows by one item per
   timeout beyond the highest item sent so far (at most ``window`` ahead of
   k), unasked: ArduPilot and PX4 accept any item whose seq is the one they
   expect, so however many requests were lost, the transfer moves on after
   an item timeout rather than after the vehicle's own re-request period
   (1 s on ArduPilot, which at 20 % loss made a 1,000-item upload take
   minutes). A vehicle that already had an item
   ignores it or answers ``MAV_MISSION_INVALID_SEQUENCE``, which is ignored:
   ArduPilot sends it for any out-of-order item without aborting.
4. ``MISSION_ACK`` ACCEPTED after the last item ends the upload (an
   ACCEPTED before that is a stale ack of an earlier transaction and is
   ignored). Any other result fails with
   ``MissionUploadError(result=MAV_MISSION_..., seq)``, but one:
5. A lost final ACCEPTED. Resends go on after the last item was sent; a
   vehicle still receiving answers a duplicate with INVALID_SEQUENCE or not
   at all, while one that is no longer receiving (ArduPilot, our SITL)
   answers ``MAV_MISSION_ERROR``. So ``MAV_MISSION_ERROR`` to a resend made
   after the last item went out means the vehicle finished: the upload
   stands. (A count read back could not tell: the vehicle may still hold an
   earlier mission of the same length.)
6. No progress for ``stall_timeout_s`` fails with ``NO_RESPONSE``, unless
   the last item was sent and the vehicle's count *and* last item read back
   equal ours (a vehicle that answers stray items with silence).

**Download** (we drive). ``MISSION_REQUEST_LIST`` until ``MISSION_COUNT``
(``ack_timeout_s``, ``max_retries``); then ``MISSION_REQUEST_INT`` per item,
re-requested after the item timeout up to ``max_retries`` times per item
(the count resets on progress); then ``MISSION_ACK``.

**Item timeout.** QGC waits a fixed 250 ms for an item. We start there
(``item_timeout_s``) and adapt to the measured round trip like TCP's RTO
(smoothed RTT + 4 × its deviation, RFC 6298), never below
``min_item_timeout_s`` nor above ``item_timeout_s``: a loopback or LAN link
recovers a lost packet in milliseconds, a slow radio keeps the 250 ms.
Only round trips without a resend are sampled (Karn's rule). The estimate
carries over to the next transfer on the same link, where the wait for the
first answer (to MISSION_COUNT or MISSION_REQUEST_LIST) becomes 10 item
timeouts (at least 0.1 s, at most ``ack_timeout_s``).

**Clear**: ``MISSION_CLEAR_ALL`` until a ``MISSION_ACK`` (same retries).

QGC gives up after 5 retries; our default is 10 because the fleet must
get its plans through 20 % packet loss, where 5 (0.36⁶ per item) loses
about one 1,000-item download in ten.

The engine sends raw item lists. ArduPilot's convention (item 0 is home)
and PX4's (no home item) are applied one level up, in :mod:`missions.mavlink.vehicle`.
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace
from typing import Any

from missions.items import GLOBAL_FRAMES, MissionItem, MissionType
from missions.mavlink.errors import (
    MissionDownloadError,
    MissionUploadError,
    MissionVerifyError,
    enum_name,
)
from missions.mavlink.link import MavLink
from missions.mavlink.modes import Autopilot
from missions.mavlink.verify import compare_items

log = logging.getLogger(__name__)

Progress = Callable[[int, int], None]
"""``progress(done, total)`` after each item."""

MAV_MISSION_ACCEPTED = 0
MAV_MISSION_ERROR = 1
MAV_MISSION_INVALID_SEQUENCE = 13
MAV_MISSION_OPERATION_CANCELLED = 15
NO_RESPONSE = "NO_RESPONSE"
NOT_READY_RESULTS = frozenset({"MAV_MISSION_NO_SPACE", "MAV_MISSION_DENIED"})


def mission_result_name(result: int) -> str:
    """``MAV_MISSION_NO_SPACE`` for 4, from pymavlink's enum table."""
    return enum_name("MAV_MISSION_RESULT", result)


@dataclass(frozen=True)
class RetryPolicy:
    """Timeouts (clock seconds) and retry counts of the mission protocol (see module doc)."""

    ack_timeout_s: float = 1.5
    item_timeout_s: float = 0.25
    min_item_timeout_s: float = 0.01
    max_retries: int = 10
    stall_timeout_s: float = 10.0
    adaptive: bool = True
    window: int = 8
    # Upload items sent unasked ahead of the vehicle's latest request (0: answer requests only).
    # The vehicle takes in-order items it has not asked for yet, so a link whose round trip
    # is slow (a base station holding 40 links on a busy host) needs ~n/ahead round trips.
    ahead: int = 0
    # A vehicle that is not ready refuses MISSION_COUNT at seq 0 with NO_SPACE or DENIED
    # (ArduCopter in the first seconds after its first client connects: "Only 0 items are
    # supported"). Ask again every not_ready_retry_s, for at most not_ready_timeout_s.
    not_ready_retry_s: float = 1.0
    not_ready_timeout_s: float = 60.0


class _Rto:
    """Retransmission timeout from measured round trips (RFC 6298 smoothing).

    Starts at ``item_timeout_s`` (QGC's 250 ms) and adapts down to
    ``min_item_timeout_s`` on a fast link, so a lost packet on loopback or a
    LAN costs milliseconds, not a quarter second; it never exceeds the start.
    """

    def __init__(self, policy: RetryPolicy) -> None:
        self._p = policy
        self._srtt: float | None = None
        self._var = 0.0

    def sample(self, rtt_s: float) -> None:
        if self._srtt is None:
            self._srtt, self._var = rtt_s, rtt_s / 2
        else:
            self._var = 0.75 * self._var + 0.25 * abs(self._srtt - rtt_s)
            self._srtt = 0.875 * self._srtt + 0.125 * rtt_s

    @property
    def measured(self) -> bool:
        return self._p.adaptive and self._srtt is not None

    @property
    def timeout_s(self) -> float:
        p = self._p
        if not p.adaptive or self._srtt is None:
            return p.item_timeout_s
        return min(p.item_timeout_s, max(p.min_item_timeout_s, self._srtt + 4 * self._var))


def item_from_msg(m: Any, mission_type: MissionType) -> MissionItem:
    """The :class:`MissionItem` of a ``MISSION_ITEM_INT`` or ``MISSION_ITEM`` message.

    Both ends use it: this engine on what a vehicle sends back, the SITL on what it is sent.
    ``MISSION_ITEM`` (a vehicle that ignored REQUEST_INT) carries degrees as floats: a global
    frame's are turned into 1e-7 degree integers, any other frame's x, y are rounded as they are.
    """
    if m.get_type() == "MISSION_ITEM":
        glob = int(m.frame) in GLOBAL_FRAMES
        k = 1e7 if glob else 1.0
        x, y = round(float(m.x) * k), round(float(m.y) * k)
    else:
        x, y = int(m.x), int(m.y)
    return MissionItem(
        seq=int(m.seq),
        command=int(m.command),
        frame=int(m.frame),
        current=int(m.current),
        autocontinue=int(m.autocontinue),
        param1=float(m.param1),
        param2=float(m.param2),
        param3=float(m.param3),
        param4=float(m.param4),
        x=x,
        y=y,
        z=float(m.z),
        mission_type=mission_type,
    )


class MissionProtocol:
    """Upload, download and clear one vehicle's MISSION, FENCE or RALLY lists."""

    def __init__(self, link: MavLink, *, policy: RetryPolicy | None = None) -> None:
        self.link = link
        self.policy = policy or RetryPolicy()
        self.retries = 0  # resends in the last transfer, for reports and benches
        self.not_ready_waits = 0  # uploads refused as not ready and retried (see upload)
        # Round-trip estimate kept across transfers: the next upload starts adapted.
        self._rto = _Rto(self.policy)

    def _first_reply_timeout(self) -> float:
        """Wait for the answer to MISSION_COUNT / REQUEST_LIST: ``ack_timeout_s`` until a
        round trip has been measured, then 10 item timeouts (at least 0.1 s)."""
        if not self._rto.measured:
            return self.policy.ack_timeout_s
        return min(self.policy.ack_timeout_s, max(0.1, 10 * self._rto.timeout_s))

    def _match(self, mission_type: MissionType) -> Callable[[Any], bool]:
        mt = int(mission_type)
        return lambda m: int(getattr(m, "mission_type", 0)) == mt

    def _send_item(self, it: MissionItem) -> None:
        ts, tc = self.link.target
        mav = self.link.mav
        self.link.send(
            mav.mission_item_int_encode(
                ts,
                tc,
                it.seq,
                it.frame,
                it.command,
                it.current,
                it.autocontinue,
                it.param1,
                it.param2,
                it.param3,
                it.param4,
                it.x,
                it.y,
                it.z,
                int(it.mission_type),
            )
        )

    # -- upload --------------------------------------------------------------
    async def upload(
        self,
        items: Sequence[MissionItem],
        *,
        mission_type: MissionType = MissionType.MISSION,
        progress: Progress | None = None,
    ) -> list[MissionItem]:
        """Upload ``items`` (re-numbered 0..n-1); returns exactly what was sent.

        A refusal at seq 0 with ``MAV_MISSION_NO_SPACE`` or ``MAV_MISSION_DENIED`` (a vehicle
        still booting) is retried every ``policy.not_ready_retry_s`` for at most
        ``policy.not_ready_timeout_s``; after that, or for any other refusal, it raises.
        """
        clock = self.link.clock
        deadline = clock.monotonic() + self.policy.not_ready_timeout_s
        waits = 0
        while True:
            try:
                return await self._upload_once(items, mission_type=mission_type, progress=progress)
            except MissionUploadError as exc:
                if exc.result not in NOT_READY_RESULTS or exc.seq != 0:
                    raise
                if clock.monotonic() + self.policy.not_ready_retry_s > deadline:
                    raise MissionUploadError(
                        exc.result,
                        0,
                        f"still refused after {waits} retries over "
                        f"{self.policy.not_ready_timeout_s:.0f} s: not ready, or the plan "
                        "has more items than the vehicle can store",
                        mission_type=mission_type.name,
                    ) from exc
                waits += 1
                self.not_ready_waits += 1
                log.info(
                    "%s: %s refused at seq 0 (%s): vehicle not ready, retry %d in %.1f s",
                    self.link.url,
                    mission_type.name,
                    exc.result,
                    waits,
                    self.policy.not_ready_retry_s,
                )
                await self.link.sleep(self.policy.not_ready_retry_s)

    async def _upload_once(
        self,
        items: Sequence[MissionItem],
        *,
        mission_type: MissionType,
        progress: Progress | None,
    ) -> list[MissionItem]:
        wire = [replace(it, seq=i, mission_type=mission_type) for i, it in enumerate(items)]
        n = len(wire)
        if n == 0:
            await self.clear(mission_type=mission_type)
            return []
        if n > 65535:
            raise MissionUploadError(
                "MAV_MISSION_NO_SPACE", n, "more than 65,535 items", mission_type=mission_type.name
            )
        pol, clock, mt = self.policy, self.link.clock, int(mission_type)
        ts, tc = self.link.target
        self.retries = 0
        types = {"MISSION_REQUEST", "MISSION_REQUEST_INT", "MISSION_ACK"}
        with self.link.subscribe(types, predicate=self._match(mission_type)) as sub:
            count_msg = self.link.mav.mission_count_encode(ts, tc, n, mt)
            self.link.send(count_msg)
            count_sends = 1
            want = -1  # the seq the vehicle asked for last: its confirmed position
            sent_max = -1  # the highest seq sent so far (asked for, or ahead of a request)
            now = clock.monotonic()
            last_progress = t_sent = now
            rto = self._rto
            clean = False  # the last answer went out once: the next request times a round trip
            resent_after_last = False  # something was resent after the last item went out
            while True:
                timeout = rto.timeout_s if want >= 0 else self._first_reply_timeout()
                try:
                    m = await sub.next(timeout)
                except TimeoutError:
                    now = clock.monotonic()
                    if want < 0:
                        if count_sends > pol.max_retries:
                            raise MissionUploadError(
                                NO_RESPONSE,
                                0,
                                f"no MISSION_REQUEST after {count_sends} MISSION_COUNT",
                                mission_type=mission_type.name,
                            ) from None
                        self.link.send(count_msg)
                        count_sends += 1
                        self.retries += 1
                        continue
                    if now - last_progress > pol.stall_timeout_s:
                        if sent_max == n - 1 and await self._readback_matches(wire, mission_type):
                            log.info(
                                "%s: vehicle silent after the last item; its count and last "
                                "item read back match",
                                self.link.url,
                            )
                            self._progress_done(progress, n)
                            return wire
                        raise MissionUploadError(
                            NO_RESPONSE,
                            want,
                            f"no request for {pol.stall_timeout_s:.0f} s",
                            mission_type=mission_type.name,
                        ) from None
                    # Resend from what the vehicle asked for, one item further each time: it
                    # takes items in order, asked or not, so lost MISSION_REQUESTs cost an item
                    # timeout instead of the vehicle's re-request period.
                    hi = min(max(sent_max + 1, want + 1), want + pol.window, n - 1)
                    if sent_max == n - 1:
                        resent_after_last = True
                    for k in range(want, hi + 1):
                        self._send_item(wire[k])
                        self.retries += 1
                    sent_max = max(sent_max, hi)
                    clean = False
                    continue
                now = clock.monotonic()
                if m.get_type() == "MISSION_ACK":
                    if m.type == MAV_MISSION_ACCEPTED:
                        if sent_max == n - 1:
                            self._progress_done(progress, n)
                            return wire
                        continue  # stale ack (e.g. of a clear before this upload)
                    if m.type == MAV_MISSION_INVALID_SEQUENCE:
                        continue
                    if m.type == MAV_MISSION_ERROR and resent_after_last:
                        # A vehicle still receiving answers a duplicate with INVALID_SEQUENCE or
                        # not at all; MAV_MISSION_ERROR means it is no longer receiving. After it
                        # got the last item, that means it finished and its ACCEPTED was lost.
                        log.info(
                            "%s: MAV_MISSION_ERROR to a resend after the last item: the "
                            "vehicle had finished",
                            self.link.url,
                        )
                        self._progress_done(progress, n)
                        return wire
                    raise MissionUploadError(
                        mission_result_name(m.type), max(want, 0), mission_type=mission_type.name
                    )
                seq = int(m.seq)
                if not 0 <= seq < n:
                    continue  # a request from some other transaction
                if seq == want + 1 and clean:
                    rto.sample(now - t_sent)
                if pol.ahead and want < seq <= sent_max:
                    pass  # first ask for an item sent ahead: it is on its way
                else:
                    if seq <= sent_max:
                        self.retries += 1
                    self._send_item(wire[seq])
                # Ahead, a request answers an earlier send: no round trip to sample.
                clean = not pol.ahead and seq > sent_max
                t_sent = now
                hi = min(seq + pol.ahead, n - 1)
                for k in range(max(sent_max, seq) + 1, hi + 1):
                    self._send_item(wire[k])
                sent_max = max(sent_max, seq, hi)
                if seq > want:
                    want = seq
                    last_progress = now
                    if progress is not None:
                        progress(seq, n)

    @staticmethod
    def _progress_done(progress: Progress | None, n: int) -> None:
        if progress is not None:
            progress(n, n)

    async def _readback_matches(
        self, wire: Sequence[MissionItem], mission_type: MissionType
    ) -> bool:
        """Last resort for a silent vehicle: its count and last item are ours."""
        n = len(wire)
        try:
            if await self.download_count(mission_type=mission_type) != n:
                return False
            ts, tc = self.link.target
            types = {"MISSION_ITEM_INT", "MISSION_ITEM", "MISSION_ACK"}
            with self.link.subscribe(types, predicate=self._match(mission_type)) as sub:
                for _ in range(self.policy.max_retries + 1):
                    self.link.send(
                        self.link.mav.mission_request_int_encode(ts, tc, n - 1, int(mission_type))
                    )
                    try:
                        got = await self._wait_item(
                            sub, n - 1, mission_type, self.policy.ack_timeout_s
                        )
                    except TimeoutError:
                        continue
                    self.link.send(
                        self.link.mav.mission_ack_encode(
                            ts, tc, MAV_MISSION_ACCEPTED, int(mission_type)
                        )
                    )
                    compare_items(
                        [wire[-1]],
                        [got],
                        skip_seq0=False,
                        mission_type=mission_type,
                        ardupilot=self.link.state.autopilot is Autopilot.ARDUPILOT,
                    )
                    return True
        except (MissionDownloadError, MissionVerifyError):
            return False
        return False

    # -- download ------------------------------------------------------------
    async def download_count(self, *, mission_type: MissionType = MissionType.MISSION) -> int:
        with self.link.subscribe({"MISSION_COUNT"}, predicate=self._match(mission_type)) as sub:
            count = await self._request_count(sub, mission_type)
        ts, tc = self.link.target
        # Close the read transaction we opened (the vehicle would time it out anyway).
        self.link.send(
            self.link.mav.mission_ack_encode(ts, tc, MAV_MISSION_ACCEPTED, int(mission_type))
        )
        return count

    async def _request_count(self, sub: Any, mission_type: MissionType) -> int:
        ts, tc = self.link.target
        msg = self.link.mav.mission_request_list_encode(ts, tc, int(mission_type))
        for attempt in range(self.policy.max_retries + 1):
            self.link.send(msg)
            if attempt:
                self.retries += 1
            try:
                while True:
                    m = await sub.next(self._first_reply_timeout())
                    if m.get_type() == "MISSION_COUNT":
                        return int(m.count)
            except TimeoutError:
                continue
        raise MissionDownloadError(
            NO_RESPONSE, 0, "no MISSION_COUNT", mission_type=mission_type.name
        )

    async def download(
        self, *, mission_type: MissionType = MissionType.MISSION, progress: Progress | None = None
    ) -> list[MissionItem]:
        """Every item the vehicle holds, in order (ArduPilot's MISSION includes home at 0)."""
        pol, mt = self.policy, int(mission_type)
        ts, tc = self.link.target
        self.retries = 0
        types = {"MISSION_COUNT", "MISSION_ITEM_INT", "MISSION_ITEM", "MISSION_ACK"}
        with self.link.subscribe(types, predicate=self._match(mission_type)) as sub:
            count = await self._request_count(sub, mission_type)
            items: list[MissionItem] = []
            rto = self._rto
            clock = self.link.clock
            for seq in range(count):
                req = self.link.mav.mission_request_int_encode(ts, tc, seq, mt)
                got = None
                for attempt in range(pol.max_retries + 1):
                    self.link.send(req)
                    t_sent = clock.monotonic()
                    if attempt:
                        self.retries += 1
                    try:
                        got = await self._wait_item(sub, seq, mission_type, rto.timeout_s)
                        if attempt == 0:
                            rto.sample(clock.monotonic() - t_sent)
                        break
                    except TimeoutError:
                        continue
                if got is None:
                    raise MissionDownloadError(
                        NO_RESPONSE,
                        seq,
                        f"no item after {pol.max_retries + 1} requests",
                        mission_type=mission_type.name,
                    )
                items.append(got)
                if progress is not None:
                    progress(seq + 1, count)
        self.link.send(self.link.mav.mission_ack_encode(ts, tc, MAV_MISSION_ACCEPTED, mt))
        if count == 0 and progress is not None:
            progress(0, 0)
        return items

    async def _wait_item(
        self, sub: Any, seq: int, mission_type: MissionType, timeout_s: float
    ) -> MissionItem:
        deadline = self.link.clock.monotonic() + timeout_s
        while True:
            m = await sub.next(max(0.0, deadline - self.link.clock.monotonic()))
            t = m.get_type()
            if t == "MISSION_ACK":
                # ACCEPTED, INVALID_SEQUENCE and OPERATION_CANCELLED belong to other (stale)
                # transactions, e.g. a vehicle timing out an abandoned upload.
                if m.type not in (
                    MAV_MISSION_ACCEPTED,
                    MAV_MISSION_INVALID_SEQUENCE,
                    MAV_MISSION_OPERATION_CANCELLED,
                ):
                    raise MissionDownloadError(
                        mission_result_name(m.type), seq, mission_type=mission_type.name
                    )
                continue
            if t in ("MISSION_ITEM_INT", "MISSION_ITEM") and int(m.seq) == seq:
                return item_from_msg(m, mission_type)

    # -- clear ---------------------------------------------------------------
    async def clear(self, *, mission_type: MissionType = MissionType.MISSION) -> None:
        """Remove every item of ``mission_type``."""
        ts, tc = self.link.target
        msg = self.link.mav.mission_clear_all_encode(ts, tc, int(mission_type))
        with self.link.subscribe({"MISSION_ACK"}, predicate=self._match(mission_type)) as sub:
            for _ in range(self.policy.max_retries + 1):
                self.link.send(msg)
                try:
                    m = await sub.next(self.policy.ack_timeout_s)
                except TimeoutError:
                    continue
                if m.type == MAV_MISSION_ACCEPTED:
                    return
                raise MissionUploadError(
                    mission_result_name(m.type), 0, "clear refused", mission_type=mission_type.name
                )
        raise MissionUploadError(
            NO_RESPONSE, 0, "no MISSION_ACK to MISSION_CLEAR_ALL", mission_type=mission_type.name
        )
