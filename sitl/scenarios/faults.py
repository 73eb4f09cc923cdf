"""``--fault SPEC`` / ``--scenario NAME`` for the emulation, and the paper's failure presets.

Specs are the one grammar of :mod:`sitl.fault_spec` (``KIND:TARGET@AT[+DURATION][=VALUE]``,
times in seconds of the emulation clock: ``kill:cd0@240``, ``cut:cd3@240+120``,
``battery:sd5@300``, ``drain:sd12@360=30``, ``datanode:1@300``, ``link``, ``gps``, ``loss``,
``latency``), fired by the one scheduler of :mod:`sitl.fault_schedule`. Targets may be
aliases the emulation resolves *when the fault fires*: ``client`` (the heartbeat client
then) and ``server`` (a live heartbeat server then). Several specs combine: repeat
``--fault`` or separate with commas.

Presets (:data:`PRESETS`, on the LARGE fleet, 8 CDs + 40 SDs, Palisades):
(A) the heartbeat client fails at 4 min; (B) a heartbeat server fails at 4 min;
(C) the client fails at 4 min and the new client 6 min later; (SD) a service
drone fails at 5 min; (P) a CD is partitioned for 3 min and heals; (DN) an
IoTDB DataNode stops at 4 min and then the client fails at 5 min; (K7) 7 of 8 CDs
killed in turn; (K8) then the eighth too (the base station takes over); (SDU) SDs
killed while a re-partition uploads; (BAT) battery failures of an SD and a CD.
"""

from __future__ import annotations

import argparse
from dataclasses import dataclass

from sitl.fault_spec import FaultError, FaultKind, FaultSpec, parse_faults

ALL_KINDS = tuple(k.value for k in FaultKind)


@dataclass(frozen=True)
class Preset:
    """A named failure scenario of the paper (or ours), with the fleet it is meant for."""

    name: str
    faults: tuple[str, ...]
    description: str
    fleet: str = "large"
    fire: str = "palisades"
    duration_s: float = 1800.0
    spares: int = 0  # the fleet's spare pool (battery handoffs)

    def parsed(self) -> list[FaultSpec]:
        return parse_faults(self.faults)


PRESETS: dict[str, Preset] = {
    p.name: p
    for p in (
        Preset(
            "A",
            ("kill:client@240",),
            "the heartbeat client fails at ~4 min (paper: 757 requests in 1,018 ms)",
        ),
        Preset(
            "B",
            ("kill:server@240",),
            "a heartbeat server fails at ~4 min (paper: 673 requests in 1,553 ms)",
        ),
        Preset(
            "C",
            ("kill:client@240", "kill:client@600"),
            "the client fails at ~4 min and the new client ~6 min later (paper: 86 in 184 ms, then 386 in 888 ms)",
        ),
        Preset(
            "SD", ("kill:sd7@300",), "a service drone fails at 5 min: re-partition and re-upload"
        ),
        Preset(
            "P",
            ("cut:cd3@240+180",),
            "a CD is cut off for 3 min, then heals: it must not serve moved requests",
        ),
        Preset(
            "K7",
            tuple(f"kill:client@{240 + 180 * i}" for i in range(7)),
            "7 of 8 CDs killed in turn, every 3 min from 4 min, each the heartbeat client then: "
            "every request ends on the last CD",
        ),
        Preset(
            "K8",
            (*(f"kill:client@{240 + 180 * i}" for i in range(7)), "kill:client@1560"),
            "K7, then the eighth CD at 26 min: the base station (the witness) takes its requests",
        ),
        Preset(
            "SDU",
            ("kill:sd7@300", "kill:sd8@305", "kill:sd9@310"),
            "three SDs killed 5 s apart: the later kills land while the re-partition is uploading",
        ),
        Preset(
            "BAT",
            ("battery:sd5@300", "battery:cd2@420", "drain:sd12@360=30", "drain:sd20@480=30"),
            "an SD's and a CD's battery fail (failsafe landing): their work is re-partitioned; "
            "two SDs' packs run low: the one spare takes the first one's unflown waypoints, the "
            "second one's re-partition is announced before it happens",
            spares=1,
        ),
        Preset(
            "FS",
            ("battery:sd2@5", "battery:sd5@240", "battery:client@300", "drain:sd7@300=30"),
            "small fleet: sd2's pack fails before it takes off (reported, its waypoints go to "
            "the others); an SD's and the heartbeat client's packs fail in flight (the autopilot's battery "
            "failsafe lands them): each leaves the fleet at once, its work to the survivors; a "
            "third SD's pack runs low and the spare takes over (and joins the CDs' heartbeats)",
            spares=1,
        ),
        Preset(
            "DN",
            ("datanode:1@240", "kill:client@300"),
            "an IoTDB DataNode stops at 4 min, then the client fails at 5 min: recovery from the replicas",
        ),
    )
}


def preset(name: str) -> Preset:
    try:
        return PRESETS[name.upper()]
    except KeyError:
        raise FaultError(f"unknown scenario {name!r}; presets: {', '.join(PRESETS)}") from None


def add_fault_args(p: argparse.ArgumentParser) -> None:
    """``--fault SPEC`` (repeatable) and ``--scenario NAME`` for an emulation command."""
    p.add_argument(
        "--fault",
        action="append",
        default=[],
        metavar="SPEC",
        help="KIND:TARGET@AT[+DUR]; kinds: "
        + ", ".join(ALL_KINDS)
        + "; targets cd0, sd3, client, server; repeat or comma-separate",
    )
    p.add_argument(
        "--scenario",
        default=None,
        choices=sorted(PRESETS),
        help="a named failure preset: "
        + "; ".join(f"{k}: {v.description}" for k, v in PRESETS.items()),
    )


def faults_from_args(args: argparse.Namespace) -> list[FaultSpec]:
    """The faults ``--scenario`` and ``--fault`` ask for, sorted by time."""
    out: list[FaultSpec] = []
    if getattr(args, "scenario", None):
        out.extend(preset(args.scenario).parsed())
    out.extend(parse_faults(getattr(args, "fault", []) or []))
    return sorted(out, key=lambda f: f.at_s)
