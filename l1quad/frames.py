"""The one place where the paper's Z-up frames meet MAVLink's NED/FRD frames.

Decision (docs/frames.md): the paper's inertial frame O-XYZ is North-West-Up (X north, Y west,
Z up) and its body frame is Forward-Left-Up. Both differ from MAVLink's local NED and body FRD by the same proper
rotation C = diag(1, -1, -1) (180 deg about the x axis), so:

* vectors (position, velocity, acceleration, force, body rates):   v_ned = C v_zup
* ZYX Euler angles:                                               (phi, theta, psi)_ned = (phi, -theta, -psi)_zup
* quaternions (w, x, y, z), body to world:                        q_ned = (w, x, -y, -z)_zup

C is its own inverse, so every conversion here is also its own inverse. Yaw 0 points north in both.

Two kinds of function:

* the sign flips (`zup_to_ned`, ...): plain float math on purpose, they run once per message, where numpy's
  per-call overhead would dominate;
* the rotations (quaternions, Euler angles and rates) and the ODOMETRY conversions: numba-compiled, so that the
  same code runs inside the batch kernels (`odometry_from_zup`, `odometry_to_zup`: the simulator's ODOMETRY
  fields from its truth, and the autopilot's measurement from ODOMETRY, over a leading batch axis) and from plain
  Python (scalars and tuples, or arrays: they index their arguments). Quaternions are (w, x, y, z), body to world;
  Euler angles ZYX (phi, theta, psi), R = Rz(psi) Ry(theta) Rx(phi).

The kernels are compiled (loaded from numba's cache) on the first use of any of them, not when the module is
imported: a ground station, which converts frames with the sign flips alone, never imports numba
(tests/test_cli_startup.py).
"""
from __future__ import annotations

import math

_KERNELS: dict = {}  # name -> Python function; compiled by `__getattr__` on first use
_ROW_LOOPS: set = set()  # of those, the loops over the rows of their callers' arrays (`_row_loop`)


def _kernel(fn):
    """Mark `fn` as a numba kernel of this module (njit, cache=True), compiled with the others on first use."""
    _KERNELS[fn.__name__] = fn
    return fn


def _row_loop(fn):
    """`_kernel`, compiled without numba's NRT (`_nrt=False`): a loop over the rows of its arguments that allocates
    nothing and returns no array, where the atomic reference count of each row's view protects nothing
    (docs/speed.md)."""
    _ROW_LOOPS.add(fn.__name__)
    return _kernel(fn)


__all__ = [
    "zup_to_ned", "ned_to_zup", "euler_zup_to_ned", "euler_ned_to_zup", "quat_zup_to_ned", "quat_ned_to_zup",
    "quat_from_euler", "euler_from_quat", "body_rates_from_euler_rates", "euler_rates_from_body_rates",
    "wrap_pi", "quat_rotate", "quat_rotate_inverse", "quat_multiply", "quat_turned_body", "odometry_from_zup",
    "odometry_to_zup", "quat_from_euler_rows", "body_rates_rows", "wrap_pi_rows",
    "ODOMETRY_FIELDS", "ODOMETRY_OK", "ODOMETRY_NO_POSITION", "ODOMETRY_INVALID",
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


@_kernel
def quat_from_euler(phi: float, theta: float, psi: float):
    """Quaternion (w, x, y, z) of R = Rz(psi) Ry(theta) Rx(phi)."""
    cr, sr = math.cos(phi / 2), math.sin(phi / 2)
    cp, sp = math.cos(theta / 2), math.sin(theta / 2)
    cy, sy = math.cos(psi / 2), math.sin(psi / 2)
    return (cr * cp * cy + sr * sp * sy,
            sr * cp * cy - cr * sp * sy,
            cr * sp * cy + sr * cp * sy,
            cr * cp * sy - sr * sp * cy)


@_kernel
def euler_from_quat(q):
    """ZYX Euler angles (phi, theta, psi) in rad of a unit quaternion (w, x, y, z); theta in [-pi/2, pi/2]."""
    w, x, y, z = q[0], q[1], q[2], q[3]
    phi = math.atan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    s = 2 * (w * y - z * x)
    theta = math.asin(1.0 if s > 1 else -1.0 if s < -1 else s)
    psi = math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    return (phi, theta, psi)


@_kernel
def body_rates_from_euler_rates(eta, eta_dot):
    """Body rates (p, q, r) in rad/s from ZYX Euler angles and their rates: omega = W(eta) eta_dot."""
    phi, theta = eta[0], eta[1]
    dphi, dth, dpsi = eta_dot[0], eta_dot[1], eta_dot[2]
    sf, cf = math.sin(phi), math.cos(phi)
    st, ct = math.sin(theta), math.cos(theta)
    return (dphi - st * dpsi, cf * dth + sf * ct * dpsi, -sf * dth + cf * ct * dpsi)


@_kernel
def euler_rates_from_body_rates(eta, omega):
    """ZYX Euler-angle rates from body rates: eta_dot = W(eta)^-1 omega (singular at theta = +-90 deg)."""
    phi, theta = eta[0], eta[1]
    p, q, r = omega[0], omega[1], omega[2]
    sf, cf = math.sin(phi), math.cos(phi)
    ct = math.cos(theta)
    ct = ct if abs(ct) > 1e-6 else math.copysign(1e-6, ct)
    tt = math.sin(theta) / ct
    return (p + sf * tt * q + cf * tt * r, cf * q - sf * r, (sf * q + cf * r) / ct)


@_kernel
def quat_rotate(q, v):
    """R(q) v: the body vector v in the world frame (q body to world)."""
    w, x, y, z = q[0], q[1], q[2], q[3]
    vx, vy, vz = v[0], v[1], v[2]
    return ((1 - 2 * (y * y + z * z)) * vx + 2 * (x * y - w * z) * vy + 2 * (x * z + w * y) * vz,
            2 * (x * y + w * z) * vx + (1 - 2 * (x * x + z * z)) * vy + 2 * (y * z - w * x) * vz,
            2 * (x * z - w * y) * vx + 2 * (y * z + w * x) * vy + (1 - 2 * (x * x + y * y)) * vz)


@_kernel
def quat_rotate_inverse(q, v):
    """R(q)^T v: the world vector v in the body frame (q body to world)."""
    w, x, y, z = q[0], q[1], q[2], q[3]
    vx, vy, vz = v[0], v[1], v[2]
    return ((1 - 2 * (y * y + z * z)) * vx + 2 * (x * y + w * z) * vy + 2 * (x * z - w * y) * vz,
            2 * (x * y - w * z) * vx + (1 - 2 * (x * x + z * z)) * vy + 2 * (y * z + w * x) * vz,
            2 * (x * z + w * y) * vx + 2 * (y * z - w * x) * vy + (1 - 2 * (x * x + y * y)) * vz)


@_kernel
def quat_multiply(a, b):
    """The Hamilton product a b of two quaternions (w, x, y, z)."""
    w, x, y, z = a[0], a[1], a[2], a[3]
    dw, dx, dy, dz = b[0], b[1], b[2], b[3]
    return (w * dw - x * dx - y * dy - z * dz, w * dx + x * dw + y * dz - z * dy,
            w * dy - x * dz + y * dw + z * dx, w * dz + x * dy - y * dx + z * dw)


@_kernel
def quat_turned_body(q, theta):
    """q exp(theta / 2): the attitude q turned by the rotation vector theta (rad) about its own body axes."""
    ax, ay, az = theta[0], theta[1], theta[2]
    a = math.sqrt(ax * ax + ay * ay + az * az)
    if a == 0.0:
        return (q[0], q[1], q[2], q[3])
    s = math.sin(0.5 * a) / a
    return quat_multiply(q, (math.cos(0.5 * a), ax * s, ay * s, az * s))


# ODOMETRY as the simulator link carries it (the message's fields after time_usec, in wire order): position local
# NED (m), attitude FRD -> NED, velocity body FRD (m/s), body rates FRD (rad/s)
ODOMETRY_FIELDS = ("x", "y", "z", "qw", "qx", "qy", "qz", "vx", "vy", "vz", "rollspeed", "pitchspeed", "yawspeed")
ODOMETRY_OK, ODOMETRY_NO_POSITION, ODOMETRY_INVALID = 0, 1, 2


@_row_loop
def odometry_from_zup(states, ipos, ivel, iquat, irates, out):
    """ODOMETRY fields (n, 13), `ODOMETRY_FIELDS` order, of n Z-up state rows `states` (n, m) holding, from column
    ipos, the position (m) and from ivel the velocity (m/s), both in the world NWU frame, from iquat the quaternion
    body FLU -> world, and from irates the body rates (rad/s, FLU)."""
    for i in range(out.shape[0]):
        s = states[i]
        o = out[i]
        qn = (s[iquat], s[iquat + 1], -s[iquat + 2], -s[iquat + 3])  # quat_zup_to_ned
        vb = quat_rotate_inverse(qn, (s[ivel], -s[ivel + 1], -s[ivel + 2]))
        o[0], o[1], o[2] = s[ipos], -s[ipos + 1], -s[ipos + 2]
        o[3], o[4], o[5], o[6] = qn
        o[7], o[8], o[9] = vb
        o[10], o[11], o[12] = s[irates], -s[irates + 1], -s[irates + 2]


@_row_loop
def odometry_to_zup(odo, out, status):
    """The Z-up measurement (n, 12) of n ODOMETRY rows (n, 13): position (m), world velocity (m/s), ZYX Euler angles
    (rad) and their rates (rad/s). status[i]: ODOMETRY_OK; ODOMETRY_NO_POSITION when x, y and z are all NaN (no
    absolute position, e.g. GPS lost: not an error; the position columns are NaN, the rest valid); ODOMETRY_INVALID
    when the quaternion is zero or any other value is not finite (the row's output is then meaningless)."""
    for i in range(odo.shape[0]):
        o = odo[i]
        y = out[i]
        w, x, qy, qz = o[3], o[4], -o[5], -o[6]                      # quat_ned_to_zup
        nq = math.sqrt(w * w + x * x + qy * qy + qz * qz)
        if not (nq > 0.0 and math.isfinite(nq)):
            status[i] = ODOMETRY_INVALID
            continue
        q = (w / nq, x / nq, qy / nq, qz / nq)
        eta = euler_from_quat(q)
        no_pos = o[0] != o[0] and o[1] != o[1] and o[2] != o[2]
        v = quat_rotate(q, (o[7], -o[8], -o[9]))                     # body FRD -> FLU -> world
        rates = (o[10], -o[11], -o[12])
        eta_dot = euler_rates_from_body_rates(eta, rates)
        y[0], y[1], y[2] = o[0], -o[1], -o[2]
        y[3], y[4], y[5] = v
        y[6], y[7], y[8] = eta
        y[9], y[10], y[11] = eta_dot
        total = v[0] + v[1] + v[2] + eta[0] + eta[1] + eta[2] + eta_dot[0] + eta_dot[1] + eta_dot[2]
        if not no_pos:
            total += o[0] + o[1] + o[2]
        status[i] = ODOMETRY_INVALID if not math.isfinite(total) else (ODOMETRY_NO_POSITION if no_pos
                                                                        else ODOMETRY_OK)


@_kernel
def wrap_pi(a: float) -> float:
    """Angle wrapped to [-pi, pi)."""
    return (a + math.pi) % (2 * math.pi) - math.pi


@_kernel
def quat_from_euler_rows(eta, out):
    """`quat_from_euler` of each row of eta (k, 3) into out (k, 4) (a flight log's k steps in one call)."""
    for i in range(eta.shape[0]):
        q = quat_from_euler(eta[i, 0], eta[i, 1], eta[i, 2])
        out[i, 0], out[i, 1], out[i, 2], out[i, 3] = q


@_kernel
def body_rates_rows(eta, eta_dot, out):
    """`body_rates_from_euler_rates` of each row of eta, eta_dot (k, 3) into out (k, 3)."""
    for i in range(eta.shape[0]):
        w = body_rates_from_euler_rates((eta[i, 0], eta[i, 1], eta[i, 2]),
                                        (eta_dot[i, 0], eta_dot[i, 1], eta_dot[i, 2]))
        out[i, 0], out[i, 1], out[i, 2] = w


@_kernel
def wrap_pi_rows(a, out):
    """`wrap_pi` of each value of a (k,) into out (k,)."""
    for i in range(a.shape[0]):
        out[i] = wrap_pi(a[i])


for _name in _KERNELS:  # reached through __getattr__ until compiled: numba is not imported with the module
    del globals()[_name]
del _name


def __getattr__(name: str):
    """A kernel, compiled on the first use of any: all of them at once, so that a kernel's callees are module
    globals when numba types it (PEP 562; numba's cache makes the compilation a load)."""
    if name not in _KERNELS:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    from numba import njit
    g = globals()
    for n, fn in _KERNELS.items():
        g.setdefault(n, njit(cache=True, **({"_nrt": False} if n in _ROW_LOOPS else {}))(fn))
    return g[name]


def __dir__():
    return sorted(set(globals()) | set(_KERNELS))
