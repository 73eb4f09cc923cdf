"""``aeroresq bench store``: put / put_many / update / get / list p50/p99 per backend.

``--store iotdb`` uses the 3+3 cluster of ``python -m sitl.iotdb ci-start`` (a fresh database
per run, dropped after). ``--json FILE`` keeps the run; ``--compare FILE`` prints an earlier
run's p50/p99 beside this one (old vs new commit, quiet vs loaded host).
"""

from __future__ import annotations

import argparse
import os
import tempfile
import uuid
from pathlib import Path
from typing import Any

from companion.store import bench
from missions.cliutil import positive_int
from missions.errors import InputError
from sitl.iotdb.state import load_state, state_path


def iotdb_cluster_urls() -> list[str]:
    """Node URLs of the ci-start 3+3 cluster, or a typed error saying how to start it."""
    st = load_state()
    if not st or "cluster" not in st:
        raise InputError(
            f"no IoTDB cluster state at {state_path()}: start one with "
            "`python -m sitl.iotdb ci-start`, or pass --store iotdb:HOST:PORT,..."
        )
    urls: list[str] = st["cluster"]["node_urls"]
    return urls


def _specs(stores: list[str], tmp: Path) -> list[str]:
    out = []
    for s in stores:
        if s == "sqlite":
            out.append(f"sqlite:{tmp / 'bench.sqlite'}")
        elif s == "iotdb":
            out.append(f"iotdb:{','.join(iotdb_cluster_urls())}/bench_{uuid.uuid4().hex[:10]}")
        elif s.startswith(("iotdb:", "sqlite:")):
            out.append(s)
        else:
            raise InputError(f"unknown --store {s!r}: sqlite, iotdb or a store spec")
    return out


def _bench(args: argparse.Namespace) -> int:
    baseline = bench.load(args.compare) if args.compare else None
    with tempfile.TemporaryDirectory() as tmp:
        specs = _specs(args.store, Path(tmp))
        print(f"load average {', '.join(f'{x:.1f}' for x in os.getloadavg())}")
        res = bench.run(
            specs=specs,
            n_requests=args.requests,
            n_updates=args.updates,
            batch=args.batch,
            progress=not args.no_progress,
        )
    if baseline is not None:
        print(f"\nbeside {baseline[0]}:")
        bench.print_table(res, baseline=baseline[1])
    if args.json:
        bench.save(args.json, res, label=args.label)
    return 0


def register(subparsers: Any) -> None:
    p = subparsers.add_parser(
        "store",
        help="store latency: put/put_many/update/get/list p50/p99 per backend",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument(
        "--store",
        action="append",
        default=None,
        help="sqlite, iotdb (the ci-start 3+3 cluster) or a spec; repeat for several "
        "(default: sqlite and iotdb)",
    )
    p.add_argument("--requests", type=positive_int, default=50, help="requests put one by one (50)")
    p.add_argument(
        "--updates", type=positive_int, default=5, help="location updates per request (5)"
    )
    p.add_argument("--batch", type=positive_int, default=10, help="requests per put_many (10)")
    p.add_argument("--json", default=None, help="write the results here")
    p.add_argument("--label", default="this run", help="a name for --json (e.g. a commit)")
    p.add_argument("--compare", default=None, help="an earlier --json to print beside")
    p.add_argument("--no-progress", action="store_true")
    p.set_defaults(func=lambda a: _bench(_defaults(a)))


def _defaults(args: argparse.Namespace) -> argparse.Namespace:
    if not args.store:
        args.store = ["sqlite", "iotdb"]
    return args
