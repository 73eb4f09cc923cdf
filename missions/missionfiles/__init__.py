"""Mission files, read and written losslessly: QGC ``.plan`` JSON, QGC WPL 110 text, GeoJSON.

All three carry a :class:`MissionFile`: mission items (``seq 0`` = home),
an optional inclusion :class:`~missions.fence.Fence` and rally points.

Conventions, so that ``read(write(m)) == m``:

* Items use the ``_INT`` frames of ``MISSION_ITEM_INT``; files use the
  frame numbers QGC and Mission Planner write (``GLOBAL``,
  ``GLOBAL_RELATIVE_ALT``, ``GLOBAL_TERRAIN_ALT``) and are mapped back on
  reading. Latitude/longitude are degE7 integers in memory and 7-decimal
  degrees in files, which convert back exactly.
* ``.plan``: home is ``mission.plannedHomePosition`` (QGC style) and is
  re-created as item 0 on reading; items carry no ``current`` flag. The
  fence ceiling, which QGC keeps in a vehicle parameter, is stored as
  ``geoFence.aeroresq_max_alt_m``; other readers ignore it.
* WPL 110: one tab-separated line per item, home first; mission items only.
* GeoJSON: one Point feature per positioned item (``role: "item"``), items
  without a position as features with a null geometry, plus the route as a
  LineString, the fence as a Polygon and the rally points, for map viewers.

Malformed input raises :class:`MissionFileError` naming the file and the
line (WPL), the JSON path (``.plan``: ``mission.items[3].params``) or the
feature.

Modules: :mod:`~missions.missionfiles.model` (:class:`MissionFile`),
:mod:`~missions.missionfiles.wpl`, :mod:`~missions.missionfiles.qgc_plan`,
:mod:`~missions.missionfiles.geojson`, and :mod:`~missions.missionfiles.fields` (frames and
the typed field reads they share). This package exports the public API of all four.
"""

from __future__ import annotations

from missions.missionfiles.geojson import (
    geojson_dict,
    parse_mission_geojson,
    read_mission_geojson,
    write_mission_geojson,
)
from missions.missionfiles.model import MissionFile, MissionFileError
from missions.missionfiles.qgc_plan import parse_plan, plan_dict, read_plan, write_plan
from missions.missionfiles.wpl import WPL_HEADER, parse_wpl, read_wpl, wpl_text, write_wpl

__all__ = [
    "WPL_HEADER",
    "MissionFile",
    "MissionFileError",
    "geojson_dict",
    "parse_mission_geojson",
    "parse_plan",
    "parse_wpl",
    "plan_dict",
    "read_mission_geojson",
    "read_plan",
    "read_wpl",
    "wpl_text",
    "write_mission_geojson",
    "write_plan",
    "write_wpl",
]
