"""Read-back verification: does the plan a vehicle reports equal the one uploaded?

Only the fields the autopilot keeps for each command count
(:mod:`missions.mavlink.stored_fields`), with the tolerances of its storage.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

from missions.items import MissionItem, MissionType
from missions.mavlink.errors import MissionVerifyError
from missions.mavlink.stored_fields import INT, Rule, stored_fields

# Frames as uploaded vs as ArduPilot reports them back (it answers with the non-_INT names).
_FRAME_CLASS = {0: 0, 5: 0, 3: 3, 6: 3, 10: 10, 11: 10}


def _close(a: float, b: float, tol: float) -> bool:
    if math.isnan(a) and math.isnan(b):
        return True
    return abs(a - b) <= tol + 1e-6 * max(abs(a), abs(b))


def _param_matches(rule: Rule, a: float, b: float) -> bool:
    if rule is None:
        return True
    if rule == INT:
        return (math.isnan(a) and b == 0) or (math.isfinite(a) and math.trunc(a) == b)
    return _close(a, b, 1e-3)


def compare_items(
    sent: Sequence[MissionItem],
    got: Sequence[MissionItem],
    *,
    skip_seq0: bool,
    mission_type: MissionType = MissionType.MISSION,
    ardupilot: bool = False,
) -> None:
    """Raise :class:`MissionVerifyError` where ``got`` (read back) differs from ``sent``.

    Only the fields the autopilot keeps for each command are compared
    (:mod:`missions.mavlink.stored_fields`; ``ardupilot`` picks ArduPilot's table, else
    every field). Tolerances follow its storage: float32 params, altitude in cm (rally
    altitude in whole metres on ArduPilot), degE7 exactly.
    """
    name = mission_type.name
    if len(sent) != len(got):
        raise MissionVerifyError(
            min(len(sent), len(got)),
            f"{len(got)} items read back, {len(sent)} uploaded",
            mission_type=name,
        )
    z_tol = 0.51 if mission_type is MissionType.RALLY else 0.011
    for a, b in zip(sent, got, strict=True):
        if skip_seq0 and a.seq == 0:
            continue
        diffs = []
        if a.command != b.command:
            diffs.append(f"command {a.command} != {b.command}")
            raise MissionVerifyError(a.seq, "; ".join(diffs), mission_type=name)
        keeps = stored_fields(a.command, ardupilot=ardupilot)
        if keeps.location:
            if _FRAME_CLASS.get(a.frame, a.frame) != _FRAME_CLASS.get(b.frame, b.frame):
                diffs.append(f"frame {a.frame} != {b.frame}")
            if a.x != b.x or a.y != b.y:
                diffs.append(f"position ({a.x},{a.y}) != ({b.x},{b.y})")
            if not _close(a.z, b.z, z_tol):
                diffs.append(f"z {a.z} != {b.z}")
        for k, rule in zip(("param1", "param2", "param3", "param4"), keeps.params, strict=True):
            if not _param_matches(rule, getattr(a, k), getattr(b, k)):
                diffs.append(f"{k} {getattr(a, k)} != {getattr(b, k)}")
        if diffs:
            raise MissionVerifyError(a.seq, "; ".join(diffs), mission_type=name)
