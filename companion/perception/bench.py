"""``aeroresq bench perception``: ms per frame (p50, p99) per model, backend and input size.

Times the whole per-frame path the SD runs (letterbox, inference, decode + NMS, pose
class) and, separately, the network alone, on real images (bus/zidane, a drone photo,
fire frames; for the thermal model, the emulation's HIT-UAV thermal frames, 640x512, at
native size and on 2x2 overlapping tiles). The paper's reference: body pose at about
20 ms median on an A10 GPU.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
from tqdm import tqdm

from companion.perception.detectors import BACKENDS, MODELS, load_detector
from companion.perception.errors import PerceptionError
from companion.perception.preprocess import letterbox, to_nchw
from companion.perception.sources import IMAGE_SUFFIXES, read_image
from companion.perception.tiling import TiledDetector, tiles
from missions.cliutil import any_int

TILED_MODELS = ("thermal",)


def _default_images(model: str = "person") -> list[Path]:
    repo = Path(__file__).resolve().parents[2]
    d = (
        repo / "sitl" / "emulate" / "images_thermal"
        if model == "thermal"
        else repo / "tests" / "perception" / "data"
    )
    return sorted(p for p in d.rglob("*") if p.suffix.lower() in IMAGE_SUFFIXES)


def bench_one(
    model: str,
    backend: str,
    imgsz: int,
    images: list[np.ndarray],
    *,
    frames: int,
    warmup: int,
    threads: int | None,
    tiled: bool = False,
) -> dict[str, Any]:
    base = load_detector(model, backend=backend, imgsz=imgsz, threads=threads)
    det: Any = TiledDetector(base) if tiled else base
    total, net, cpu = [], [], []
    for i in range(warmup + frames):
        img = images[i % len(images)]
        c0, t0 = time.process_time(), time.perf_counter()
        det.detect_image(img)
        t1, c1 = time.perf_counter(), time.process_time()
        if tiled:
            crops = [
                letterbox(
                    img[y0:y1, x0:x1], imgsz=imgsz, stride=base.runner.info.stride, auto=base.rect
                )[0]
                for x0, y0, x1, y1 in tiles(img.shape[1], img.shape[0], det.grid)
            ]
        else:
            crops = [letterbox(img, imgsz=imgsz, stride=base.runner.info.stride, auto=base.rect)[0]]
        batch = to_nchw(crops)
        t2 = time.perf_counter()
        base.runner.run(batch)
        t3 = time.perf_counter()
        if i >= warmup:
            total.append((t1 - t0) * 1e3)
            net.append((t3 - t2) * 1e3)
            cpu.append((c1 - c0) * 1e3)
    return {
        "model": f"{model}-tiled" if tiled else model,
        "backend": backend,
        "imgsz": imgsz,
        "tiles": det.grid.label if tiled else None,
        "frames": frames,
        "p50_ms": float(np.percentile(total, 50)),
        "p99_ms": float(np.percentile(total, 99)),
        "net_p50_ms": float(np.percentile(net, 50)),
        "net_p99_ms": float(np.percentile(net, 99)),
        # CPU time of the whole process per frame: what the frame costs, whatever else
        # runs on the host (wall time on a shared host waits for the scheduler too).
        "cpu_p50_ms": float(np.percentile(cpu, 50)),
        "threads": getattr(base.runner, "threads", None),
        "load_avg_1m": _load_1m(),
    }


def _load_1m() -> float | None:
    try:
        return float(os.getloadavg()[0])
    except OSError:
        return None


def _plot(rows: list[dict[str, Any]], path: Path) -> None:
    # deferred: loads PIL, matplotlib only when needed
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 3.5))
    labels = [f"{r['model']}\n{r['backend']} {r['imgsz']}" for r in rows]
    x = np.arange(len(rows))
    ax.bar(x - 0.2, [r["net_p50_ms"] for r in rows], 0.4, label="network p50")
    ax.bar(x + 0.2, [r["p50_ms"] for r in rows], 0.4, label="whole frame p50")
    ax.errorbar(
        x + 0.2,
        [r["p50_ms"] for r in rows],
        yerr=[[0] * len(rows), [r["p99_ms"] - r["p50_ms"] for r in rows]],
        fmt="none",
        c="k",
        capsize=3,
        label="to p99",
    )
    ax.axhline(20, ls="--", c="r", lw=1, label="paper: body pose on A10 GPU")
    ax.set_xticks(x, labels, fontsize=8)
    ax.set_ylabel("ms per frame")
    ax.legend(fontsize=7)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)


def _run(args: argparse.Namespace) -> int:
    images: dict[str, list[np.ndarray]] = {}
    for m in args.models:
        paths = [Path(p) for p in args.images] if args.images else _default_images(m)
        if not paths:
            print("error: no images to benchmark on (pass --images)", file=sys.stderr)
            return 2
        images[m] = [read_image(p) for p in paths]
    rows, skipped = [], []
    combos = [
        (m, b, s, t, n)
        for n in args.threads
        for m in args.models
        for b in args.backends
        for s in args.sizes
        for t in ((False, True) if m in TILED_MODELS and not args.no_tiles else (False,))
    ]
    for m, b, s, t, n in tqdm(combos, desc="bench perception", file=sys.stderr):
        try:
            rows.append(
                bench_one(
                    m,
                    b,
                    s,
                    images[m],
                    frames=args.frames,
                    warmup=args.warmup,
                    threads=n,
                    tiled=t,
                )
            )
        except PerceptionError as exc:
            skipped.append(f"{m}/{b}/{s}: {exc}")
    if args.json:
        print(json.dumps({"rows": rows, "skipped": skipped}, indent=1))
    else:
        print(
            f"perception latency, {sum(len(v) for v in images.values())} real images, "
            f"{args.frames} frames each "
            f"(paper: body pose ~20 ms median on an A10 GPU)"
        )
        print(
            f"{'model':<13} {'backend':<8} {'thr':>3} {'imgsz':>5} {'p50 ms':>8} {'p99 ms':>8} {'net p50':>8} "
            f"{'net p99':>8} {'cpu p50':>8} {'load':>5}"
        )
        for r in rows:
            print(
                f"{r['model']:<13} {r['backend']:<8} {r['threads'] or '-':>3} {r['imgsz']:>5} {r['p50_ms']:>8.1f} {r['p99_ms']:>8.1f} "
                f"{r['net_p50_ms']:>8.1f} {r['net_p99_ms']:>8.1f} {r['cpu_p50_ms']:>8.1f} "
                f"{r['load_avg_1m'] or 0:>5.1f}"
            )
        for s in skipped:
            print(f"skipped {s}")
    if args.plot and rows:
        _plot(rows, Path(args.plot))
        print(f"plot: {args.plot}", file=sys.stderr)
    return 0


def _threads(s: str) -> list[int | None]:
    return [any_int(x) for x in s.split(",") if x] or [None]


def _csv(kind: type) -> Any:
    return lambda s: [kind(x) for x in s.split(",") if x]


def register(subparsers: Any) -> None:
    p = subparsers.add_parser(
        "perception",
        help="detector ms/frame (p50, p99) per model, backend, size",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument(
        "--models",
        type=_csv(str),
        default=sorted(MODELS),
        help="comma list: person,fire,thermal",
    )
    p.add_argument(
        "--no-tiles", action="store_true", help="skip the tiled rows of the thermal model"
    )
    p.add_argument(
        "--backends", type=_csv(str), default=list(BACKENDS), help="comma list: onnx,torch,tensorrt"
    )
    p.add_argument("--sizes", type=_csv(int), default=[320, 640], help="comma list of input sizes")
    p.add_argument("--frames", type=any_int, default=30)
    p.add_argument("--warmup", type=any_int, default=3)
    p.add_argument(
        "--threads",
        type=_threads,
        default=[None],
        help="comma list of ONNX Runtime intra-op threads, a row each (default: all cores)",
    )
    p.add_argument("--images", nargs="*", default=None)
    p.add_argument("--json", action="store_true")
    p.add_argument("--plot", default=None, help="write a bar chart (PNG)")
    p.set_defaults(func=_run)
