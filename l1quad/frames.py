"""The one place where the paper's Z-up frames meet MAVLink's NED/FRD frames.

Decision (documented in docs/frames.md): the paper's inertial frame O-XYZ is North-West-Up (X north, Y west,
Z up) and its body frame is Forward-Left-Up. Both differ from MAVLink's local NED and body FRD by the same proper
rotation C = diag(1, -1, -1) (180 deg about the x axis), so:

* vectors (position, velocity, acceleration, force, body rates):   v_ned = C v_zup
* ZYX Euler angles:                                               (phi, theta, psi)_ned = (phi, -theta, -psi)_zup
* quaternions (w, x, y, z), body to world:                        q_ned = (w, x, -y, -z)_zup

C is its own inverse, so every conversion here is also its own inverse. Yaw 0 points north in both.
Plain float math on purpose: these run once per message, where numpy's per-call overhead would dominate.
"""
from __future__ import annotations

import math

__all__ = [
    "zup_to_ned", "ned_to_zup", "euler_zup_to_ned", "euler_ned_to_zup", "quat_zup_to_ned", "quat_ned_to_zup",
    "quat_from_euler", "euler_from_quat", "body_rates_from_euler_rates", "euler_rates_from_body_rates",
    "wrap_pi",
]


def zup_to_ned(v):
    """Vector in the Z-up world (NWU) or body (FLU) frame -> NED or FRD. Returns a 3-tuple."""
    return (v[0], -v[1], -v[2])


ned_to_zup = zup_to_ned  # C = C^-1


def euler_zup_to_ned(phi: float, theta: float, psi: float):
    """ZYX Euler angles (rad) of FLU-in-NWU -> FRD-in-NED."""
    return (phi, -theta, -psi)


euler_ned_to_zup = euler_zup_to_ned


def quat_zup_to_ned(q):
    """Body-to-world quaternion (w, x, y, z) of FLU-in-NWU -> FRD-in-NED."""
    return (q[0], q[1], -q[2], -q[3])


quat_ned_to_zup = quat_zup_to_ned


def quat_from_euler(phi: float, theta: float, psi: float):
    """Quaternion (w, x, y, z) of R = Rz(psi) Ry(theta) Rx(phi)."""
    cr, sr = math.cos(phi / 2), math.sin(phi / 2)
    cp, sp = math.cos(theta / 2), math.sin(theta / 2)
    cy, sy = math.cos(psi / 2), math.sin(psi / 2)
    return (cr * cp * cy + sr * sp * sy,
            sr * cp * cy - cr * sp * sy,
            cr * sp * cy + sr * cp * sy,
            cr * cp * sy - sr * sp * cy)


def euler_from_quat(q):
    """ZYX Euler angles (phi, theta, psi) in rad of a unit quaternion (w, x, y, z); theta in [-pi/2, pi/2]."""
    w, x, y, z = q
    phi = math.atan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    s = 2 * (w * y - z * x)
    theta = math.asin(1.0 if s > 1 else -1.0 if s < -1 else s)
    psi = math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    return (phi, theta, psi)


def body_rates_from_euler_rates(eta, eta_dot):
    """Body rates (p, q, r) in rad/s from ZYX Euler angles and their rates: omega = W(eta) eta_dot."""
    phi, theta = eta[0], eta[1]
    dphi, dth, dpsi = eta_dot
    sf, cf = math.sin(phi), math.cos(phi)
    st, ct = math.sin(theta), math.cos(theta)
    return (dphi - st * dpsi, cf * dth + sf * ct * dpsi, -sf * dth + cf * ct * dpsi)


def euler_rates_from_body_rates(eta, omega):
    """ZYX Euler-angle rates from body rates: eta_dot = W(eta)^-1 omega (singular at theta = +-90 deg)."""
    phi, theta = eta[0], eta[1]
    p, q, r = omega
    sf, cf = math.sin(phi), math.cos(phi)
    ct = math.cos(theta)
    ct = ct if abs(ct) > 1e-6 else math.copysign(1e-6, ct)
    tt = math.sin(theta) / ct
    return (p + sf * tt * q + cf * tt * r, cf * q - sf * r, (sf * q + cf * r) / ct)


def wrap_pi(a: float) -> float:
    """Angle wrapped to [-pi, pi)."""
    return (a + math.pi) % (2 * math.pi) - math.pi
