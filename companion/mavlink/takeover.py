"""When the autopilot takes the drone over: a failsafe RTL/LAND, or a mode change nobody here asked for.

ArduPilot acts on its own failsafes (battery, GCS link, fence, EKF): it announces one in a
STATUSTEXT and switches to RTL, LAND or SMART_RTL. From then on the drone no longer flies
what the fleet gave it, so the fleet must treat it as leaving (docs/resilience.md,
"Autopilot failsafes"). :func:`detect_takeover` reads that from the link's
:class:`~missions.mavlink.telemetry.VehicleState`:

* ``FAILSAFE``: a failsafe announced and the vehicle in a homeward mode;
* ``MODE_CHANGE``: a homeward mode entered from a flying one while the companion never
  commanded one (an operator's RC switch, a base-station RTL over its own link);
* ``GROUNDED``: a battery failsafe while disarmed: the pack cannot fly (arming is refused),
  so the drone's work must go elsewhere although nothing flies home.

A mission's own RTL item keeps ArduCopter in AUTO, so finishing a mission is no takeover.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass

from missions.mavlink.telemetry import VehicleState

HOME_MODES = ("RTL", "LAND", "SMART_RTL")
# Modes the companion flies in (or a pilot holds position in): leaving one of them for a
# homeward mode without a command from here is the autopilot's (or someone else's) decision.
FLYING_MODES = ("AUTO", "GUIDED", "LOITER", "POSHOLD", "ALT_HOLD", "BRAKE")


class TakeoverKind(enum.Enum):
    FAILSAFE = "autopilot failsafe"
    MODE_CHANGE = "uncommanded mode change"
    GROUNDED = "failsafe on the ground"


@dataclass(frozen=True)
class AutopilotTakeover:
    """The autopilot took the drone over (see the module docstring)."""

    kind: TakeoverKind
    mode: str
    text: str | None  # the failsafe's STATUSTEXT, if one was announced
    t_mono_s: float  # link clock: when it was seen (the mode entered, or the text)
    armed: bool

    def describe(self) -> str:
        """One line for logs, events and the loss report's ``reason``."""
        what = f"{self.kind.value}: mode {self.mode or '?'}"
        if self.text:
            what += f" ({self.text})"
        on_ground = not self.armed and self.kind is not TakeoverKind.GROUNDED
        return what + (", on the ground" if on_ground else "")


def _entered_s(state: VehicleState) -> tuple[float, str | None]:
    """When the current mode was entered, and the mode before it (None: none known)."""
    hist = state.mode_history
    for i in range(len(hist) - 1, -1, -1):
        if hist[i].mode != state.mode:
            return hist[i + 1].t_mono_s, hist[i].mode
    return (hist[0].t_mono_s if hist else 0.0), None


def detect_takeover(state: VehicleState, *, commanded_home: bool) -> AutopilotTakeover | None:
    """The takeover ``state`` shows now, or None.

    ``commanded_home``: the companion itself sent the drone home (``MavlinkFlight.rtl``);
    then a homeward mode is its own doing unless a failsafe was announced.
    """
    fs = state.failsafe
    if state.mode in HOME_MODES:
        t_s, before = _entered_s(state)
        if fs is not None:
            return AutopilotTakeover(
                kind=TakeoverKind.FAILSAFE,
                mode=state.mode,
                text=fs.text,
                t_mono_s=max(t_s, fs.t_mono_s),
                armed=state.armed,
            )
        if not commanded_home and before in FLYING_MODES:
            return AutopilotTakeover(
                kind=TakeoverKind.MODE_CHANGE,
                mode=state.mode,
                text=None,
                t_mono_s=t_s,
                armed=state.armed,
            )
        return None
    if fs is not None and not state.armed and "battery" in fs.text.lower():
        return AutopilotTakeover(
            kind=TakeoverKind.GROUNDED,
            mode=state.mode,
            text=fs.text,
            t_mono_s=fs.t_mono_s,
            armed=False,
        )
    return None
