"""The autopilot's step: from a measurement to the rotor commands, for n vehicles of one configuration.

Pure (no sockets, clocks or printing): time comes in with the measurement (the vehicle clock, in µs), so the same
step follows lockstep and real time. The autopilot process (`autopilot.link`, n = 1), the in-process path and the
sweep (`ground.campaign.batch`, n vehicles) all fly this object; nothing of it is written twice.

One control period of a vehicle, in order (`Autopilot.step`):

1. estimate: the ODOMETRY of this instant (`odometry`, converted to the paper's Z-up frames by
   `l1quad.frames.odometry_to_zup`), or, without it, dead reckoning (`autopilot.deadreckon`): the velocity
   integrated while ODOMETRY has no position (GPS lost), a strapdown propagation from the IMU sample when no
   ODOMETRY came at all;
2. the commander (`autopilot.commander`): landing detection, mode logic, mission events;
3. the failsafes (`autopilot.failsafe`): estimate lost, data link lost, geofence, tilt; they act through the
   commander (hold, return, land, terminate), within this very step;
4. arming: `Commander.armed` is the one arming state; a vehicle that arms starts its law from a blank memory;
5. the reference of the commander's mode (p_d, v_d, a_d, psi_d) at the measurement's time, through the ground
   phase (`autopilot.groundphase`: spool-up, idle, the takeoff ramp, the land detector, auto-disarm);
6. the control law (`autopilot.laws.control.step`), one kernel call for every vehicle that steps;
7. the rotor commands normalised to the nominal vehicle's omega_max (zeros while disarmed; the ground phase's
   speed on the ground, where the law's memory is held at rest), and the diagnostics
   (`fill_control`: the `l1quad.telemetry.CONTROL_FIELDS` sample).

Steps 2-5 of the vehicles in a steady flight sharing a reference are taken together in one compiled kernel
(`autopilot.fastpath.steady`, the same bits; `steady`, and `watched` for the process's); the others', one at a time.

Arrays (float64, Z-up; `autopilot.laws.control`'s letters in brackets): `estimate` (n, 12) what each vehicle flies on
(position m, velocity m/s, Euler angles rad, their rates rad/s), copied into the law's input `law_input` [Y] at
its step; `reference` [R] (n, 10) (p_d m, v_d m/s, a_d m/s^2, psi_d rad); `gains` [G] and `law_state` [C] (the
law's memory); `rotor_radps` [W] (n, 4); `diagnostics` [D] (n, ND); `out` (n, 4) the normalised commands in [0, 1];
layouts of `autopilot.laws.layout`.
"""
from __future__ import annotations

import math

import numpy as np
from numba import njit

from l1quad import frames, geo
from autopilot.laws import control as ctl
from autopilot.commander import Commander
from autopilot.navigator.trajectory import SharedReferences
from autopilot.fastpath.steady import FastPath
from autopilot.samples import _control_columns, _control_samples, _log_row
from autopilot.deadreckon import DeadReckoning
from autopilot.laws.delay import LoopDelayBank
from autopilot.failsafe import FailsafeConfig, Failsafes
from autopilot.laws.params import CONTROLLERS, ControllerParams, gain_vector


_INT64 = np.dtype(np.int64)


@njit(cache=True)
def _gather(rows, times, E, odo_time, D, Y, out):
    """The estimates of `rows` become their law inputs Y; out[j] = (pos, vel, ODOMETRY age s, tilt deg, time us,
    roll and pitch rates rad/s, the law's last collective thrust N): what the per-vehicle steps read."""
    for j in range(rows.shape[0]):
        i = rows[j]
        for c in range(12):
            Y[i, c] = E[i, c]
        for c in range(6):
            out[j, c] = E[i, c]
        out[j, 6] = (times[j] - odo_time[i]) * 1e-6
        ct = math.cos(E[i, 6]) * math.cos(E[i, 7])  # the body z axis against the vertical
        out[j, 7] = math.degrees(math.acos(-1.0 if ct < -1.0 else (1.0 if ct > 1.0 else ct)))
        out[j, 8] = times[j]
        out[j, 9], out[j, 10] = E[i, 9], E[i, 10]
        out[j, 11] = D[i, ctl.D_UWRENCH]


@njit(cache=True)
def _accept(rows, times, odo, meas, status, E, E_time, odo_time, has_estimate, position_valid):
    """ODOMETRY rows `odo` of `rows` into Z-up measurements (`l1quad.frames.odometry_to_zup`: meas, status); the
    full ones (status 0) become their estimates. True when other rows are left."""
    frames.odometry_to_zup(odo, meas, status)
    left = False
    for j in range(rows.shape[0]):
        if status[j] != 0:
            left = True
            continue
        i = rows[j]
        for c in range(12):
            E[i, c] = meas[j, c]
        E_time[i] = odo_time[i] = times[j]
        has_estimate[i] = position_valid[i] = True
    return left


@njit(cache=True)
def _take(rows, src, dst):
    for j in range(rows.shape[0]):
        dst[j] = src[rows[j]]


@njit(cache=True)
def _put(rows, src, dst):
    for j in range(rows.shape[0]):
        dst[rows[j]] = src[j]


@njit(cache=True)
def _law(rows, G, C, Y, R, W, D, sC, sY, sR, sW, sD):
    """Step 6: the law (`autopilot.laws.control.step`) over the rows that step: all of them in place, some gathered
    into the scratch rows sC..sD and scattered back."""
    m = rows.shape[0]
    if m == C.shape[0]:
        ctl.step(G, C, Y, R, W, D)
        return
    _take(rows, C, sC[:m])
    _take(rows, Y, sY[:m])
    _take(rows, R, sR[:m])
    ctl.step(G, sC[:m], sY[:m], sR[:m], sW[:m], sD[:m])
    _put(rows, sC[:m], C)
    _put(rows, sW[:m], W)
    _put(rows, sD[:m], D)


@njit(cache=True)
def _law_commands(rows, G, C, Y, R, W, D, sC, sY, sR, sW, sD, armed, set_frac, omax, out, saturated):
    """Steps 6-7 in one call: `_law`, then `_commands`; returns whether a rotor was out of range."""
    _law(rows, G, C, Y, R, W, D, sC, sY, sR, sW, sD)
    return _commands(rows, W, D, C, armed, set_frac, omax, out, saturated)


@njit(cache=True)
def _commands(rows, W, D, C, armed, set_frac, omax, out, saturated):
    """Normalised commands of `rows` (zeros while disarmed) into out; saturated[j]: a rotor was out of range.
    Returns True when any was. set_frac[j] >= 0 (the ground phase): that speed on every rotor (W too), and the law's
    memory C held at rest, so that it starts from rest when the law is released (as on arming)."""
    anysat = False
    for j in range(rows.shape[0]):
        i = rows[j]
        if set_frac[j] >= 0.0:
            for c in range(4):
                W[i, c] = set_frac[j] * omax
            C[i, :] = 0.0
        for c in range(4):
            out[i, c] = W[i, c] / omax if armed[j] else 0.0
        saturated[j] = D[i, ctl.D_SAT] > 0.0 and set_frac[j] < 0.0
        anysat = anysat or saturated[j]
    return anysat


class VehicleState:
    """What the autopilot keeps of one vehicle besides its rows of the batch arrays: its commander and failsafes,
    its dead reckoning, counters."""

    def __init__(self, home, gravity_mps2: float, failsafe_cfg: FailsafeConfig, shared: SharedReferences):
        self.commander = Commander(home=home, shared=shared)
        self.failsafes = Failsafes(self.commander, failsafe_cfg)
        self.dead = DeadReckoning(gravity_mps2)  # seeded from the estimate when it is needed
        self.law_armed = False      # the commander's arming state at the last step (a change resets the law)
        self.saturated_steps = 0
        self.dead_reckoned_steps = 0
        self.bad_state = 0          # ODOMETRY refused (non-finite values, zero quaternion)


class Autopilot:
    """n vehicles flying one configuration (module docstring). For one vehicle (the process), `commander`,
    `failsafes` and the counters' properties refer to vehicle 0."""

    def __init__(self, params: ControllerParams, n: int = 1, home=geo.DEFAULT_HOME,
                 failsafe_cfg: FailsafeConfig | None = None, steady: bool | None = None, watched: bool = False):
        """`steady`: the vehicles may take the fast path (`autopilot.fastpath.steady`; None: a batch does, n > 1, one
        vehicle does not); `watched`: a ground station reads their objects between steps (the process's vehicle)."""
        self.n = n
        self.home = home
        cfg = failsafe_cfg if failsafe_cfg is not None else FailsafeConfig()
        shared = SharedReferences()  # timed references of vehicles that start alike are built and sampled once
        self.vehicles = [VehicleState(home, params.vehicle.gravity_mps2, cfg, shared) for _ in range(n)]
        self.fast = FastPath(self.vehicles, shared, n > 1 if steady is None else steady, watched)
        self.law_state = ctl.new_state(n)
        self.law_input = np.zeros((n, 12))
        self.reference = np.zeros((n, 10))
        self.rotor_radps = np.zeros((n, 4))
        self.diagnostics = np.zeros((n, ctl.ND))
        self.out = np.zeros((n, 4))
        self.estimate = np.zeros((n, 12))  # what each vehicle flies on (the law_input of its next step)
        self.E_time_us = np.zeros(n, dtype=np.int64)  # vehicle time of the estimate
        self.odo_time_us = np.zeros(n, dtype=np.int64)  # vehicle time of the last ODOMETRY (the estimate's age)
        self.has_estimate = np.zeros(n, dtype=np.bool_)  # an estimate to fly on (after the first valid ODOMETRY)
        self.position_valid = np.ones(n, dtype=np.bool_)  # false while ODOMETRY carries no position
        self._meas = np.zeros((n, 12))
        self._status = np.zeros(n, dtype=np.int64)
        self._all_rows = np.arange(n, dtype=np.int64)
        self._times = np.zeros(n, dtype=np.int64)
        self._scratch = np.zeros((n, 12))  # `_gather`'s rows
        self._armed = np.zeros(n, dtype=np.bool_)
        self._law_armed = np.zeros(n, dtype=np.bool_)  # each vehicle's `law_armed`, for the samples' kernel
        self.delay = LoopDelayBank(params.ts_s, n, reply_lag_periods=1)  # each vehicle's loop delay, from TIMESYNC
        self._delay_periods = np.zeros(n)  # the robust law's C_DELAY: the bank's periods, 0 before an answer
        self._set_frac = np.full(n, -1.0)  # rotor speeds the ground phase sets (fraction of omega_max; < 0: the law's)
        self._sat = np.zeros(n, dtype=np.bool_)
        self._law_scratch = (np.zeros((n, ctl.NC)), np.zeros((n, 12)), np.zeros((n, 10)), np.zeros((n, 4)),
                             np.zeros((n, ctl.ND)))
        self.set_params(params)

    # ---- configuration
    def set_params(self, params: ControllerParams) -> None:
        """Take new parameters; they act from the next step. Changing the control law resets its memory."""
        old = getattr(self, "params", None)
        if old is not None:
            self.fast.leave_all()  # its checks were made with the old configuration
        self.params = params
        self.gains = gain_vector(params)
        self.omega_max = params.vehicle.omega_max_radps
        v = params.vehicle
        self.thrust_max_n = 4.0 * v.lift_coeff * v.omega_max_radps ** 2
        self.hover_frac = v.mass_kg * v.gravity_mps2 / self.thrust_max_n  # the ground phase's hover thrust
        self.ts_us = int(round(params.ts_s * 1e6))
        self.controller_code = float(CONTROLLERS.index(params.controller))
        # the robust profile compensates the loop delay the link measures (TIMESYNC), unless it is configured
        self.measures_delay = params.profile == "robust" and params.robust.delay_periods < 0
        if old is not None and old.controller != params.controller:
            self.law_state[:] = 0.0
        # `steady_arrays`'s tuples, built once for these parameters (every array is the vehicle's for its life)
        self._steady = ((self._all_rows, self._times, self._meas, self._status, self.estimate, self.E_time_us,
                         self.odo_time_us, self.has_estimate, self.position_valid, self.diagnostics, self.law_input,
                         self._scratch, self.reference, self._armed, self._set_frac, self.rotor_radps,
                         self._law_armed, self.controller_code),
                        (self.gains, self.law_state, *self._law_scratch, self.omega_max, self.out, self._sat))

    def warm_up(self) -> None:
        """Run the compiled kernels once on scratch arrays, so that loading numba's cache (0.3-0.9 s) happens before
        the simulator is connected rather than inside its lockstep watchdog."""
        ctl.step(self.gains, self.law_state[:1].copy(), self.law_input[:1].copy(), self.reference[:1].copy(),
                 self.rotor_radps[:1].copy(), self.diagnostics[:1].copy())
        odo = np.zeros((1, 13))
        odo[0, 3] = 1.0
        frames.odometry_to_zup(odo, np.zeros((1, 12)), np.zeros(1, dtype=np.int64))
        self.fast.warm_up(self._scratch, self.position_valid, self.reference, self._armed, self._set_frac)

    # ---- vehicle 0 (the autopilot process flies one)
    @property
    def commander(self) -> Commander:
        return self.vehicles[0].commander

    @property
    def failsafes(self) -> Failsafes:
        return self.vehicles[0].failsafes

    @property
    def armed(self) -> bool:
        """Vehicle 0's arming state (the commander's)."""
        return self.vehicles[0].commander.armed

    @property
    def measurement(self):
        """Vehicle 0's latest estimate (pos, vel, eta, eta_dot), Z-up, or None before the first ODOMETRY."""
        if not self.has_estimate[0]:
            return None
        e = self.estimate[0].tolist()
        return tuple(e[0:3]), tuple(e[3:6]), tuple(e[6:9]), tuple(e[9:12])

    # ---- inputs
    def odometry(self, time_usec, odo, rows=None) -> None:
        """ODOMETRY of `rows` (default all vehicles): `odo` (len(rows), 13) in `l1quad.frames.ODOMETRY_FIELDS` order
        (MAVLink's frames and units) at vehicle time `time_usec` (an int, or one per row)."""
        idx, times = self._rows_times(rows, time_usec)
        m = len(idx)
        out, status = (self._meas, self._status) if m == self.n else (self._meas[:m], self._status[:m])
        if not _accept(idx, times, odo, out, status, self.estimate, self.E_time_us, self.odo_time_us,
                       self.has_estimate, self.position_valid):
            return
        for j in np.flatnonzero(status).tolist():  # the rows the kernel left: invalid, or without a position
            i, t = int(idx[j]), int(times[j])
            if status[j] == frames.ODOMETRY_INVALID:
                self.vehicles[i].bad_state += 1
                continue
            self.position_valid[i] = False
            if not self.has_estimate[i]:  # no fix ever: nothing to fly on yet
                continue
            y = out[j].tolist()
            meas = self._dead(i).without_position((None, tuple(y[3:6]), tuple(y[6:9]), tuple(y[9:12])), t)
            self.estimate[i] = (*meas[0], *meas[1], *meas[2], *meas[3])
            self.E_time_us[i] = self.odo_time_us[i] = t

    def _dead(self, i: int) -> DeadReckoning:
        """Vehicle i's dead reckoning, seeded with its estimate (the last measurement carried forward)."""
        e = self.estimate[i].tolist()
        dead = self.vehicles[i].dead
        dead.fix((tuple(e[0:3]), tuple(e[3:6]), tuple(e[6:9]), tuple(e[9:12])), int(self.E_time_us[i]))
        return dead

    def observe(self, time_usec: int, i: int = 0) -> None:
        """Vehicle i's state to its commander without a control step (the start gate holds the loop)."""
        if self.has_estimate[i]:
            e = self.estimate[i].tolist()
            self.vehicles[i].commander.update(time_usec * 1e-6, tuple(e[0:3]), tuple(e[3:6]))

    def timesync(self, tc1: int, ts1: int, now_us: int, i: int = 0) -> None:
        """A TIMESYNC answer (tc1 the simulator's time, ts1 our request's) handled at vehicle time now_us: a round
        trip of vehicle i's loop delay (`autopilot.laws.delay`)."""
        if self.delay.on_one(i, tc1, ts1, now_us):
            self._delay_periods[i] = self.delay.periods[i]

    def timesyncs(self, who, tc1, ts1, now_us) -> None:
        """TIMESYNC answers in the order they came (`timesync`'s), answer j vehicle who[j]'s at now_us[j] (int64)."""
        delay = self.delay
        delay.on_timesync(who, tc1, ts1, now_us)
        self._delay_periods[who] = np.maximum(delay.periods[who], 0)

    @staticmethod
    def timesync_request(time_usec: int) -> tuple[int, int]:
        """(tc1, ts1) of the TIMESYNC request that goes with the command answering the bundle of time_usec."""
        return LoopDelayBank.request(time_usec)

    # ---- the step
    def ready(self, i: int = 0) -> bool:
        """True once vehicle i has an estimate to fly on."""
        return bool(self.has_estimate[i])

    def _rows(self, rows) -> np.ndarray:
        """`rows` (None: all vehicles) as an int64 array."""
        if rows is None:
            return self._all_rows
        if type(rows) is np.ndarray and rows.dtype is _INT64:  # (what asarray would return, at a tenth of its cost)
            return rows
        return np.asarray(rows, dtype=np.int64)

    def _rows_times(self, rows, times_us):
        """(`_rows(rows)`, their times: `times_us`, an int or one per row, as an int64 array: `times_us` itself when
        it is one, else a buffer of ours)."""
        idx = self._rows(rows)
        if type(times_us) is np.ndarray and times_us.dtype is _INT64 and len(times_us) == len(idx):
            return idx, times_us
        times = self._times if len(idx) == self.n else self._times[:len(idx)]
        if isinstance(times_us, int):
            times.fill(times_us)  # (a third of a slice assignment's cost)
        else:
            times[:] = times_us
        return idx, times

    def step(self, time_usec, rows=None, imu=None, gcs_silence_s=None) -> np.ndarray:
        """One control period of `rows` (default all vehicles; each must be `ready`) at vehicle time `time_usec` (an
        int, or one per row): the module docstring's steps 1-7. `imu` (vehicle 0 only): (accel, gyro) body FRD of
        this instant, for the strapdown estimate when no ODOMETRY of this instant came. `gcs_silence_s`: wall
        seconds since the last ground-station HEARTBEAT (None: none heard). Returns `out` (n, 4); rows that did not
        step keep their last commands."""
        idx, times = self._rows_times(rows, time_usec)
        m = len(idx)
        if imu is not None:
            self._strapdown(idx, times, imu)
        if m == self.n:
            scratch, armed, set_frac = self._scratch, self._armed, self._set_frac
        else:
            scratch, armed, set_frac = self._scratch[:m], self._armed[:m], self._set_frac[:m]
        _gather(idx, times, self.estimate, self.odo_time_us, self.diagnostics, self.law_input, scratch)
        steady = from_reference = None  # the fast path's rows (None: none, as for a batch of one)
        if self.fast.on:
            steady, from_reference = self.fast.step(idx, times, scratch, self.position_valid, gcs_silence_s,
                                                    self.reference, armed, set_frac)
            if self.measures_delay and len(steady):
                self.law_state[idx[steady], ctl.C_DELAY] = self._delay_periods[idx[steady]]
        if steady is None or len(steady) < m:
            self._step_vehicles(idx, scratch, steady, from_reference, gcs_silence_s)
        if _law_commands(idx, self.gains, self.law_state, self.law_input, self.reference, self.rotor_radps,
                         self.diagnostics, *self._law_scratch, armed, set_frac, self.omega_max, self.out, self._sat):
            self.saturated(idx)
        return self.out

    def saturated(self, idx) -> None:
        """After a step of the rows idx in which a rotor was out of range: each such vehicle's count."""
        for i in idx[self._sat[:len(idx)]].tolist():
            self.vehicles[i].saturated_steps += 1

    def steady_arrays(self) -> tuple:
        """(apt, lawt): the arrays of a step of every vehicle on the steady fast path, in the order of
        `ground.campaign.kernels._period` (`odometry`'s and `step`'s, the law's and the allocation's), built by
        `set_params`."""
        return self._steady

    def _strapdown(self, idx, times, imu) -> None:
        """No ODOMETRY of this instant (vehicle 0): the strapdown propagation of the estimate from the IMU."""
        for j, i in enumerate(idx.tolist()):
            t = int(times[j])
            if self.E_time_us[i] != t:
                e = self._dead(i).from_imu(imu[0], imu[1], t)
                self.estimate[i] = (*e[0], *e[1], *e[2], *e[3])
                self.vehicles[i].dead_reckoned_steps += 1
                self.E_time_us[i] = t  # the estimate is of this instant now; the ODOMETRY's age keeps growing

    def _step_vehicles(self, idx, scratch, steady, from_reference, gcs_silence_s) -> None:
        """Steps 2-5 of the rows the fast path did not step (`steady` None: every row), one vehicle at a time:
        `from_reference` had their commander and failsafes updated there; each vehicle left steady joins the fast
        path for its next step."""
        ids = idx.tolist()
        todo, updated = range(len(ids)), None
        if steady is not None and (len(steady) or len(from_reference)):
            left = np.ones(len(ids), dtype=np.bool_)
            left[steady] = False
            todo = np.flatnonzero(left).tolist()
            updated = np.zeros(len(ids), dtype=np.bool_)
            updated[from_reference] = True
        vals = scratch.tolist()
        valid = self.position_valid
        for j in todo:
            i = ids[j]
            x, y, z, vx, vy, vz, age, tilt, t_us, p_rate, q_rate, uwrench = vals[j]
            pos, vel, t = (x, y, z), (vx, vy, vz), t_us * 1e-6
            v = self.vehicles[i]
            if updated is None or not updated[j]:
                v.commander.update(t, pos, vel)
                v.failsafes.update(t, state_age_s=age, position_valid=bool(valid[i]), gcs_silence_s=gcs_silence_s,
                                   pos=pos, tilt_deg=tilt)
            self._vehicle_reference(j, i, t, pos, vel, math.hypot(p_rate, q_rate), uwrench / self.thrust_max_n)
            self.fast.admit(i)

    def _vehicle_reference(self, j: int, i: int, t: float, pos, vel, rates_xy: float, thrust: float) -> None:
        """Steps 4-5 of vehicle i (row j): arming, the reference of its commander's mode through its ground phase
        (`rates_xy` its roll/pitch rate rad/s, `thrust` the law's last collective thrust, fraction of the most)."""
        v = self.vehicles[i]
        c = v.commander
        law_state = self.law_state
        armed = c.armed
        if armed and not v.law_armed:
            law_state[i] = 0.0  # a fresh start of the law's memory (integrals, predictors) on arming
        if self.measures_delay:
            law_state[i, ctl.C_DELAY] = self._delay_periods[i]
        ref = c.sample(t, pos)
        (p, vd, a, yaw), frac = c.ground.step(c, t, pos, vel, rates_xy, thrust, self.hover_frac, ref)
        self._set_frac[j] = -1.0 if frac is None else frac
        armed = c.armed  # (the ground phase may have disarmed)
        v.law_armed = armed
        self._armed[j] = self._law_armed[i] = armed
        self.reference[i] = (*p, *vd, *a, yaw)

    # ---- outputs
    def fill_control(self, buf: np.ndarray, time_usec: int, i: int = 0) -> None:
        """Write vehicle i's `l1quad.telemetry.CONTROL_FIELDS` sample of its last step into buf (70,)."""
        self.fill_control_rows(buf.reshape(1, -1), (i,), (time_usec,))

    def fill_log_row(self, out: np.ndarray, time_usec: int, i: int = 0) -> None:
        """Write vehicle i's flight-log row of its last step (`l1quad.ulog.ROW_FIELDS`: the CONTROL_FIELDS sample,
        the estimate, the position's validity) into out, in one kernel call (`autopilot.flightlog`, every step)."""
        _log_row(i, time_usec, self.reference, self.diagnostics, self.rotor_radps, self.estimate,
                 self.position_valid, self.vehicles[i].law_armed, self.controller_code, out)

    def fill_control_rows(self, out: np.ndarray, rows, times_us) -> None:
        """The `l1quad.telemetry.CONTROL_FIELDS` samples of the last steps of `rows`, at `times_us`, into out."""
        idx, times = self._rows_times(rows, times_us)
        _control_samples(idx, times, self.reference, self.diagnostics, self.rotor_radps, self._law_armed,
                         self.controller_code, out)

    def record_control_columns(self, rows, times_us, cols, ts_us: int, control, present) -> None:
        """The columns `cols` (int64 indices of CONTROL_FIELDS) of the samples of `rows` at `times_us` straight into
        a recording (`ground.campaign.batch.Recorder`): control[t // ts_us, row] (steps, n, len(cols)), present[t //
        ts_us, row] set; the values `fill_control_rows` gives, without the others."""
        idx, times = self._rows_times(rows, times_us)
        _control_columns(idx, times, self.reference, self.diagnostics, self.rotor_radps, self._law_armed,
                         self.controller_code, cols, ts_us, control, present)
