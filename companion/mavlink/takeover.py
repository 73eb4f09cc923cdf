"""When the autopilot takes the drone over: a failsafe RTL/LAND, or a mode change nobody here asked for.

ArduPilot acts on its own failsafes (battery, GCS link, fence, EKF): it announces one in a
STATUSTEXT and switches to RTL, LAND or SMART_RTL. From then on the drone no longer flies
what the fleet gave it, so the fleet must treat it as leaving (docs/resilience.md,
"Autopilot failsafes"). :func:`detect_takeover` reads that from the link's
:class:`~missions.mavlink.telemetry.VehicleState`:

* ``FAILSAFE``: a failsafe announced and the vehicle in a homeward mode;
* ``MODE_CHANGE``: a homeward mode entered from a flying one while the companion never
  commanded one (an operator's RC switch, a base-station RTL over its own link);
* ``GROUNDED``: a battery failsafe while disarmed (the STATUSTEXT, or ``BATTERY_STATUS``
  charge state CRITICAL / EMERGENCY / FAILED / UNHEALTHY): the pack cannot fly (arming is
  refused), so the drone's work must go elsewhere although nothing flies home.

A mission's own RTL item keeps ArduCopter in AUTO, so finishing a mission is no takeover.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass

from missions.mavlink.telemetry import HOME_MODES, VehicleState

# MAV_BATTERY_CHARGE_STATE: CRITICAL, EMERGENCY, FAILED, UNHEALTHY. BATTERY_STATUS repeats it
# every second, so a pack failure is seen even when its one-shot STATUSTEXT was missed (a
# companion that connected after it, a lost packet).
BAD_CHARGE = {3: "CRITICAL", 4: "EMERGENCY", 5: "FAILED", 6: "UNHEALTHY"}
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
    b = state.battery
    bad = BAD_CHARGE.get(b.charge_state) if b is not None else None
    text = fs.text if fs is not None else (f"battery {bad}" if bad else None)
    seen_s = fs.t_mono_s if fs is not None else (b.t_mono_s if b is not None else 0.0)
    if state.mode in HOME_MODES:
        t_s, before = _entered_s(state)
        if text is not None:
            return AutopilotTakeover(
                kind=TakeoverKind.FAILSAFE,
                mode=state.mode,
                text=text,
                t_mono_s=max(t_s, seen_s),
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
    battery_text = text if (bad or (fs is not None and "battery" in fs.text.lower())) else None
    if battery_text is not None and not state.armed:
        return AutopilotTakeover(
            kind=TakeoverKind.GROUNDED,
            mode=state.mode,
            text=battery_text,
            t_mono_s=seen_s,
            armed=False,
        )
    return None
