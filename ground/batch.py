"""One batch of a Monte Carlo campaign: many vehicles of one scenario and controller flown at once.

Many vehicles fly in one batch through the same pure kernels as a single run: `sitl.sim.SimBatch` (plant
`sitl.dynamics.step`/`observe`, Dryden wind `sitl.wind`, the periodic disturbance and the damage, one seed per
vehicle) and `autopilot.control.step` on n vehicles; no law has a second implementation here. What is the same for
every vehicle of a scenario is computed once per step:

* the reference: the scenario's timed mission (`ground.missions`, flown by `autopilot.commander.Commander` as in
  `ground.inprocess`). A timed mission never waits for the vehicle and the potential-field guidance runs on its
  own guide point (`autopilot.guidance`), so the reference depends on the plan only; `reference_plan` samples it
  once per control step, exactly as `FlightCore` would (`ConfigError` for a mission that is not timed);
* the periodic disturbance and the damage (`sitl.disturbances`, inside `SimBatch`).

A vehicle whose state leaves the region of interest stops recording at that step, as the single run stops
(status "diverged"); its batch slot then idles on the initial state. Each run is scored by `ground.run.score_run`
on telemetry arrays of the `l1quad.telemetry` schemas holding the columns scoring reads, so a sweep row equals the
`l1quad run --in-process` row of the same seed and configuration (tests/test_sweep.py).
"""
from __future__ import annotations

import dataclasses
import time

import numpy as np

from autopilot import control as ctl
from autopilot.commander import Commander
from autopilot.params import gain_vector
from l1quad.config import ConfigError
from l1quad.telemetry import CONTROL_FIELDS, CONTROL_INDEX as CI, TRUTH_FIELDS, TRUTH_INDEX as TI
from sitl import dynamics as dyn
from sitl.sim import SimBatch
from . import scenario as scen
from .missions import configure_commander
from .run import score_run

PROGRESS_EVERY = 250               # steps between progress reports of a batch

# the measurement is truth[0:9] (pos, vel, eta) and truth[T_ETAD:T_ETAD+3]
if (dyn.T_POS, dyn.T_VEL, dyn.T_ETA) != (0, 3, 6):  # pragma: no cover - a layout change must be noticed
    raise ImportError("sitl.dynamics truth layout changed: update ground.batch.run_batch")

# recorded per vehicle and step: what scoring reads (position, tilt, saturation)
_REC_POS, _REC_QXY, _REC_SAT, _NREC = 0, 3, 5, 6
REC_BYTES_PER_STEP = _NREC * 8     # bytes of recording per vehicle and step


def reference_plan(sc: scen.Scenario, pos0, vel0):
    """The scenario's reference at every control step, as `FlightCore` samples it from the Commander in
    `ground.inprocess`: (R (steps, 10): p_d, v_d, a_d, psi_d; armed (steps,) bool). `pos0`, `vel0`: the vehicles'
    (common) position and velocity at t = 0, where the mission starts."""
    steps, ts = sc.sim.steps, sc.sim.ts_s
    commander = Commander(home=sc.sim.home)
    configure_commander(commander, sc)
    if not commander.timed:
        raise ConfigError(f"{sc.name}: a sweep needs a timed mission (its reference must not wait for the vehicle)")
    R = np.zeros((steps, 10))
    armed = np.zeros(steps, dtype=bool)
    for k in range(steps):
        t = k * ts
        if k == 0:  # what the in-process run (and the ground over MAVLink) does before the first step
            commander.update(t, tuple(pos0), tuple(vel0))
            commander.arm(None)
            commander.start_mission()
        armed[k] = commander.armed
        p, v, a, yaw = commander.sample(t, None)  # timed mission, guidance on its guide point: no vehicle input
        r = R[k]
        r[0:3] = p
        r[3:6] = v
        r[6:9] = a
        r[9] = yaw
    tr = commander.trajectory
    if tr is not None and tr.landed:
        raise ConfigError(f"{sc.name}: a sweep cannot fly a mission that lands (the commander then follows the "
                          "vehicle)")
    return R, armed


def run_batch(sc: scen.Scenario, controller: str, seeds, progress=None) -> list[dict]:
    """Fly `sc` with `controller` on every seed of `seeds` at once; returns one `score_run` row per seed.

    `progress(vehicle_steps)`, when given, is called every PROGRESS_EVERY steps with the vehicle-steps done since
    the last call."""
    wall0 = time.perf_counter()
    seeds = [int(s) for s in seeds]
    n = len(seeds)
    steps = sc.sim.steps
    sim = SimBatch(sc.sim, sc.vehicle, seeds)
    params = dataclasses.replace(sc.autopilot, controller=controller)
    G = gain_vector(params)
    C = ctl.new_state(n)
    Y = np.zeros((n, 12))
    Rk = np.zeros((n, 10))
    W = np.zeros((n, 4))
    D = np.zeros((n, ctl.ND))
    cmd = np.zeros((n, 4))
    omax_nominal = params.vehicle.omega_max_radps     # FlightCore's normalisation of the commands
    omax_plant = sc.vehicle.omega_max_radps           # and the simulator's scale back to rad/s
    T = sim.T
    ref, armed = reference_plan(sc, T[0, dyn.T_POS:dyn.T_POS + 3].copy(), T[0, dyn.T_VEL:dyn.T_VEL + 3].copy())
    rec = np.empty((steps, n, _NREC))
    end = np.full(n, steps)
    alive = np.ones(n, dtype=bool)
    reported = 0
    etad = slice(dyn.T_ETAD, dyn.T_ETAD + 3)
    qxy = slice(dyn.T_QUAT + 1, dyn.T_QUAT + 3)
    for k in range(steps):
        dead = sim.diverged_mask()
        if dead.any():
            newly = dead & alive
            end[newly] = k
            alive &= ~dead
            if not alive.any():
                break
            sim.S[dead] = sim.S0        # idle the lost vehicles on a finite state; nothing of them is recorded
            C[dead] = 0.0
        r = rec[k]
        r[:, _REC_POS:_REC_POS + 3] = T[:, 0:3]
        r[:, _REC_QXY:_REC_QXY + 2] = T[:, qxy]
        Y[:, 0:9] = T[:, 0:9]
        Y[:, 9:12] = T[:, etad]
        Rk[:] = ref[k]
        ctl.step(G, C, Y, Rk, W, D)
        r[:, _REC_SAT] = D[:, ctl.D_SAT]
        if armed[k]:
            np.divide(W, omax_nominal, out=cmd)
            np.multiply(cmd, omax_plant, out=cmd)
        else:
            cmd[:] = 0.0
        sim.command_all(cmd)
        sim.advance()
        if progress is not None and (k + 1) % PROGRESS_EVERY == 0:
            done = int(alive.sum()) * (k + 1) + int(end[~alive].sum())
            progress(done - reported)
            reported = done
    if progress is not None:
        progress(int(end.sum()) - reported)
    wall = time.perf_counter() - wall0
    return _score(sc, controller, seeds, ref, rec, end, wall)


def _score(sc, controller, seeds, ref, rec, end, wall) -> list[dict]:
    """One `score_run` row per vehicle from the recorded columns, in the telemetry schemas."""
    steps = sc.sim.steps
    ts_us = int(round(sc.sim.ts_s * 1e6))
    truth = np.zeros((steps, len(TRUTH_FIELDS)))
    control = np.zeros((steps, len(CONTROL_FIELDS)))
    times = np.arange(steps, dtype=np.int64) * ts_us
    truth[:, 0] = times
    control[:, 0] = times
    ip, iq, ir, isat = TI["pos_m_x"], TI["quat_x"], CI["ref_pos_m_x"], CI["saturated_rotors"]
    if (TI["quat_y"], TI["pos_m_z"]) != (iq + 1, ip + 2):  # pragma: no cover
        raise ImportError("l1quad.telemetry layout changed: update ground.batch._score")
    control[:, ir:ir + 3] = ref[:, 0:3]
    rows = []
    n = len(seeds)
    for i, seed in enumerate(seeds):
        m = int(end[i])
        truth[:, ip:ip + 3] = rec[:, i, _REC_POS:_REC_POS + 3]
        truth[:, iq:iq + 2] = rec[:, i, _REC_QXY:_REC_QXY + 2]
        control[:, isat] = rec[:, i, _REC_SAT]
        sci = scen.with_seed(sc, seed)
        row = score_run(sci, controller, truth[:m], control[:m], "diverged" if m < steps else "done")
        share = wall / n
        row.update(wall_time_s=share, mode="sweep", batch_size=n,
                   real_time_factor=row["sim_time_s"] / share if share > 0 else None)
        row["parameters"] = sci.resolved()
        rows.append(row)
    return rows
