"""Proactive battery handoff (§2.2.3): replace a drone before it reaches its reserve.

The base station hears each drone's battery in the heartbeats (``battery_pct`` of
``SdHeartbeatReply``, from the autopilot's ``BATTERY_STATUS`` / ``SYS_STATUS``) and
predicts its **time to reserve** two ways:

* the **energy model** (:class:`missions.energy.Airframe`): a CD at its hover point
  drains at hover power (its plan's ``hover_endurance_s`` is the same budget, counted
  from arrival, with the flight home kept); an SD at cruise power at its speed;
* the **measured drain**: a least-squares slope of the last ``window_s`` of samples.

It uses the faster of the two (the prediction that leaves more time is the one that
can be wrong in the dangerous direction). A drone is due for a handoff when its time
to reserve is less than the spare's time to get there plus ``margin_s``:

* with a spare in the pool (``spares`` of the fleet config), the spare is launched
  now and takes over (a CD's hover point and its requests, by the ownership move of a
  failover; an SD's unflown waypoints); the old drone flies home (RTL) and joins the
  pool as charging for ``charge_s``;
* with none, the re-partition among the survivors is **announced** now, with the time
  it will happen (when the drone must turn home), instead of being found after a loss.
"""

from __future__ import annotations

import enum
from collections import deque
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np

from missions.energy import Airframe
from missions.geodesy import haversine_m

LatLon = tuple[float, float]
WINDOW_S = 120.0
MIN_SPAN_S = 20.0  # a slope over less time than this is noise


class Role(enum.StrEnum):
    CD = "cd"
    SD = "sd"


@dataclass
class DrainEstimate:
    """A drone's battery and the two predictions of its time to reserve (fleet s)."""

    drone_id: str
    pct: float
    model_s: float
    measured_s: float | None

    @property
    def time_to_reserve_s(self) -> float:
        return self.model_s if self.measured_s is None else min(self.model_s, self.measured_s)


@dataclass(frozen=True)
class SpareHandoff:
    """A spare launched now to replace ``old``; ``old`` then flies home and charges."""

    old: str
    spare: str
    role: Role
    decided_at_s: float
    arrives_at_s: float
    reserve_at_s: float
    takes_over: str  # "hover point and requests" or "unflown waypoints"
    waypoints: tuple[LatLon, ...] = ()
    send_home: bool = True  # False: its autopilot already flies it home (a failsafe)


@dataclass(frozen=True)
class RepartitionAnnounced:
    """No spare: ``old``'s work goes to the survivors at ``happens_at_s`` (announced now)."""

    old: str
    role: Role
    decided_at_s: float
    happens_at_s: float
    waypoints: tuple[LatLon, ...] = ()


@dataclass
class SparePool:
    """Drones ready to launch, and those charging (ready again at a fleet time).

    ``roles`` says what each spare can replace (an SD spare carries a camera, a CD spare the
    coordinator's compute); a spare without a role there replaces either.
    """

    ready: list[str] = field(default_factory=list)
    charging: dict[str, float] = field(default_factory=dict)
    roles: dict[str, Role] = field(default_factory=dict)

    def take(self, *, now_s: float, role: Role | None = None) -> str | None:
        """The first ready spare that can replace a drone of ``role`` (any with None)."""
        for d, t in sorted(self.charging.items(), key=lambda kv: kv[1]):
            if t <= now_s:
                del self.charging[d]
                self.ready.append(d)
        for d in self.ready:
            if role is None or self.roles.get(d, role) is role:
                self.ready.remove(d)
                return d
        return None

    def back(self, drone_id: str, *, ready_at_s: float, role: Role | None = None) -> None:
        self.charging[drone_id] = ready_at_s
        if role is not None:
            self.roles[drone_id] = role


class BatteryWatch:
    """Battery samples in, handoff decisions out (once per drone).

    Parameters
    ----------
    airframe : the fleet's power and battery model.
    base : where spares launch from (lat, lon).
    pool : the spare pool (size from the fleet config).
    speed_mps : spares' transit speed.
    cd_speed_mps : a CD spare's transit speed (default ``speed_mps``).
    margin_s : extra time a handoff keeps before the reserve.
    charge_s : how long a drone that came home charges before it is a spare again.
    hover_endurance_s : per CD, the plan's hover budget from arrival (the model then uses it).
    """

    def __init__(
        self,
        *,
        airframe: Airframe,
        base: LatLon,
        pool: SparePool,
        speed_mps: float = 10.0,
        sd_speed_mps: float = 5.0,
        margin_s: float = 60.0,
        charge_s: float = 3600.0,
        hover_endurance_s: Mapping[str, float] | None = None,
        window_s: float = WINDOW_S,
        cd_speed_mps: float | None = None,
    ) -> None:
        self.airframe = airframe
        self.base = base
        self.pool = pool
        self.speed_mps = speed_mps
        self.cd_speed_mps = speed_mps if cd_speed_mps is None else cd_speed_mps
        self.sd_speed_mps = sd_speed_mps
        self.margin_s = margin_s
        self.charge_s = charge_s
        self.hover_endurance_s = dict(hover_endurance_s or {})
        self.window_s = window_s
        self.samples: dict[str, deque[tuple[float, float]]] = {}
        self.roles: dict[str, Role] = {}
        self.where: dict[str, LatLon] = {}
        self.arrived_s: dict[str, float] = {}
        self.decided: dict[str, SpareHandoff | RepartitionAnnounced] = {}

    def observe(
        self,
        drone_id: str,
        *,
        role: Role,
        t_s: float,
        battery_pct: float,
        position: LatLon | None = None,
        on_station: bool = True,
    ) -> None:
        """One heartbeat's battery (``battery_pct < 0``: the autopilot did not say)."""
        if battery_pct < 0:
            return
        q = self.samples.setdefault(drone_id, deque())
        q.append((t_s, float(battery_pct)))
        while q and q[0][0] < t_s - self.window_s:
            q.popleft()
        self.roles[drone_id] = role
        if position is not None:
            self.where[drone_id] = position
        if on_station:
            self.arrived_s.setdefault(drone_id, t_s)

    def estimate(self, drone_id: str) -> DrainEstimate:
        q = self.samples[drone_id]
        t_now, pct = q[-1]
        reserve_pct = 100.0 * self.airframe.reserve_frac
        left_pct = max(0.0, pct - reserve_pct)
        role = self.roles[drone_id]
        power_w = (
            self.airframe.hover_power_w
            if role is Role.CD
            else self.airframe.power_w(speed_mps=self.sd_speed_mps)
        )
        model_s = left_pct / 100.0 * self.airframe.battery_wh * 3600.0 / power_w
        if role is Role.CD and drone_id in self.hover_endurance_s and drone_id in self.arrived_s:
            # The plan's budget keeps the flight home: never predict past it.
            planned_left_s = self.hover_endurance_s[drone_id] - (t_now - self.arrived_s[drone_id])
            model_s = min(model_s, max(0.0, planned_left_s))
        measured_s = None
        if role is Role.CD:
            # A CD's climb and transit draw more than its hover: only on-station samples
            # predict the hover drain (none yet: the model alone).
            since = self.arrived_s.get(drone_id, float("inf"))
            q = deque(s for s in q if s[0] >= since)
        if len(q) >= 3 and q[-1][0] - q[0][0] >= MIN_SPAN_S:
            t = np.array([s[0] for s in q])
            p = np.array([s[1] for s in q])
            slope = float(np.polyfit(t - t[0], p, 1)[0])  # % per s, negative while draining
            if slope < 0:
                measured_s = left_pct / -slope
        return DrainEstimate(drone_id=drone_id, pct=pct, model_s=model_s, measured_s=measured_s)

    def lead_s(self, drone_id: str) -> float:
        """A spare's time from the base to ``drone_id`` plus the margin."""
        pos = self.where.get(drone_id, self.base)
        speed = self.cd_speed_mps if self.roles.get(drone_id) is Role.CD else self.speed_mps
        return haversine_m(*self.base, *pos) / speed + self.margin_s

    def decide(
        self,
        *,
        now_s: float,
        unflown: Mapping[str, Sequence[LatLon]] | None = None,
    ) -> list[SpareHandoff | RepartitionAnnounced]:
        """Handoffs due now (each drone once); ``unflown`` gives SDs' remaining waypoints."""
        out: list[SpareHandoff | RepartitionAnnounced] = []
        for d in sorted(self.samples):
            if d in self.decided:
                continue
            est = self.estimate(d)
            lead = self.lead_s(d)
            if est.time_to_reserve_s > lead:
                continue
            role = self.roles[d]
            wps = tuple((unflown or {}).get(d, ()))
            spare = self.pool.take(now_s=now_s, role=role)
            decision: SpareHandoff | RepartitionAnnounced
            if spare is not None:
                decision = SpareHandoff(
                    old=d,
                    spare=spare,
                    role=role,
                    decided_at_s=now_s,
                    arrives_at_s=now_s + lead - self.margin_s,
                    reserve_at_s=now_s + est.time_to_reserve_s,
                    takes_over="hover point and requests"
                    if role is Role.CD
                    else "unflown waypoints",
                    waypoints=wps,
                )
                self.pool.back(
                    d, ready_at_s=now_s + est.time_to_reserve_s + self.charge_s, role=role
                )
            else:
                decision = RepartitionAnnounced(
                    old=d,
                    role=role,
                    decided_at_s=now_s,
                    happens_at_s=now_s + max(0.0, est.time_to_reserve_s - self.margin_s),
                    waypoints=wps,
                )
            self.decided[d] = decision
            out.append(decision)
        return out

    def forget(self, drone_ids: Iterable[str]) -> None:
        """Drones that left the fleet (lost, or handed off and home)."""
        for d in drone_ids:
            self.samples.pop(d, None)
            self.roles.pop(d, None)
