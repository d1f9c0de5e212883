"""Sensor models fed to the autopilot as HIL_SENSOR / HIL_GPS: pure functions of the ground truth.

Inputs are Z-up truth rows (`sitl.plant.dynamics` T_* layout); outputs are in MAVLink's frames (body FRD, NED) and
units (m/s^2, rad/s, gauss, hPa, degC, m), converted through `l1quad.frames` only.

Fast path (the simulator's per-step encoder): `ned_signs()` is the whole truth row's Z-up -> NED/FRD conversion
as one sign vector, built from `l1quad.frames` (every conversion there is a diagonal +-1 map), so a row converts
with one numpy multiply; `body_frd` then gives the body-frame vectors from the converted row (rotations:
`l1quad.frames`). `imu` is the same model on a Z-up row (tests check that both agree).
"""
from __future__ import annotations

import math

import numpy as np
from numba import njit

from l1quad import frames, geo
from sitl.plant import dynamics as dyn

# Earth's field near the default home, NED, gauss (a fixed field is enough for SITL; no declination model)
MAG_NED_GAUSS = (0.21, 0.015, 0.42)
MAG_ZUP_GAUSS = frames.ned_to_zup(MAG_NED_GAUSS)
ISA_P0_PA = 101325.0
ISA_T0_K = 288.15
ISA_LAPSE_KPM = 0.0065


@njit(cache=True)
def isa(alt_amsl_m: float):
    """International Standard Atmosphere below 11 km: (pressure hPa, temperature degC)."""
    t = ISA_T0_K - ISA_LAPSE_KPM * alt_amsl_m
    p = ISA_P0_PA * (t / ISA_T0_K) ** 5.255877
    return p / 100.0, t - 273.15


def imu(t_row, gravity_mps2: float):
    """(accel FRD m/s^2 specific force, gyro FRD rad/s, mag FRD gauss) of one Z-up truth row."""
    q = t_row[dyn.T_QUAT:dyn.T_QUAT + 4]
    a = t_row[dyn.T_ACC:dyn.T_ACC + 3]
    f_flu = frames.quat_rotate_inverse(q, (a[0], a[1], a[2] + gravity_mps2))
    gyro_flu = t_row[dyn.T_RATES:dyn.T_RATES + 3]
    mag_flu = frames.quat_rotate_inverse(q, MAG_ZUP_GAUSS)
    return frames.zup_to_ned(f_flu), frames.zup_to_ned(gyro_flu), frames.zup_to_ned(mag_flu)


def ned_signs() -> np.ndarray:
    """(NT,) signs s such that `truth_row * s` is the row in NED / body FRD (quaternion FRD-in-NED, Euler angles
    and rates of FRD-in-NED, rotor speeds unchanged), each block converted by its `l1quad.frames` function."""
    s = np.ones(dyn.NT)
    for i in (dyn.T_POS, dyn.T_VEL, dyn.T_RATES, dyn.T_ACC, dyn.T_FDIST, dyn.T_TDIST):
        s[i:i + 3] = frames.zup_to_ned((1.0, 1.0, 1.0))
    for i in (dyn.T_ETA, dyn.T_ETAD):
        s[i:i + 3] = frames.euler_zup_to_ned(1.0, 1.0, 1.0)
    s[dyn.T_QUAT:dyn.T_QUAT + 4] = frames.quat_zup_to_ned((1.0, 1.0, 1.0, 1.0))
    return s


@njit(cache=True)
def body_frd(qw, qx, qy, qz, an, ae, ad, gravity_mps2: float):
    """Body FRD (specific force, magnetic field) as a flat 6-tuple, from the FRD-in-NED quaternion and the NED
    acceleration: R^T (a - g e_down) and R^T mag."""
    q = (qw, qx, qy, qz)
    f = frames.quat_rotate_inverse(q, (an, ae, ad - gravity_mps2))
    m = frames.quat_rotate_inverse(q, (MAG_NED_GAUSS[0], MAG_NED_GAUSS[1], MAG_NED_GAUSS[2]))
    return f[0], f[1], f[2], m[0], m[1], m[2]


def baro(t_row, home_alt_m: float):
    """(abs_pressure hPa, pressure_alt m, temperature degC) at the vehicle's altitude (Z-up truth row)."""
    return baro_at(home_alt_m + t_row[dyn.T_POS + 2])


@njit(cache=True)
def baro_at(alt_amsl_m: float):
    """(abs_pressure hPa, pressure_alt m, temperature degC) at an altitude AMSL."""
    p, temp = isa(alt_amsl_m)
    return p, alt_amsl_m, temp


def gps(t_row, home=geo.DEFAULT_HOME):
    """(lat deg, lon deg, alt AMSL m, vel NED m/s) of the vehicle."""
    n, e, d = frames.zup_to_ned(t_row[dyn.T_POS:dyn.T_POS + 3])
    lat, lon, alt = geo.ned_to_geodetic(n, e, d, home)
    return lat, lon, alt, frames.zup_to_ned(t_row[dyn.T_VEL:dyn.T_VEL + 3])


def ground_speed_course(vel_ned):
    """(ground speed m/s, course over ground deg in [0, 360)) of a NED velocity."""
    vn, ve = vel_ned[0], vel_ned[1]
    return math.hypot(vn, ve), math.degrees(math.atan2(ve, vn)) % 360.0
