"""The emulation's fault actions from the handles it already holds.

:func:`emulation_actions` builds the :class:`~sitl.fault_schedule.FaultActions` that
:func:`~sitl.fault_schedule.schedule_faults` fires:

========== ===============================================================================
kind       what happens
========== ===============================================================================
kill       ``kill_process(drone)`` (``SIGKILL`` of its companion: no goodbye) and the
           vehicle dies (``SitlFleet.inject(i, "kill")``)
cut        the drone's gRPC traffic stalls in the :class:`~sitl.scenarios.netcut.CutFabric`
           and its MAVLink radio goes down (``inject(i, "link")``); ``restore`` undoes both
battery    the vehicle's battery fails (``inject(i, "battery", remaining_pct=0)``): failsafe LAND
datanode   ``IoTDBCluster.stop_datanode(i)`` (``SIGKILL``)
others     passed to the vehicle (``link``, ``gps``, ``loss``, ``latency``)
========== ===============================================================================

``client()`` and ``servers()`` resolve the ``client`` / ``server`` aliases when a fault
fires (e.g. from the CDs' status files).
"""

from __future__ import annotations

import os
import signal
from collections.abc import Callable, Mapping, Sequence
from typing import Any

from sitl.fault_schedule import FaultActions
from sitl.fault_spec import FaultError, FaultSpec


def kill_pid(pid: int, *, group: bool = True) -> None:
    """``kill -9`` a process (its whole process group when ``group``): no goodbye."""
    try:
        if group:
            os.killpg(pid, signal.SIGKILL)
        else:
            os.kill(pid, signal.SIGKILL)
    except ProcessLookupError:
        pass  # already gone: the fault's effect holds


def emulation_actions(
    *,
    vehicle_index: Mapping[str, int],
    sitl: Any = None,
    kill_process: Callable[[str], None] | None = None,
    fabric: Any = None,
    cluster: Any = None,
    client: Callable[[], str | None] | None = None,
    servers: Callable[[], Sequence[str]] | None = None,
) -> FaultActions:
    """Fault actions over a ``SitlFleet`` (``sitl``), a ``CutFabric``, an ``IoTDBCluster``.

    Parameters
    ----------
    vehicle_index : drone id -> its SITL vehicle index.
    sitl : the ``SitlFleet`` (or anything with ``inject(i, kind, **params)`` and ``clear(i, kind)``).
    kill_process : ``SIGKILL`` the drone's companion process (e.g. via :func:`kill_pid`).
    fabric : the emulation's :class:`~sitl.scenarios.netcut.CutFabric`, for ``cut``.
    cluster : the ``IoTDBCluster``, for ``datanode``.
    client, servers : the current heartbeat client, and the live servers, for the aliases.
    """

    def idx(drone: str) -> int:
        try:
            return vehicle_index[drone]
        except KeyError:
            raise FaultError(
                f"no SITL vehicle for {drone!r}; known: {sorted(vehicle_index)}"
            ) from None

    def kill(drone: str) -> None:
        if kill_process is not None:
            kill_process(drone)
        if sitl is not None:
            sitl.inject(idx(drone), "kill")

    def cut(drone: str) -> None:
        if fabric is not None:
            fabric.cut(drone)
        if sitl is not None:
            sitl.inject(idx(drone), "link")

    def restore(drone: str) -> None:
        if fabric is not None:
            fabric.heal(drone)
        if sitl is not None:
            sitl.clear(idx(drone), "link")

    def battery(drone: str) -> None:
        if sitl is None:
            raise FaultError("battery faults need the SITL")
        sitl.inject(idx(drone), "battery", remaining_pct=0.0)

    def vehicle_fault(drone: str, spec: FaultSpec) -> None:
        if sitl is None:
            raise FaultError(f"{spec.kind.value} faults need the SITL")
        params = dict(spec.params)
        if spec.duration_s is not None:
            params["duration_s"] = spec.duration_s
        sitl.inject(idx(drone), spec.kind, **params)

    def resolve(target: str) -> str:
        if target == "client":
            c = client() if client is not None else None
            if c is None:
                raise FaultError("no heartbeat client is known to resolve 'client'")
            return c
        if target == "server":
            live = list(servers()) if servers is not None else []
            if not live:
                raise FaultError("no live heartbeat server is known to resolve 'server'")
            return live[0]
        return target

    return FaultActions(
        kill=kill if (kill_process is not None or sitl is not None) else None,
        cut=cut if (fabric is not None or sitl is not None) else None,
        restore=restore if (fabric is not None or sitl is not None) else None,
        drain_battery=battery if sitl is not None else None,
        stop_datanode=cluster.stop_datanode if cluster is not None else None,
        vehicle_fault=vehicle_fault if sitl is not None else None,
        resolve=resolve,
    )
