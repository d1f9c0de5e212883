"""The simulated vehicle as one pure object: plant, wind, periodic disturbance and propeller damage, stepped one
control period at a time. No sockets, clocks or printing: `sitl.link` drives it, and so can an in-process run.

`SimBatch` is n vehicles of one configuration, each with its own seed (a Monte Carlo sweep, `ground.campaign.sweep`):
the same kernels over a leading batch axis (`sitl.plant.dynamics`, `sitl.environment.wind`), the periodic
disturbance and the damage computed once per period for all. `Simulation` is the batch of one vehicle with the
single-vehicle interface the simulator process and the in-process run use, so a sweep's vehicle on seed s is the
very same computation as a `Simulation` on seed s.
"""
from __future__ import annotations

import dataclasses
import math

import numpy as np
from numba import njit

from l1quad import frames
from sitl.plant import dynamics as dyn
from sitl.environment import gusts
from sitl.environment import wind as dryden
from sitl.config import SimConfig
from sitl.environment.disturbances import periodic_wrench, rotor_effectiveness
from sitl.plant.vehicle import VehicleConfig
from sitl.environment.wind import DrydenWindBatch

# The per-vehicle loops that allocate nothing and return no array take numba's NRT off: the atomic reference counts
# of each row view protect nothing there (33 increments and decrements a vehicle-step in the wind's, docs/speed.md).
_NO_NRT = dict(cache=True, _nrt=False)


@njit(**_NO_NRT)
def wind_inputs(model, S, U, PP, WP, W, N, WA, NA, WIND, dt):
    """Wind of the period starting now for every vehicle: the Dryden model (`sitl.environment.wind`, state rows W, noise
    rows N; with the angular gusts `sitl.environment.gusts`, rows WA, noise NA) at the vehicle's altitude and at its
    airspeed against the last period's wind WIND[v] (the airspeed that sets the frozen-turbulence V); the total wind
    into WIND (n, 3). Coupling "drag": that wind into U[:, U_WIND:U_WIND + 3]; "channels": `gusts.channel_wrench` (the
    mean wind into U_WIND, the gusts added to U_FEXT and U_TEXT, which hold the periodic wrench already).
    PP: the plant parameters (mass and inertia)."""
    iv = 6 if model == dyn.MODEL_PAPER else 3
    channels = WP[dryden.WP_CHANNELS] != 0.0
    for v in range(S.shape[0]):
        s = S[v]
        u = U[v]
        wind = WIND[v]
        rx = s[iv] - wind[0]
        ry = s[iv + 1] - wind[1]
        rz = s[iv + 2] - wind[2]
        airspeed = math.sqrt(rx * rx + ry * ry + rz * rz)
        if channels:
            gusts.advance(WP, W[v], WA[v], N[v], NA[v], dt, s[2], airspeed, wind)
            gusts.channel_wrench(model, s, u, PP, WP, W[v], WA[v])
        else:
            dryden.advance(WP, W[v], N[v], dt, s[2], airspeed, wind)
            u[dyn.U_WIND], u[dyn.U_WIND + 1], u[dyn.U_WIND + 2] = wind[0], wind[1], wind[2]


@njit(**_NO_NRT)
def _hold_inputs(U, eff, effd, force, torque):
    """The period's rotor effectiveness and periodic wrench into every row of U (one call, not four slices)."""
    for v in range(U.shape[0]):
        u = U[v]
        for i in range(4):
            u[dyn.U_EFF + i] = eff[i]
            u[dyn.U_EFFD + i] = effd[i]
        for i in range(3):
            u[dyn.U_FEXT + i] = force[i]
            u[dyn.U_TEXT + i] = torque[i]


@njit(cache=True)
def _period_inputs(model, S, P, U, dt, eff, effd, force, torque, WP, W, N, WA, NA, WIND, T):
    """The inputs of the period starting now (`SimBatch._prepare`) in one call: the rotor effectiveness and the
    periodic wrench held over it (`_hold_inputs`), the wind (`wind_inputs`, noise rows N and NA), the truth T."""
    _hold_inputs(U, eff, effd, force, torque)
    wind_inputs(model, S, U, P, WP, W, N, WA, NA, WIND, dt)
    dyn.observe(model, S, P, U, T)


@njit(**_NO_NRT)
def _truth_rows(T, U, WIND, t_us, out):
    """`SimBatch.fill_truth_rows` in one call: time, T's first 16 columns, rotor speeds, accelerations, the wind,
    the commands and the effectiveness of every vehicle into out (n, 41)."""
    for v in range(T.shape[0]):
        t, u, o = T[v], U[v], out[v]
        o[0] = t_us
        for c in range(16):
            o[1 + c] = t[c]
        for c in range(4):
            o[17 + c] = t[dyn.T_OMEGA + c]
            o[33 + c] = u[dyn.U_CMD + c]
            o[37 + c] = u[dyn.U_EFF + c]
        for c in range(9):
            o[21 + c] = t[dyn.T_ACC + c]
        for c in range(3):
            o[30 + c] = WIND[v, c]


@njit(cache=True)
def _instant_rows(T, U, WIND, t_us, truth, odo):
    """`SimBatch.fill_truth_rows` and `SimBatch.odometry` in one call."""
    _truth_rows(T, U, WIND, t_us, truth)
    frames.odometry_from_zup(T, dyn.T_POS, dyn.T_VEL, dyn.T_QUAT, dyn.T_RATES, odo)


@njit(**_NO_NRT)
def _diverged_rows(S, lim, out):
    """out[v]: vehicle v's state is not finite (its sum is not) or |x|, |y| or |z| > lim; returns whether any is."""
    anyv = False
    for v in range(S.shape[0]):
        s = S[v]
        total = 0.0
        for c in range(s.shape[0]):
            total += s[c]
        inside = abs(s[0]) <= lim and abs(s[1]) <= lim and abs(s[2]) <= lim
        out[v] = not (inside and math.isfinite(total))
        anyv = anyv or out[v]
    return anyv


@njit(cache=True)
def _advance(model, S, P, U, cmd, dt, nsub, lim, dead, eff, effd, force, torque, WP, W, N, WA, NA, WIND, T):
    """`SimBatch.advance` in one call: the period's rotor commands `cmd` (n, 4) into U (none when cmd has no rows),
    the period integrated (`sitl.plant.dynamics.step`), the new state's divergence (`_diverged_rows` into dead,
    limit lim m; returns whether any diverged), the next period's inputs (`_period_inputs`, with its
    effectiveness, wrench and noise)."""
    for v in range(cmd.shape[0]):
        for c in range(4):
            U[v, dyn.U_CMD + c] = cmd[v, c]
    dyn.step(model, S, P, U, dt, nsub)
    _period_inputs(model, S, P, U, dt, eff, effd, force, torque, WP, W, N, WA, NA, WIND, T)
    return _diverged_rows(S, lim, dead)


class SimBatch:
    """n vehicles of one configuration, one seed each (`seeds`; `cfg.seed` is not used). Arrays with a leading
    batch axis: S (n, NS) state, U (n, NU) inputs of the current period, T (n, NT) truth of the current instant.
    `command_all(W)` sets the rotor-speed commands (n, 4) held over the next period; `advance()` integrates it
    (`advance(W)`: both).
    Every vehicle's wind draws from its own Generator, `numpy.random.default_rng(seed)`, `wind_block` steps ahead
    (the numbers, and so the runs, do not depend on the block); the angular gusts of the channels coupling from
    one of their own (`sitl.environment.gusts.AngularGusts`). `wind_mps` (n, 3): the current period's wind (NWU,
    m/s)."""

    def __init__(self, cfg: SimConfig, vehicle: VehicleConfig, seeds, wind_block: int = 256):
        self.cfg = cfg
        self.vehicle = vehicle
        self.model = dyn.MODELS[cfg.model]
        self.P = vehicle.to_array()
        self.seeds = [int(s) for s in seeds]
        self.n = n = len(self.seeds)
        rotor = vehicle.hover_radps() if cfg.initial.rotors == "hover" else 0.0
        self.S0 = dyn.initial_state(self.model, cfg.initial.pos_m, cfg.initial.yaw_rad, rotor)
        if vehicle.ground == "contact" and self.S0[2] <= vehicle.gear_height_m:
            self.S0[2] = vehicle.rest_z_m(rotor)  # on or below the gear height: standing on its feet, at rest
        self.S = np.repeat(self.S0[None, :], n, axis=0)
        self.U = dyn.healthy_inputs(n)
        self.T = np.zeros((n, dyn.NT))
        self.rngs = [np.random.default_rng(s) for s in self.seeds]
        self.wind = DrydenWindBatch(cfg.wind, self.rngs, block=wind_block)
        self.gusts = gusts.AngularGusts(cfg.wind, self.seeds, block=wind_block)
        self.wind_mps = np.zeros((n, 3))
        self.k = 0
        self.ts_us = int(round(cfg.ts_s * 1e6))
        self._inertia = (vehicle.ixx_kgm2, vehicle.iyy_kgm2, vehicle.izz_kgm2)
        self._dead = np.zeros(n, dtype=np.bool_)
        self._diverge_m = float(cfg.diverge_pos_m)
        self.any_diverged = False
        self._checked_k = -1  # the step whose state `_dead` describes (`advance` checks it, `diverged_mask`)
        self._no_command = np.zeros((0, 4))
        # without damage and periodic disturbance their inputs are the same every period (healthy rotors, no
        # wrench: `sitl.environment.disturbances`): taken once
        self._held_inputs = None  # (the configuration, its inputs)
        self._period_arrays = None  # (the configuration, the held inputs, `period_arrays`'s tuple)
        if not (cfg.damage.enabled or cfg.periodic.enabled):
            self._held_inputs = (cfg, (*rotor_effectiveness(cfg.damage, 0.0),
                                       *periodic_wrench(cfg.periodic, 0.0, vehicle.mass_kg, self._inertia)))
        self._prepare()

    @property
    def time_s(self) -> float:
        return self.k * self.cfg.ts_s

    @property
    def time_usec(self) -> int:
        return self.k * self.ts_us

    def _disturbance(self):
        """The arguments of `_period_inputs` after the state ones: the period's rotor effectiveness, periodic
        wrench, wind arrays and noise draws, the truth array."""
        t = self.k * self.cfg.ts_s
        cfg, held = self.cfg, self._held_inputs
        if held is None or held[0] is not cfg:
            eff, effd = rotor_effectiveness(cfg.damage, t)
            force, torque = periodic_wrench(cfg.periodic, t, self.vehicle.mass_kg, self._inertia)
        else:
            eff, effd, force, torque = held[1]
        w, g = self.wind, self.gusts
        return eff, effd, force, torque, w.P, w.W, w.noise(), g.WA, g.noise(), self.wind_mps, self.T

    def _prepare(self) -> None:
        """Disturbance inputs for the period starting now, held over it (zero-order hold at the control rate)."""
        _period_inputs(self.model, self.S, self.P, self.U, self.cfg.ts_s, *self._disturbance())

    def warm_up(self) -> None:
        """Run the compiled integrator once on a scratch copy (loads or compiles numba's cache before the link
        opens, so the first lockstep step is not seconds long)."""
        dyn.step(self.model, self.S.copy(), self.P, self.U.copy(), self.cfg.ts_s, 1)

    def command_all(self, omega_cmd_radps: np.ndarray) -> None:
        """Rotor-speed commands (n, 4), rad/s, for the current period."""
        self.U[:, dyn.U_CMD:dyn.U_CMD + 4] = omega_cmd_radps

    def advance(self, omega_cmd_radps: np.ndarray | None = None) -> None:
        """Integrate one control period and prepare the next one (one kernel call: `_advance`); with
        `omega_cmd_radps` (n, 4), rad/s, the period's rotor commands first (`command_all`)."""
        self.k += 1
        cfg = self.cfg
        cmd = self._no_command if omega_cmd_radps is None else omega_cmd_radps
        self.any_diverged = _advance(self.model, self.S, self.P, self.U, cmd, cfg.ts_s, cfg.substeps,
                                     self._diverge_m, self._dead, *self._disturbance())
        self._checked_k = self.k

    def held_inputs(self):
        """(eff, effd, force, torque): the rotor effectiveness and periodic wrench of every period when they do not
        change (no damage, no periodic disturbance), else None."""
        held = self._held_inputs
        return held[1] if held is not None and held[0] is self.cfg else None

    def period_arrays(self, held) -> tuple:
        """The arrays and numbers `_advance` takes besides the commands and the normals, in its order, with the
        inputs `held` (`held_inputs`), and the state's divergence check (for `ground.campaign.kernels._period`); built
        once for a configuration and its inputs (the arrays are the batch's for its life)."""
        cached = self._period_arrays
        if cached is not None and cached[0] is self.cfg and cached[1] is held:
            return cached[2]
        w = self.wind
        arrays = (self.model, self.S, self.P, self.U, self.T, self.wind_mps, self.cfg.ts_s, self.cfg.substeps,
                  self._diverge_m, self._dead, *held, w.P, w.W, self.gusts.WA)
        self._period_arrays = (self.cfg, held, arrays)
        return arrays

    def next_noise(self):
        """(N, NA): the wind's and the angular gusts' normals the next `advance` takes, not taken (for a compiled
        caller of `_advance`, `ground.campaign.kernels`; `advanced` then takes them)."""
        return self.wind.next_noise(), self.gusts.next_noise()

    def advanced(self, diverged: bool) -> None:
        """What `advance` does besides its kernel, after a compiled caller ran `_advance` with `held_inputs` and
        `next_noise` (whether the state `diverged`, as the kernel answered): the clock, the normals taken, the
        divergence check's answer."""
        self.k += 1
        self.wind.noise()
        self.gusts.noise()
        self.any_diverged = diverged
        self._checked_k = self.k

    def odometry(self, out: np.ndarray) -> None:
        """The ODOMETRY fields (n, 13) of the current instant, from the truth (`l1quad.frames.odometry_from_zup`):
        what the simulator process sends and what the in-process path and the sweep fly on."""
        frames.odometry_from_zup(self.T, dyn.T_POS, dyn.T_VEL, dyn.T_QUAT, dyn.T_RATES, out)

    def fill_truth_rows(self, out: np.ndarray) -> None:
        """Every vehicle's `l1quad.telemetry.TRUTH_FIELDS` sample of the current instant into out (n, 41)."""
        _truth_rows(self.T, self.U, self.wind_mps, float(self.time_usec), out)

    def fill_instant(self, truth: np.ndarray, odo: np.ndarray) -> None:
        """`fill_truth_rows(truth)` and `odometry(odo)` of the current instant, in one kernel call."""
        _instant_rows(self.T, self.U, self.wind_mps, float(self.time_usec), truth, odo)

    def diverged_mask(self) -> np.ndarray:
        """(n,) True where the state is not finite or the vehicle left the region of interest (`diverged`); an
        internal buffer, overwritten by the next call; `any_diverged` then says whether any is True. The last
        `advance` checked the state it integrated in its kernel: that check is the answer until the vehicle steps
        again (a write into S in between is not seen; the check runs here before the first step)."""
        if self._checked_k != self.k:
            self.any_diverged = _diverged_rows(self.S, self._diverge_m, self._dead)
            self._checked_k = self.k
        return self._dead


class Simulation(SimBatch):
    """One vehicle (a batch of one, seed `cfg.seed`). `truth()` describes the current instant; `command(omega)`
    sets the rotor-speed commands held over the next period; `advance()` integrates that period. `time_usec` is
    the vehicle clock. The wind's normals come from the seed's Generator in blocks of steps, as a batch's do (the
    same numbers: nothing else draws from that Generator)."""

    def __init__(self, cfg: SimConfig, vehicle: VehicleConfig):
        super().__init__(cfg, vehicle, (cfg.seed,))

    def truth(self) -> np.ndarray:
        """Ground truth (NT,) at the current instant, Z-up (see `sitl.plant.dynamics` T_* indices)."""
        return self.T[0]

    @property
    def inputs(self) -> np.ndarray:
        """The (NU,) input row of the current period: commands, effectiveness, disturbance wrench, wind."""
        return self.U[0]

    def command(self, omega_cmd_radps) -> None:
        """Rotor-speed commands (rad/s, 4) for the current period; NaN entries keep the previous command."""
        u = self.U[0]
        for i in range(4):
            w = float(omega_cmd_radps[i])
            if w == w:  # not NaN
                u[dyn.U_CMD + i] = w

    def fill_truth(self, buf: np.ndarray) -> None:
        """Write the `l1quad.telemetry.TRUTH_FIELDS` sample of the current instant into buf (41,)."""
        self.fill_truth_rows(buf.reshape(1, -1))

    def diverged(self) -> bool:
        """True when the state is not finite or the vehicle left the region of interest (`diverged_mask`'s kernel:
        one call, where a numpy sum alone costs several microseconds on the lockstep's hot path)."""
        self.diverged_mask()
        return self.any_diverged


def replace(cfg: SimConfig, **changes) -> SimConfig:
    """A copy of cfg with changes (convenience for tests and sweeps)."""
    return dataclasses.replace(cfg, **changes)
