"""Artificial-potential guidance (paper, Section 4.2): attraction to a moving target, repulsion from obstacles.

    U_s = C_s sqrt(|e_p|^2 + L_s)            e_p = p - p_target      (attractive)
    U_r = C_r exp(-|e_o|^2 / L_r)            e_o = p - p_obstacle    (repulsive, one per obstacle)
    v_d = -grad U_s - sum grad U_r,          p_d = integral of v_d dt

Where the gradients are evaluated (`GuidanceConfig.gradient_at`, open in the paper's equations; docs/scenarios.md):

* "guide" (default): at the guide point p_d itself, so p_d is a smooth kinematic reference that the vehicle's
  disturbances do not feed back into (the controllers' tracking of it is what ISE measures); p_d is integrated
  with classical RK4 over T_s using the target's motion, and a_d = dv_d/dt is the exact derivative along the
  guide point's motion, so p_d, v_d, a_d are continuous.
* "vehicle": at the vehicle's current position, as the paper's words have it (e_p and e_o are the distances
  "between the target / the obstacle and current positions"): v_d = -grad U(p_vehicle), p_d = integral of v_d.
  Over a step the last measured position is held (the target moves, Simpson's rule, exact for the held
  position); a_d is the same Jacobian form along the vehicle's motion, its velocity the backward difference of
  the measured positions. The reference then depends on the vehicle: it needs the position at every sample, and
  a batch of vehicles gives each its own (`autopilot.navigator.trajectory.SharedReferences` shares only the guide
  reading).

Other decisions: the target is the moving reference point; obstacles are vertical cylinders (fence exclusion
circles), so e_o is horizontal.
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

from l1quad.config import ConfigError, param

GRADIENT_AT = ("guide", "vehicle")


@dataclass(frozen=True)
class GuidanceConfig:
    """Potential-field parameters (the paper does not give them)."""
    c_s_mps: float = param(2.0, 0.01, 50.0, "m/s", "attractive gradient magnitude (top guide speed)")
    l_s_m2: float = param(1.0, 1e-4, 100.0, "m^2", "attractive smoothing near the target")
    c_r_m2ps: float = param(4.0, 0.0, 1000.0, "m^2/s", "repulsive magnitude C_r")
    l_r_m2: float = param(2.0, 1e-3, 100.0, "m^2", "repulsive width L_r")
    gradient_at: str = dataclasses.field(default="guide", metadata={
        "choices": GRADIENT_AT, "unit": "", "lo": None, "hi": None,
        "doc": "where the potential's gradients are evaluated: guide (the guide point p_d) or vehicle (the "
               "vehicle's current position, the paper's words)"})

    def validate(self) -> None:
        """Raise ConfigError when gradient_at is not one of GRADIENT_AT."""
        if self.gradient_at not in GRADIENT_AT:
            raise ConfigError(f"gradient_at = {self.gradient_at!r} is not one of {', '.join(GRADIENT_AT)}")


def velocity(p, target, cfg: GuidanceConfig, obstacles) -> tuple:
    """v_d at guide point p (Z-up, m) for a target point and obstacles [(centre xyz, radius)], m/s."""
    ex, ey, ez = p[0] - target[0], p[1] - target[1], p[2] - target[2]
    s = math.sqrt(ex * ex + ey * ey + ez * ez + cfg.l_s_m2)
    vx, vy, vz = -cfg.c_s_mps * ex / s, -cfg.c_s_mps * ey / s, -cfg.c_s_mps * ez / s
    k = 2.0 * cfg.c_r_m2ps / cfg.l_r_m2
    for c, _r in obstacles:
        ox, oy = p[0] - c[0], p[1] - c[1]
        g = k * math.exp(-(ox * ox + oy * oy) / cfg.l_r_m2)
        vx += g * ox
        vy += g * oy
    return vx, vy, vz


def acceleration(p, target, target_vel, v, cfg: GuidanceConfig, obstacles) -> tuple:
    """a_d = d v_d / dt along the motion: J_s (v - v_target) + sum J_r v (exact Jacobians)."""
    ex, ey, ez = p[0] - target[0], p[1] - target[1], p[2] - target[2]
    de = (v[0] - target_vel[0], v[1] - target_vel[1], v[2] - target_vel[2])
    s2 = ex * ex + ey * ey + ez * ez + cfg.l_s_m2
    s = math.sqrt(s2)
    edot = ex * de[0] + ey * de[1] + ez * de[2]
    a = [-cfg.c_s_mps * (de[i] / s - (ex, ey, ez)[i] * edot / (s2 * s)) for i in range(3)]
    k = 2.0 * cfg.c_r_m2ps / cfg.l_r_m2
    for c, _r in obstacles:
        ox, oy = p[0] - c[0], p[1] - c[1]
        g = k * math.exp(-(ox * ox + oy * oy) / cfg.l_r_m2)
        odot = ox * v[0] + oy * v[1]
        a[0] += g * (v[0] - 2.0 * ox * odot / cfg.l_r_m2)
        a[1] += g * (v[1] - 2.0 * oy * odot / cfg.l_r_m2)
    return a[0], a[1], a[2]


class GuidedReference:
    """Wraps a target reference (`.sample(t) -> p, v, a, yaw`) with potential-field guidance.

    Call `sample` once per control step with increasing t; the first call puts the guide point at `start`.
    """

    def __init__(self, target, cfg: GuidanceConfig, obstacles, start=(0.0, 0.0, 0.0)):
        self.target = target
        self.cfg = cfg
        self.obstacles = list(obstacles)
        self.p = tuple(start)
        self.t = None
        self.at_vehicle = cfg.gradient_at == "vehicle"
        self._last_vehicle = None
        self._last = None  # the last sample, over a timed target and at the guide point (then it depends on t alone)

    def _v(self, p, t):
        tp = self.target.sample(t, self._vehicle)[0]
        return velocity(p, tp, self.cfg, self.obstacles)

    def sample(self, t_s: float, vehicle_pos=None):
        """(p_d, v_d, a_d, psi_d) of the guide point; the target sees the guide point as its 'vehicle'.
        `vehicle_pos` (Z-up, m): the measured position, needed by gradient_at = "vehicle" (module docstring). Over
        a timed target at the guide point the last sample is remembered (a reference shared by many vehicles is
        asked once per vehicle at the same t)."""
        if t_s == self.t and self._last is not None:
            return self._last
        if self.at_vehicle and vehicle_pos is None:
            raise ConfigError("guidance.gradient_at = \"vehicle\" evaluates the potential at the vehicle's own "
                              "position, so its reference needs that position at every step")
        self._vehicle = self.p
        prev = self.t
        if prev is not None and t_s > prev:
            h = t_s - prev
            p = self.p
            if self.at_vehicle:     # gradient at the last measured position, held over the step
                x = self._last_vehicle
                k1, k2, k4 = self._v(x, prev), self._v(x, prev + 0.5 * h), self._v(x, prev + h)
                self.p = tuple(p[i] + h / 6.0 * (k1[i] + 4 * k2[i] + k4[i]) for i in range(3))
            else:
                k1 = self._v(p, prev)
                k2 = self._v(tuple(p[i] + 0.5 * h * k1[i] for i in range(3)), prev + 0.5 * h)
                k3 = self._v(tuple(p[i] + 0.5 * h * k2[i] for i in range(3)), prev + 0.5 * h)
                k4 = self._v(tuple(p[i] + h * k3[i] for i in range(3)), prev + h)
                self.p = tuple(p[i] + h / 6.0 * (k1[i] + 2 * k2[i] + 2 * k3[i] + k4[i]) for i in range(3))
        self.t = t_s
        tp, tv, _ta, yaw = self.target.sample(t_s, self.p)
        if not self.at_vehicle:
            v = velocity(self.p, tp, self.cfg, self.obstacles)
            out = (self.p, v, acceleration(self.p, tp, tv, v, self.cfg, self.obstacles), yaw)
            self._last = out if getattr(self.target, "timed", False) else None
            return out
        x = tuple(float(c) for c in vehicle_pos)
        last = self._last_vehicle
        moving = tuple((x[i] - last[i]) / (t_s - prev) for i in range(3)) if (
            last is not None and prev is not None and t_s > prev) else (0.0, 0.0, 0.0)
        self._last_vehicle = x
        v = velocity(x, tp, self.cfg, self.obstacles)
        return self.p, v, acceleration(x, tp, tv, moving, self.cfg, self.obstacles), yaw
