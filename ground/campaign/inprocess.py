"""The in-process path: one vehicle flown in this process, a batch of one of `ground.campaign.batch` (the simulator's
pure parts, the simulator link's model and the autopilot's step composed directly, no sockets or processes).

It produces the same telemetry arrays as a run across the processes (schemas of `l1quad.telemetry`), so the same
scoring applies; tests compare the two. Faults in vehicle time (the simulator link's loss, latency, jitter and
outages, sensor noise and bias, GPS loss) act here as across the processes, on the same seeded streams; faults on
the ground-station links act on the wall clock between the processes and are refused.
"""
from __future__ import annotations

import time

from ground.campaign import batch
from ground.scenario import Scenario


def run(scenario: Scenario, controller: str, progress=None):
    """Fly `scenario` with `controller`: returns (truth (N, 41), control (M, 70), summary dict).
    `progress(k, n)`, when given, is called with the steps flown and the run's steps."""
    n = scenario.sim.steps
    done = [0]

    def report(inc):
        done[0] += inc
        progress(done[0], n)

    wall0 = time.perf_counter()
    rec, end, counters = batch.fly(scenario, controller, [scenario.seed], full=True,
                                   progress=report if progress is not None else None)
    k = int(end[0])
    truth, control = rec.arrays(0, k)
    summary = {"status": "diverged" if k < n else "done", "wall_time_s": time.perf_counter() - wall0,
               "sim_time_s": k * scenario.sim.ts_s}
    if counters is not None:
        summary["sim_link"] = counters[0]
    return truth, control, summary
