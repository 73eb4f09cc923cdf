"""Start and stop IoTDB clusters on loopback: a single node or N ConfigNodes + N DataNodes.

>>> c = start_cluster(n_nodes=3, base_dir=Path("/tmp/iot"), replication=3)  # doctest: +SKIP
>>> c.node_urls                                                               # doctest: +SKIP
['127.0.0.1:6667', '127.0.0.1:6668', '127.0.0.1:6669']
>>> c.stop_datanode(0); c.stop()                                              # doctest: +SKIP
"""

from __future__ import annotations

import contextlib
import shutil
import signal
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from tqdm import tqdm

from sitl.iotdb.assemble import IOTDB_VERSION, assemble, lib_dir
from sitl.iotdb.errors import IoTDBServerError
from sitl.iotdb.node import (
    NodeKind,
    NodeProcess,
    NodeSpec,
    PortPlan,
    check_ports_free,
    find_java,
)

SINGLE_PORT_OFFSET = 100
"""The single node's ports sit 100 above the cluster's (rpc 6767, cn 10810)."""


@dataclass
class ClusterNodeStatus:
    node_id: int
    node_type: str
    status: str
    internal_port: int


@dataclass
class IoTDBCluster:
    """A running set of IoTDB nodes started by this module (or re-attached from a state file)."""

    name: str
    base_dir: Path
    replication: int
    config_nodes: list[NodeProcess]
    data_nodes: list[NodeProcess]
    version: str = IOTDB_VERSION
    startup_s: dict[str, float] = field(default_factory=dict)

    @property
    def node_urls(self) -> list[str]:
        """Client RPC endpoints of the DataNodes, ``"127.0.0.1:6667"`` ..."""
        return [dn.spec.url for dn in self.data_nodes]

    @property
    def pids(self) -> list[int]:
        return [n.pid for n in self.config_nodes + self.data_nodes]

    def live_node_urls(self) -> list[str]:
        return [dn.spec.url for dn in self.data_nodes if dn.alive()]

    def stop_datanode(self, i: int, *, sig: int = signal.SIGKILL) -> None:
        """Kill DataNode ``i`` by PID (``kill -9`` unless ``sig`` says otherwise)."""
        self.data_nodes[i].kill(sig=sig)

    def stop_confignode(self, i: int, *, sig: int = signal.SIGKILL) -> None:
        self.config_nodes[i].kill(sig=sig)

    def restart_datanode(self, i: int, *, timeout_s: float = 120.0, attempts: int = 3) -> float:
        """Start DataNode ``i`` again on its old data directory; returns seconds to ready.

        A DataNode that rejoins while the ConfigNodes still mark it Unknown can fail its
        start-up ("Stream Closed" pulling the configuration); it is killed and tried again.
        """
        old = self.data_nodes[i]
        if old.alive():
            raise IoTDBServerError(f"{old.spec.name} (pid {old.pid}) is still running")
        t0 = time.monotonic()
        for attempt in range(1, attempts + 1):
            node = NodeProcess.launch(old.spec, java=find_java(), lib=lib_dir(self.version))
            self.data_nodes[i] = node
            try:
                node.wait_ready(timeout_s=max(1.0, timeout_s - (time.monotonic() - t0)))
                return time.monotonic() - t0
            except IoTDBServerError:
                node.kill()
                if attempt == attempts or time.monotonic() - t0 > timeout_s:
                    raise
                time.sleep(2.0)
        raise AssertionError("unreachable")

    def show_cluster(self, *, timeout_s: float = 5.0) -> list[ClusterNodeStatus]:
        """``show cluster`` through any live DataNode."""
        # deferred: loads iotdb, pandas only when needed
        from iotdb.Session import Session

        urls = self.live_node_urls()
        if not urls:
            raise IoTDBServerError(f"cluster {self.name}: no DataNode is alive")
        session = Session.init_from_node_urls(
            urls, "root", "root", connection_timeout_in_ms=int(timeout_s * 1000)
        )
        session.open(False)
        try:
            rows: list[ClusterNodeStatus] = []
            with session.execute_query_statement("show cluster") as ds:
                while ds.has_next():
                    f = ds.next().get_fields()
                    rows.append(
                        ClusterNodeStatus(
                            node_id=int(f[0].get_object_value(f[0].get_data_type())),
                            node_type=str(f[1]),
                            status=str(f[2]),
                            internal_port=int(str(f[4])),
                        )
                    )
            return rows
        finally:
            session.close()

    def wait_running(self, *, timeout_s: float = 120.0) -> float:
        """Poll ``show cluster`` until every node of this cluster reports Running."""
        t0 = time.monotonic()
        want = len(self.config_nodes) + len(self.data_nodes)
        last: object = None
        while time.monotonic() - t0 < timeout_s:
            try:
                rows = self.show_cluster()
                last = [(r.node_type, r.status) for r in rows]
                if len(rows) >= want and all(r.status == "Running" for r in rows):
                    return time.monotonic() - t0
            except Exception as e:  # not up yet: the session cannot open
                last = e
            time.sleep(0.5)
        raise IoTDBServerError(f"cluster {self.name} not Running after {timeout_s:.0f} s: {last}")

    def stop(self, *, sig: int = signal.SIGKILL) -> None:
        """Stop every node by PID (DataNodes first)."""
        errors = []
        for node in [*self.data_nodes, *self.config_nodes]:
            try:
                node.kill(sig=sig)
            except (IoTDBServerError, OSError) as e:
                errors.append(str(e))
        if errors:
            raise IoTDBServerError("; ".join(errors))

    def to_state(self) -> dict[str, Any]:
        return {
            "name": self.name,
            "version": self.version,
            "base_dir": str(self.base_dir),
            "replication": self.replication,
            "node_urls": self.node_urls,
            "startup_s": self.startup_s,
            "config_nodes": [{"pid": n.pid, "spec": n.spec.to_dict()} for n in self.config_nodes],
            "data_nodes": [{"pid": n.pid, "spec": n.spec.to_dict()} for n in self.data_nodes],
        }

    @classmethod
    def from_state(cls, d: dict[str, Any]) -> IoTDBCluster:
        def nodes(key: str) -> list[NodeProcess]:
            return [NodeProcess(NodeSpec.from_dict(n["spec"]), int(n["pid"])) for n in d[key]]

        return cls(
            name=d["name"],
            base_dir=Path(d["base_dir"]),
            replication=int(d["replication"]),
            config_nodes=nodes("config_nodes"),
            data_nodes=nodes("data_nodes"),
            version=d.get("version", IOTDB_VERSION),
            startup_s=dict(d.get("startup_s", {})),
        )


def free_port_offset(n_nodes: int, *, start: int = 200, stop: int = 3000, step: int = 100) -> int:
    """The first port offset (from ``start``, in ``step``s) whose whole plan is free right now.

    For test and emulation clusters that must not collide with ci-start's (offsets 0 and 100)
    or with each other. Two processes asking at the same moment can still pick the same one;
    the loser's start fails with the busy port named.
    """
    for offset in range(start, stop, step):
        ports = [
            p for i in range(n_nodes) for kind in NodeKind for p in PortPlan(i, offset).ports(kind)
        ]
        try:
            check_ports_free(ports)
        except IoTDBServerError:
            continue
        return offset
    raise IoTDBServerError(f"no free IoTDB port offset in {start}..{stop}")


DATANODE_HEAP_MB = 768


def start_cluster(
    *,
    n_nodes: int,
    base_dir: Path,
    replication: int,
    port_offset: int = 0,
    data_consensus: str | None = None,
    heap_mb: int = 256,
    datanode_heap_mb: int = DATANODE_HEAP_MB,
    name: str | None = None,
    timeout_s: float = 180.0,
    progress: bool = True,
) -> IoTDBCluster:
    """Start ``n_nodes`` ConfigNodes and ``n_nodes`` DataNodes on loopback and wait until Running.

    Parameters
    ----------
    n_nodes : ConfigNodes and DataNodes each (1 for a single node, 3 for the paper's cluster).
    base_dir : node directories go under it; it is wiped first (ports and replication are
        first-start settings of IoTDB).
    replication : schema and data replication factor (<= n_nodes).
    port_offset : added to every port of the plan (0: rpc 6667.., 100: rpc 6767..).
    data_consensus : "ratis" (strong, quorum writes; the default when replication > 1) or "iot"
        (IoTDB's asynchronous IoTConsensus; the default for a single node).
    heap_mb : -Xms/-Xmx and MaxDirectMemorySize of every ConfigNode.
    datanode_heap_mb : the same for every DataNode. At 256 MB a DataNode under a LARGE
        fleet's writes spent seconds in full GCs (old generation 85-90 % full).
    timeout_s : for the whole start-up.

    Raises
    ------
    IoTDBServerError : assembling or a node failed; nodes already started are stopped.
    """
    if not 1 <= replication <= n_nodes:
        raise IoTDBServerError(f"replication must be in 1..n_nodes={n_nodes}, got {replication}")
    if not 1 <= n_nodes <= 10:
        raise IoTDBServerError(f"n_nodes must be in 1..10, got {n_nodes}")
    consensus = data_consensus or ("ratis" if replication > 1 else "iot")
    t_start = time.monotonic()
    lib = assemble(progress=progress)
    java = find_java()
    base_dir = Path(base_dir).resolve()
    if base_dir.exists():
        shutil.rmtree(base_dir)
    base_dir.mkdir(parents=True)
    cname = name or f"aeroresq{port_offset}"
    seed = f"127.0.0.1:{PortPlan(0, port_offset).cn_internal_port}"

    def spec(kind: NodeKind, i: int) -> NodeSpec:
        return NodeSpec(
            kind=kind,
            index=i,
            home=base_dir / f"{'cn' if kind is NodeKind.CONFIGNODE else 'dn'}{i}",
            seed=seed,
            ports=PortPlan(i, port_offset),
            cluster_name=cname,
            schema_replication=replication,
            data_replication=replication,
            data_consensus=consensus,
            heap_mb=datanode_heap_mb if kind is NodeKind.DATANODE else heap_mb,
            direct_mb=datanode_heap_mb if kind is NodeKind.DATANODE else heap_mb,
        )

    cluster = IoTDBCluster(
        name=cname, base_dir=base_dir, replication=replication, config_nodes=[], data_nodes=[]
    )
    bar = tqdm(
        total=2 * n_nodes + 1,
        desc=f"IoTDB {cname} start",
        file=sys.stderr,
        disable=not progress,
        unit=" nodes",
    )

    def remaining() -> float:
        left = timeout_s - (time.monotonic() - t_start)
        if left <= 0:
            raise IoTDBServerError(f"IoTDB {cname} start-up exceeded {timeout_s:.0f} s")
        return left

    try:
        # The seed ConfigNode first; the others join it; then the DataNodes.
        cluster.config_nodes.append(
            NodeProcess.launch(spec(NodeKind.CONFIGNODE, 0), java=java, lib=lib)
        )
        cluster.config_nodes[0].wait_ready(timeout_s=remaining())
        bar.update(1)
        cluster.startup_s["seed_confignode"] = time.monotonic() - t_start
        for i in range(1, n_nodes):
            cluster.config_nodes.append(
                NodeProcess.launch(spec(NodeKind.CONFIGNODE, i), java=java, lib=lib)
            )
        for i in range(n_nodes):
            cluster.data_nodes.append(
                NodeProcess.launch(spec(NodeKind.DATANODE, i), java=java, lib=lib)
            )
        for node in [*cluster.config_nodes[1:], *cluster.data_nodes]:
            node.wait_ready(timeout_s=remaining())
            bar.update(1)
        cluster.wait_running(timeout_s=remaining())
        bar.update(1)
    except BaseException:
        bar.close()
        with contextlib.suppress(IoTDBServerError):
            cluster.stop()
        raise
    bar.close()
    cluster.startup_s["total"] = time.monotonic() - t_start
    return cluster


def start_single(
    *,
    base_dir: Path,
    port_offset: int = SINGLE_PORT_OFFSET,
    heap_mb: int = 256,
    datanode_heap_mb: int = DATANODE_HEAP_MB,
    timeout_s: float = 120.0,
    progress: bool = True,
) -> IoTDBCluster:
    """One ConfigNode + one DataNode, replication 1 (client at ``127.0.0.1:6767`` by default)."""
    return start_cluster(
        n_nodes=1,
        base_dir=base_dir,
        replication=1,
        port_offset=port_offset,
        heap_mb=heap_mb,
        datanode_heap_mb=datanode_heap_mb,
        name="aeroresq-single",
        timeout_s=timeout_s,
        progress=progress,
    )
