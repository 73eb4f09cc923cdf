"""Every backend keeps the operator's safe-zone changes (``ZoneChangeLog``): newest per key,
oldest first, across sessions of the same store."""

from __future__ import annotations

from typing import Any

from companion.store.base import ZoneChange, ZoneChangeLog


def test_zone_changes_keep_the_newest_of_each_key(store: Any) -> None:
    assert isinstance(store, ZoneChangeLog)
    assert store.zone_changes() == []
    zone = {"id": "op1", "lat": 39.76, "lon": -121.62, "name": "school", "added_by": "alice"}
    store.put_zone_change(ZoneChange(key="op1", kind="added", payload=zone, t_wall_s=10.0))
    fire = {"version_id": "08:30+closed:z1", "geojson": '{"type": "Feature"}', "t_wall_s": 1.0}
    store.put_zone_change(
        ZoneChange(key="perimeter", kind="perimeter", payload=fire, t_wall_s=11.0)
    )
    opened = {**fire, "version_id": "08:30+open"}
    store.put_zone_change(
        ZoneChange(key="perimeter", kind="perimeter", payload=opened, t_wall_s=12.0)
    )
    got = store.zone_changes()
    assert [(c.key, c.kind) for c in got] == [("op1", "added"), ("perimeter", "perimeter")]
    assert got[0].payload == zone and got[1].payload["version_id"] == "08:30+open"
    assert got[1].t_wall_s == 12.0
