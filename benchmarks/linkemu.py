"""The simulator link's faults emulated in one process, for fast exploration of margins (benchmarks only).

`run(scenario, controller)` flies `ground.inprocess.run`'s composition (the `sitl.sim.Simulation`, the commander,
`autopilot.core.FlightCore`) with the scenario's sim-link latency, jitter and loss and its ODOMETRY noise and
bias, reusing the very models the processes use: `l1quad.netem.Impairment` on each direction with the same named
streams (so the same packets are lost and delayed at the same steps), `sitl.faults.SensorFaults.odometry` for the
noise (the same Gaussian draws) and `autopilot.link.measurement_from_odometry` for the autopilot's conversion,
with the wire's float32 rounding. The timing is that of `sitl.faults.SimLinkShaper` in lockstep: a bundle offered at
step k is delivered at the first step its delivery time reaches; the autopilot answers each delivered bundle; the
answer goes down at that step and acts from the first step its own delivery time reaches (a command acts over the
period that starts at the step it is applied). GPS loss, HIL_SENSOR faults and the dead reckoning are not
emulated. This is a stand-in until the in-process path and the sweep model faults; the process run stays the
reference (`benchmarks/margins.py --runner processes`), and `--check` compares the two.
"""
from __future__ import annotations

import dataclasses
import math
import sys
import time
from collections import deque
from pathlib import Path
from types import SimpleNamespace

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from autopilot.commander import Commander  # noqa: E402
from autopilot.core import FlightCore  # noqa: E402
from autopilot.link import measurement_from_odometry  # noqa: E402
from ground.missions import configure_commander  # noqa: E402
from ground.run import score_run  # noqa: E402
from l1quad import telemetry  # noqa: E402
from l1quad.netem import Impairment, stream  # noqa: E402
from sitl import sensors  # noqa: E402
from sitl.faults import SensorFaults  # noqa: E402
from sitl.sim import Simulation  # noqa: E402

_f32 = np.float32


def _odometry_reader(faults, seed: int, gravity: float):
    """truth row -> the autopilot's Z-up measurement from the (perturbed, float32) ODOMETRY of that instant."""
    signs = sensors.ned_signs()

    def pack(tu, x, y, z, qw, qx, qy, qz, vx, vy, vz, p, q, r):
        f = [float(_f32(v)) for v in (x, y, z, qw, qx, qy, qz, vx, vy, vz, p, q, r)]
        msg = SimpleNamespace(time_usec=tu, x=f[0], y=f[1], z=f[2], q=f[3:7], vx=f[7], vy=f[8], vz=f[9],
                              rollspeed=f[10], pitchspeed=f[11], yawspeed=f[12])
        return measurement_from_odometry(msg)

    packed = SensorFaults(faults, seed).odometry(pack) if faults is not None and (
        faults.noise.any() or faults.bias.any()) else pack

    def read(truth, tu):
        n = (truth * signs).tolist()
        pn, pe, pd, vn, ve, vd = n[0:6]
        qw, qx, qy, qz, gx, gy, gz = n[9:16]
        bx, by, bz = sensors.body_frd(qw, qx, qy, qz, vn, ve, vd, 0.0, 0.0, 0.0, gravity)[0:3]
        return packed(tu, pn, pe, pd, qw, qx, qy, qz, bx, by, bz, gx, gy, gz)
    return read


def run(sc, controller: str, autopilot=None):
    """Fly scenario `sc` with `controller` (and `autopilot` parameters, default the scenario's) over the emulated
    link: (result row as `ground.run.score_run`, truth, control)."""
    faults = sc.faults
    sim = Simulation(sc.sim, sc.vehicle)
    commander = Commander(home=sc.sim.home)
    configure_commander(commander, sc)
    params = dataclasses.replace(autopilot or sc.autopilot, controller=controller)
    core = FlightCore(params, reference=commander)
    n = sc.sim.steps
    ts = sc.sim.ts_s
    omax = sc.vehicle.omega_max_radps
    read = _odometry_reader(faults, sc.seed, sc.vehicle.gravity_mps2)
    link = faults.sim_link
    up = Impairment(link, stream(sc.seed, "sim_link.up")) if link.active else None
    down = Impairment(link, stream(sc.seed, "sim_link.down")) if link.active else None

    def due(t):
        return math.ceil(t / ts - 1e-6)

    truth = np.zeros((n, len(telemetry.TRUTH_FIELDS)))
    control = np.zeros((n + 64, len(telemetry.CONTROL_FIELDS)))
    bundles: deque = deque()
    commands: deque = deque()
    nc = 0
    status = "done"
    wall0 = time.perf_counter()
    k = 0
    for k in range(n):
        if sim.diverged():
            status = "diverged"
            break
        t = sim.truth()
        sim.fill_truth(truth[k])
        tu = sim.time_usec
        meas = read(t, tu)
        if k == 0:  # the ground arms and starts the mission on the first measurement (held at the start gate)
            commander.update(0.0, meas[0], meas[1])
            commander.arm(None)
            commander.start_mission()
        if up is None:
            arrived = [(tu, meas)]
        else:
            d = up.offer(tu * 1e-6)
            if d is not None:
                bundles.append((due(d), tu, meas))
            arrived = []
            while bundles and bundles[0][0] <= k:
                arrived.append(bundles.popleft()[1:])
        while commands and commands[0][0] <= k:  # held-back commands due now, before this step's answers
            sim.command(commands.popleft()[1])
        for tb, m in arrived:
            commander.update(tb * 1e-6, m[0], m[1])
            core.armed = commander.armed
            cmd = [float(_f32(c)) * omax for c in core.step(tb * 1e-6, *m)]  # float32 on the wire
            if nc < len(control):
                core.fill_control(control[nc], tb)
                nc += 1
            if down is None:
                sim.command(cmd)
                continue
            d = down.offer(k * ts)
            if d is None:
                continue
            kd = due(d)
            if kd > k:
                commands.append((kd, cmd))
            else:
                sim.command(cmd)
        sim.advance()
    else:
        k = n
    truth, control = truth[:k], control[:nc]
    row = score_run(sc, controller, truth, control, sim_status=status)
    row.update(wall_time_s=time.perf_counter() - wall0, mode="link-emulation")
    return row, truth, control
