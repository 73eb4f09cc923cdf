"""``aeroresq bench emulate``: LARGE fleet at speedup ≥ 10, end-to-end latency and losses."""

from __future__ import annotations

import argparse
import json
from typing import Any

from sitl.emulate.cli import add_emulate_args, config_from_args, headline
from sitl.emulate.run import run_emulation


def _bench(args: argparse.Namespace) -> int:
    report = run_emulation(config_from_args(args))
    r, e2e = report["requests"], report["latency_ms"]["end_to_end"]
    print(headline(report))
    print(
        json.dumps(
            {
                "bench": "emulate",
                "fleet": args.fleet,
                "fire": args.fire,
                "speedup": args.speedup,
                "duration_s": args.duration,
                "end_to_end_p50_ms": e2e["p50"],
                "end_to_end_p99_ms": e2e["p99"],
                "target_ms": {"p50": 50, "p99": 200},
                "lost": r["lost"],
                "processed": r["processed"],
                "total": r["total"],
                "all_processed": r["processed"] == r["total"] - r["no_route"],
            }
        )
    )
    return 0


def register(subparsers: Any) -> None:
    p = subparsers.add_parser(
        "emulate",
        help="LARGE fleet emulation: end-to-end p50/p99, lost, processed",
        description="Run the LARGE fleet on paradise at speedup 10 and print latency "
        "percentiles (no DNN), lost and processed requests.",
    )
    add_emulate_args(p, fleet="large", duration_s=600.0, speedup=10.0)
    p.set_defaults(func=_bench)
