"""Follow a running emulation from its out folder (``aeroresq gs map --follow OUT``).

The map runs in a process of its own, so it never takes CPU or the GIL from the fleet:
the emulation only appends its telemetry (``events/telemetry.jsonl``) and replans
(``events/replans.jsonl``); this process tails those and every event log, and polls the
stores (the URIs in the telemetry's ``start`` line) for positions, states, owners and routes.
"""

from __future__ import annotations

import json
import logging
import threading
import time
from pathlib import Path
from typing import Any

from groundstation.livemap.outdir import TELEMETRY_NAME, OutDirFeed, apply_telemetry, mark_burnt
from groundstation.livemap.state import LiveState
from missions.errors import InputError

log = logging.getLogger(__name__)


class Follow:
    """Tails ``out`` into ``state`` on a daemon thread until :meth:`stop`."""

    def __init__(
        self,
        out: str | Path,
        state: LiveState,
        *,
        period_s: float = 0.5,
        store_poll_s: float = 1.0,
        wait_s: float = 300.0,
    ) -> None:
        self.out = Path(out)
        self.state = state
        self.period_s = period_s
        self.store_poll_s = store_poll_s
        tel = self.out / "events" / TELEMETRY_NAME
        t0 = time.monotonic()
        while not (tel.exists() and tel.stat().st_size > 0):
            if time.monotonic() - t0 > wait_s:
                raise InputError(
                    f"{tel} did not appear within {wait_s:.0f} s: is an emulation running?"
                )
            time.sleep(0.2)
        self.feed = OutDirFeed(self.out, state)
        if self.feed.timebase() is None:
            raise InputError(f"{tel} has no start line")
        self._stores: dict[str, Any] = {}
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="livemap-follow", daemon=True)

    def targets(self) -> dict[str, str]:
        """c_id -> host:port of every CD not lost (for the operator's actions)."""
        try:
            coords = json.loads((self.out / "coordinators.json").read_text())
        except (OSError, ValueError):
            return {}
        lost = {d.id for d in self.state.drones.values() if d.lost}
        return {str(c["c_id"]): str(c["target"]) for c in coords if c["c_id"] not in lost}

    def start(self) -> Follow:
        self._thread.start()
        return self

    def _run(self) -> None:
        try:
            self.feed.load_static(fire=self.feed.config.get("fire"))
        except Exception:
            log.exception("live map: the fire, plan or safe zones could not be loaded")
        next_store = 0.0
        while not self._stop.wait(self.period_s):
            try:
                self._tick()
                if time.monotonic() >= next_store:
                    next_store = time.monotonic() + self.store_poll_s
                    self._poll_store()
            except Exception:
                log.exception("live map follow tick failed")

    def _tick(self) -> None:
        recs = self.feed.poll_events()
        tel = [r for r in recs if r.get("kind") == "tel"]
        if tel:  # only the latest position matters
            apply_telemetry(self.state, tel[-1], t_s=float(tel[-1]["t_s"]))
        for ev in recs:
            if ev.get("kind") in ("tel", "start") or ev.get("src") == "operator":
                continue  # the operator's actions log their own events here
            self.feed.apply(ev, positions=False)
            if ev.get("kind") == "perimeter_applied":
                mark_burnt(self.state)

    def _poll_store(self) -> None:
        # deferred: loads cryptography, grpc, scipy, ... only when needed
        from companion.cd.runtime import open_request_store

        uris = self.feed.config.get("store_uris") or {}
        for uri in dict.fromkeys(uris.values()):
            store = self._stores.get(uri)
            if store is None:
                if uri.startswith("sqlite:") and not Path(uri[len("sqlite:") :]).exists():
                    continue
                try:
                    store = self._stores[uri] = open_request_store(uri)
                except Exception as exc:
                    log.debug("live map: store %s not open yet: %s", uri, exc)
                    continue
            try:
                self.feed.apply_requests(store.list())
            except Exception as exc:
                log.debug("live map: store %s list failed: %s", uri, exc)

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(5.0)
        for s in self._stores.values():
            try:
                s.close()
            except Exception as exc:  # closing at exit: nothing left to save
                log.debug("store close: %s", exc)
