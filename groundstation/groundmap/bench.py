"""``aeroresq bench routes``: per-route latency of the escape planners (numbers printed, never asserted).

Planners: ``fast`` (one walk up the multi-source Dijkstra tree), ``paper``
(Algorithm 3, our A* on CSR arrays) and ``networkx`` (the same Algorithm 3 with
``networkx.astar_path``: the plain baseline). Origins are random points on the
fire's edge, pushed 25 m outward (a person just outside the front), inside the
ground map. Also measured: pruning a perimeter version, the ``fast`` tree
rebuild after a perimeter update (``update_fire``), and a full ground-map build.

``--synthetic N`` benches a road-like grid of N nodes (jittered 100 m blocks,
15 % of the streets missing, a round fire in the middle, safe zones around
the border), built straight into arrays. On graphs above 100k nodes the slow
planners run on ``--n-slow`` origins (default 20), and the networkx baseline
is skipped above 1M arcs (its DiGraph alone would take gigabytes).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import tempfile
import time
from collections.abc import Callable, Sequence
from typing import Any

import networkx as nx
import numpy as np
import shapely
from tqdm import tqdm

import groundstation.groundmap as gmapi
from companion.escape.groundmap import GroundMap, load_groundmap
from companion.escape.planners import FastPlanner, PaperPlanner, make_planner
from companion.escape.route import NoEscapeRoute, OutsideGroundMap, SafeZone
from companion.escape.safezones import load_safe_zones
from missions.cliutil import add_fire_args, any_int, finite_float
from missions.errors import InputError
from missions.fires import fire_versions, resolve_perimeter, safe_zones_path
from missions.geodesy import LocalENU, haversine_m, haversine_m_vec
from missions.perimeter import Perimeter, as_multipolygon


def register(subparsers: Any) -> None:
    p = subparsers.add_parser(
        "routes",
        help="escape-route latency: fast vs paper vs networkx A*",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    add_fire_args(p)
    p.add_argument("--osm", default=None, help="road graph for --perimeter (ad-hoc)")
    p.add_argument("--safe", default=None, help="safe-zone GeoJSON for --perimeter (ad-hoc)")
    p.add_argument("--dem", default=None)
    p.add_argument(
        "--synthetic",
        type=any_int,
        default=None,
        metavar="N",
        help="a road-like grid of N nodes instead",
    )
    p.add_argument("--n", type=any_int, default=1000, help="origins (default 1000)")
    p.add_argument(
        "--n-slow",
        type=any_int,
        default=None,
        help="origins for paper/networkx (default: --n, or 20 above 100k nodes)",
    )
    p.add_argument("--alpha", type=finite_float, default=1.0)
    p.add_argument("--beta", type=finite_float, default=0.1)
    p.add_argument("--seed", type=any_int, default=0)
    p.add_argument("--cache-dir", default=None)
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=run)


NETWORKX_MAX_ARCS = (
    1_000_000  # a networkx DiGraph costs ~1 kB per arc: skip the baseline above this
)


def _pct(xs: Sequence[tuple[float, float]]) -> dict[str, float | int]:
    """Wall-clock p50/p99, and the same in CPU time (robust when other jobs share the cores)."""
    if not xs:
        return {
            "p50_ms": float("nan"),
            "p99_ms": float("nan"),
            "cpu_p50_ms": float("nan"),
            "cpu_p99_ms": float("nan"),
            "n": 0,
        }
    a = np.asarray(xs) * 1e3
    return {
        "p50_ms": round(float(np.percentile(a[:, 0], 50)), 4),
        "p99_ms": round(float(np.percentile(a[:, 0], 99)), 4),
        "cpu_p50_ms": round(float(np.percentile(a[:, 1], 50)), 4),
        "cpu_p99_ms": round(float(np.percentile(a[:, 1], 99)), 4),
        "n": len(xs),
    }


def edge_origins(
    gm: GroundMap, perimeter: Perimeter, n: int, *, rng: np.random.Generator, offset_m: float = 25.0
) -> list[tuple[float, float]]:
    """``n`` random points on the fire's edge, ``offset_m`` outward, within the map's bbox."""
    fire = gm.fire_to_enu(perimeter)
    ring = shapely.get_parts(shapely.buffer(fire, offset_m, quad_segs=4))
    lines = [shapely.get_exterior_ring(p) for p in ring]
    lengths = np.array([ln.length for ln in lines])
    e0, n0 = gm.node_e_m.min(), gm.node_n_m.min()
    e1, n1 = gm.node_e_m.max(), gm.node_n_m.max()
    out: list[tuple[float, float]] = []
    for _ in range(50):
        if len(out) >= n:
            break
        which = rng.choice(len(lines), size=4 * n, p=lengths / lengths.sum())
        pts = shapely.line_interpolate_point(
            np.asarray(lines, dtype=object)[which], rng.random(4 * n) * lengths[which]
        )
        xy = shapely.get_coordinates(pts)
        ok = (xy[:, 0] >= e0) & (xy[:, 0] <= e1) & (xy[:, 1] >= n0) & (xy[:, 1] <= n1)
        lat, lon = gm.enu.to_latlon(xy[ok, 0], xy[ok, 1])
        out.extend(zip(lat.tolist(), lon.tolist(), strict=True))
    if not out:
        raise InputError("the fire's edge does not cross this ground map: no origins to bench")
    return out[:n]


class NetworkxPlanner:
    """Algorithm 3 with ``networkx.astar_path`` on a DiGraph of the kept arcs: the baseline."""

    name = "networkx"

    def __init__(self, paper: PaperPlanner) -> None:
        self.paper = paper
        gm = paper.groundmap
        ok = paper.pruned.arc_ok
        G = nx.DiGraph()
        G.add_weighted_edges_from(
            zip(
                gm.arc_src[ok].tolist(),
                gm.arc_dst[ok].tolist(),
                paper.arc_cost[ok].tolist(),
                strict=True,
            )
        )
        self.G = G
        self.lat = gm.node_lat_deg.tolist()
        self.lon = gm.node_lon_deg.tolist()

    def route(self, lat: float, lon: float) -> float:
        p = self.paper
        start = p._start(lat, lon)
        a = p.alpha

        def h(u: int, v: int) -> float:
            return a * haversine_m(self.lat[u], self.lon[u], self.lat[v], self.lon[v])

        for stop in p._stops_by_distance(start.node):
            try:
                return float(
                    nx.astar_path_length(
                        self.G, start.node, stop.node, heuristic=h, weight="weight"
                    )
                )
            except (nx.NetworkXNoPath, nx.NodeNotFound):
                continue
        raise NoEscapeRoute((lat, lon), [s.zone.id for s in p.zone_stops])


def synthetic_grid(
    n_nodes: int,
    *,
    seed: int = 0,
    block_m: float = 100.0,
    lat0: float = 39.76,
    lon0: float = -121.62,
) -> tuple[GroundMap, Perimeter, list[SafeZone]]:
    """A road-like grid of about ``n_nodes`` nodes, a round fire in its middle and border safe zones."""
    rng = np.random.default_rng(seed)
    side = max(3, math.isqrt(n_nodes))
    ii, jj = np.divmod(np.arange(side * side, dtype=np.int64), side)
    e = jj * block_m + rng.normal(0, block_m * 0.1, side * side)
    n = ii * block_m + rng.normal(0, block_m * 0.1, side * side)
    enu = LocalENU(lat0_deg=lat0, lon0_deg=lon0)
    lat, lon = enu.to_latlon(e - e.mean(), n - n.mean())
    idx = np.arange(side * side, dtype=np.int64).reshape(side, side)
    eu = np.concatenate([idx[:, :-1].ravel(), idx[:-1, :].ravel()])
    ev = np.concatenate([idx[:, 1:].ravel(), idx[1:, :].ravel()])
    keep = rng.random(len(eu)) > 0.15
    eu, ev = eu[keep], ev[keep]
    geom_lat = np.column_stack([lat[eu], lat[ev]]).ravel()
    geom_lon = np.column_stack([lon[eu], lon[ev]]).ravel()
    length = haversine_m_vec(lat[eu], lon[eu], lat[ev], lon[ev])
    elev = 30.0 * np.sin(e / 800.0) * np.cos(n / 1100.0)  # rolling hills
    gm = GroundMap.from_arrays(
        {
            "node_lat_deg": lat,
            "node_lon_deg": lon,
            "node_elev_m": elev,
            "edge_u": eu,
            "edge_v": ev,
            "edge_length_m": length,
            "edge_gain_fwd_m": np.maximum(0, elev[ev] - elev[eu]),
            "edge_gain_rev_m": np.maximum(0, elev[eu] - elev[ev]),
            "geom_offsets": np.arange(0, 2 * len(eu) + 1, 2, dtype=np.int64),
            "geom_lat_deg": geom_lat,
            "geom_lon_deg": geom_lon,
        },
        {"format": "synthetic", "fire": f"synthetic-{side * side}", "enu_origin_deg": [lat0, lon0]},
    )
    half = side * block_m / 2
    r = 0.2 * half
    circle = shapely.Point(0, 0).buffer(r, quad_segs=32)
    ring = np.asarray(circle.exterior.coords)
    clat, clon = enu.to_latlon(ring[:, 0], ring[:, 1])
    fire = Perimeter(
        fire="synthetic",
        geometry=as_multipolygon(shapely.Polygon(np.column_stack([clon, clat]))),
        version_id="synthetic-circle",
        source="synthetic",
    )
    zones = []
    for k in range(16):
        t = 2 * math.pi * k / 16
        zl, zo = enu.to_latlon(0.95 * half * math.cos(t), 0.95 * half * math.sin(t))
        zones.append(SafeZone(id=f"b{k:02d}", lat_deg=float(zl), lon_deg=float(zo), name="border"))
    return gm, fire, zones


def _time_routes(
    fn: Callable[[float, float], Any],
    origins: Sequence[tuple[float, float]],
    label: str,
    progress: bool,
) -> tuple[list[tuple[float, float]], int]:
    times: list[tuple[float, float]] = []
    failed = 0
    for la, lo in tqdm(origins, desc=label, file=sys.stderr, disable=not progress, leave=False):
        t0, c0 = time.perf_counter(), time.thread_time()
        try:
            fn(la, lo)
        except (NoEscapeRoute, OutsideGroundMap):
            failed += 1
            continue
        times.append((time.perf_counter() - t0, time.thread_time() - c0))
    return times, failed


def bench(
    gm: GroundMap,
    perimeter: Perimeter,
    zones: list[SafeZone],
    *,
    n: int,
    n_slow: int | None = None,
    alpha: float = 1.0,
    beta: float = 0.1,
    seed: int = 0,
    versions: Sequence[Perimeter] = (),
    progress: bool = True,
) -> dict[str, Any]:
    """Measure everything but the build; returns the benchmark's JSON object."""
    rng = np.random.default_rng(seed)
    big = gm.n_nodes > 100_000
    n_slow = n_slow if n_slow is not None else (20 if big else n)
    t0 = time.perf_counter()
    gm.warm()
    index_s = time.perf_counter() - t0
    prune = []
    for _ in range(5):
        t0 = time.perf_counter()
        gm.with_fire(perimeter)
        prune.append(time.perf_counter() - t0)
    fast = make_planner("fast", gm, zones, alpha=alpha, beta=beta, perimeter=perimeter)
    paper = make_planner("paper", gm, zones, alpha=alpha, beta=beta, perimeter=perimeter)
    assert isinstance(fast, FastPlanner) and isinstance(paper, PaperPlanner)
    rebuild = []
    for v in list(versions) or [perimeter] * 5:
        t0 = time.perf_counter()
        fast.update_fire(v)
        rebuild.append(time.perf_counter() - t0)
    fast.update_fire(perimeter)
    origins = edge_origins(gm, perimeter, n, rng=rng)
    tf, ff = _time_routes(fast.route, origins, "fast", progress)
    tp, fp = _time_routes(paper.route, origins[:n_slow], "paper", progress)
    nx_build_s = float("nan")
    tn: list[tuple[float, float]] = []
    fn = 0
    if gm.n_arcs <= NETWORKX_MAX_ARCS:
        t0 = time.perf_counter()
        base = NetworkxPlanner(paper)
        nx_build_s = time.perf_counter() - t0
        tn, fn = _time_routes(base.route, origins[:n_slow], "networkx", progress)
        del base
    out: dict[str, Any] = {
        "fast": _pct(tf),
        "paper": _pct(tp),
        "networkx": _pct(tn)
        if gm.n_arcs <= NETWORKX_MAX_ARCS
        else {
            "p50_ms": None,
            "p99_ms": None,
            "cpu_p50_ms": None,
            "cpu_p99_ms": None,
            "n": 0,
            "skipped": f"more than {NETWORKX_MAX_ARCS:,} arcs",
        },
        "graph": {
            "nodes": gm.n_nodes,
            "edges": gm.n_edges,
            "arcs": gm.n_arcs,
            "fire": str(gm.meta.get("fire", "")),
            "perimeter": perimeter.version_id,
            "safe_zones": len(zones),
            "usable_safe_zones": len(fast.zone_stops),
        },
        "origins": len(origins),
        "no_route": {"fast": ff, "paper": fp, "networkx": fn},
        "rebuild_ms": {
            "p50": round(float(np.median(rebuild)) * 1e3, 3),
            "max": round(max(rebuild) * 1e3, 3),
            "versions": len(rebuild),
        },
        "prune_ms": round(float(np.median(prune)) * 1e3, 3),
        "index_build_s": round(index_s, 3),
        "networkx_graph_build_s": round(nx_build_s, 3) if math.isfinite(nx_build_s) else None,
    }
    fp50 = out["fast"]["p50_ms"]
    nx50 = out["networkx"]["p50_ms"]
    out["ratio"] = {
        "paper_over_fast_p50": round(out["paper"]["p50_ms"] / fp50, 1) if fp50 else None,
        "networkx_over_fast_p50": round(nx50 / fp50, 1) if fp50 and nx50 is not None else None,
    }
    return out


def run(args: argparse.Namespace) -> int:
    progress = not args.json
    if args.synthetic:
        t0 = time.perf_counter()
        gm, per, zones = synthetic_grid(args.synthetic, seed=args.seed)
        build_s = time.perf_counter() - t0
        versions: list[Perimeter] = []
    else:
        per = resolve_perimeter(fire=args.fire, perimeter_path=args.perimeter, at=args.at)
        with tempfile.TemporaryDirectory(prefix="aeroresq-bench-") as tmp:
            t0 = time.perf_counter()
            if args.fire is not None and args.perimeter is None:
                art = gmapi.ensure_groundmap(
                    args.fire, cache_dir=tmp, progress=progress, osm=args.osm
                )
                zones = load_safe_zones(args.safe or safe_zones_path(args.fire))
                versions = fire_versions(args.fire)
            else:
                if args.osm is None or args.safe is None:
                    raise InputError(
                        "bench routes needs --fire F, or --perimeter P --osm G --safe S"
                    )
                art = gmapi.cached_build(
                    args.osm,
                    name="adhoc",
                    perimeter=per,
                    clip_bbox_wsen=gmapi.buffered_bbox(per.bbox_wsen, 3000.0),
                    dem=args.dem,
                    flat=args.dem is None,
                    cache_dir=tmp,
                    progress=progress,
                )
                zones = load_safe_zones(args.safe)
                versions = []
            build_s = time.perf_counter() - t0
            t0 = time.perf_counter()
            gm = load_groundmap(art)
            load_s = time.perf_counter() - t0
    res = bench(
        gm,
        per,
        zones,
        n=args.n,
        n_slow=args.n_slow,
        alpha=args.alpha,
        beta=args.beta,
        seed=args.seed,
        versions=versions,
        progress=progress,
    )
    res["build_s"] = round(build_s, 3)
    if not args.synthetic:
        res["load_s"] = round(load_s, 4)
    if args.json:
        print(json.dumps(res))
        return 0
    g = res["graph"]
    print(
        f"routes on {g['fire']} ({g['nodes']:,} nodes, {g['edges']:,} edges; perimeter {g['perimeter']}; "
        f"{g['usable_safe_zones']}/{g['safe_zones']} safe zones usable); {res['origins']} origins on the fire's edge"
    )
    print(
        f"{'planner':<10} {'p50 ms':>10} {'p99 ms':>10} {'cpu p50':>10} {'cpu p99':>10} {'routes':>7} "
        f"{'no route':>9}"
    )
    for k in ("fast", "paper", "networkx"):
        if res[k]["p50_ms"] is None:
            print(f"{k:<10} skipped: {res[k]['skipped']}")
            continue
        print(
            f"{k:<10} {res[k]['p50_ms']:>10.3f} {res[k]['p99_ms']:>10.3f} {res[k]['cpu_p50_ms']:>10.3f} "
            f"{res[k]['cpu_p99_ms']:>10.3f} "
            f"{res[k]['n']:>7} {res['no_route'][k]:>9}"
        )
    r = res["ratio"]
    print(
        f"paper/fast p50: {r['paper_over_fast_p50']}x   networkx/fast p50: {r['networkx_over_fast_p50']}x"
    )
    print(
        f"prune {res['prune_ms']:.1f} ms   fast-tree rebuild p50 {res['rebuild_ms']['p50']:.1f} ms "
        f"(max {res['rebuild_ms']['max']:.1f} ms over {res['rebuild_ms']['versions']} versions)   "
        f"ground-map build {res['build_s']:.2f} s"
        + (f"   load {res['load_s']:.3f} s" if "load_s" in res else "")
    )
    return 0
