"""Suite-wide settings: everything offline, shared data located once."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
SHARED = REPO.parent / "shared"

# Nothing may reach a hub or download at test time.
os.environ.setdefault("YOLO_OFFLINE", "1")
os.environ.setdefault("YOLO_AUTOINSTALL", "0")
os.environ.setdefault("HF_HUB_OFFLINE", "1")
os.environ.setdefault("MPLBACKEND", "Agg")


@pytest.fixture(scope="session")
def repo_root() -> Path:
    return REPO


@pytest.fixture(scope="session")
def shared_data() -> Path:
    """../shared/data, beside the clone (CI lays a copy there)."""
    p = SHARED / "data"
    if not p.exists():
        pytest.skip(f"shared data not found at {p}")
    return p


@pytest.fixture(scope="session")
def groundmap_cache(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """One fresh ground-map cache for the whole session.

    Built from this checkout's code (never a stale ``~/.cache``), and shared: each map
    (keyed by its source, perimeter and settings) is built once, not once per module.
    """
    return tmp_path_factory.mktemp("groundmaps")


@pytest.fixture(scope="session")
def paradise_2km(groundmap_cache: Path) -> Path:
    """The ground-map artifact of the Paradise 2 km OSM graph at 08:30 (built once per session)."""
    from groundstation.groundmap.cache import cached_build
    from missions.fires import load_fire

    return cached_build(
        REPO / "groundstation/data/osm/paradise_camp_osm20181107_drive_service_2km.graphml.gz",
        name="paradise-2km",
        perimeter=load_fire("paradise", at="08:30"),
        clip_bbox_wsen=None,
        cache_dir=groundmap_cache,
        progress=False,
    )
