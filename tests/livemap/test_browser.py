"""The live map in headless Chromium, on a real SMALL emulation (live) and then its replay.

One emulation (Paradise 07:45, SMALL, 300 s survey, a CD killed at 60 s) serves every test: the live
page while the fleet works, the operator closing a safe zone and adding one from the page, then a replay
of the finished run's event logs. Screenshots go to out/test-artifacts/.
"""

from __future__ import annotations

import collections
import json
import os
import signal
import subprocess
import sys
import time
import urllib.request
from collections.abc import Iterator
from typing import Any

import pytest
from livemap_browser import console_errors, make_driver, screenshot, wait_for

pytestmark = pytest.mark.slow


def _api(base: str, path: str) -> Any:
    with urllib.request.urlopen(base + path, timeout=30) as r:
        return json.loads(r.read())


@pytest.fixture(scope="module")
def emulation(tmp_path_factory: pytest.TempPathFactory) -> Iterator[dict[str, Any]]:
    out = tmp_path_factory.mktemp("livemap") / "emu"
    cmd = [
        sys.executable,
        "-c",
        "import sys; from groundstation.cli import main; sys.exit(main())",
        "emulate",
        "--fire", "paradise", "--at", "07:45", "--fleet", "small", "--ignore-energy",
        "--duration", "300", "--max-time", "9000", "--speedup", "10",
        "--fault", "kill:cd1@60",
        "--map", "0",
        "--out", str(out),
    ]  # fmt: skip
    log = open(out.parent / "emulate.log", "wb")  # noqa: SIM115 - closed below
    p = subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT, start_new_session=True)
    try:
        port_file = out / "status" / "map.port"
        wait_for(lambda: port_file.exists() or p.poll() is not None, timeout_s=180, what="map.port")
        assert p.poll() is None, (out.parent / "emulate.log").read_text()[-3000:]
        base = f"http://127.0.0.1:{port_file.read_text().strip()}"
        # People routed to a safe zone, and the SDs' survey over (the picture stops growing).
        wait_for(
            lambda: sum(e["state"] == "ACTIVE" for e in _api(base, "/api/state")["evacuees"]) >= 3,
            timeout_s=240,
            what="ACTIVE requests",
            every_s=1.0,
        )
        yield {"out": out, "base": base, "proc": p}
    finally:
        if p.poll() is None:
            os.killpg(p.pid, signal.SIGTERM)
            try:
                p.wait(120)
            except subprocess.TimeoutExpired:
                os.killpg(p.pid, signal.SIGKILL)
                p.wait(10)
        log.close()


@pytest.fixture(scope="module")
def driver() -> Iterator[Any]:
    d = make_driver()
    try:
        yield d
    finally:
        d.quit()


def _open(driver: Any, base: str) -> None:
    driver.get(base + "/")
    wait_for(
        lambda: driver.execute_script("return !!(window.livemap && window.livemap.state.ready)"),
        timeout_s=90,
        what="the page's first state",
    )


def _counts_match(driver: Any, base: str) -> dict[str, Any] | None:
    page = driver.execute_script("return window.livemap.counts()")
    st = _api(base, "/api/state")
    want = {
        "drones": len(st["drones"]),
        "evacuees": len(st["evacuees"]),
        "routes": sum(1 for e in st["evacuees"] if len(e["route"]) >= 2),
        "lost": sum(1 for d in st["drones"] if d["lost"]),
        "modes": {
            m: sum(1 for e in st["evacuees"] if (e["mode"] or "unknown") == m)
            for m in ("foot", "car", "unknown")
        },
    }
    got = {k: page[k] for k in want}
    return got if got == want else None


def test_a_telemetry_update_moves_a_drone_on_screen(emulation: dict[str, Any], driver: Any) -> None:
    base = emulation["base"]
    _open(driver, base)
    ids = [d["id"] for d in _api(base, "/api/state")["drones"] if d["id"].startswith("sd")]
    before = {
        i: driver.execute_script("return window.livemap.droneScreen(arguments[0])", i) for i in ids
    }

    def moved() -> float:
        best = 0.0
        for i in ids:
            now = driver.execute_script("return window.livemap.droneScreen(arguments[0])", i)
            if now["t_s"] > before[i]["t_s"]:
                best = max(best, abs(now["x"] - before[i]["x"]) + abs(now["y"] - before[i]["y"]))
        return best if best >= 2.0 else 0.0

    assert wait_for(moved, timeout_s=30, what="a drone moving on screen") >= 2.0


def test_live_page_layers_match_the_state_api(emulation: dict[str, Any], driver: Any) -> None:
    base = emulation["base"]
    _open(driver, base)

    def settled() -> bool:  # the SDs' survey is over: no new requests
        n = len(_api(base, "/api/state")["evacuees"])
        time.sleep(3.0)
        return n == len(_api(base, "/api/state")["evacuees"])

    wait_for(settled, timeout_s=120, what="the survey to end", every_s=0.5)
    got = wait_for(lambda: _counts_match(driver, base), timeout_s=60, what="page == /api/state")
    assert got["drones"] == 13  # SMALL: 3 CDs + 10 SDs
    assert got["evacuees"] > 0 and got["routes"] > 0
    # every request's travel mode came with it (the SDs send it): none unknown, some by car
    assert got["modes"]["unknown"] == 0 and got["modes"]["car"] > 0
    # the roads came from the ground map, the fire version in force is drawn
    n_roads = driver.execute_script(
        "let n = 0; window.livemap.map.eachLayer(l => { if (l.feature && l.feature.properties"
        " && l.feature.properties.highway) n++; }); return n"
    )
    assert n_roads >= 3
    assert driver.find_element("id", "fire-label").text.startswith("camp-nist@07:45")
    assert console_errors(driver) == []


def test_closing_a_safe_zone_in_the_page_reroutes_a_request_in_the_store(
    emulation: dict[str, Any], driver: Any
) -> None:
    from companion.cd.runtime import open_request_store

    base, out = emulation["base"], emulation["out"]
    _open(driver, base)
    st = _api(base, "/api/state")
    heading = collections.Counter(
        e["safe_zone_id"] for e in st["evacuees"] if e["state"] == "ACTIVE" and e["safe_zone_id"]
    )
    zone, _ = heading.most_common(1)[0]
    store = open_request_store(
        f"sqlite:{out / 'store' / 'fleet.sqlite'}"
    )  # faults: one shared file
    try:
        going = {
            r.r_id for r in store.list() if r.status.value == "ACTIVE" and r.safe_zone_id == zone
        }
        assert going
        button = driver.find_element("css selector", f"button.zone-action[data-zone='{zone}']")
        assert button.text == "close"
        button.click()

        def rerouted() -> list[str]:
            return [
                r.r_id
                for r in store.list()
                if r.r_id in going and r.reroutes >= 1 and r.safe_zone_id != zone
            ]

        moved = wait_for(rerouted, timeout_s=90, what=f"a request rerouted away from {zone}")
        assert moved
    finally:
        store.close()
    # the page shows the zone closed, and the timeline says who did it
    wait_for(
        lambda: any(
            not z["open"] for z in _api(base, "/api/state")["safe_zones"] if z["id"] == zone
        ),
        timeout_s=10,
        what="zone closed in the state",
    )
    ops = [e for e in _api(base, "/api/events?since=0")["events"] if e["kind"] == "operator"]
    assert ops and ops[-1]["who"] == "operator" and zone in ops[-1]["text"]
    # the operator's log in the run (a replay shows it)
    assert zone in (out / "events" / "operator.jsonl").read_text()
    time.sleep(1.5)
    screenshot(driver, "livemap_live.png")
    assert console_errors(driver) == []


def test_adding_a_safe_zone_in_the_page_reroutes_a_request_to_it(
    emulation: dict[str, Any], driver: Any
) -> None:
    from selenium.webdriver.common.action_chains import ActionChains

    from companion.cd.runtime import open_request_store

    base, out = emulation["base"], emulation["out"]
    _open(driver, base)
    store = open_request_store(f"sqlite:{out / 'store' / 'fleet.sqlite'}")
    try:
        ahead = [
            r for r in store.list() if r.status.value == "ACTIVE" and len(r.lambda_esc) - r.ind >= 6
        ]
        assert ahead
        # the new zone: a road node two thirds along the longest way still ahead of someone
        r = max(ahead, key=lambda q: len(q.lambda_esc) - q.ind)
        lat, lon = r.lambda_esc[r.ind + 2 * (len(r.lambda_esc) - r.ind) // 3]
        driver.execute_script(
            "window.livemap.map.setView([arguments[0], arguments[1]], 16)", lat, lon
        )
        time.sleep(0.5)
        pt = driver.execute_script(
            "const p = window.livemap.map.latLngToContainerPoint([arguments[0], arguments[1]]);"
            " return [p.x, p.y]",
            lat,
            lon,
        )
        m = driver.find_element("id", "map")
        driver.find_element("id", "add-zone").click()
        ActionChains(driver).move_to_element_with_offset(
            m, int(pt[0] - m.size["width"] / 2), int(pt[1] - m.size["height"] / 2)
        ).click().perform()
        added = wait_for(
            lambda: [z for z in _api(base, "/api/state")["safe_zones"] if z["added_by"]],
            timeout_s=60,
            what="the added zone in the state",
        )
        zid = added[0]["id"]

        def rerouted() -> list[str]:
            return [q.r_id for q in store.list() if q.safe_zone_id == zid and q.reroutes >= 1]

        assert wait_for(rerouted, timeout_s=60, what=f"a request rerouted to {zid}")
    finally:
        store.close()
    ops = [e for e in _api(base, "/api/events?since=0")["events"] if e["kind"] == "operator"]
    assert ops[-1]["who"] == "operator" and f"added safe zone {zid}" in ops[-1]["text"]
    assert "evacuees rerouted" in ops[-1]["text"]
    screenshot(driver, "livemap_added_zone.png")
    assert console_errors(driver) == []


def test_replay_of_the_finished_run(emulation: dict[str, Any], driver: Any) -> None:
    from companion.cd.runtime import open_request_store
    from groundstation.livemap.app import start_replay
    from groundstation.livemap.server import MapConfig

    p, out = emulation["proc"], emulation["out"]
    os.killpg(p.pid, signal.SIGTERM)  # interrupted as an operator would: the CDs drain and stop
    p.wait(180)
    server, replay = start_replay(out, MapConfig(listen="127.0.0.1:0"), speed=200.0)
    try:
        base = f"http://127.0.0.1:{server.port}"
        driver.get("about:blank")
        console_errors(driver)  # drop the live page's reconnects to the stopped emulation
        _open(driver, base)
        wait_for(
            lambda: not _api(base, "/api/state")["clock"]["playing"],
            timeout_s=120,
            what="replay end",
        )
        wait_for(lambda: _counts_match(driver, base), timeout_s=30, what="page == /api/state")
        st = _api(base, "/api/state")
        store = open_request_store(f"sqlite:{out / 'store' / 'fleet.sqlite'}")
        try:
            stored = {r.r_id for r in store.list()}
        finally:
            store.close()
        assert {e["r_id"] for e in st["evacuees"]} == stored  # every request in the store
        kinds = collections.Counter(e["kind"] for e in st["events"])
        take_overs = sum(
            '"kind":"take_over"' in line
            for f in (out / "events").glob("cd*.jsonl")
            for line in f.read_text().splitlines()
        )
        assert kinds["failure"] >= 1 and kinds["operator"] >= 1
        assert kinds["reassignment"] == take_overs  # one line per take-over in the CDs' logs
        assert any(d["lost"] and d["id"] == "cd1" for d in st["drones"])
        # seek back to the start: nobody detected yet; the page follows
        req = urllib.request.Request(
            base + "/api/replay",
            data=json.dumps({"action": "seek", "value": 0}).encode(),
            method="POST",
            headers={"Content-Type": "application/json"},
        )
        urllib.request.urlopen(req, timeout=30).read()
        assert _api(base, "/api/state")["evacuees"] == []
        wait_for(
            lambda: driver.execute_script("return window.livemap.counts().evacuees") == 0,
            timeout_s=20,
            what="the page dropping the evacuees after the seek",
        )
        screenshot(driver, "livemap_replay.png")
        assert console_errors(driver) == []
    finally:
        replay.stop()
        server.stop()
