"""Sensor models fed to the autopilot as HIL_SENSOR / HIL_GPS: pure functions of the ground truth.

Inputs are Z-up truth rows (`sitl.dynamics` T_* layout); outputs are in MAVLink's frames (body FRD, NED) and
units (m/s^2, rad/s, gauss, hPa, degC, m), converted through `l1quad.frames` only.
"""
from __future__ import annotations

import math

from l1quad import frames, geo
from . import dynamics as dyn

# Earth's field near the default home, NED, gauss (a fixed field is enough for SITL; no declination model)
MAG_NED_GAUSS = (0.21, 0.015, 0.42)
ISA_P0_PA = 101325.0
ISA_T0_K = 288.15
ISA_LAPSE_KPM = 0.0065


def _world_to_body(q, v):
    """Rotate world vector v into the body frame: R^T v for body->world quaternion q = (w, x, y, z)."""
    w, x, y, z = q
    vx, vy, vz = v
    return ((1 - 2 * (y * y + z * z)) * vx + 2 * (x * y + w * z) * vy + 2 * (x * z - w * y) * vz,
            2 * (x * y - w * z) * vx + (1 - 2 * (x * x + z * z)) * vy + 2 * (y * z + w * x) * vz,
            2 * (x * z + w * y) * vx + 2 * (y * z - w * x) * vy + (1 - 2 * (x * x + y * y)) * vz)


def isa(alt_amsl_m: float):
    """International Standard Atmosphere below 11 km: (pressure hPa, temperature degC)."""
    t = ISA_T0_K - ISA_LAPSE_KPM * alt_amsl_m
    p = ISA_P0_PA * (t / ISA_T0_K) ** 5.255877
    return p / 100.0, t - 273.15


def imu(t_row, gravity_mps2: float):
    """(accel FRD m/s^2 specific force, gyro FRD rad/s, mag FRD gauss) of one truth row."""
    q = t_row[dyn.T_QUAT:dyn.T_QUAT + 4]
    a = t_row[dyn.T_ACC:dyn.T_ACC + 3]
    f_flu = _world_to_body(q, (a[0], a[1], a[2] + gravity_mps2))
    gyro_flu = t_row[dyn.T_RATES:dyn.T_RATES + 3]
    mag_flu = _world_to_body(q, frames.ned_to_zup(MAG_NED_GAUSS))
    return frames.zup_to_ned(f_flu), frames.zup_to_ned(gyro_flu), frames.zup_to_ned(mag_flu)


def baro(t_row, home_alt_m: float):
    """(abs_pressure hPa, pressure_alt m, temperature degC) at the vehicle's altitude."""
    alt = home_alt_m + t_row[dyn.T_POS + 2]
    p, temp = isa(alt)
    return p, alt, temp


def gps(t_row, home=geo.DEFAULT_HOME):
    """(lat deg, lon deg, alt AMSL m, vel NED m/s) of the vehicle."""
    n, e, d = frames.zup_to_ned(t_row[dyn.T_POS:dyn.T_POS + 3])
    lat, lon, alt = geo.ned_to_geodetic(n, e, d, home)
    return lat, lon, alt, frames.zup_to_ned(t_row[dyn.T_VEL:dyn.T_VEL + 3])


def ground_speed_course(vel_ned):
    """(ground speed m/s, course over ground deg in [0, 360)) of a NED velocity."""
    vn, ve = vel_ned[0], vel_ned[1]
    return math.hypot(vn, ve), math.degrees(math.atan2(ve, vn)) % 360.0
