"""Stage stamps of a request in the coordinator's pipeline, and the latencies they give.

Every stage stamps host monotonic and wall times into ``Request.stamps`` (``<stage>`` and
``<stage>@wall``); latencies are real milliseconds, independent of the emulation's speedup.
"""

from __future__ import annotations

import time

# Latency name -> (from stage, to stage).
LATENCIES = {
    "end_to_end": ("detected", "stored"),
    "pending_wait": ("received", "route_start"),  # waiting for a planner slot (or the queue)
    "route": ("route_start", "routed"),
    "active_wait": ("routed", "store_start"),
    "store_write": ("store_start", "stored"),
    "network": ("sent", "received"),
}
# When the SD stamps the frame's capture (a real detector on every frame), end-to-end
# starts there and includes inference (capture -> detected).
CAPTURE_LATENCIES = {
    "inference": ("captured", "detected"),
    "end_to_end": ("captured", "stored"),
}


def stamp(stamps: dict[str, float], stage: str) -> None:
    """Record host-monotonic and wall time of ``stage``."""
    stamps[stage] = time.monotonic()
    stamps[f"{stage}@wall"] = time.time()


def latencies_ms(stamps: dict[str, float]) -> dict[str, float]:
    """Per-stage latencies (ms) that the stamps allow."""
    out = {}
    spans = {**LATENCIES, **CAPTURE_LATENCIES} if "captured" in stamps else LATENCIES
    for name, (a, b) in spans.items():
        if a in stamps and b in stamps:
            out[name] = (stamps[b] - stamps[a]) * 1000.0
    return out
