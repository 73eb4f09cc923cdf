"""Failure scenarios of §5/§7: presets, their injection in the emulation, network cuts, maps.

- :mod:`sitl.scenarios.faults`: ``--fault SPEC`` / ``--scenario`` (the grammar is
  :mod:`sitl.fault_spec`, the scheduler :mod:`sitl.fault_schedule`) and the paper's presets;
- :mod:`sitl.scenarios.actions`: the emulation's :class:`~sitl.fault_schedule.FaultActions`;
- :mod:`sitl.scenarios.netcut`: cutting a drone off the network without a clean
  shutdown (a stalling TCP proxy fabric, the unprivileged stand-in for ``ip netns``);
- :mod:`sitl.scenarios.plots`: pre/post hover maps and re-partition maps (PNG).
"""

from sitl.scenarios.faults import PRESETS, preset

__all__ = ["PRESETS", "preset"]
