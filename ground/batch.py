"""Vehicles flown in this process: the simulator's pure parts, the simulator link's model and the autopilot's step,
composed for n vehicles of one scenario and controller (a sweep's batch; the in-process run is a batch of one).

Every part is the one the processes run, over a batch axis: `sitl.sim.SimBatch` (plant, Dryden wind, periodic
disturbance, damage; one seed per vehicle), the ODOMETRY it sends (`SimBatch.odometry`) and its sensor faults
(`sitl.faults.OdometryFaults`), the simulator link in vehicle time (`l1quad.netem.VehicleTimeLink`), and the
autopilot (`autopilot.flight.Autopilot`: estimate, commander, failsafes, arming, reference, law). Nothing here
computes a law, a plant or a fault itself. One control period k, in the processes' order (`sitl.link.run`,
`autopilot.link.ControlLoop`):

1. the truth of instant k is recorded and its ODOMETRY built, perturbed by the scenario's sensor faults;
2. the link: the held-back commands due at k act, and the bundles delivered at k come out (none when lost or still
   delayed, several when delayed ones catch up; without link faults, this instant's bundle);
3. at a vehicle's first delivered bundle, what the ground does over MAVLink before the start gate opens: the
   scenario's plan and parameters (`ground.missions.configure_commander`, beforehand), arm, start the mission;
4. the autopilot steps once per delivered bundle, in order, at the bundle's time;
5. each command goes down the link (acts now, later or never); the plant integrates the period.

With the robust profile measuring the loop delay, each command carries a TIMESYNC request (the same packet) and the
simulator answers it in the bundle after the step the command acted (`_Timesync`), as `sitl.link.run` does.

The rotors hold the last command that acted (a zero-order hold). The messages' float32 fields are rounded as the
wire rounds them (ODOMETRY's pose and twist, HIL_ACTUATOR_CONTROLS' commands; the plan's items are held in their
wire form, `l1quad.mission.MissionItem`), so a flight here is the flight across the processes, step for step
(tests/test_inprocess.py). GCS-link faults act on the wall clock between processes and are refused here
(`require_vehicle_time_faults`).

A vehicle whose state leaves the region of interest stops at that step, as the simulator stops (status
"diverged"); its slot then idles on the initial state. Each run is scored by `ground.run.score_run` on telemetry
arrays of the `l1quad.telemetry` schemas: all columns (`full`, the in-process run: its figures), or only those
scoring reads (a sweep: 80 bytes a vehicle and step).
"""
from __future__ import annotations

import dataclasses
import time

import numpy as np

from autopilot.flight import Autopilot
from l1quad.config import ConfigError
from l1quad.mav import wire_float32
from l1quad.netem import VehicleTimeLink
from l1quad.telemetry import CONTROL_FIELDS, CONTROL_INDEX as CI, TRUTH_FIELDS, TRUTH_INDEX as TI
from sitl.faults import OdometryFaults
from sitl.sim import SimBatch
from . import scenario as scen
from .missions import configure_commander
from .run import score_run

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
        self._cbuf = np.zeros((n, len(CONTROL_FIELDS)))

    def record_truth(self, k: int, sim: SimBatch) -> None:
        sim.fill_truth_rows(self._tbuf)
        self.truth[k] = self._tbuf[:, self.tcols]

    def record_control(self, ap: Autopilot, rows, times_us) -> None:
        buf = self._cbuf[:len(rows)]
        ap.fill_control_rows(buf, rows, times_us)
        ks = np.asarray(times_us, dtype=np.int64) // self.ts_us
        r = np.asarray(rows, dtype=np.int64)
        self.control[ks, r] = buf[:, self.ccols]
        self.present[ks, r] = True

    def arrays(self, i: int, end: int):
        """(truth (end, len TRUTH_FIELDS), control (m, len CONTROL_FIELDS)) of vehicle i's first `end` steps."""
        times = np.arange(end, dtype=np.int64) * self.ts_us
        truth = np.zeros((end, len(TRUTH_FIELDS)))
        truth[:, 0] = times
        truth[:, self.tcols] = self.truth[:end, i]
        keep = self.present[:end, i]
        control = np.zeros((int(keep.sum()), len(CONTROL_FIELDS)))
        control[:, 0] = times[keep]
        control[:, self.ccols] = self.control[:end, i][keep]
        return truth, control


def fly(sc: scen.Scenario, controller: str, seeds, *, full: bool = False, progress=None, script=None):  # noqa: C901 - until the one vehicle-time loop (issue #21 item 3)
    """Fly `sc` with `controller` on every seed of `seeds` at once (module docstring). Returns (recorder, end,
    link counters): vehicle i's telemetry is `recorder.arrays(i, end[i])`, it diverged when end[i] < the scenario's
    steps; the link counters are per vehicle (None without link faults). `progress(vehicle_steps)`, when given,
    is called every PROGRESS_EVERY steps with the vehicle-steps flown since the last call. `script(k, sim, ap)`,
    when given, plays the ground station instead of the start gate (no mission is started): it is called at the
    start of every period k and commands the vehicles through their commanders."""
    require_vehicle_time_faults(sc)
    seeds = [int(s) for s in seeds]
    n = len(seeds)
    steps = sc.sim.steps
    sim = SimBatch(sc.sim, sc.vehicle, seeds)
    ap = Autopilot(dataclasses.replace(sc.autopilot, controller=controller), n, home=sc.sim.home)
    for v in ap.vehicles:
        configure_commander(v.commander, sc)
    faults = sc.faults
    odo_faults = OdometryFaults(faults, seeds) if OdometryFaults.needed(faults) else None
    link = VehicleTimeLink(faults.sim_link, seeds, sc.sim.ts_s) if faults.sim_link.active else None
    if link is not None:  # the packets in flight, in the link's slots: ODOMETRY rows and their times, commands
        up_odo, up_t = np.zeros((n, link.depth, 13)), np.zeros((n, link.depth), dtype=np.int64)
        down_cmd = np.zeros((n, link.depth, 4))
        down_t = np.zeros((n, link.depth), dtype=np.int64)
    rec = Recorder(n, steps, sim.ts_us, full)
    odo = np.empty((n, 13))
    cmd = np.zeros((n, 4))
    omax = sc.vehicle.omega_max_radps  # the simulator's scale of the normalised commands
    started = np.full(n, script is not None)  # the start gate is the ground's, or the script's
    alive = np.ones(n, dtype=bool)
    end = np.full(n, steps)
    rows = list(range(n))
    sync = _Timesync(n) if ap.measures_delay else None
    reported = 0
    for k in range(steps):
        dead = sim.diverged_mask()
        if dead.any():
            end[dead & alive] = k
            alive &= ~dead
            if not alive.any():
                break
            sim.S[dead] = sim.S0  # idle the lost vehicles on a finite state; nothing of them is recorded
            rows = np.flatnonzero(alive).tolist()
        tu = sim.time_usec
        if script is not None:
            script(k, sim, ap)
        rec.record_truth(k, sim)
        sim.odometry(odo)
        if odo_faults is not None:
            odo_faults.apply(tu, odo)
        wire_float32(odo)
        if link is None:
            if sync is not None:
                sync.deliver(ap, rows, None, tu)
            _deliver(ap, rec, sc, started, rows, [tu] * len(rows), odo[rows] if len(rows) < n else odo)
            cmd[rows] = wire_float32(ap.out[rows]) * omax
            if sync is not None:  # each command acts at once: its request is answered in the next bundle
                sync.acted(rows, [tu] * len(rows))
        else:
            r_all = np.asarray(rows, dtype=np.int64)
            slot = link.offer_up(k, tu, r_all)
            kept = slot >= 0
            up_odo[r_all[kept], slot[kept]] = odo[r_all[kept]]
            up_t[r_all[kept], slot[kept]] = tu
            if sync is not None:
                sync.bundled(r_all, slot)
            counts, slots = link.deliver_up(k, r_all)
            counts, slots = counts.copy(), slots.copy()
            for rnd in range(int(counts.max(initial=0))):  # round r: every vehicle's r-th bundle delivered now
                sel = counts > rnd
                vr, sr = r_all[sel], slots[sel, rnd]
                tv = up_t[vr, sr]
                t_r, vl = tv.tolist(), vr.tolist()
                if sync is not None:
                    sync.deliver(ap, vl, sr.tolist(), t_r)
                _deliver(ap, rec, sc, started, vl, t_r, up_odo[vr, sr])
                answer = link.offer_down(k, vr)
                ok = answer >= 0
                vo, ao = vr[ok], answer[ok]
                down_cmd[vo, ao] = wire_float32(ap.out[vo]) * omax
                if sync is not None:
                    down_t[vo, ao] = tv[ok]  # the request's ts1: the bundle's time
            dcounts, dslots = link.deliver_down(k, r_all)
            acted = dcounts > 0  # the rotors take the last command that acted (FIFO: the newest)
            cmd[r_all[acted]] = down_cmd[r_all[acted], dslots[acted, dcounts[acted] - 1]]
            if sync is not None:
                for j in np.flatnonzero(acted).tolist():
                    i = int(r_all[j])
                    sync.acted([i] * int(dcounts[j]), down_t[i, dslots[j, :dcounts[j]]].tolist())
        sim.command_all(cmd)
        sim.advance()
        if progress is not None and (k + 1) % PROGRESS_EVERY == 0:
            done = int(alive.sum()) * (k + 1) + int(end[~alive].sum())
            progress(done - reported)
            reported = done
    if progress is not None:
        progress(int(end.sum()) - reported)
    counters = [link.counters(i) for i in range(n)] if link is not None else None
    return rec, end, counters


class _Timesync:
    """The TIMESYNC exchange of the robust profile's delay measurement (`autopilot.delay`), per vehicle: a request
    rides with each command (ts1 = the time of the bundle it answers) and arrives when that command acts; the
    simulator answers it (tc1 = that step's time, in ns) in its next bundle, which the link loses, delays or
    delivers like any bundle; the autopilot reads the answer when the bundle arrives, before its step."""

    def __init__(self, n: int):
        self.next = [[] for _ in range(n)]  # the ts1 (ns) answered in each vehicle's next bundle
        self.in_bundle: dict = {}           # (vehicle, up slot) -> the ts1 answered in that bundle

    def acted(self, rows, ts1_us) -> None:
        """The commands of `rows` acted this step (one request each, ts1_us the time of the bundle it answered)."""
        for i, ts1 in zip(rows, ts1_us):
            self.next[i].append(int(ts1) * 1000)

    def bundled(self, rows, slots) -> None:
        """This step's bundles were offered in these up slots (-1: lost): the pending answers go with them."""
        for i, s in zip(rows.tolist(), slots.tolist()):
            if self.next[i]:
                if s >= 0:
                    self.in_bundle[(i, s)] = self.next[i]
                self.next[i] = []

    def deliver(self, ap, rows, slots, times) -> None:
        """Bundles delivered now (in these up slots; None: no link, this instant's bundle): their answers read."""
        for j, i in enumerate(rows):
            if slots is None:
                answers, self.next[i] = self.next[i], []
                t = times
            else:
                answers = self.in_bundle.pop((i, slots[j]), ())
                t = times[j]
            for ts1 in answers:  # tc1: the time of the bundle that carries the answer (ns; 0 is a request)
                ap.timesync(max(1, int(t) * 1000), ts1, t, i)


def _deliver(ap: Autopilot, rec: Recorder, sc, started, rows, times, odo) -> None:
    """One bundle for each vehicle of `rows` (its time and ODOMETRY rows): the autopilot's step, recorded."""
    ap.odometry(times, odo, rows)
    for i, t in zip(rows, times):
        if not started[i]:  # the start gate: the ground arms and starts the mission at the first bundle
            started[i] = True
            ap.observe(t, i)
            c = ap.vehicles[i].commander
            c.arm(None)
            c.start_mission()
    ap.step(times, rows)
    rec.record_control(ap, rows, times)


def run_batch(sc: scen.Scenario, controller: str, seeds, progress=None) -> list[dict]:
    """Fly `sc` with `controller` on every seed of `seeds` at once; returns one `score_run` row per seed (the
    sweep's rows: `mode` "sweep", the batch's wall time shared out among its vehicles)."""
    wall0 = time.perf_counter()
    seeds = [int(s) for s in seeds]
    rec, end, counters = fly(sc, controller, seeds, progress=progress)
    share = (time.perf_counter() - wall0) / len(seeds)
    rows = []
    for i, seed in enumerate(seeds):
        sci = scen.with_seed(sc, seed)
        truth, control = rec.arrays(i, int(end[i]))
        row = score_run(sci, controller, truth, control, "diverged" if end[i] < sc.sim.steps else "done")
        row.update(wall_time_s=share, mode="sweep", batch_size=len(seeds),
                   real_time_factor=row["sim_time_s"] / share if share > 0 else None)
        if counters is not None:
            row["sim_link"] = counters[i]
        row["parameters"] = sci.resolved()
        rows.append(row)
    return rows
