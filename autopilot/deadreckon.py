"""Dead reckoning: the vehicle state the controller flies on while the state stream (ODOMETRY) is lost.

Pure (explicit state, Z-up frames, no I/O). Two cases, as a flight stack's estimator degrades:
* position lost (ODOMETRY without position, e.g. GPS lost): attitude, velocity and rates still come from the
  estimator; the position integrates the velocity from the last valid fix.
* the whole state stream lost while the IMU (HIL_SENSOR) still arrives: a strapdown propagation from the last
  state: Euler angles by the gyro rates, velocity by the accelerometer's specific force rotated to the world plus
  gravity, position by the velocity. Forward Euler at the control period: it drifts, as dead reckoning does, which
  is why the failsafe lands after `FS_LAND_DELAY`.
"""
from __future__ import annotations

from l1quad import frames


class DeadReckoning:
    """The last good measurement (pos, vel, eta, eta_dot), Z-up, carried forward in time."""

    def __init__(self, gravity_mps2: float = 9.81):
        self.g = gravity_mps2
        self.meas = None
        self.time_us = None

    def fix(self, meas, time_us: int) -> None:
        """A valid measurement from the estimator."""
        self.meas = meas
        self.time_us = time_us

    def without_position(self, meas, time_us: int):
        """ODOMETRY without a position (pos None): the position advanced by the measured velocity."""
        if self.meas is None:
            return None
        dt = (time_us - self.time_us) * 1e-6
        p = self.meas[0]
        _, vel, eta, eta_dot = meas
        pos = (p[0] + vel[0] * dt, p[1] + vel[1] * dt, p[2] + vel[2] * dt)
        self.meas = (pos, vel, eta, eta_dot)
        self.time_us = time_us
        return self.meas

    def from_imu(self, accel_frd_mps2, gyro_frd_radps, time_us: int):
        """No ODOMETRY: propagate the last state with one IMU sample (HIL_SENSOR, body FRD) to time_us."""
        if self.meas is None:
            return None
        dt = (time_us - self.time_us) * 1e-6
        if dt <= 0:
            return self.meas
        pos, vel, eta, _ = self.meas
        rates = frames.ned_to_zup(gyro_frd_radps)       # FRD -> FLU: the same C as the world frames
        f = frames.ned_to_zup(accel_frd_mps2)            # specific force, body FLU
        eta_dot = frames.euler_rates_from_body_rates(eta, rates)
        eta = (eta[0] + eta_dot[0] * dt, eta[1] + eta_dot[1] * dt, frames.wrap_pi(eta[2] + eta_dot[2] * dt))
        a = frames.quat_rotate(frames.quat_from_euler(eta[0], eta[1], eta[2]), f)
        vel_new = (vel[0] + a[0] * dt, vel[1] + a[1] * dt, vel[2] + (a[2] - self.g) * dt)
        pos = tuple(p + 0.5 * (v0 + v1) * dt for p, v0, v1 in zip(pos, vel, vel_new))
        self.meas = (pos, vel_new, eta, eta_dot)
        self.time_us = time_us
        return self.meas
