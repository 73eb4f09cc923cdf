"""The one fault grammar: the SITL vehicles, the fleet emulation and ``bench faults`` parse it.

A fault is written as ``KIND:TARGET@AT[+DURATION][=VALUE]``:

- ``kill:cd0@240``: coordinator drone 0 dies at t = 240 s and never returns (``kill -9``
  of its companion process and its vehicle);
- ``battery:sd3@120``: service drone 3's battery fails at 120 s;
- ``link:sd1@300+60``: sd1's radio link is down from 300 s for 60 s;
- ``loss:sd2@0=20``: 20 % packet loss on sd2 from the start;
- ``latency:cd1@50+30=250``: 250 ms extra one-way latency on cd1 for 30 s;
- ``gps:sd0@90+20``: sd0 loses GPS for 20 s;
- ``drain:sd5@300=30``: sd5's pack is down to 30 % at 300 s (a cold or aged pack: the
  drone flies on, and the battery watch must hand it off before its reserve);
- ``cut:cd3@240+120``: cd3 is cut off the network for 120 s (no ``+DUR``: for good);
  nothing it sends or is sent arrives, no socket is closed, its MAVLink radio is down too;
- ``datanode:1@300``: ``kill -9`` of the store's IoTDB DataNode with index 1.

Times are seconds of the injected clock (simulated time). ``TARGET`` is a name the
injector resolves when the fault fires (``cd0``, ``sd3``, ``bs``, the aliases ``client`` and
``server``, or a plain vehicle index such as ``2``); the SITL itself only sees vehicle
indices. Several specs combine: repeat ``--fault`` or separate them with commas. The one
scheduler is :mod:`sitl.fault_schedule`.

>>> f = FaultSpec.parse("link:sd1@300+60")
>>> f.kind, f.target, f.at_s, f.duration_s
(<FaultKind.LINK: 'link'>, 'sd1', 300.0, 60.0)
>>> str(FaultSpec.parse("loss:sd2@0=20"))
'loss:sd2@0=20'
"""

from __future__ import annotations

import enum
import re
from collections.abc import Iterable
from dataclasses import dataclass, field
from typing import Any

from missions.errors import InputError


class FaultError(InputError):
    """A fault specification or injection request is malformed."""


class FaultKind(enum.StrEnum):
    """What goes wrong. The value is the word used in specs and on the command line."""

    KILL = "kill"  # the vehicle stops responding entirely, no goodbye
    BATTERY = "battery"  # the battery fails: charge collapses, critical failsafe (LAND)
    GPS = "gps"  # no GPS fix: EKF loses position, failsafe LAND
    LINK = "link"  # the radio link is down: nothing sent, input ignored
    LOSS = "loss"  # packet loss in percent (VALUE), both directions
    LATENCY = "latency"  # extra one-way latency in ms (VALUE), both directions
    DRAIN = "drain"  # the charge drops to VALUE percent; no failure, the drone flies on
    CUT = "cut"  # the drone is cut off the network (and its radio): silence, no closed socket
    DATANODE = "datanode"  # kill -9 of an IoTDB DataNode of the replicated store (TARGET: index)


# Kinds a SITL vehicle injects itself; ``cut`` reaches it as ``link``; ``datanode`` never does.
VEHICLE_KINDS = frozenset(
    {
        FaultKind.KILL,
        FaultKind.BATTERY,
        FaultKind.GPS,
        FaultKind.LINK,
        FaultKind.LOSS,
        FaultKind.LATENCY,
        FaultKind.DRAIN,
    }
)
PERMANENT = frozenset({FaultKind.KILL, FaultKind.BATTERY, FaultKind.DRAIN, FaultKind.DATANODE})


# Which kinds need a VALUE, what it means, and its accepted range.
VALUE_KINDS: dict[FaultKind, tuple[str, float, float]] = {
    FaultKind.LOSS: ("pct", 0.0, 100.0),
    FaultKind.LATENCY: ("ms", 0.0, 60_000.0),
    FaultKind.DRAIN: ("remaining_pct", 0.0, 100.0),
}

_SPEC_RE = re.compile(
    r"^(?P<kind>[a-z]+):(?P<target>[A-Za-z0-9_\-]+)@(?P<at>[0-9.]+)"
    r"(?:\+(?P<dur>[0-9.]+))?(?:=(?P<val>[0-9.]+))?$"
)


def _num(text: str, what: str, spec: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise FaultError(f"{what} {text!r} is not a number in fault spec {spec!r}") from None
    return v


@dataclass(frozen=True)
class FaultSpec:
    """One scheduled fault.

    Parameters
    ----------
    kind
        What goes wrong.
    target
        The vehicle: an emulation name (``cd0``, ``sd3``) or an index as text.
    at_s
        When, in seconds of the emulation clock.
    duration_s
        How long; ``None`` means until the end (``kill`` is always permanent).
    params
        Extra parameters: ``pct`` for ``loss``, ``ms`` for ``latency``.
    """

    kind: FaultKind
    target: str
    at_s: float = 0.0
    duration_s: float | None = None
    params: dict[str, float] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if self.at_s < 0:
            raise FaultError(f"fault time must be >= 0 s, got {self.at_s}")
        if self.duration_s is not None and self.duration_s <= 0:
            raise FaultError(f"fault duration must be > 0 s, got {self.duration_s}")
        if self.kind in PERMANENT and self.duration_s is not None:
            raise FaultError(
                f"a {self.kind.value} fault is permanent: drop the +DURATION in "
                f"'{self.kind.value}:{self.target}@{self.at_s:g}+{self.duration_s:g}'"
            )
        if self.kind is FaultKind.DATANODE and not self.target.isdigit():
            raise FaultError(
                f"datanode needs a node index, e.g. 'datanode:1@300', got target {self.target!r}"
            )
        if self.kind in VALUE_KINDS:
            name, lo, hi = VALUE_KINDS[self.kind]
            if name not in self.params:
                raise FaultError(
                    f"{self.kind.value} needs a value ({name}), e.g. "
                    f"'{self.kind.value}:{self.target}@{self.at_s:g}=20'"
                )
            v = self.params[name]
            if not (lo <= v <= hi):
                raise FaultError(f"{self.kind.value} {name}={v} is outside [{lo:g}, {hi:g}]")

    @property
    def end_s(self) -> float | None:
        return None if self.duration_s is None else self.at_s + self.duration_s

    def for_vehicle(self, drone_id: str) -> FaultSpec | None:
        """The fault to inject on ``drone_id``'s vehicle (a cut is its radio link; a DataNode
        has none)."""
        if self.kind is FaultKind.DATANODE:
            return None
        kind = FaultKind.LINK if self.kind is FaultKind.CUT else self.kind
        return FaultSpec(
            kind=kind,
            target=drone_id,
            at_s=self.at_s,
            duration_s=self.duration_s,
            params=dict(self.params),
        )

    @property
    def vehicle_index(self) -> int:
        """The trailing number of the target (``sd3`` -> 3, ``2`` -> 2)."""
        m = re.search(r"(\d+)$", self.target)
        if m is None:
            raise FaultError(f"fault target {self.target!r} has no vehicle number")
        return int(m.group(1))

    @classmethod
    def parse(cls, text: str) -> FaultSpec:
        """Parse ``KIND:TARGET@AT[+DURATION][=VALUE]`` (see the module docstring)."""
        spec = text.strip()
        m = _SPEC_RE.match(spec)
        if m is None:
            raise FaultError(
                f"cannot parse fault spec {text!r}: expected KIND:TARGET@AT[+DUR][=VALUE], "
                f"e.g. 'kill:cd0@240' or 'link:sd1@300+60'"
            )
        kind = parse_kind(m.group("kind"))
        at_s = _num(m.group("at"), "time", spec)
        dur = None if m.group("dur") is None else _num(m.group("dur"), "duration", spec)
        params: dict[str, float] = {}
        if m.group("val") is not None:
            if kind not in VALUE_KINDS:
                raise FaultError(f"{kind.value} takes no =VALUE in {text!r}")
            params[VALUE_KINDS[kind][0]] = _num(m.group("val"), "value", spec)
        return cls(kind=kind, target=m.group("target"), at_s=at_s, duration_s=dur, params=params)

    def __str__(self) -> str:
        s = f"{self.kind.value}:{self.target}@{self.at_s:g}"
        if self.duration_s is not None:
            s += f"+{self.duration_s:g}"
        if self.kind in VALUE_KINDS:
            s += f"={self.params[VALUE_KINDS[self.kind][0]]:g}"
        return s


def parse_kind(text: str) -> FaultKind:
    """A :class:`FaultKind` from its word, with the list of words on error."""
    try:
        return FaultKind(text.strip().lower())
    except ValueError:
        words = ", ".join(k.value for k in FaultKind)
        raise FaultError(f"unknown fault kind {text!r}; expected one of {words}") from None


def parse_faults(texts: Iterable[str] | str) -> list[FaultSpec]:
    """Parse several specs (a list of comma/space separated strings, or one), sorted by time."""
    chunks = [texts] if isinstance(texts, str) else list(texts)
    items = [t for c in chunks for t in c.replace(",", " ").split()]
    return sorted((FaultSpec.parse(t) for t in items), key=lambda f: f.at_s)


def check_params(kind: FaultKind, params: dict[str, Any]) -> dict[str, float]:
    """Validate run-time injection parameters for ``kind`` (``pct``, ``ms``, ``duration_s``...)."""
    allowed = {"duration_s"}
    if kind in VALUE_KINDS:
        allowed.add(VALUE_KINDS[kind][0])
    if kind is FaultKind.BATTERY:
        allowed.add("remaining_pct")
    unknown = set(params) - allowed
    if unknown:
        raise FaultError(
            f"{kind.value} does not take {sorted(unknown)}; allowed: {sorted(allowed)}"
        )
    out: dict[str, float] = {}
    for k, v in params.items():
        if v is None:
            continue
        try:
            out[k] = float(v)
        except (TypeError, ValueError):
            raise FaultError(f"{kind.value} {k}={v!r} is not a number") from None
    if kind in VALUE_KINDS:
        name, lo, hi = VALUE_KINDS[kind]
        if name not in out:
            raise FaultError(f"{kind.value} needs {name}=VALUE")
        if not (lo <= out[name] <= hi):
            raise FaultError(f"{kind.value} {name}={out[name]} is outside [{lo:g}, {hi:g}]")
    if "duration_s" in out and out["duration_s"] <= 0:
        raise FaultError(f"duration_s must be > 0, got {out['duration_s']}")
    if kind is FaultKind.KILL and "duration_s" in out:
        raise FaultError("a kill is permanent: no duration_s")
    return out
