"""Replay a finished emulation on the live map, with play / pause / speed / seek.

The event logs give every state change at its time; the telemetry log gives the drones.
Evacuees walk their stored route at the guided walk's pace (1.5 m/s in 10 s steps,
from when the route was stored or last rerouted), which is what the CDs' trackers did;
the store holds the last route only, so an evacuee is drawn on it from the time it was
given (before, at the detection point).
"""

from __future__ import annotations

import bisect
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np

from companion.cd.walk import WALK_INTERVAL_S
from companion.escape.route import EVACUEE_SPEED_MPS
from groundstation.livemap.outdir import OutDirFeed, mark_burnt
from groundstation.livemap.state import Evacuee, LiveState
from missions.errors import InputError
from missions.geodesy import haversine_m_vec

LatLon = tuple[float, float]


def _cumulative_m(route: list[LatLon]) -> np.ndarray[Any, np.dtype[np.float64]]:
    a = np.asarray(route, dtype=np.float64)
    if len(a) < 2:
        return np.zeros(len(a))
    d = haversine_m_vec(a[:-1, 0], a[:-1, 1], a[1:, 0], a[1:, 1])
    return np.concatenate([[0.0], np.cumsum(d)])


def along(route: list[LatLon], cum_m: np.ndarray[Any, np.dtype[np.float64]], s_m: float) -> LatLon:
    """The point ``s_m`` metres along ``route`` (the end beyond its length)."""
    if not route:
        raise ValueError("empty route")
    if s_m <= 0 or len(route) == 1:
        return route[0]
    if s_m >= cum_m[-1]:
        return route[-1]
    i = int(np.searchsorted(cum_m, s_m, side="right")) - 1
    seg = cum_m[i + 1] - cum_m[i]
    g = 0.0 if seg <= 0 else (s_m - cum_m[i]) / seg
    (a0, b0), (a1, b1) = route[i], route[i + 1]
    return a0 + g * (a1 - a0), b0 + g * (b1 - b0)


class Replay:
    """Plays ``out``'s records into ``state`` on a daemon thread.

    ``speed`` is fleet seconds per wall second; the page's controls call :meth:`control`.
    """

    def __init__(
        self,
        out: str | Path,
        state: LiveState,
        *,
        speed: float = 10.0,
        store_uris: dict[str, str] | None = None,
        tick_s: float = 0.25,
    ) -> None:
        self.out = Path(out)
        self.state = state
        self.speed = float(speed)
        self.tick_s = tick_s
        self._feed = OutDirFeed(self.out, state)
        if self._feed.timebase() is None:
            raise InputError(
                f"{self.out}: no time base (neither events/telemetry.jsonl nor report.json's "
                "speedup with a CD walk round): is it a finished `aeroresq emulate --out` folder?"
            )
        self._feed.load_static()
        self._static = (
            list(state.perimeters),
            state.perimeter_id,
            {k: (v.lat, v.lon, v.hover, v.segment) for k, v in state.drones.items()},
        )
        self.records = self._feed.records()
        self._times = [r["t_s"] for r in self.records]
        self.t_end_s = self._times[-1] if self._times else 0.0
        uris = store_uris or self._feed.config.get("store_uris") or {}
        self._routes = self._final_routes(uris)
        self._starts: dict[str, float] = {}
        for r in self.records:
            if r.get("kind") == "reroute" and r.get("what") == "rerouted":
                self._starts[r["r_id"]] = r["t_s"]
        self._lock = threading.Lock()
        self.t_s = 0.0
        self._i = 0
        self.playing = True
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._publish_clock()

    def _final_routes(
        self, uris: dict[str, str]
    ) -> dict[str, tuple[list[LatLon], np.ndarray[Any, np.dtype[np.float64]]]]:
        # deferred: loads cryptography, grpc only when needed
        from companion.cd.runtime import open_request_store

        routes: dict[str, tuple[list[LatLon], np.ndarray[Any, np.dtype[np.float64]]]] = {}
        for uri in dict.fromkeys(uris.values()):
            try:
                store = open_request_store(uri)
            except Exception as exc:  # a replay without the store shows no routes, says why
                self.state.add_event("replay", f"store {uri} unreadable: {exc}", t_s=0.0)
                continue
            try:
                for r in store.list():
                    self._feed.final_owner.setdefault(r.r_id, r.c_id_p)
                    if r.lambda_esc and r.r_id not in routes:
                        route = [(float(a), float(b)) for a, b in r.lambda_esc]
                        routes[r.r_id] = (route, _cumulative_m(route))
            finally:
                store.close()
        return routes

    # ---- control ------------------------------------------------------------------------
    def control(self, _target: str, body: dict[str, Any], _who: str) -> dict[str, Any]:
        """``{"action": "play"|"pause"|"speed"|"seek", "value": x}`` (the page's buttons)."""
        action = body.get("action")
        with self._lock:
            if action == "play":
                self.playing = True
            elif action == "pause":
                self.playing = False
            elif action == "speed":
                v = float(body.get("value", 0))
                if not 0 < v <= 10000:
                    raise InputError(f"speed {v} must be in (0, 10000] fleet s per second")
                self.speed = v
            elif action == "seek":
                v = float(body.get("value", 0))
                if not 0 <= v <= self.t_end_s + 1:
                    raise InputError(f"seek to {v} s: the run is 0-{self.t_end_s:.0f} s")
                if v < self.t_s:
                    self._reset()
                self._advance(v)
            else:
                raise InputError(f"replay action {action!r}: play, pause, speed or seek")
            self._publish_clock()
        return dict(self.state.clock)

    def _publish_clock(self) -> None:
        self.state.clock = {
            "mode": "replay",
            "playing": self.playing,
            "speed": self.speed,
            "t_s": round(self.t_s, 1),
            "t_end_s": round(self.t_end_s, 1),
        }

    def _reset(self) -> None:
        st = self.state
        perims, pid, drones = self._static
        with st.lock():
            st.evacuees.clear()
            st.events.clear()
            st.fire_reports.clear()
            st._latency.clear()
            st.outcomes = {"lost": 0, "duplicates": 0}
            st.perimeters, st.perimeter_id = list(perims), pid
            for d in st.drones.values():
                d.lost, d.lost_at_s, d.lost_reason = False, None, ""
                if d.id in drones:
                    d.lat, d.lon, d.hover, d.segment = drones[d.id]
            st.t_s = 0.0
            st.epoch += 1
            st.rev += 1
            st.meta_rev = st.rev
        mark_burnt(st)
        owners = self._feed.final_owner
        self._feed = OutDirFeed(self.out, st, timebase=self._feed.tb)
        self._feed.final_owner = owners
        self._i = 0
        self.t_s = 0.0

    def _advance(self, t_s: float) -> None:
        j = bisect.bisect_right(self._times, t_s)
        for rec in self.records[self._i : j]:
            self._feed.apply(rec, positions=True)
        self._i = j
        self.t_s = t_s
        self.state.set_time(t_s)
        self._walk(t_s)

    def _walk(self, t_s: float) -> None:
        st = self.state
        step = EVACUEE_SPEED_MPS * WALK_INTERVAL_S
        for ev in list(st.evacuees.values()):
            got = self._routes.get(ev.r_id)
            if got is None or ev.state not in ("ACTIVE", "PROCESSED"):
                continue
            route, cum = got
            t0 = self._starts.get(ev.r_id, ev.t_e_s if ev.t_e_s is not None else ev.t_d_s)
            if ev.state == "PROCESSED":
                pos = route[-1]
            elif t_s < t0:
                pos = (ev.lat_d, ev.lon_d)
            else:
                pos = along(route, cum, step * int((t_s - t0) // WALK_INTERVAL_S))
            self._place(ev, pos, route)

    def _place(self, ev: Evacuee, pos: LatLon, route: list[LatLon]) -> None:
        if (ev.lat, ev.lon) != pos or not ev.route:
            self.state.upsert_evacuee(ev.r_id, lat=pos[0], lon=pos[1], route=route)

    # ---- the thread -------------------------------------------------------------------------
    def start(self) -> Replay:
        self._thread = threading.Thread(target=self._run, name="livemap-replay", daemon=True)
        self._thread.start()
        return self

    def _run(self) -> None:
        last = time.monotonic()
        while not self._stop.wait(self.tick_s):
            now = time.monotonic()
            dt, last = now - last, now
            with self._lock:
                if self.playing and self.t_s < self.t_end_s:
                    self._advance(min(self.t_end_s, self.t_s + dt * self.speed))
                    if self.t_s >= self.t_end_s:
                        self.playing = False
                self._publish_clock()

    def stop(self) -> None:
        self._stop.set()
