"""``aeroresq bench faults``: one table over a fault matrix, on the fleet logic at virtual time.

Each row runs a fresh fleet: ``n_cds`` coordinators and the base station (the witness)
on a :class:`~companion.fleet.local.LocalNetwork`, a real SQLite request store, and
``n_sds`` service drones, each with its real durable outbox file. SDs detect a person
every ``detect_every_s``; a detection goes to the nearest live CD (the intake stores the
request before it answers, as the coordinator does; here PENDING, the bench does not
route), else to the base station,
else stays in the outbox. One fault is injected at ``fault_at_s``; the run goes on for
``run_s``, then the outboxes are flushed once more.

Columns: **detect_s** (fault to the loss being declared, fleet s), **recover_s** (fault to
every open request on a live owner and every outbox empty again), **lost** (detections
made but neither in an outbox nor in the store, plus stored requests left on a dead
owner), **duplicated** (stored requests beyond one per detection), **split** (intervals
with two acting clients).

Each row is a list of fault specs in the one grammar (:mod:`sitl.fault_spec`, e.g.
``kill:client@20``, ``cut:client@20+60``), fired by the one scheduler
(:mod:`sitl.fault_schedule`) on the bench's virtual clock. ``kill_store_node`` runs on a
throwaway IoTDB 3+3 cluster of its own (replication 3, ports above ci-start's, a temp
folder; never the shared one): ``datanode:1@20`` is a ``kill -9`` of one DataNode while
the fleet writes. Its times are wall seconds (IoTDB's own failure detector runs on the
wall clock): detect_s until ``show cluster`` no longer lists the node Running, recover_s
until every acknowledged detection reads back from the store again.
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
import tempfile
import threading
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
from tqdm import tqdm

from companion.fleet.election import Role
from companion.fleet.heartbeat import HeartbeatConfig
from companion.fleet.local import LocalFleet
from companion.fleet.membership import CdLoss
from companion.fleet.recovery import OPEN_STATUSES, RecoveryService
from companion.sd.outbox import Outbox, OutboxEntry
from companion.store import open_store
from companion.store.base import Request, RequestStatus, RequestStore
from missions.cliutil import positive_int
from missions.clock import VirtualClock
from sitl.fault_schedule import FaultActions, FaultSchedule
from sitl.fault_spec import FaultError, FaultSpec, parse_faults
from sitl.iotdb.cluster import free_port_offset, start_cluster
from sitl.iotdb.errors import IoTDBServerError

BS = "bs"
# Each row's faults, ``{t}`` the fault time (fleet s), and what the row shows.
ROWS: dict[str, tuple[tuple[str, ...], str]] = {
    "kill_sd": (("kill:sd0@{t}",), "sd0 killed, restarted by its service manager after 10 s"),
    "kill_cd": (("kill:server@{t}",), "a server"),
    "kill_client": (("kill:client@{t}",), "the client"),
    "kill_bs": (("kill:bs@{t}",), "the witness dies; an odd view keeps its own majority"),
    "kill_last_cd": (
        ("kill:client@{t}", "kill:client@{t30}", "kill:client@{t60}"),
        "every CD killed 30 s apart: the base station ends with all",
    ),
    "cut": (("cut:client@{t}+60",), "the client cut off for 60 s, then healed"),
    "battery": (("battery:server@{t}",), "a server's battery failsafe landing, seen by its link"),
    "link": (("link:server@{t}",), "a server's MAVLink link lost for good, seen by the client"),
    "kill_store_node": (
        ("datanode:1@{t}",),
        "kill -9 of DataNode 1 of a throwaway IoTDB 3+3 (replication 3); wall s",
    ),
}
FAULTS = tuple(ROWS)
SD_RESTART_S = 10.0


@dataclass
class Row:
    fault: str
    detect_s: float | None
    recover_s: float | None
    made: int
    acked: int
    in_outboxes: int
    lost: int
    duplicated: int
    split: int
    note: str = ""


class _Fleet:
    def __init__(
        self, *, n_cds: int, n_sds: int, dirpath: Path, interval_s: float, store_uri: str = ""
    ) -> None:
        self.cfg = HeartbeatConfig(interval_s=interval_s, miss_count=3)
        self.store: RequestStore = open_store(store_uri or f"sqlite:{dirpath / 'fleet.sqlite'}")
        self.services: dict[str, RecoveryService] = {}
        self.cd_ids = [f"cd{i}" for i in range(n_cds)]
        self.fleet = LocalFleet(
            cd_ids=self.cd_ids,
            clock=VirtualClock(),
            config=self.cfg,
            on_lost=self._lost,
            witness=BS,
        )
        self.clock = self.fleet.clock
        for cd, node in self.fleet.nodes.items():
            self.services[cd] = RecoveryService(node=node, store=self.store, clock=self.clock)
        self.dir = dirpath
        self.sd_ids = [f"sd{i}" for i in range(n_sds)]
        self.outboxes = {sd: self._open(sd) for sd in self.sd_ids}
        self.sd_dead: set[str] = set()
        self.restarts: list[tuple[float, str]] = []  # (fleet s, SD) its service manager restarts
        self.losses: list[CdLoss] = []
        self.split = 0

    def _open(self, sd: str) -> Outbox:
        return Outbox(path=self.dir / f"{sd}.sqlite", sd_id=sd, clock=self.clock, max_backoff_s=8.0)

    def _lost(self, loss: CdLoss) -> None:
        self.losses.append(loss)
        self.services[loss.detected_by].handle(loss)

    def live(self, node: str) -> bool:
        return node not in self.fleet.network.dead

    def receivers(self, sd: str) -> list[str]:
        # "Nearest" is a fixed order per SD; the base station comes last.
        k = int(sd[2:]) % len(self.cd_ids)
        return [*self.cd_ids[k:], *self.cd_ids[:k], BS]

    def intake(self, node: str, e: OutboxEntry, attempt: int) -> str:
        """A receiver's intake: the request's row under its id (or the stored one on resend)."""
        n = self.fleet.nodes[node]
        if n.role is Role.EVICTED:
            raise RuntimeError("evicted")
        if attempt > 1 and self.store.get(e.r_id) is not None:
            return e.r_id
        self.store.put(
            Request(
                r_id=e.r_id,
                t_d_s=e.t_d_s,
                lambda_d=(e.lat_deg, e.lon_deg),
                s_id=e.sd_id,
                c_id_e=node,
                c_id_p=node,
                status=RequestStatus.PENDING,
            )
        )
        return e.r_id

    def flush(self, sd: str) -> None:
        if sd in self.sd_dead:
            return
        box = self.outboxes[sd]
        for e in box.due():
            attempt = box.begin_attempt(e.detection_id)
            for i, node in enumerate(self.receivers(sd)):
                if i:
                    attempt = box.begin_attempt(e.detection_id)
                if not self.fleet.network.can_talk(sd, node) or node not in self.fleet.nodes:
                    continue
                try:
                    r_id = self.intake(node, e, attempt)
                except Exception:  # refused, or its store write failed: no acknowledgement
                    continue
                box.acked(e.detection_id, r_id=r_id, taken_by=node, duplicate=False)
                break
            else:
                box.failed(e.detection_id, error="nobody answered")

    def step(self, *, detect: bool) -> None:
        self.fleet.step()
        for cd, svc in self.services.items():
            if self.live(cd):
                svc.sweep()
        if len([n for n in self.fleet.alive() if n.role is Role.CLIENT and n.has_lease()]) > 1:
            self.split += 1
        for i, sd in enumerate(self.sd_ids):
            if sd in self.sd_dead:
                continue
            if detect:
                self.outboxes[sd].add(
                    t_d_s=self.clock.wall(),
                    lat_deg=34.0 + 1e-4 * i,
                    lon_deg=-118.5,
                    conf=0.9,
                    detector="bench",
                )
            self.flush(sd)

    def gone(self) -> set[str]:
        """Dead nodes, and CDs the acting client evicted (a healed cut CD must hold nothing)."""
        out = set(self.fleet.network.dead)
        for n in self.fleet.alive():
            if n.role is Role.CLIENT and n.has_lease():
                out |= set(n.evicted)
        return out

    def open_on_gone(self) -> int:
        gone = self.gone()
        return sum(1 for r in self.store.list(statuses=list(OPEN_STATUSES)) if r.c_id_p in gone)

    def settled(self) -> bool:
        return self.open_on_gone() == 0 and all(
            self.outboxes[sd].counts().pending == 0 for sd in self.sd_ids if sd not in self.sd_dead
        )

    def close(self) -> None:
        for b in self.outboxes.values():
            b.close()
        self.store.close()


def run_fault(
    fault: str,
    *,
    n_cds: int = 3,
    n_sds: int = 6,
    interval_s: float = 2.0,
    fault_at_s: float = 20.0,
    run_s: float = 120.0,
    detect_every_s: float = 4.0,
) -> Row:
    """One row of the matrix (see the module docstring)."""
    if fault not in ROWS:
        raise ValueError(f"unknown fault {fault!r}: one of {', '.join(FAULTS)}")
    templates, note = ROWS[fault]
    t = fault_at_s
    specs = parse_faults([x.format(t=t, t30=t + 30.0, t60=t + 60.0) for x in templates])
    if fault == "kill_store_node":
        return _store_node_row(specs, note=note, n_cds=n_cds, n_sds=n_sds, interval_s=interval_s)
    tmp = Path(tempfile.mkdtemp(prefix=f"bench-faults-{fault}-"))
    f = _Fleet(n_cds=n_cds, n_sds=n_sds, dirpath=tmp, interval_s=interval_s)
    try:
        sched = FaultSchedule(specs, clock=f.clock, actions=_actions(f))
        return _run(f, sched, fault=fault, note=note, interval_s=interval_s, run_s=run_s,
                    detect_every_s=detect_every_s)  # fmt: skip
    finally:
        f.close()
        shutil.rmtree(tmp, ignore_errors=True)


def _run(
    f: _Fleet,
    sched: FaultSchedule,
    *,
    fault: str,
    note: str,
    interval_s: float,
    run_s: float,
    detect_every_s: float,
    clock: Callable[[], float] | None = None,
    fault_at: Callable[[], float | None] | None = None,
) -> Row:
    """Step the fleet for ``run_s``, firing ``sched``.

    ``clock`` and ``fault_at`` (when the fault struck, on ``clock``) time a row on another
    clock than the fleet's (the store node's: wall s); detection is then the caller's.
    """
    now_fn = clock or f.clock.monotonic
    recovered_at: float | None = None
    steps = int(run_s / interval_s)
    every = max(1, int(detect_every_s / interval_s))
    needs_loss = fault not in ("kill_sd", "kill_bs", "kill_store_node")
    for k in range(steps):
        sched.run_due()
        for at, sd in [r for r in f.restarts if r[0] <= f.clock.monotonic()]:
            f.restarts.remove((at, sd))
            f.outboxes[sd] = f._open(sd)  # the restarted process reopens its outbox
            f.sd_dead.discard(sd)
        f.step(detect=k % every == 0)
        fired = sched.fired
        if (
            fired
            and recovered_at is None
            and ((not sched.pending() and not f.restarts) or fault == "cut")  # before the heal
            and (f.losses or not needs_loss)
            and f.settled()
        ):
            recovered_at = now_fn()
    for _ in range(int(30.0 / interval_s)):  # drain the outboxes without new detections
        f.step(detect=False)
    made = acked = pending = 0
    for b in f.outboxes.values():
        c = b.counts()
        made, acked, pending = made + c.made, acked + c.acked, pending + c.pending
    stored = f.store.list()
    acked_ids = {r for b in f.outboxes.values() for r in b.acked_r_ids()}
    lost = (made - acked - pending) + len(acked_ids - {r.r_id for r in stored}) + f.open_on_gone()
    per_detection = len(stored) - len({r.r_id for r in stored})
    losses = [lo for lo in f.losses if lo.cd_id != BS]
    fired_at = sched.fired[0].t_mono_s if sched.fired else None
    if fault_at is not None:
        fired_at = fault_at()
    detect_s = (
        None
        if fired_at is None or not losses or fault_at is not None
        else round(min(lo.detected_at_s for lo in losses) - fired_at, 1)
    )
    errors = [x.error for x in sched.fired if x.error]
    return Row(
        fault=fault,
        detect_s=detect_s,
        recover_s=None
        if recovered_at is None or fired_at is None
        else round(recovered_at - fired_at, 1),
        made=made,
        acked=acked,
        in_outboxes=pending,
        lost=lost,
        duplicated=per_detection,
        split=f.split,
        note=note + (f" (errors: {'; '.join(errors)})" if errors else ""),
    )


def _actions(f: _Fleet) -> FaultActions:
    """The bench's way of carrying out each kind, over the local network of the fleet logic."""
    net = f.fleet.network

    def client() -> str:
        return next(
            (n.cd_id for n in f.fleet.alive() if n.role is Role.CLIENT and not n.is_witness),
            next((c for c in f.cd_ids if f.live(c)), f.cd_ids[0]),
        )

    def resolve(target: str) -> str:
        if target == "client":
            return client()
        if target == "server":
            c = client()
            live = [x for x in f.cd_ids if x != c and f.live(x)]
            if not live:
                raise FaultError("no live heartbeat server is left to resolve 'server'")
            return live[0]
        return target

    def kill(drone: str) -> None:
        if drone in f.outboxes:  # an SD: kill -9, only what is on disk survives
            f.sd_dead.add(drone)
            f.outboxes[drone].close()
            f.restarts.append((f.clock.monotonic() + SD_RESTART_S, drone))
        else:
            net.kill(drone)

    def cut(drone: str) -> None:
        net.partition({drone}, {*f.cd_ids, BS, *f.sd_ids} - {drone})

    def gone_with_its_link(drone: str, *_: Any) -> None:
        # A battery failsafe landing, or a MAVLink link lost: the drone leaves the fleet, and the
        # client's link to it says so at once.
        watcher = client()
        net.kill(drone)
        if watcher != drone:
            f.fleet.nodes[watcher].link_lost(drone)

    return FaultActions(
        kill=kill,
        cut=cut,
        restore=lambda drone: net.heal(),
        drain_battery=gone_with_its_link,
        vehicle_fault=gone_with_its_link,
        resolve=resolve,
    )


def _store_node_row(
    specs: list[FaultSpec], *, note: str, n_cds: int, n_sds: int, interval_s: float
) -> Row:
    """``kill_store_node`` on a throwaway IoTDB 3+3 cluster (see the module docstring)."""
    tmp = Path(tempfile.mkdtemp(prefix="bench-faults-store-node-"))
    try:
        cluster = start_cluster(
            n_nodes=3,
            base_dir=tmp / "iotdb",
            replication=3,
            port_offset=free_port_offset(3),
            name="benchfaults",
            progress=False,
        )
    except (IoTDBServerError, OSError) as exc:
        shutil.rmtree(tmp, ignore_errors=True)
        return Row("kill_store_node", None, None, 0, 0, 0, 0, 0, 0, f"not run: {exc}")
    db = f"benchfaults_{int(time.time())}"
    f = _Fleet(
        n_cds=n_cds,
        n_sds=n_sds,
        dirpath=tmp,
        interval_s=interval_s,
        store_uri=f"iotdb:{','.join(cluster.node_urls)}/{db}",
    )
    t_kill: list[float] = []
    detected: list[float] = []

    def stop_datanode(i: int) -> None:
        cluster.stop_datanode(i)  # SIGKILL
        t_kill.append(time.monotonic())
        threading.Thread(target=watch, name="store-node-watch", daemon=True).start()

    def watch() -> None:  # IoTDB's own detector: the killed node is no longer Running
        while t_kill and not detected:
            try:
                rows = cluster.show_cluster()
            except Exception:
                rows = []
            dn = [r for r in rows if r.node_type == "DataNode"]
            if dn and any(r.status != "Running" for r in dn):
                detected.append(time.monotonic())
                return
            time.sleep(0.5)

    try:
        sched = FaultSchedule(
            specs, clock=f.clock, actions=FaultActions(stop_datanode=stop_datanode)
        )
        t0 = time.monotonic()
        row = _run(f, sched, fault="kill_store_node", note=note, interval_s=interval_s,
                   run_s=120.0, detect_every_s=4.0, clock=time.monotonic,
                   fault_at=lambda: t_kill[0] if t_kill else None)  # fmt: skip
        deadline = time.monotonic() + 60.0
        while t_kill and not detected and time.monotonic() < deadline:
            time.sleep(0.5)
        # recover_s (from _run): every outbox empty again, its rows written through the two
        # surviving replicas; lost (from _run) reads every acknowledged row back.
        if t_kill:
            row.detect_s = round(detected[0] - t_kill[0], 1) if detected else None
        row.note += f"; {time.monotonic() - t0:.0f} s wall in all"
        return row
    finally:
        f.close()
        cluster.stop()
        shutil.rmtree(tmp, ignore_errors=True)


def run(args: argparse.Namespace) -> int:
    faults = [x for x in (args.faults or ",".join(FAULTS)).split(",") if x]
    bad = [x for x in faults if x not in FAULTS]
    if bad:
        raise SystemExit(f"bench faults: unknown fault(s) {bad}; choose from {', '.join(FAULTS)}")
    rows: list[Row] = []
    for name in tqdm(faults, desc="faults", unit="fault", disable=args.json):
        rows.append(run_fault(name, n_cds=args.cds, n_sds=args.sds))
    if args.plot:
        print(f"plot: {plot_rows(rows, Path(args.plot))}", file=sys.stderr)
    if args.json:
        print(json.dumps([asdict(r) for r in rows], indent=1))
        return 0
    print(
        f"{args.cds} CDs + the base station (witness), {args.sds} SDs with outboxes, SQLite store "
        "(kill_store_node: IoTDB 3+3, wall s); heartbeat 2 s x 3 misses; times in fleet seconds "
        "(virtual clock)"
    )
    print(_table(rows))
    return 0


def plot_rows(rows: list[Row], path: Path) -> Path:
    """Detection and recovery time per fault, lost and duplicated written on the bars (PNG)."""
    # deferred: loads PIL, matplotlib only when needed
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = [r.fault for r in rows]
    det = np.array([np.nan if r.detect_s is None else r.detect_s for r in rows])
    rec = np.array([np.nan if r.recover_s is None else r.recover_s for r in rows])
    x = np.arange(len(rows))
    fig, ax = plt.subplots(figsize=(9, 4))
    ax.bar(x - 0.2, det, 0.4, label="detected after (s)")
    ax.bar(x + 0.2, rec, 0.4, label="recovered after (s)")
    for i, r in enumerate(rows):
        top = np.nanmax([det[i], rec[i], 0.0])
        ax.text(i, top + 1, f"lost {r.lost}\ndup {r.duplicated}", ha="center", fontsize=7)
    ax.set_ylim(0, float(np.nanmax([*det, *rec, 1.0])) * 1.35 + 2.0)
    ax.set_xticks(x, names, rotation=30, ha="right")
    ax.set_ylabel("seconds (fleet; kill_store_node: wall)")
    ax.set_title("aeroresq bench faults: detection and recovery per fault")
    ax.legend()
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def _table(rows: list[Row]) -> str:
    def fmt(v: object) -> str:
        return "-" if v is None else str(v)

    head = [
        "fault",
        "detect_s",
        "recover_s",
        "made",
        "acked",
        "outbox",
        "lost",
        "dup",
        "split",
        "note",
    ]
    lines = [
        [
            r.fault,
            fmt(r.detect_s),
            fmt(r.recover_s),
            str(r.made),
            str(r.acked),
            str(r.in_outboxes),
            str(r.lost),
            str(r.duplicated),
            str(r.split),
            r.note,
        ]
        for r in rows
    ]
    widths = [max(len(h), *(len(x[i]) for x in lines)) for i, h in enumerate(head)]
    out = ["  ".join(h.ljust(w) for h, w in zip(head, widths, strict=True))]
    out += ["  ".join(c.ljust(w) for c, w in zip(x, widths, strict=True)) for x in lines]
    return "\n".join(out)


def register(subparsers: Any) -> None:
    p = subparsers.add_parser(
        "faults",
        help="fault matrix: detection, recovery, lost, duplicated (fleet logic, virtual time)",
        description=__doc__.split("\n\n")[0] if __doc__ else None,
    )
    p.add_argument("--faults", default=None, help=f"comma-separated subset of {', '.join(FAULTS)}")
    p.add_argument("--cds", type=positive_int, default=3, help="coordinators (default 3)")
    p.add_argument("--sds", type=positive_int, default=6, help="service drones (default 6)")
    p.add_argument("--json", action="store_true", help="print the rows as JSON")
    p.add_argument("--plot", default=None, metavar="PNG", help="also draw the rows to this PNG")
    p.set_defaults(func=run)
