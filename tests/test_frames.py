"""l1quad.frames: Z-up (NWU/FLU) <-> NED/FRD conversions, ZYX Euler <-> quaternion, body <-> Euler rates.

Oracle: scipy.spatial.transform.Rotation (intrinsic "ZYX" = Rz(psi) Ry(theta) Rx(phi), quaternions scalar-last).
"""
from __future__ import annotations

import math

import numpy as np
from hypothesis import example, given, settings
from hypothesis import strategies as st
from numpy.testing import assert_allclose
from scipy.spatial.transform import Rotation

from l1quad import frames as fr

from numerics import roundings

C = np.diag([1.0, -1.0, -1.0])  # NWU -> NED and FLU -> FRD (180 deg about x)
E3 = np.array([0.0, 0.0, 1.0])

finite = st.floats(min_value=-1e6, max_value=1e6, allow_nan=False, allow_infinity=False)
angle = st.floats(min_value=-math.pi, max_value=math.pi, allow_nan=False)
# pitch away from the +-90 deg gimbal lock, where ZYX Euler angles are not unique
pitch = st.floats(min_value=-1.5, max_value=1.5, allow_nan=False)
rate = st.floats(min_value=-50.0, max_value=50.0, allow_nan=False)


def random_euler(rng, n):
    return np.column_stack([rng.uniform(-math.pi, math.pi, n), rng.uniform(-1.5, 1.5, n),
                            rng.uniform(-math.pi, math.pi, n)])


def rot_from_euler(phi, theta, psi):
    return Rotation.from_euler("ZYX", [psi, theta, phi]).as_matrix()


def rot_from_quat(q):
    w, x, y, z = q
    return Rotation.from_quat([x, y, z, w]).as_matrix()


def same_quat(q1, q2, **kw):
    """Quaternions equal up to the double cover (q and -q are the same rotation)."""
    q1, q2 = np.asarray(q1), np.asarray(q2)
    s = 1.0 if np.dot(q1, q2) >= 0.0 else -1.0
    assert_allclose(q1, s * q2, **kw)


# ---------------------------------------------------------------- round trips

@given(st.tuples(finite, finite, finite))
def test_vector_round_trip_and_matrix(v):
    assert_allclose(fr.ned_to_zup(fr.zup_to_ned(v)), v, rtol=0, atol=0)
    assert_allclose(fr.zup_to_ned(v), C @ np.asarray(v), rtol=0, atol=0)


@given(angle, pitch, angle)
def test_euler_round_trip(phi, theta, psi):
    assert_allclose(fr.euler_ned_to_zup(*fr.euler_zup_to_ned(phi, theta, psi)), (phi, theta, psi), atol=0)


@given(st.tuples(finite, finite, finite, finite).filter(lambda q: np.linalg.norm(q) > 1e-3))
def test_quat_round_trip(q):
    q = np.asarray(q) / np.linalg.norm(q)
    assert_allclose(fr.quat_ned_to_zup(fr.quat_zup_to_ned(q)), q, atol=0)


@given(angle, pitch, angle)
def test_euler_quat_euler(phi, theta, psi):
    q = fr.quat_from_euler(phi, theta, psi)
    assert_allclose(np.linalg.norm(q), 1.0, rtol=roundings(16))     # 4 products of 3 half-angle sin/cos, the norm
    eta = fr.euler_from_quat(q)
    # compare as angles (wrap differences) to survive psi = +-pi
    d = [fr.wrap_pi(a - b) for a, b in zip(eta, (phi, theta, psi))]
    # asin and atan2 of the quaternion's products amplify its ~16 roundings by up to 1 / cos(theta) each
    assert_allclose(d, 0.0, atol=roundings(32, 1.0 / math.cos(theta) ** 2))


# ---------------------------------------------------------------- against the rotation-matrix oracle

def test_quat_from_euler_matches_scipy(rng):
    for phi, theta, psi in random_euler(rng, 200):
        q = fr.quat_from_euler(phi, theta, psi)
        x, y, z, w = Rotation.from_euler("ZYX", [psi, theta, phi]).as_quat()
        # each side: half-angle sin/cos and a 3-factor product (scipy composes the 3 rotations), ~16 roundings on
        # unit values; the matrices: ~16 more
        same_quat(q, (w, x, y, z), atol=roundings(32))
        assert_allclose(rot_from_quat(q), rot_from_euler(phi, theta, psi), atol=roundings(64))


def test_euler_from_quat_matches_scipy(rng):
    q = rng.normal(size=(200, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    for qq in q:
        phi, theta, psi = fr.euler_from_quat(qq)
        assert -math.pi / 2 <= theta <= math.pi / 2
        # the angles carry the quaternion's ~16 roundings amplified by 1 / cos(theta) (near gimbal lock for some q)
        assert_allclose(rot_from_euler(phi, theta, psi), rot_from_quat(qq), atol=roundings(64, 1 / math.cos(theta)))


def test_elementary_rotations():
    """Rz(psi) Ry(theta) Rx(phi): a pure roll/pitch/yaw gives the textbook single-axis quaternion."""
    a = 0.3
    # the other angles' cos 0 = 1 and sin 0 = 0 are exact: the products and sums round at most twice
    same_quat(fr.quat_from_euler(a, 0, 0), (math.cos(a / 2), math.sin(a / 2), 0, 0), atol=roundings(2))
    same_quat(fr.quat_from_euler(0, a, 0), (math.cos(a / 2), 0, math.sin(a / 2), 0), atol=roundings(2))
    same_quat(fr.quat_from_euler(0, 0, a), (math.cos(a / 2), 0, 0, math.sin(a / 2)), atol=roundings(2))


# ---------------------------------------------------------------- physical consistency of the frame change

def test_ned_conversions_agree_with_the_matrix_C(rng):
    """R_ned = C R_zup C: Euler and quaternion conversions are the same change of frame."""
    for phi, theta, psi in random_euler(rng, 100):
        R_zup = rot_from_euler(phi, theta, psi)
        R_ned_expected = C @ R_zup @ C
        # as above: ~16 roundings per quaternion, ~16 more per matrix, on unit values (C is exact)
        assert_allclose(rot_from_euler(*fr.euler_zup_to_ned(phi, theta, psi)), R_ned_expected, atol=roundings(64))
        q_ned = fr.quat_zup_to_ned(fr.quat_from_euler(phi, theta, psi))
        assert_allclose(rot_from_quat(q_ned), R_ned_expected, atol=roundings(64))
        same_quat(q_ned, fr.quat_from_euler(*fr.euler_zup_to_ned(phi, theta, psi)), atol=roundings(32))


def test_positive_zup_pitch_is_nose_down_and_a_negative_ned_pitch():
    """In FLU/NWU a pitch theta > 0 (about the *left* axis) turns forward x to (cos, 0, -sin): nose below the
    horizon. In FRD/NED positive pitch (about the *right* axis) is nose up, so the same attitude is -theta.
    """
    theta = 0.2
    R_zup = rot_from_euler(0.0, theta, 0.0)
    nose_nwu = R_zup @ np.array([1.0, 0, 0])
    assert nose_nwu[2] < 0.0  # nose below the horizon (Z up)
    phi_n, theta_n, psi_n = fr.euler_zup_to_ned(0.0, theta, 0.0)
    assert theta_n < 0.0
    assert_allclose((phi_n, theta_n, psi_n), (0.0, -theta, 0.0), atol=0)
    nose_ned = rot_from_euler(phi_n, theta_n, psi_n) @ np.array([1.0, 0, 0])
    assert nose_ned[2] > 0.0  # the nose points down: NED z is down
    assert_allclose(nose_ned, fr.zup_to_ned(nose_nwu), atol=roundings(4))   # cos, sin of one angle, each side


def test_thrust_axis_up_flu_is_minus_down_frd(rng):
    """Thrust along body up (FLU e3) is along body -down (FRD -e3): R_zup e3 in NWU == -R_ned e3 expressed back."""
    for phi, theta, psi in random_euler(rng, 100):
        thrust_nwu = rot_from_euler(phi, theta, psi) @ E3
        R_ned = rot_from_quat(fr.quat_zup_to_ned(fr.quat_from_euler(phi, theta, psi)))
        thrust_ned = -R_ned @ E3
        assert_allclose(fr.zup_to_ned(thrust_nwu), thrust_ned, atol=roundings(64))      # as in the test above
        assert_allclose(fr.ned_to_zup(thrust_ned), thrust_nwu, atol=roundings(64))


def test_yaw_sense():
    """A yaw of +90 deg in NWU (nose to the west) is -90 deg in NED (west is -east)."""
    psi_zup = math.pi / 2
    nose_nwu = rot_from_euler(0, 0, psi_zup) @ np.array([1.0, 0, 0])
    assert_allclose(nose_nwu, (0, 1, 0), atol=roundings(2))  # +Y = west; cos(pi / 2) = 6e-17, not 0
    _, _, psi_ned = fr.euler_zup_to_ned(0, 0, psi_zup)
    assert_allclose(psi_ned, -math.pi / 2)
    assert_allclose(rot_from_euler(0, 0, psi_ned) @ np.array([1.0, 0, 0]), (0, -1, 0), atol=roundings(2))  # -y: W


# ---------------------------------------------------------------- rates

@settings(max_examples=200)
@given(angle, pitch, angle, rate, rate, rate)
@example(0.0, 1.0, 0.0, 0.0, 0.0, 2.2250738585e-313)  # subnormal rates: an underflow's error is absolute
def test_body_euler_rates_inverse(phi, theta, psi, a, b, c):
    eta = (phi, theta, psi)
    W = np.column_stack([fr.body_rates_from_euler_rates(eta, e) for e in np.eye(3)])
    # a round trip through W(eta) and its inverse: ~16 roundings of 3-term sums, amplified by cond(W) (1 / cos^2)
    atol = roundings(16, np.linalg.cond(W) * max(abs(a), abs(b), abs(c)))
    assert_allclose(fr.euler_rates_from_body_rates(eta, fr.body_rates_from_euler_rates(eta, (a, b, c))),
                    (a, b, c), rtol=0, atol=atol)
    assert_allclose(fr.body_rates_from_euler_rates(eta, fr.euler_rates_from_body_rates(eta, (a, b, c))),
                    (a, b, c), rtol=0, atol=atol)


def test_body_rates_are_the_kinematics_of_R(rng):
    """omega = W(eta) eta_dot is the body angular velocity: R^T dR/dt = [omega]x (central difference oracle)."""
    h = 1e-6
    for _ in range(50):
        eta = random_euler(rng, 1)[0]
        etad = rng.uniform(-3, 3, 3)
        Rp = rot_from_euler(*(eta + h * etad))
        Rm = rot_from_euler(*(eta - h * etad))
        Om = rot_from_euler(*eta).T @ (Rp - Rm) / (2 * h)
        omega_fd = np.array([Om[2, 1], Om[0, 2], Om[1, 0]])
        assert_allclose(Om + Om.T, 0.0, atol=1e-7)  # skew-symmetric
        assert_allclose(fr.body_rates_from_euler_rates(eta, etad), omega_fd, atol=1e-7)


def test_body_rates_convert_like_vectors(rng):
    """Body rates FLU -> FRD by C, and the NED Euler rates are (phid, -thetad, -psid): both routes agree."""
    for _ in range(50):
        eta = random_euler(rng, 1)[0]
        etad = rng.uniform(-3, 3, 3)
        w_flu = fr.body_rates_from_euler_rates(eta, etad)
        eta_n = fr.euler_zup_to_ned(*eta)
        etad_n = (etad[0], -etad[1], -etad[2])
        # W's entries (<= 1 / cos(theta)) on rates <= 3, 3-term sums and the sin/cos: ~16 roundings each side
        assert_allclose(fr.zup_to_ned(w_flu), fr.body_rates_from_euler_rates(eta_n, etad_n),
                        atol=roundings(32, 3 * 3 / math.cos(eta[1])))


def test_wrap_pi():
    x = np.linspace(-20, 20, 401)
    w = np.array([fr.wrap_pi(a) for a in x])
    assert np.all(w >= -math.pi) and np.all(w < math.pi)
    # w = x - 2 pi k (|x| <= 20, k <= 3) rounds ~4 times on 20; sin and cos are 1-Lipschitz
    assert_allclose(np.sin(w), np.sin(x), atol=roundings(4, 20))
    assert_allclose(np.cos(w), np.cos(x), atol=roundings(4, 20))


def test_row_kernels_are_the_scalar_conversions_row_by_row():
    """The flight log's row kernels (`quat_from_euler_rows`, `body_rates_rows`, `wrap_pi_rows`) give, bit for bit,
    what the scalar conversions' Python bodies give row by row (the same IEEE operations and libm calls), on
    angles over several turns, where the wrap and the trigonometry's range reduction both matter."""
    import numpy as np
    rng = np.random.default_rng(3)
    eta, rates = rng.uniform(-10.0, 10.0, (500, 3)), rng.normal(0.0, 2.0, (500, 3))
    q, w, a = np.empty((500, 4)), np.empty((500, 3)), np.empty(500)
    fr.quat_from_euler_rows(eta, q)
    fr.body_rates_rows(eta, rates, w)
    fr.wrap_pi_rows(eta[:, 2], a)
    np.testing.assert_array_equal(q, [fr.quat_from_euler.py_func(*e) for e in eta.tolist()])
    np.testing.assert_array_equal(w, [fr.body_rates_from_euler_rates.py_func(e, r)
                                      for e, r in zip(eta.tolist(), rates.tolist())])
    np.testing.assert_array_equal(a, [fr.wrap_pi.py_func(x) for x in eta[:, 2].tolist()])
