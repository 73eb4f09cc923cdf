"""The page's pixel layers in headless Chromium: evacuees drawn where they are, by mode, and moved
by a push; and ``bench livemap`` measuring a small picture end to end."""

from __future__ import annotations

import time
from collections.abc import Iterator
from typing import Any

import pytest
from livemap_browser import console_errors, make_driver, wait_for

from groundstation.livemap.server import LiveMapServer, MapConfig, bundle_missing
from groundstation.livemap.state import LiveState

pytestmark = pytest.mark.slow
CD0 = (230, 25, 75)  # the page's colour of the first CD it sees (#e6194b)
FOOT, CAR = (39.760, -121.620), (39.765, -121.600)


@pytest.fixture(scope="module")
def page() -> Iterator[tuple[Any, LiveState]]:
    if bundle_missing():
        pytest.skip(bundle_missing() or "")
    st = LiveState()
    with st.lock():  # the page frames the drones: these two around both people
        for i, (lat, lon) in enumerate([(39.755, -121.625), (39.770, -121.595)]):
            d = st.drone(f"sd{i}", role="sd")
            d.lat, d.lon = lat, lon
    st.upsert_evacuee("foot", lat=FOOT[0], lon=FOOT[1], state="ACTIVE", c_id="cd0", mode="foot")
    st.upsert_evacuee("car", lat=CAR[0], lon=CAR[1], state="ACTIVE", c_id="cd0", mode="car")
    server = LiveMapServer(st, MapConfig(listen="127.0.0.1:0", tick_s=0.5)).start()
    driver = make_driver()
    try:
        driver.get(f"http://127.0.0.1:{server.port}/")
        wait_for(
            lambda: driver.execute_script(
                "return !!(window.livemap && window.livemap.state.ready)"
            ),
            timeout_s=60,
            what="the page",
        )
        yield driver, st
    finally:
        driver.quit()
        server.stop()


def _pixel(driver: Any, r_id: str, dx: int = 0, dy: int = 0) -> list[int]:
    """RGBA of the pixel layer at evacuee ``r_id``'s sprite centre + (dx, dy)."""
    got: list[int] = driver.execute_script(
        "const [id, dx, dy] = arguments; const c = document.querySelector('canvas.livemap-pix');"
        "const p = window.livemap.evacueePixel(id);"
        "return Array.from(c.getContext('2d').getImageData(p[0] + dx, p[1] + dy, 1, 1).data)",
        r_id,
        dx,
        dy,
    )
    return got


def _offset_px(driver: Any, r_id: str, lat: float, lon: float) -> float:
    """How far the sprite's pixel is from where Leaflet puts (lat, lon) on screen."""
    d: float = driver.execute_script(
        "const [id, lat, lon] = arguments; const m = window.livemap.map;"
        "const c = document.querySelector('canvas.livemap-pix');"
        "const q = window.livemap.evacueePixel(id), p = m.latLngToContainerPoint([lat, lon]);"
        "const r = c.getBoundingClientRect(), b = m.getContainer().getBoundingClientRect();"
        "return Math.hypot(q[0] + r.left - b.left - p.x, q[1] + r.top - b.top - p.y)",
        r_id,
        lat,
        lon,
    )
    return d


def test_evacuees_are_drawn_where_they_are_a_square_on_foot_a_diamond_by_car(
    page: tuple[Any, LiveState],
) -> None:
    driver, _ = page
    wait_for(lambda: _pixel(driver, "foot")[:3] == list(CD0), timeout_s=10, what="the foot sprite")
    assert _offset_px(driver, "foot", *FOOT) < 1.5 and _offset_px(driver, "car", *CAR) < 1.5
    assert _pixel(driver, "car")[:3] == list(CD0)
    assert _pixel(driver, "foot", 3, 3)[:3] == list(CD0)  # a square's corner
    assert _pixel(driver, "car", 3, 3)[3] == 0  # outside a diamond: nothing drawn
    assert _pixel(driver, "car", 4, 0)[:3] == list(CD0)  # the diamond's tip
    assert console_errors(driver) == []


def test_a_push_moves_an_evacuee_on_the_pixel_layer(page: tuple[Any, LiveState]) -> None:
    driver, st = page
    before = driver.execute_script("return window.livemap.evacueePixel('foot')")
    to = (FOOT[0] + 0.004, FOOT[1] - 0.004)
    st.upsert_evacuee("foot", lat=to[0], lon=to[1])
    wait_for(
        lambda: driver.execute_script("return window.livemap.evacueePixel('foot')") != before,
        timeout_s=10,
        what="the push",
    )
    time.sleep(0.3)  # the next frame draws it
    assert _offset_px(driver, "foot", *to) < 1.5
    assert _pixel(driver, "foot")[:3] == list(CD0)
    old: list[int] = driver.execute_script(
        "const p = arguments[0]; return Array.from(document.querySelector('canvas.livemap-pix')"
        ".getContext('2d').getImageData(p[0], p[1], 1, 1).data)",
        before,
    )
    assert old[3] == 0  # gone from where it was
    assert console_errors(driver) == []


def test_bench_livemap_measures_a_small_picture() -> None:
    from groundstation.livemap.bench import run_bench

    if bundle_missing():
        pytest.skip(bundle_missing() or "")
    res = run_bench(
        n_drones=5, n_evacuees=50, route_points=10, moving=0.2, seconds=2.0, period_s=0.5
    )
    assert res["page_counts"] == {"drones": 5, "evacuees": 50, "routes": 30}
    assert res["frames"] > 0 and res["update_latency_ms"]["n"] >= 1
    assert res["update_latency_ms"]["p50"] > 0 and res["routes_drawn"] == 30
