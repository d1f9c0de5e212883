"""The paper's scenario disturbances as pure configuration + functions (no state, no randomness, no I/O).

* Scenario 2, periodic disturbance: d_p = A_p [sin t, sin t, cos t] (m/s^2, world NWU, Z up) and
  d_eta = A_eta [sin t, sin t, cos t] (rad/s^2), applied to the plant as the wrench D_p = m d_p (world force, N)
  and D_eta = I d_eta (body FLU torque, N m, I = diag(Ixx, Iyy, Izz)). In the paper's model, whose Euler-angle
  rates are treated as body rates, this torque gives exactly eta'' += d_eta. The amplitudes are open in the
  paper (default 1, i.e. the paper's expressions read as accelerations). t is the simulation time itself, not
  the time since `start_s`, so the signal equals the paper's expression whenever it is on; before `start_s`
  the wrench is zero.
* Scenario 3, propeller damage: from `time_s` on (t >= time_s), rotor `rotor` (1 front, 2 right, 3 back,
  4 left, see `sitl.plant.dynamics`) keeps a fraction `factor` of its thrust (paper: 60 %). The controller is not
  told; this only feeds the plant's thrust and drag-torque effectiveness inputs.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Sequence

from l1quad.config import ConfigError, param


@dataclass(frozen=True)
class PeriodicConfig:
    """Scenario 2 periodic disturbance d_p = A_p [sin t, sin t, cos t], d_eta = A_eta [sin t, sin t, cos t]."""
    enabled: bool = param(False, doc="periodic disturbance on")
    amplitude_p_mps2: float = param(1.0, 0.0, 50.0, "m/s^2", "A_p, translational acceleration amplitude")
    amplitude_eta_radps2: float = param(1.0, 0.0, 50.0, "rad/s^2", "A_eta, angular acceleration amplitude")
    start_s: float = param(0.0, 0.0, 1e6, "s", "the disturbance is zero before this time")


@dataclass(frozen=True)
class DamageConfig:
    """Scenario 3 propeller damage of one rotor from a given time on.

    A damaged (chipped or cracked) propeller has less blade area, so at a given speed it makes both less lift
    and less drag torque (both coefficients scale with the blade's area); with `scale_drag_torque` (default)
    the rotor's drag-torque effectiveness drops by the same `factor` as its thrust, otherwise only its thrust
    does (the paper states only the thrust drop)."""
    enabled: bool = param(False, doc="propeller damage on")
    rotor: int = param(1, 1, 4, "", "damaged rotor: 1 front, 2 right, 3 back, 4 left")
    time_s: float = param(15.0, 0.0, 1e6, "s", "time of the damage; damaged for t >= time_s")
    factor: float = param(0.6, 0.0, 1.0, "", "thrust effectiveness of the damaged rotor (1 = healthy)")
    scale_drag_torque: bool = param(True, doc="also scale the damaged rotor's drag torque by factor")

    def validate(self) -> None:
        """Raise ConfigError if `rotor` is not an integer 1..4."""
        if isinstance(self.rotor, bool) or not float(self.rotor).is_integer() or not 1 <= self.rotor <= 4:
            raise ConfigError(f"rotor = {self.rotor!r} must be an integer 1..4")


def periodic_wrench(cfg: PeriodicConfig, t_s: float, mass_kg: float, inertia_diag: Sequence[float]
                    ) -> tuple[tuple[float, float, float], tuple[float, float, float]]:
    """Scenario 2 disturbance wrench at time `t_s` (s) for a vehicle of `mass_kg` (kg) and principal inertia
    `inertia_diag` = (Ixx, Iyy, Izz) (kg m^2, 3).

    Returns (force_world_N, torque_body_Nm), each a 3-tuple: m A_p [sin t, sin t, cos t] in the NWU world frame
    and (Ixx, Iyy, Izz) * A_eta [sin t, sin t, cos t] in the FLU body frame; zeros when disabled or t < start_s."""
    if not cfg.enabled or t_s < cfg.start_s:
        return (0.0, 0.0, 0.0), (0.0, 0.0, 0.0)
    s, c = math.sin(t_s), math.cos(t_s)
    fp = mass_kg * cfg.amplitude_p_mps2
    ae = cfg.amplitude_eta_radps2
    ixx, iyy, izz = (float(v) for v in inertia_diag)
    return (fp * s, fp * s, fp * c), (ixx * ae * s, iyy * ae * s, izz * ae * c)


def rotor_effectiveness(cfg: DamageConfig, t_s: float
                        ) -> tuple[tuple[float, float, float, float], tuple[float, float, float, float]]:
    """Per-rotor effectiveness at time `t_s` (s), rotors 1..4 in order.

    Returns (thrust_eff, drag_eff), each a 4-tuple of floats (1.0 = healthy): the damaged rotor has `factor` for
    t >= time_s, in drag_eff too when `scale_drag_torque`; all ones when disabled or before time_s."""
    healthy = (1.0, 1.0, 1.0, 1.0)
    if not cfg.enabled or t_s < cfg.time_s:
        return healthy, healthy
    k = int(cfg.rotor) - 1
    thrust = tuple(float(cfg.factor) if i == k else 1.0 for i in range(4))
    return thrust, (thrust if cfg.scale_drag_torque else healthy)  # type: ignore[return-value]
