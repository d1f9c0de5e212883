"""Vehicles flown in this process: n vehicles of one scenario and controller in the vehicle-time loop
(`l1quad.vehicletime`), the simulator's pure parts (`sitl.sim.SimBatch`, `sitl.faults.OdometryFaults`) on one side
and the autopilot's step (`autopilot.flight.Autopilot`) on the other; a sweep's batch, the in-process run a batch of
one. The float32 fields are rounded as the wire rounds them, so a flight here is the flight across the processes
(docs/architecture.md). A vehicle that diverges stops at that step (status "diverged"); scoring reads the
`Recorder`'s arrays (all columns: `full`; a sweep: those scoring reads).
"""
from __future__ import annotations

import dataclasses
import time

import numpy as np
from autopilot.flight import Autopilot
from autopilot.fastpath.steady import _one_group
from l1quad.config import ConfigError
from l1quad.mavlink.mav import wire_float32
from l1quad.netem import VehicleTimeLink
from l1quad.telemetry import CONTROL_FIELDS, CONTROL_INDEX as CI, TRUTH_FIELDS, TRUTH_INDEX as TI
from l1quad.vehicletime import StartGate, VehicleTime, answer_tc1
from sitl.faults import OdometryFaults
from sitl.sim import SimBatch
from ground import scenario as scen
from ground.campaign import kernels
from ground.campaign.kernels import _rotor_commands, _truth_and_wire, _wire_rows
from ground.missions import configure_commander
from ground.run import scenario_places, score_run, score_run_steps

PROGRESS_EVERY = 250               # steps between progress reports of a batch
TRUTH_SCORED = [TI[f] for f in ("pos_m_x", "pos_m_y", "pos_m_z", "quat_x", "quat_y")]
CONTROL_SCORED = [CI[f] for f in ("ref_pos_m_x", "ref_pos_m_y", "ref_pos_m_z", "saturated_rotors")]
REC_BYTES_PER_STEP = 8 * (len(TRUTH_SCORED) + len(CONTROL_SCORED) + 1)  # a sweep's recording, vehicle and step


def require_vehicle_time_faults(sc: scen.Scenario, what: str = "this in-process flight") -> None:
    """ConfigError when the scenario impairs the ground-station links: they run on the wall clock between the
    processes, which a flight in this process does not have."""
    if sc.faults.gcs_link.active:
        raise ConfigError(f"{sc.path}: {what} does not model faults.gcs_link (it acts on the wall clock between the "
                          "processes); fly it across the processes (l1quad run without --in-process)")


def _columns(cols: list):
    """`cols` as an index of the columns it names: a slice when they follow one another (all of a schema's)."""
    return slice(cols[0], cols[-1] + 1) if cols == list(range(cols[0], cols[-1] + 1)) else cols


class Recorder:
    """The telemetry of a batch: truth per step, control per control sample (indexed by its step), per vehicle;
    all schema columns (`full`) or those scoring reads."""

    def __init__(self, n: int, steps: int, ts_us: int, full: bool):
        self.ts_us = ts_us
        self.tcols = list(range(1, len(TRUTH_FIELDS))) if full else TRUTH_SCORED
        self.ccols = list(range(1, len(CONTROL_FIELDS))) if full else CONTROL_SCORED
        self.truth = np.zeros((steps, n, len(self.tcols)))
        self.control = np.zeros((steps, n, len(self.ccols)))
        self.present = np.zeros((steps, n), dtype=bool)
        self._tbuf = np.zeros((n, len(TRUTH_FIELDS)))
        self._tsel = np.asarray(self.tcols, dtype=np.int64)
        self._csel = np.asarray(self.ccols, dtype=np.int64)
        self._tdst, self._cdst = _columns(self.tcols), _columns(self.ccols)
        # what `kernels._period` records into (`record_truth`'s and `record_control`'s arrays)
        self.period_arrays = (self._tbuf, self._tsel, self.truth, self._csel, ts_us, self.control, self.present)

    def record_truth(self, k: int, sim: SimBatch, odo: np.ndarray, wire: bool) -> None:
        """The truth of step k, and the instant's ODOMETRY rows into odo (n, 13) (`SimBatch.fill_instant`), with
        `wire` rounded as the wire rounds them."""
        sim.fill_instant(self._tbuf, odo)
        _truth_and_wire(self._tbuf, self._tsel, self.truth, k, odo, wire)

    def record_control(self, ap: Autopilot, rows, times_us) -> None:
        """The control samples of `rows` (int64 array) at `times_us` (one int, or one per row): their recorded
        columns written in place (`Autopilot.record_control_columns`)."""
        ap.record_control_columns(rows, times_us, self._csel, self.ts_us, self.control, self.present)

    def steps(self, i: int, end: int) -> dict | None:
        """Vehicle i's first `end` steps as `ground.scoring.score_steps` reads them (views of the recording, no
        telemetry arrays), or None when a step has no control sample (scoring's join interpolates those)."""
        if end == 0 or not self.present[:end, i].all():
            return None
        t, c = self.truth[:end, i], self.control[:end, i]
        tp, cp = self.tcols.index, self.ccols.index
        p, r = tp(TI["pos_m_x"]), cp(CI["ref_pos_m_x"])
        return {"time_us": (np.arange(end, dtype=np.int64) * self.ts_us).astype(np.float64),
                "pos": t[:, p:p + 3], "ref": c[:, r:r + 3], "quat_x": t[:, tp(TI["quat_x"])],
                "quat_y": t[:, tp(TI["quat_y"])], "saturated": c[:, cp(CI["saturated_rotors"])]}

    def arrays(self, i: int, end: int):
        """(truth (end, len TRUTH_FIELDS), control (m, len CONTROL_FIELDS)) of vehicle i's first `end` steps."""
        times = np.arange(end, dtype=np.int64) * self.ts_us
        truth = np.zeros((end, len(TRUTH_FIELDS)))
        truth[:, 0] = times
        truth[:, self._tdst] = self.truth[:end, i]
        keep = self.present[:end, i]
        control = np.zeros((int(keep.sum()), len(CONTROL_FIELDS)))
        control[:, 0] = times[keep]
        control[:, self._cdst] = self.control[:end, i][keep]
        return truth, control


class _Batch:
    """n vehicles of one scenario in the vehicle-time loop (`l1quad.vehicletime`): the plant and the ODOMETRY rows
    on the simulator's side, `autopilot.flight.Autopilot` on the autopilot's, the packets in the loop's slots."""

    def __init__(self, sc: scen.Scenario, controller: str, seeds: list, full: bool, script, steady: bool = True,
                 fused: bool = True):
        self.n = n = len(seeds)
        self.sim = sim = SimBatch(sc.sim, sc.vehicle, seeds)
        # no ground station watches these vehicles between steps: the steady fast path is theirs
        # (`autopilot.fastpath.steady`)
        self.ap = ap = Autopilot(dataclasses.replace(sc.autopilot, controller=controller), n, home=sc.sim.home,
                                 steady=steady)
        for v in ap.vehicles:
            configure_commander(v.commander, sc)
        faults = sc.faults
        self.odo_faults = OdometryFaults(faults, seeds) if OdometryFaults.needed(faults) else None
        link = VehicleTimeLink(faults.sim_link, seeds, sc.sim.ts_s) if faults.sim_link.active else None
        self.vt = VehicleTime(link, n, timesync=ap.measures_delay)
        self.gate = StartGate(n, None if script is not None else self._ground_starts)  # the ground's, or the script's
        self.gate_open = bool(self.gate.open.all())
        if link is not None:  # the packets in flight, in the link's slots: ODOMETRY rows, commands
            self.up_odo = np.zeros((n, link.depth, 13))
            self.down_cmd = np.zeros((n, link.depth, 4))
        self.rec = Recorder(n, sc.sim.steps, sim.ts_us, full)
        self.odo = np.empty((n, 13))
        self.cmd = np.zeros((n, 4))
        self.omax = sc.vehicle.omega_max_radps  # the simulator's scale of the normalised commands
        self._bt = (self.odo, self.cmd, self.omax)
        self._period_arrays = None  # (five tuples, `kernels.PeriodArrays` of them): `fused`'s argument (`_arrays`)
        self.script = script
        self.alive = np.ones(n, dtype=bool)
        self.end = np.full(n, sc.sim.steps)
        self.rows = list(range(n))
        self.r_all = np.asarray(self.rows, dtype=np.int64)
        # a steady period in one call (`kernels._period`, `fused`): only on a direct link without TIMESYNC, sensor
        # faults or a script (what the kernel does not do)
        self.fusable = fused and link is None and not self.vt.timesync and self.odo_faults is None and script is None
        self._same_time = np.zeros(n, dtype=np.int64)  # `_one_group`'s times: the period's one time

    def _ground_starts(self, i: int, t_us: int) -> bool:
        """What the ground does over MAVLink while vehicle i's first bundle waits at the gate: arm, start."""
        self.ap.observe(t_us, i)
        c = self.ap.vehicles[i].commander
        c.arm(None)
        c.start_mission()
        return True

    def prune(self, k: int) -> bool:
        """Stop the vehicles that diverged at k (their slots idle on a finite state); False once none is left."""
        sim = self.sim
        dead = sim.diverged_mask()
        if sim.any_diverged:
            self.end[dead & self.alive] = k
            self.alive &= ~dead
            if not self.alive.any():
                return False
            sim.S[dead] = sim.S0  # nothing of them is recorded
            self.rows = np.flatnonzero(self.alive).tolist()
            self.r_all = np.asarray(self.rows, dtype=np.int64)
        return True

    def period(self, k: int) -> None:
        """Period k: the instant's truth and ODOMETRY, bundle, deliver, the autopilot's steps, act, integrate."""
        sim, vt, odo = self.sim, self.vt, self.odo
        tu = sim.time_usec
        if self.script is not None:
            self.script(k, sim, self.ap)
        faults = self.odo_faults
        self.rec.record_truth(k, sim, odo, faults is None)
        if faults is not None:  # the sensors' faults, then the wire's rounding
            faults.apply(tu, odo)
            _wire_rows(odo)
        r_all = self.r_all
        slot = vt.bundle(k, tu, r_all)
        if slot is not None:
            kept = slot >= 0
            self.up_odo[r_all[kept], slot[kept]] = odo[r_all[kept]]
        for vr, sr, tv in vt.rounds(k, r_all):  # round r: every vehicle's r-th bundle delivered now
            self._answer(k, tu, vr, sr, tv)
        if vt.link is not None:
            counts, slots = vt.act(k, r_all)
            acted = counts > 0  # the rotors take the last command that acted (FIFO: the newest)
            self.cmd[r_all[acted]] = self.down_cmd[r_all[acted], slots[acted, counts[acted] - 1]]
        sim.advance(self.cmd)  # the commands held over the period, integrated

    def fused(self, k: int) -> bool:
        """Period k in one compiled call (`kernels._period`) when it is a steady one; False (nothing done that
        `period` does not do again with the same values) when it is not.

        It qualifies with every vehicle alive and past the start gate, all on the fast path in one group, the group
        still at this time (`_Group.still`) and its reference sampled (`_Group.sample`: the rest of the step is the
        kernels'), the rotor effectiveness and the periodic wrench the same every period (`SimBatch.held_inputs`).
        The sample is taken before the call where `FastPath._step_group` takes it after the steady rows' kernel: it
        does not look at the vehicles, and a second sample at the same time (the period flown by `period` after
        the kernel stopped) is the trajectory's remembered one, in a version of its own. The kernel stops before
        the law where the period is not steady after all: an ODOMETRY row left to the per-vehicle code (invalid,
        or without a position), or a vehicle the steady checks do not keep (a failsafe's or a battery warning's
        step). What it wrote until then (the truth row, the instant's estimates and law inputs, the steady rows'
        measurement, tilt and charge) `period` writes again with the same values."""
        if not self.gate_open or len(self.r_all) < self.n:
            return False
        sim, ap = self.sim, self.ap
        fp = ap.fast
        idx = self.r_all
        g = _one_group(idx, fp.fast, fp.group_of, self._same_time)
        held = sim.held_inputs()
        if g < 0 or held is None:
            return False
        tu = sim.time_usec
        t_s = float(tu) * 1e-6
        group = fp.groups[g]
        if not group.still(t_s, None):
            return False
        row = group.sample(t_s)
        if row is None:
            return False
        N, NA = sim.next_noise()
        r = kernels._period(k, tu, row, group.version, N, NA, self._arrays(sim.period_arrays(held)))
        if r == kernels.STOPPED:
            return False
        sim.advanced(bool(r & kernels.DIVERGED))
        fp.cut_history(g)
        if r & kernels.SATURATED:
            ap.saturated(idx)
        return True

    def _arrays(self, simt) -> kernels.PeriodArrays:
        """`kernels.PeriodArrays` of this period's tuples: the last one while each tuple is the same object (they are
        built once, `SimBatch.period_arrays`, `Autopilot.steady_arrays`)."""
        apt, lawt = self.ap.steady_arrays()
        rect, fpt = self.rec.period_arrays, self.ap.fast.arrays_of_step
        last = self._period_arrays
        if last is None or not (last[0] is simt and last[1] is rect and last[2] is apt and last[3] is fpt
                                and last[4] is lawt):
            last = self._period_arrays = (simt, rect, apt, fpt, lawt,
                                          kernels.period_arrays(simt, rect, self._bt, apt, fpt, lawt))
        return last[5]

    def _answer(self, k: int, tu: int, vr, sr, tv) -> None:
        """The autopilot's side of one round of delivered bundles (`sr` None: this instant's, on a direct link):
        TIMESYNC answers, the start gate, the step, the answer down the link."""
        ap, vt = self.ap, self.vt
        if sr is None:
            rows, odo, times = self.r_all, (self.odo[self.r_all] if len(self.r_all) < self.n else self.odo), tu
        else:
            rows, odo, times = vr, self.up_odo[vr, sr], tv
        if vt.timesync:  # the TIMESYNC answers the bundles carry, read before the step
            who, ts1, now = vt.answers_of(rows, sr, tu if sr is None else tv)
            if len(who):
                ap.timesyncs(who, answer_tc1(now), ts1, now)
        ap.odometry(times, odo, rows)
        gate = self.gate
        if not self.gate_open:
            for j, i in enumerate(rows.tolist()):
                gate.held(i, tu if sr is None else int(tv[j]))
            self.gate_open = bool(gate.open.all())  # (a gate open stays open)
        ap.step(times, rows)
        self.rec.record_control(ap, rows, times)
        ts1 = (np.full(len(rows), tu, dtype=np.int64) if sr is None else tv) if vt.timesync else None
        down = vt.answer(k, vr, ts1)  # the TIMESYNC request rides with the command (ts1: the bundle's time)
        if down is None:
            _rotor_commands(rows, ap.out, self.omax, self.cmd)
        else:
            ok = down >= 0
            vo = vr[ok]
            self.down_cmd[vo, down[ok]] = wire_float32(ap.out[vo]) * self.omax


def seed_parameters(resolved: dict, seed: int) -> dict:
    """`with_seed(sc, seed).resolved(controller)` from `sc.resolved(controller)`: only the seeds differ
    (`ground.scenario.with_seed`); the other sections are shared with `resolved`, not copied (a row's parameters are
    read, never written)."""
    d = dict(resolved)
    d["sim"] = dict(resolved["sim"], seed=int(seed))
    d["seed"] = int(seed)
    return d


def fly(sc: scen.Scenario, controller: str, seeds, *, full: bool = False, progress=None, script=None,
        steady: bool = True, fused: bool = True):
    """Fly `sc` with `controller` on every seed of `seeds` at once (module docstring). Returns (recorder, end,
    link counters): vehicle i's telemetry is `recorder.arrays(i, end[i])`, it diverged when end[i] < the scenario's
    steps; the link counters are per vehicle (None without link faults). `progress(vehicle_steps)`, when given,
    is called every PROGRESS_EVERY steps with the vehicle-steps flown since the last call. `script(k, sim, ap)`,
    when given, plays the ground station instead of the start gate (no mission is started): it is called at the
    start of every period k and commands the vehicles through their commanders. `steady` False: every step on the
    autopilot's per-vehicle path (`autopilot.fastpath.steady`'s oracle; the same bits). `fused` False: no steady
    period in one call (`_Batch.fused`'s oracle; the same bits)."""
    require_vehicle_time_faults(sc)
    b = _Batch(sc, controller, [int(s) for s in seeds], full, script, steady, fused)
    reported = 0
    for k in range(sc.sim.steps):
        if not b.prune(k):
            break
        if not (b.fusable and b.fused(k)):
            b.period(k)
        if progress is not None and (k + 1) % PROGRESS_EVERY == 0:
            done = int(b.alive.sum()) * (k + 1) + int(b.end[~b.alive].sum())
            progress(done - reported)
            reported = done
    if progress is not None:
        progress(int(b.end.sum()) - reported)
    link = b.vt.link
    counters = [link.counters(i) for i in range(b.n)] if link is not None else None
    return b.rec, b.end, counters


def score_batch(sc: scen.Scenario, controller: str, seeds, rec: Recorder, end) -> list[dict]:
    """One `score_run` row per seed of a flown batch (`fly`'s recorder and end steps), scored from the recording's
    columns where every step has its sample, else from its telemetry arrays."""
    places = scenario_places(sc)  # the same for every seed
    rows = []
    for i, seed in enumerate(seeds):
        sci = scen.with_seed(sc, int(seed))
        status = "diverged" if end[i] < sc.sim.steps else "done"
        steps = rec.steps(i, int(end[i]))
        if steps is not None:  # every step sampled: scored from the recording's columns
            rows.append(score_run_steps(sci, controller, steps, status, places))
        else:
            rows.append(score_run(sci, controller, *rec.arrays(i, int(end[i])), status))
    return rows


def run_batch(sc: scen.Scenario, controller: str, seeds, progress=None) -> list[dict]:
    """Fly `sc` with `controller` on every seed of `seeds` at once; returns one `score_run` row per seed (the
    sweep's rows: `mode` "sweep", the batch's wall time shared out among its vehicles)."""
    wall0 = time.perf_counter()
    seeds = [int(s) for s in seeds]
    rec, end, counters = fly(sc, controller, seeds, progress=progress)
    share = (time.perf_counter() - wall0) / len(seeds)
    base = sc.resolved(controller)  # the controller flown, as `l1quad run`'s rows say
    rows = score_batch(sc, controller, seeds, rec, end)
    for i, (row, seed) in enumerate(zip(rows, seeds)):
        row.update(wall_time_s=share, mode="sweep", batch_size=len(seeds),
                   real_time_factor=row["sim_time_s"] / share if share > 0 else None)
        if counters is not None:
            row["sim_link"] = counters[i]
        row["parameters"] = seed_parameters(base, seed)
    return rows
