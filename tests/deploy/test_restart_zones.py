"""Safe zones the operator added and closed from the map survive a CD killed with -9 and
started again from its file (what ``Restart=on-failure`` does).

Real parts: ``aeroresq companion run`` of a CD file (SQLite store, or IoTDB on the CI
single node, marked ``iotdb``; the Paradise ground map, the 08:30 fire), the map's own actions (:class:`SafeZoneActions`: ``AddSafeZone``, and a
closure as ``UpdatePerimeter``) over gRPC, ``SIGKILL`` of the process group. What the
restarted CD does is read from its store: where it routes a new request. On IoTDB the
changes are the fleet's: a second CD started afterwards from its own file applies them too.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import uuid
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from deploy_helpers import wait_for

from companion.deploy.tomlwrite import dump_config

CLI = [sys.executable, "-c", "import sys; from groundstation.cli import main; sys.exit(main())"]
PERSON = (39.7596, -121.6219)


@pytest.fixture(params=["sqlite", pytest.param("iotdb", marks=pytest.mark.iotdb)])
def store_uri(request: pytest.FixtureRequest, tmp_path: Path) -> Iterator[str]:
    if request.param == "sqlite":
        yield f"sqlite:{tmp_path / 'cd0.sqlite'}"
        return
    from companion.store.iotdb import IoTDBRequestStore
    from sitl.iotdb import IoTDBCluster, load_state

    state = load_state()
    if state is None or "single" not in state:
        pytest.skip("no IoTDB single node (python -m sitl.iotdb ci-start)")
    nodes = IoTDBCluster.from_state(state["single"]).node_urls
    db = "t_" + uuid.uuid4().hex[:12]
    yield f"iotdb:{','.join(nodes)}/{db}"
    s = IoTDBRequestStore(nodes, database=db)
    s.drop_database()
    s.close()


@pytest.mark.slow
def test_a_restarted_cd_applies_the_zones_the_operator_added_and_closed(
    tmp_path: Path, store_uri: str
) -> None:
    from companion.store import open_store
    from groundstation.groundmap import ensure_groundmap
    from groundstation.livemap.actions import SafeZoneActions
    from groundstation.livemap.outdir import load_safe_zones
    from groundstation.livemap.state import LiveState
    from missions.fires import load_fire, safe_zones_path
    from missions.proto import aeroresq_pb2 as pb
    from missions.proto import aeroresq_pb2_grpc as pbg
    from missions.proto.rpc import make_channel

    port_file = tmp_path / "cd0.port"
    events = tmp_path / "cd0.events.jsonl"
    cfg = tmp_path / "cd0.toml"
    cfg.write_text(
        dump_config(
            {
                "drone": {"id": "cd0", "role": "cd"},
                "store": {"uri": store_uri},
                "mission": {
                    "fire": "paradise",
                    "at": "08:30",
                    "groundmap": str(ensure_groundmap("paradise")),
                },
                "fleet": {"listen": "127.0.0.1:0"},
                "logging": {
                    "dir": str(tmp_path / "log"),
                    "port_file": str(port_file),
                    "events": str(events),
                },
            }
        )
    )
    procs: list[subprocess.Popen[bytes]] = []

    def start(conf: Path = cfg, port_file: Path = port_file) -> tuple[subprocess.Popen[bytes], str]:
        port_file.unlink(missing_ok=True)
        err = tmp_path / f"{conf.stem}-{len(procs)}.stderr"
        proc = subprocess.Popen(
            [*CLI, "companion", "run", "--config", str(conf)],
            stdout=subprocess.DEVNULL,
            stderr=open(err, "ab"),  # noqa: SIM115 - the child holds it
            start_new_session=True,
        )
        procs.append(proc)
        port = wait_for(
            "the CD's port", lambda: port_file.exists() and port_file.read_text(), proc, err
        )
        return proc, f"127.0.0.1:{port.strip()}"

    def kill(proc: subprocess.Popen[bytes]) -> None:
        os.killpg(proc.pid, signal.SIGKILL)  # no drain, no goodbye
        proc.wait(10)

    def route(target: str, k: int, proc: subprocess.Popen[bytes]) -> Any:
        """The zone cd0 routes a new person at PERSON to (read from its store)."""
        with make_channel(target) as ch:
            r_id = (
                pbg.CoordinatorStub(ch)
                .SubmitRequest(
                    pb.SubmitRequestRequest(
                        s_id="sd0",
                        t_d_s=1.7e9 + 1000.0 * k,  # apart: not the same person (dedup)
                        location=pb.LatLon(lat_deg=PERSON[0], lon_deg=PERSON[1]),
                    ),
                    timeout=30,
                )
                .r_id
            )
        store = open_store(store_uri)
        try:
            return wait_for(
                f"{r_id} routed",
                lambda: (r := store.get(r_id)) is not None and r.status.value == "ACTIVE" and r,
                proc,
                tmp_path / f"cd0-{len(procs) - 1}.stderr",
            )
        finally:
            store.close()

    live = LiveState()
    live.set_safe_zones(load_safe_zones(safe_zones_path("paradise")))
    fire = json.loads(json.dumps(load_fire("paradise", at="08:30").to_feature()))
    live.set_perimeters([fire], in_force=fire["properties"]["version_id"])
    target = ""
    actions = SafeZoneActions(live, targets=lambda: {"cd0": target})
    try:
        proc, target = start()
        first = route(target, 0, proc)
        # 1. The operator adds a zone on that person's road ahead of them; cd0 is killed.
        z_lat, z_lon = first.lambda_esc[2 * len(first.lambda_esc) // 3]
        added = actions.add("", {"lat": z_lat, "lon": z_lon, "id": "op1"}, "alice")
        assert added["sent_to"] == ["cd0"]
        kill(proc)
        proc, target = start()
        # The restarted CD routes a new person there: it took the zone back from its store.
        assert route(target, 1, proc).safe_zone_id == "op1"
        # 2. The operator closes it; cd0 is killed again.
        closed = actions.close("op1", {}, "bob")
        assert closed["replies"]["cd0"]["ok"], closed
        kill(proc)
        proc, target = start()
        # Added again and closed again: a new person goes elsewhere, as before the zone.
        again = route(target, 2, proc)
        assert again.safe_zone_id not in (None, "op1")
        assert again.safe_zone_id == first.safe_zone_id
        if store_uri.startswith("iotdb:"):  # the fleet's database: a CD that joins later
            cd1 = tmp_path / "cd1.toml"
            cd1.write_text(cfg.read_text().replace("cd0", "cd1"))
            start(cd1, tmp_path / "cd1.port")
            late = wait_for(
                "cd1's restore",
                lambda: (
                    (tmp_path / "cd1.events.jsonl").exists()
                    and "zones_restored" in (tmp_path / "cd1.events.jsonl").read_text()
                ),
                procs[-1],
                tmp_path / "cd1-4.stderr",
            )
            assert late
            got = [
                e
                for e in map(json.loads, (tmp_path / "cd1.events.jsonl").read_text().splitlines())
                if e["kind"] == "zones_restored"
            ]
            assert [(e["zones"], e["perimeter"]) for e in got] == [
                (["op1"], fire["properties"]["version_id"] + "+closed:op1")
            ]
    finally:
        for p in procs:
            if p.poll() is None:
                os.killpg(p.pid, signal.SIGTERM)
                p.wait(60)
    restored = [
        e for e in map(json.loads, events.read_text().splitlines()) if e["kind"] == "zones_restored"
    ]
    assert [(e["zones"], e["perimeter"]) for e in restored] == [
        ([], None),
        (["op1"], None),
        (["op1"], fire["properties"]["version_id"] + "+closed:op1"),
    ]
