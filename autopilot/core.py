"""The autopilot's flight core: reference -> controller -> rotor commands, one control period per call.

Pure (no sockets or clocks): time comes in with the measurement, so the same core follows lockstep and real time.
`autopilot.link` feeds it from MAVLink; an in-process run feeds it from the simulator object directly.
"""
from __future__ import annotations

import numpy as np

from . import control as ctl
from .params import CONTROLLERS, ControllerParams, gain_vector
from .reference import circle


class CircleReference:
    """The paper's circle, parameterised by the vehicle clock from t = 0."""

    def sample(self, t_s: float, vehicle_pos=None):
        """(p_d, v_d, a_d, psi_d) at time t_s, Z-up (the vehicle position is not needed)."""
        p, v, a = circle(t_s)
        return p, v, a, 0.0


class FlightCore:
    """Controller state and buffers for one vehicle. `step` returns normalised rotor commands in [0, 1]."""

    def __init__(self, params: ControllerParams, reference=None):
        self.reference = reference if reference is not None else CircleReference()
        self.C = ctl.new_state(1)
        self.Y = np.zeros((1, 12))
        self.R = np.zeros((1, 10))
        self.W = np.zeros((1, 4))
        self.D = np.zeros((1, ctl.ND))
        self.armed = False
        self.steps = 0
        self.saturated_steps = 0
        self.set_params(params)

    def set_params(self, params: ControllerParams) -> None:
        """Take new parameters; they act from the next step. Changing the control law resets its state."""
        old = getattr(self, "params", None)
        self.params = params
        self.G = gain_vector(params)
        self.omega_max = params.vehicle.omega_max_radps
        self.controller_code = float(CONTROLLERS.index(params.controller))
        if old is not None and old.controller != params.controller:
            self.C[:] = 0.0

    def warm_up(self) -> None:
        """Run the compiled kernel once on scratch arrays, so that loading numba's cache (0.3-0.9 s) happens before
        the simulator is connected rather than inside its lockstep watchdog."""
        ctl.step(self.G, self.C.copy(), self.Y.copy(), self.R.copy(), self.W.copy(), self.D.copy())

    def reset(self) -> None:
        """Forget the controller's memory (integrals, predictors): used on arming."""
        self.C[:] = 0.0

    def step(self, t_s: float, pos, vel, eta, eta_dot):
        """One control period from a Z-up measurement; returns (cmd0..cmd3) normalised to omega_max."""
        y = self.Y[0]
        y[0:3] = pos
        y[3:6] = vel
        y[6:9] = eta
        y[9:12] = eta_dot
        p, v, a, yaw = self.reference.sample(t_s, pos)
        r = self.R[0]
        r[0:3] = p
        r[3:6] = v
        r[6:9] = a
        r[9] = yaw
        ctl.step(self.G, self.C, self.Y, self.R, self.W, self.D)
        self.steps += 1
        if self.D[0, ctl.D_SAT] > 0:
            self.saturated_steps += 1
        if not self.armed:
            return (0.0, 0.0, 0.0, 0.0)
        w = self.W[0] / self.omega_max
        return (float(w[0]), float(w[1]), float(w[2]), float(w[3]))

    def fill_control(self, buf: np.ndarray, time_usec: int) -> None:
        """Write the `l1quad.telemetry.CONTROL_FIELDS` sample of the last step into buf."""
        buf[0] = time_usec
        buf[1:10] = self.R[0, 0:9]
        buf[10:64] = self.D[0]
        buf[64:68] = self.W[0] if self.armed else 0.0
        buf[68] = self.controller_code
        buf[69] = 1.0 if self.armed else 0.0
