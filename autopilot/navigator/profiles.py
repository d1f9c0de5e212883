"""Time laws of the mission reference: holds, straight lines, circle arcs and the heading.

u_eq feeds the reference acceleration forward, so every piece has continuous position, velocity and acceleration
and joins the next one at rest (lines) or at the speed both share (arcs in a timed mission). Z-up metres (NWU).

* `Line(p0, p1, speed, accel)`: the speed ramps up with a quintic smooth step whose peak acceleration is `accel`,
  cruises at `speed`, ramps down; a line too short to reach `speed` peaks at sqrt(accel L / 1.875). At rest at both
  ends. (PX4's cruise speed and horizontal acceleration, MPC_XY_CRUISE and MPC_ACC_HOR, play these roles.)
* `Arc(...)`: a circle at constant height; its speed ramps over `ramp_s` (0: constant speed from the first instant,
  as the paper's circle).
* `Hold(p, duration)`.
* `HeadingTracker`: the yaw reference psi_d. It follows a target angle with a rate limit (PX4's MPC_YAWRAUTO_MAX)
  and an acceleration limit, so psi_d and its rate are continuous whatever the target does (a waypoint's yaw, the
  bearing to a region of interest).
"""
from __future__ import annotations

import math

DEFAULT_ACCEL_MPS2 = 3.0      # PX4 MPC_ACC_HOR
YAW_RATE_MAX_RADPS = math.radians(45.0)   # PX4 MPC_YAWRAUTO_MAX
YAW_ACCEL_MAX_RADPS2 = math.radians(30.0)  # what the paper's vehicle gives in yaw without starving roll/pitch
ZERO3 = (0.0, 0.0, 0.0)


class Hold:
    def __init__(self, p, duration_s):
        self.p, self.duration = tuple(p), duration_s
        self.end = self.p

    def sample(self, tau):
        return self.p, ZERO3, ZERO3


class Ramped:
    """Distance along a path of `length` m at peak speed `speed`, the speed ramping up and down over `ramp_s`
    (shortened so that both ramps fit the path): `at(tau) -> (s, ds/dt, d2s/dt2)`."""

    def __init__(self, length, speed, ramp_s):
        self.length = length
        self.v = max(speed, 1e-3)
        self.ramp = min(ramp_s, length / self.v) if ramp_s > 0 else 0.0
        self.cruise = (length - self.v * self.ramp) / self.v
        self.duration = 2 * self.ramp + self.cruise

    def at(self, tau):
        v, T = self.v, self.ramp
        if T > 0 and tau < T:
            x = tau / T
            h = x ** 3 * (10 - 15 * x + 6 * x * x)
            return v * T * (2.5 * x ** 4 - 3 * x ** 5 + x ** 6), v * h, v * 30 * x * x * (1 - x) ** 2 / T
        if tau < T + self.cruise:
            return v * T / 2 + v * (tau - T), v, 0.0
        x = min(1.0, (tau - T - self.cruise) / T) if T > 0 else 1.0
        h = 1 - x ** 3 * (10 - 15 * x + 6 * x * x)
        dist = v * T / 2 + v * self.cruise + v * T * (x - (2.5 * x ** 4 - 3 * x ** 5 + x ** 6))
        return dist, v * h, (-v * 30 * x * x * (1 - x) ** 2 / T) if T > 0 else 0.0


class Line:
    """p0 -> p1 at rest at both ends: cruise at `speed`, quintic speed ramps of peak acceleration `accel`."""

    def __init__(self, p0, p1, speed, accel=DEFAULT_ACCEL_MPS2):
        self.p0, self.end = tuple(p0), tuple(p1)
        self.d = tuple(b - a for a, b in zip(p0, p1))
        length = math.sqrt(sum(c * c for c in self.d))
        self.length = length
        if length <= 1e-9:
            self.duration = 0.0
            return
        a = max(accel, 1e-3)
        v = min(max(speed, 1e-3), math.sqrt(a * length / 1.875))  # both ramps (0.9375 v^2 / a each) must fit
        self.law = Ramped(length, v, 1.875 * v / a)
        self.duration = self.law.duration
        self.u = tuple(c / length for c in self.d)

    def sample(self, tau):
        if self.duration <= 0:
            return self.end, ZERO3, ZERO3
        if tau >= self.duration:  # waiting at the end (for the vehicle or the heading): nothing to evaluate
            return self.end, ZERO3, ZERO3
        s, ds, dds = self.law.at(max(tau, 0.0))
        u = self.u
        return (tuple(a + c * s for a, c in zip(self.p0, u)), tuple(c * ds for c in u), tuple(c * dds for c in u))


class Arc:
    """Circle about `centre` (Z-up) at height z, from angle theta0 (from north towards east), `angle_rad` long,
    direction +1 clockwise seen from above (MAVLink: positive loiter radius); speed ramps over `ramp_s`."""

    def __init__(self, centre, radius, z, theta0, angle_rad, direction, speed, ramp_s):
        self.c, self.r, self.z, self.th0, self.dir = centre, radius, z, theta0, direction
        self.law = Ramped(radius * angle_rad, speed, ramp_s)
        self.v = self.law.v
        self.length = self.law.length
        self.duration = self.law.duration
        self.end = self._point(self.th0 + self.dir * angle_rad)

    def _point(self, th):
        n, e = self.r * math.cos(th), self.r * math.sin(th)
        return (self.c[0] + n, self.c[1] - e, self.z)

    def sample(self, tau):
        s, ds, dds = self.law.at(tau)
        th = self.th0 + self.dir * s / self.r
        c, sn = math.cos(th), math.sin(th)
        vn, ve = -sn * ds * self.dir, c * ds * self.dir
        an = -sn * dds * self.dir - c * ds * ds / self.r
        ae = c * dds * self.dir - sn * ds * ds / self.r
        return self._point(th), (vn, -ve, 0.0), (an, -ae, 0.0)


class HeadingTracker:
    """psi_d (Z-up yaw, rad, unwrapped) following a target angle within a rate and an acceleration limit.

    `step(t, target, rate_max=None)` advances to vehicle time t (earlier or equal times change nothing) and returns
    psi_d; `target` None holds the heading (the rate decelerates to zero). The target is taken as given, so the
    caller decides the direction of a turn (unwrap it near `psi` for the shortest one)."""

    def __init__(self, psi0: float = 0.0, rate_max=YAW_RATE_MAX_RADPS, accel_max=YAW_ACCEL_MAX_RADPS2):
        self.psi = float(psi0)
        self.rate = 0.0
        self.t = None
        self.rate_max, self.accel_max = rate_max, accel_max
        self.target = None
        self._prev_target = None

    def settled(self, tol_rad: float = math.radians(1.0)) -> bool:
        """True when the heading is within `tol_rad` of the target and (nearly) at rest."""
        return self.target is None or (abs(self.target - self.psi) <= tol_rad and abs(self.rate) < 0.05)

    def step(self, t: float, target=None, rate_max=None) -> float:
        if self.t is None:
            self.t = t
        dt = t - self.t
        self.target = target
        prev, self._prev_target = self._prev_target, target
        if dt <= 0:
            self._prev_target = prev
            return self.psi
        self.t = t
        a = self.accel_max
        rmax = self.rate_max if rate_max is None or not rate_max > 0 else rate_max
        if target is None:
            want = 0.0
        else:
            # the target's own rate (a bearing that turns as the vehicle flies by) fed forward: no lag on a ramp
            ff = (target - prev) / dt if prev is not None else 0.0
            ff = max(-rmax, min(rmax, ff))
            e = target - self.psi
            want = max(-rmax, min(rmax, ff + math.copysign(min(rmax, math.sqrt(2.0 * a * abs(e))), e)))
            if ff == 0.0 and abs(e) < a * dt * dt and abs(self.rate) <= a * dt:  # arrived: no chatter
                self.psi, self.rate = target, 0.0
                return self.psi
        dv = max(-a * dt, min(a * dt, want - self.rate))
        new_rate = self.rate + dv
        self.psi += 0.5 * (self.rate + new_rate) * dt
        self.rate = new_rate
        return self.psi
