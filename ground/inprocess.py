"""The in-process fast path: the simulator and autopilot cores composed directly, no sockets or processes.

It produces the same telemetry arrays as a run across the processes (schemas of `l1quad.telemetry`), so the same
scoring applies; tests compare the two to show that the MAVLink link adds no quantization or lag.

Faults (`[faults]`, `l1quad.faults`) are not modelled here: they act on the links and on the messages between the
processes, which this path does not have, so a scenario with faults is refused (`require_no_faults`, also used by
`l1quad sweep`) rather than flown without them. Fly it across the processes.
"""
from __future__ import annotations

import dataclasses
import time

import numpy as np

from autopilot.commander import Commander
from autopilot.core import FlightCore
from l1quad import telemetry
from sitl import dynamics as dyn
from sitl.sim import Simulation
from l1quad.config import ConfigError
from .missions import configure_commander
from .scenario import Scenario


def require_no_faults(scenario: Scenario, what: str = "--in-process") -> None:
    """ConfigError when the scenario injects faults, which only the processes model (module docstring)."""
    if scenario.faults.active:
        raise ConfigError(f"{scenario.path}: {what} does not model faults ({scenario.faults.describe()}); they act on "
                          "the links and messages between the processes: fly it across the processes (l1quad run "
                          "without --in-process)")


def run(scenario: Scenario, controller: str, progress=None):
    """Fly `scenario` with `controller`: returns (truth (N, 41), control (N, 70), summary dict)."""
    require_no_faults(scenario)
    sim = Simulation(scenario.sim, scenario.vehicle)
    commander = Commander(home=scenario.sim.home)
    configure_commander(commander, scenario)
    core = FlightCore(dataclasses.replace(scenario.autopilot, controller=controller), reference=commander)
    n = scenario.sim.steps
    truth = np.zeros((n, len(telemetry.TRUTH_FIELDS)))
    control = np.zeros((n, len(telemetry.CONTROL_FIELDS)))
    omax = scenario.vehicle.omega_max_radps
    wall0 = time.perf_counter()
    status = "done"
    k = 0
    for k in range(n):
        if sim.diverged():
            status = "diverged"
            break
        t = sim.truth()
        sim.fill_truth(truth[k])
        commander.update(sim.time_s, t[dyn.T_POS:dyn.T_POS + 3], t[dyn.T_VEL:dyn.T_VEL + 3])
        if k == 0:  # what the ground does over MAVLink before the first step: arm, start the mission
            commander.arm(None)
            commander.start_mission()
        core.armed = commander.armed
        cmd = core.step(sim.time_s, t[dyn.T_POS:dyn.T_POS + 3], t[dyn.T_VEL:dyn.T_VEL + 3],
                        t[dyn.T_ETA:dyn.T_ETA + 3], t[dyn.T_ETAD:dyn.T_ETAD + 3])
        core.fill_control(control[k], sim.time_usec)
        sim.command([c * omax for c in cmd])
        sim.advance()
        if progress is not None and (k + 1) % 1000 == 0:
            progress(k + 1, n)
    else:
        k = n
    return truth[:k], control[:k], {"status": status, "wall_time_s": time.perf_counter() - wall0,
                                    "sim_time_s": k * scenario.sim.ts_s}
