"""``aeroresq bench ...``: benchmarks that print numbers (never asserts)."""

from __future__ import annotations

from typing import Any

from missions.cliutil import add_group, register_modules

BENCH_MODULES = [
    "groundstation.groundmap.bench",  # bench routes
    "groundstation.planning.bench",  # bench plan
    "sitl.bench_mavlink",  # bench mavlink
    "companion.perception.bench",  # bench perception
    "sitl.scenarios.faultbench",  # bench faults (the fault matrix, fleet logic on virtual time)
    "sitl.scenarios.bench",  # bench failover (companion.fleet.bench + groundstation.replan on the SITL)
    "sitl.emulate.bench",  # bench emulate
    "sitl.timeline.replan_bench",  # bench replan (moving fire: the Camp Fire replay)
    "companion.cd.intake_bench",  # bench intake (SubmitRequest burst and sustained rate)
    "sitl.evacuate.bench",  # bench evacuate (outcomes: aeroresq vs paper vs no drones)
    "sitl.scale.store_cli",  # bench store (companion.store.bench)
    "sitl.scale.cli",  # bench scale (48 -> 480 drones)
    "groundstation.livemap.bench",  # bench livemap (page smoothness, 500 drones, 10k evacuees)
    "sitl.arducopter.bench",  # bench arducopter (real SITL: CPU per instance, speedup reached)
]


def register(subparsers: Any) -> None:
    sub = add_group(subparsers, "bench", "benchmarks: print p50/p99 and throughput numbers")
    register_modules(sub, BENCH_MODULES)
