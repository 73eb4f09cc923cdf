"""The coordinator's event log: what it did, one JSON line an event, for reports and figures."""

from __future__ import annotations

import json
import threading
import time
from pathlib import Path
from typing import IO, Any


class EventLog:
    """Append-only JSON-lines record of what a coordinator did; ``path`` None writes nothing."""

    def __init__(self, path: str | Path | None) -> None:
        self._lock = threading.Lock()
        self._fh: IO[str] | None = None
        if path is not None:
            Path(path).parent.mkdir(parents=True, exist_ok=True)
            self._fh = open(path, "a", buffering=1)  # noqa: SIM115 - closed in close()

    def write(self, kind: str, **fields: Any) -> None:
        if self._fh is None:
            return
        line = json.dumps({"kind": kind, "t_wall_s": time.time(), **fields}, separators=(",", ":"))
        with self._lock:
            self._fh.write(line + "\n")

    def close(self) -> None:
        with self._lock:
            if self._fh is not None:
                self._fh.close()
                self._fh = None
