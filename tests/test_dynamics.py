"""sitl.plant.dynamics: physical and numerical properties of the paper model (eqs 1-6) and the rigid-body model.

Every test states the property it checks; oracles are closed forms (hover, free fall, first-order lag), an
independent formula (rotation matrices, Euler kinematics), a finite difference, or a conservation law.
"""
from __future__ import annotations

import math

import numpy as np
import pytest
from numpy.testing import assert_allclose
from scipy.spatial.transform import Rotation

from l1quad import frames as fr
from sitl.plant import dynamics as dyn

PAPER, RIGID = dyn.MODEL_PAPER, dyn.MODEL_RIGID


# ---------------------------------------------------------------- helpers (state layout of the module docstring)

def pos(model, s):
    return s[..., 0:3]


def vel(model, s):
    return s[..., 6:9] if model == PAPER else s[..., 3:6]


def rotors(model, s):
    return s[..., 12:16] if model == PAPER else s[..., 13:17]


def attitude_matrix(model, s):
    if model == PAPER:
        return Rotation.from_euler("ZYX", [s[5], s[4], s[3]]).as_matrix()
    return Rotation.from_quat([s[7], s[8], s[9], s[6]]).as_matrix()


def inputs(cmd=0.0):
    U = dyn.healthy_inputs(1)
    U[0, dyn.U_CMD:dyn.U_CMD + 4] = cmd
    return U


def deriv(model, s, U, P):
    ds = np.empty_like(s)
    dyn.rhs(model, s, U[0], P, ds)
    return ds


def observe1(model, s, U, P):
    T = np.zeros((1, dyn.NT))
    dyn.observe(model, s[None, :].copy(), P, U, T)
    return T[0]


def set_attitude(model, s, phi, theta, psi):
    if model == PAPER:
        s[3:6] = (phi, theta, psi)
    else:
        s[6:10] = fr.quat_from_euler(phi, theta, psi)


def set_body_rates(model, s, omega):
    """Paper model: Euler rates such that W(eta) eta_dot = omega; rigid: omega directly."""
    if model == PAPER:
        s[9:12] = fr.euler_rates_from_body_rates(s[3:6], omega)
    else:
        s[10:13] = omega


# ---------------------------------------------------------------- equilibrium and free motion

def test_hover_rotor_speed_carries_the_weight(vehicle, hover_radps):
    """f_i = b Omega_i^2 = m g / 4 at the hover speed."""
    # sqrt, square and 4 products: ~8 roundings, 8 EPS = 1.8e-15
    assert_allclose(4 * vehicle.lift_coeff * hover_radps ** 2, vehicle.mass_kg * vehicle.gravity_mps2, rtol=2e-15)


@pytest.mark.parametrize("yaw", [0.0, 1.0])
def test_hover_keeps_the_vehicle_still(model, P_free, hover_radps, yaw):
    """Level, at rest, rotors at and commanded to sqrt(m g / (4 b)): zero acceleration, nothing moves in 5 s."""
    P_free[dyn.P_KDRAG] = 0.1  # drag on: at rest in calm air it must do nothing
    s0 = dyn.initial_state(model, pos=(1.0, -2.0, 3.0), yaw=yaw, rotor_radps=hover_radps)
    U = inputs(hover_radps)
    assert_allclose(deriv(model, s0, U, P_free), 0.0, atol=3e-14)  # thrust / m - g: ~10 roundings on g, 2.2e-14
    S = s0[None, :].copy()
    for _ in range(50):
        dyn.step(model, S, P_free, U, 0.1, 10)
    assert_allclose(S[0], s0, atol=1e-12)  # the derivative's 3e-14 over 5 s: a t^2 / 2 = 4e-13 at most
    assert_allclose(observe1(model, S[0], U, P_free)[dyn.T_ACC:dyn.T_ACC + 3], 0.0, atol=3e-14)   # as deriv above


def test_hover_thrust_scales_quadratically(model, P_free, hover_radps, vehicle):
    """Rotors at k * hover: Z'' = (k^2 - 1) g, level flight, no torque."""
    k = 1.1
    s = dyn.initial_state(model, rotor_radps=k * hover_radps)
    ds = deriv(model, s, inputs(k * hover_radps), P_free)
    # ~10 roundings on k^2 g = 11.9: 2.6e-14
    assert_allclose(vel(model, ds), (0.0, 0.0, (k * k - 1.0) * vehicle.gravity_mps2), atol=3e-14)


def test_free_fall_follows_minus_half_g_t_squared(model, P_free, vehicle):
    """Zero rotors, no ground, no drag: Z(t) = Z0 - g t^2 / 2, V_Z = -g t, attitude unchanged."""
    z0, g = 100.0, vehicle.gravity_mps2
    S = dyn.initial_state(model, pos=(0.0, 0.0, z0))[None, :].copy()
    U = inputs(0.0)
    t, dt = 0.0, 0.05
    for _ in range(60):
        dyn.step(model, S, P_free, U, dt, 5)
        t += dt
        # RK4 is exact on a constant acceleration: only roundings, <= 300 substeps x ~10 on |z| <= 100 m (7e-11)
        # and on |v| <= 30 m/s (2e-11)
        assert_allclose(pos(model, S[0]), (0.0, 0.0, z0 - 0.5 * g * t * t), rtol=0, atol=1e-10)  # 300 x 10 roundings
        assert_allclose(vel(model, S[0]), (0.0, 0.0, -g * t), rtol=0, atol=3e-11)
    assert_allclose(attitude_matrix(model, S[0]), np.eye(3), atol=1e-15)  # no torque: zero rates, ~4 roundings


def test_drag_slows_a_falling_vehicle(model, P_free, vehicle):
    """With quadratic drag the fall is slower than free fall and tends to the terminal speed sqrt(m g / k)."""
    P_free[dyn.P_KDRAG] = 0.5 * 1.225 * 0.1
    S = dyn.initial_state(model, pos=(0.0, 0.0, 1e4))[None, :].copy()
    for _ in range(200):
        dyn.step(model, S, P_free, inputs(0.0), 0.5, 50)
    v_term = math.sqrt(vehicle.mass_kg * vehicle.gravity_mps2 / P_free[dyn.P_KDRAG])
    assert_allclose(vel(model, S[0])[2], -v_term, rtol=1e-6)
    assert pos(model, S[0])[2] > 1e4 - 0.5 * vehicle.gravity_mps2 * 100.0 ** 2


# ---------------------------------------------------------------- rotors

def test_rotor_lag_reaches_63_percent_after_Tc(model, P_free, vehicle):
    """First-order lag: Omega(T_c) = Omega_cmd (1 - e^-1) from rest; and Omega(t) = cmd (1 - e^(-t/T_c))."""
    tc = vehicle.rotor_tc_s
    cmd = np.array([300.0, 400.0, 500.0, 600.0])
    S = dyn.initial_state(model, pos=(0.0, 0.0, 50.0))[None, :].copy()
    U = inputs(0.0)
    U[0, dyn.U_CMD:dyn.U_CMD + 4] = cmd
    dyn.step(model, S, P_free, U, tc, 20)
    assert_allclose(rotors(model, S[0]), cmd * (1.0 - math.exp(-1.0)), rtol=1e-7)
    dyn.step(model, S, P_free, U, 2.0 * tc, 40)
    assert_allclose(rotors(model, S[0]), cmd * (1.0 - math.exp(-3.0)), rtol=1e-7)


def test_rotor_command_is_clipped_to_0_and_omega_max(model, P_free):
    omax = P_free[dyn.P_OMAX]
    S = dyn.initial_state(model, pos=(0.0, 0.0, 50.0), rotor_radps=400.0)[None, :].copy()
    U = inputs(0.0)
    U[0, dyn.U_CMD:dyn.U_CMD + 4] = (-1e4, 2 * omax, 1e9, -1.0)
    dyn.step(model, S, P_free, U, 0.2, 100)  # 20 T_c: fully settled
    assert_allclose(rotors(model, S[0]), (0.0, omax, omax, 0.0), atol=1e-5)


def test_thrust_effectiveness_scales_thrust(model, P_free, hover_radps, vehicle):
    """eff = 0.5 on all rotors halves the thrust: Z'' = -g/2; eff on rotor 1 only (front) pitches nose down."""
    s = dyn.initial_state(model, rotor_radps=hover_radps)
    U = inputs(hover_radps)
    U[0, dyn.U_EFF:dyn.U_EFF + 4] = 0.5
    ds = deriv(model, s, U, P_free)
    assert_allclose(vel(model, ds), (0.0, 0.0, -0.5 * vehicle.gravity_mps2), atol=3e-14)   # ~10 roundings on g
    U = inputs(hover_radps)
    U[0, dyn.U_EFF] = 0.6  # rotor 1 (front, +x) at 60 %
    ds = deriv(model, s, U, P_free)
    f = vehicle.lift_coeff * hover_radps ** 2
    # U3 = L (f3 - 0.6 f1) > 0: positive pitch about FLU +y, the front (weak rotor) drops
    alpha_pitch = ds[10] if model == PAPER else ds[11]
    # ~10 roundings, f3 - 0.6 f1 = 0.4 f cancelling 2.5x (6e-15); the thrust's 0.9 g - g, 10x (3e-14)
    assert_allclose(alpha_pitch, vehicle.arm_m * 0.4 * f / vehicle.iyy_kgm2, rtol=6e-15)
    assert_allclose(vel(model, ds)[2], -0.1 * vehicle.gravity_mps2, rtol=3e-14)
    # drag-torque effectiveness: rotor 2 weaker in drag -> net yaw torque of the other pair, negative here
    U = inputs(hover_radps)
    U[0, dyn.U_EFFD + 1] = 0.0
    ds = deriv(model, s, U, P_free)
    assert_allclose(ds[11] if model == PAPER else ds[12],
                    -vehicle.drag_coeff * hover_radps ** 2 / vehicle.izz_kgm2, rtol=7e-15)  # 10 roundings, 3x cancel


def test_rotor_torque_signs(model, P_free, hover_radps, vehicle):
    """U2 = L (f4 - f2) rolls about +x, U4 = d (W2^2 + W4^2 - W1^2 - W3^2) yaws about +z (eqs 1-6)."""
    s = dyn.initial_state(model, rotor_radps=hover_radps)
    s_r = s.copy()
    rotors(model, s_r)[3] *= 1.1  # rotor 4 (left, +y) faster lifts the left side: positive roll about FLU +x
    ds = deriv(model, s_r, inputs(0.0), P_free)
    f4, f = vehicle.lift_coeff * (1.1 * hover_radps) ** 2, vehicle.lift_coeff * hover_radps ** 2
    # ~10 roundings, f4 - f = 0.21 f cancelling 10x: 2.2e-14
    assert_allclose(ds[9] if model == PAPER else ds[10], vehicle.arm_m * (f4 - f) / vehicle.ixx_kgm2, rtol=3e-14)
    s_y = s.copy()
    rotors(model, s_y)[[1, 3]] *= 1.1
    rotors(model, s_y)[[0, 2]] /= 1.1
    ds = deriv(model, s_y, inputs(0.0), P_free)
    w = hover_radps
    u4 = vehicle.drag_coeff * 2 * ((1.1 * w) ** 2 - (w / 1.1) ** 2)
    assert_allclose(ds[11] if model == PAPER else ds[12], u4 / vehicle.izz_kgm2, rtol=2e-14)  # 10 roundings, 5x cancel


def test_gyroscopic_rotor_term_follows_eqs_4_5(model, P_free, vehicle):
    """Rotor momentum J_r Omega, Omega = W2 + W4 - W1 - W3 (no net thrust/roll/pitch torque: W1 = W3, W2 = W4):
    phi'' = -(J_r/Ixx) theta' Omega and theta'' = +(J_r/Iyy) phi' Omega at level attitude (eqs 4-5)."""
    s = dyn.initial_state(model, pos=(0.0, 0.0, 50.0))
    rotors(model, s)[:] = (500.0, 300.0, 500.0, 300.0)
    og = 300.0 + 300.0 - 500.0 - 500.0
    jr = vehicle.jr_kgm2
    for rates in ((0.0, 0.7, 0.0), (0.9, 0.0, 0.0)):
        set_body_rates(model, s, rates)
        ds = deriv(model, s, inputs(0.0), P_free)
        ang = ds[9:11] if model == PAPER else ds[10:12]
        assert_allclose(ang, (-jr / vehicle.ixx_kgm2 * rates[1] * og, jr / vehicle.iyy_kgm2 * rates[0] * og),
                        rtol=2e-15, atol=1e-15)   # ~6 roundings of products; ~4 on the terms' ~1 rad/s^2 where 0


# ---------------------------------------------------------------- external wrench, drag, ground

def test_external_force_and_torque(model, P_free, hover_radps, vehicle):
    """F_ext (world) adds F/m to the acceleration; tau_ext (body) adds tau / I to the angular acceleration."""
    s = dyn.initial_state(model, rotor_radps=hover_radps)
    U = inputs(hover_radps)
    F = np.array([2.0, -3.0, 4.0])
    tau = np.array([0.03, -0.02, 0.01])
    U[0, dyn.U_FEXT:dyn.U_FEXT + 3] = F
    U[0, dyn.U_TEXT:dyn.U_TEXT + 3] = tau
    ds = deriv(model, s, U, P_free)
    assert_allclose(vel(model, ds), F / vehicle.mass_kg, atol=3e-14)    # thrust / m - g: ~10 roundings on g
    inertia = np.array([vehicle.ixx_kgm2, vehicle.iyy_kgm2, vehicle.izz_kgm2])
    # the rotor torques cancel exactly at hover: ~4 roundings on |tau / I| <= 0.1
    assert_allclose(ds[9:12] if model == PAPER else ds[10:13], tau / inertia, atol=1e-16)  # ~4 roundings on 0.1
    T = observe1(model, s, U, P_free)
    assert_allclose(T[dyn.T_FDIST:dyn.T_FDIST + 3], F, atol=4e-15)      # ~4 roundings on |F| <= 4 N
    assert_allclose(T[dyn.T_TDIST:dyn.T_TDIST + 3], tau, atol=3e-17)    # ~4 roundings on |tau| <= 0.03 N m


def test_drag_opposes_the_air_relative_velocity(model, P, hover_radps, vehicle):
    """Quadratic drag -k |v - w| (v - w): against motion in calm air, along the wind on a vehicle at rest;
    the wind force acts at the centre of pressure above the CG and tips the top downwind."""
    k = P[dyn.P_KDRAG]
    assert k > 0.0
    s = dyn.initial_state(model, pos=(0.0, 0.0, 5.0), rotor_radps=hover_radps)
    v = np.array([3.0, -4.0, 0.0])
    vel(model, s)[:] = v
    ds = deriv(model, s, inputs(hover_radps), P)
    assert_allclose(vel(model, ds), -k * 5.0 * v / vehicle.mass_kg, atol=3e-14)   # ~10 roundings on g
    # at rest in a wind from the south (blowing towards +X north)
    s = dyn.initial_state(model, pos=(0.0, 0.0, 5.0), rotor_radps=hover_radps)
    U = inputs(hover_radps)
    U[0, dyn.U_WIND:dyn.U_WIND + 3] = (6.0, 0.0, 0.0)
    ds = deriv(model, s, U, P)
    assert_allclose(vel(model, ds), (k * 36.0 / vehicle.mass_kg, 0.0, 0.0), atol=3e-14)    # as above
    # torque r_cp x F = (0, 0, z_cp) x (F, 0, 0) = (0, z_cp F, 0): positive pitch, body up axis leans to +X
    alpha = ds[9:12] if model == PAPER else ds[10:13]
    # ~10 roundings on z_cp k 36 / Iyy = 0.35 rad/s^2
    assert_allclose(alpha, (0.0, P[dyn.P_ZCP] * k * 36.0 / vehicle.iyy_kgm2, 0.0), atol=1e-15)  # ~10 roundings


def test_ground_stops_a_descending_vehicle(model, P, hover_radps):
    """The paper's ground at Z = 0: a falling vehicle ends at Z = 0 with zero velocity and rates, never below."""
    P[dyn.P_GROUND] = dyn.GROUND_PAPER  # the vehicle file's default is the contact model (tests/test_contact.py)
    S = dyn.initial_state(model, pos=(1.0, 2.0, 2.0))[None, :].copy()
    s_rates = slice(9, 12) if model == PAPER else slice(10, 13)
    S[0, s_rates] = (0.1, -0.2, 0.3)
    zmin = np.inf
    for _ in range(300):
        dyn.step(model, S, P, inputs(0.0), 0.01, 4)
        zmin = min(zmin, S[0, 2])
    assert zmin >= 0.0
    assert_allclose(S[0, 2], 0.0, atol=0)
    assert_allclose(vel(model, S[0]), 0.0, atol=0)
    assert_allclose(S[0, s_rates], 0.0, atol=0)
    # and it can take off again with more than hover thrust
    S2 = S.copy()
    rotors(model, S2[0])[:] = 1.2 * hover_radps
    for _ in range(50):
        dyn.step(model, S2, P, inputs(1.2 * hover_radps), 0.01, 4)
    assert S2[0, 2] > 0.1


def test_no_ground_when_disabled(model, P):
    P[dyn.P_GROUND] = dyn.GROUND_NONE
    S = dyn.initial_state(model, pos=(0.0, 0.0, 0.5))[None, :].copy()
    dyn.step(model, S, P, inputs(0.0), 1.0, 100)
    assert S[0, 2] < -3.0


# ---------------------------------------------------------------- the two models against each other

def _torque_impulse_run(model, P, hover_radps, tau, n=100):
    S = dyn.initial_state(model, pos=(0.0, 0.0, 5.0), rotor_radps=hover_radps)[None, :].copy()
    U = inputs(hover_radps)
    T = np.zeros((1, dyn.NT))
    out = []
    for k in range(n):
        U[0, dyn.U_TEXT:dyn.U_TEXT + 3] = tau if k < 20 else 0.0  # 0.2 s impulse, then coast at hover thrust
        dyn.step(model, S, P, U, 0.01, 4)
        dyn.observe(model, S, P, U, T)
        out.append(T[0].copy())
    return np.array(out)


def test_rigid_and_paper_models_agree_at_small_angles(P, hover_radps):
    """The paper's model is the small-angle rigid body: their difference is second order in the amplitude."""
    tau = np.array([2.0, -1.5, 1.0])
    diffs, sizes = [], []
    for scale in (1e-3, 1e-2):
        a = _torque_impulse_run(PAPER, P, hover_radps, scale * tau)
        b = _torque_impulse_run(RIGID, P, hover_radps, scale * tau)
        eta = slice(dyn.T_ETA, dyn.T_ETA + 3)
        size = np.abs(a[:, eta]).max()
        assert size > 1e-4 * scale / 1e-3  # the impulse did tilt the vehicle
        assert_allclose(b[:, eta], a[:, eta], rtol=0, atol=1e-3 * size * scale / 1e-3)
        for sl in (slice(dyn.T_POS, dyn.T_POS + 3), slice(dyn.T_VEL, dyn.T_VEL + 3),
                   slice(dyn.T_RATES, dyn.T_RATES + 3), slice(dyn.T_ETAD, dyn.T_ETAD + 3)):
            assert_allclose(b[:, sl], a[:, sl], rtol=0, atol=2e-3 * np.abs(a[:, sl] - a[0, sl]).max() * scale / 1e-3
                            + 1e-12)   # a floor where neither model moves a component: both hold it to its ulps
        diffs.append(np.abs(b[:, eta] - a[:, eta]).max())
        sizes.append(size)
    # 10x the amplitude -> ~100x the difference (quadratic), i.e. the models agree to first order
    assert_allclose(diffs[1] / diffs[0], 100.0, rtol=0.2)


# ---------------------------------------------------------------- integrator

def test_quaternion_norm_and_angular_momentum_over_a_long_spin(P_free, vehicle):
    """Torque-free tumbling (rotors off, g = 0) for 60 s: |q| = 1, world angular momentum and energy conserved."""
    P_free[dyn.P_G] = 0.0
    s = dyn.initial_state(RIGID, pos=(0.0, 0.0, 10.0))
    s[6:10] = np.array([0.8, 0.3, -0.4, 0.33]) / np.linalg.norm([0.8, 0.3, -0.4, 0.33])
    s[10:13] = (3.0, -2.0, 6.0)
    inertia = np.array([vehicle.ixx_kgm2, vehicle.iyy_kgm2, vehicle.izz_kgm2])

    def momentum(s):
        return attitude_matrix(RIGID, s) @ (inertia * s[10:13])

    h0, e0 = momentum(s), 0.5 * np.sum(inertia * s[10:13] ** 2)
    S = s[None, :].copy()
    for _ in range(600):
        dyn.step(RIGID, S, P_free, inputs(0.0), 0.1, 20)
        assert_allclose(np.linalg.norm(S[0, 6:10]), 1.0, rtol=0, atol=2e-15)   # renormalized each step: ~8 roundings
    # RK4 at h = 5 ms: the invariants drift by ~1e-8 relative over 60 s (no secular growth of |q| error)
    assert_allclose(momentum(S[0]), h0, rtol=0, atol=1e-7 * np.linalg.norm(h0))
    assert_allclose(0.5 * np.sum(inertia * S[0, 10:13] ** 2), e0, rtol=1e-7)
    # axisymmetric body (Ixx = Iyy): r stays constant, (p, q) precesses at (Izz - Ixx)/Ixx r
    # r' = (Ixx - Iyy) p q / Izz = 0 up to a rounding of Ixx p q (|p q| <= 13) per step: < 1e-13 over 60 s
    assert_allclose(S[0, 12], 6.0, rtol=2e-14)
    assert_allclose(np.hypot(S[0, 10], S[0, 11]), math.hypot(3.0, -2.0), rtol=5e-7)


def _rotating_case(model, hover_radps):
    s = dyn.initial_state(model, pos=(0.0, 0.0, 10.0), rotor_radps=hover_radps)
    if model == RIGID:
        s[6:10] = np.array([0.9, 0.2, -0.3, 0.25]) / np.linalg.norm([0.9, 0.2, -0.3, 0.25])
        s[10:13] = (4.0, -3.0, 5.0)
        s[3:6] = (2.0, 1.0, -1.0)
        s[13:17] = hover_radps * np.array([1.05, 0.97, 1.0, 0.99])
    else:
        s[3:6] = (0.3, -0.2, 0.5)
        s[9:12] = (2.0, -1.5, 3.0)
        s[6:9] = (2.0, 1.0, -1.0)
        s[12:16] = hover_radps * np.array([1.05, 0.97, 1.0, 0.99])
    U = inputs(0.0)
    U[0, dyn.U_CMD:dyn.U_CMD + 4] = hover_radps * np.array([1.02, 0.98, 1.01, 0.99])  # rotor lag active
    return s, U


def test_rk4_is_fourth_order(model, P, hover_radps):
    """Halving the RK4 substep divides the error at t = 1 s by ~16 (observed order 4 +- 0.3)."""
    P[dyn.P_GROUND] = dyn.GROUND_NONE
    s0, U = _rotating_case(model, hover_radps)

    def run(nsub):
        S = s0[None, :].copy()
        dyn.step(model, S, P, U, 1.0, nsub)
        return S[0]

    ref = run(6400)
    err = np.array([np.abs(run(n) - ref).max() for n in (200, 400, 800)])
    # truncation, not round-off: RK4's roundings random-walk to ~sqrt(6400) x 4 EPS x |s| (505) = 4e-11 in ref
    assert err[-1] > 1e-10
    order = np.log2(err[:-1] / err[1:])
    assert_allclose(order, 4.0, atol=0.3)


def test_batch_kernel_equals_single_vehicles(model, P, hover_radps, rng):
    """The batch axis is independent: n vehicles stepped together equal each stepped alone."""
    s0, U0 = _rotating_case(model, hover_radps)
    n = 5
    S = np.tile(s0, (n, 1)) + 1e-2 * rng.standard_normal((n, s0.size))
    if model == RIGID:
        S[:, 6:10] /= np.linalg.norm(S[:, 6:10], axis=1, keepdims=True)
    U = np.tile(U0, (n, 1))
    U[:, dyn.U_CMD:dyn.U_CMD + 4] += rng.uniform(-20, 20, (n, 4))
    singles = []
    for i in range(n):
        si = S[i:i + 1].copy()
        dyn.step(model, si, P, U[i:i + 1], 0.05, 5)
        singles.append(si[0])
    dyn.step(model, S, P, U, 0.05, 5)
    assert_allclose(S, np.array(singles), rtol=0, atol=0)


# ---------------------------------------------------------------- observe()

def _random_state(model, rng, hover_radps):
    s = dyn.initial_state(model, pos=rng.uniform(-5, 5, 3) + (0, 0, 10), rotor_radps=hover_radps)
    eta = (rng.uniform(-0.8, 0.8), rng.uniform(-0.8, 0.8), rng.uniform(-3, 3))
    set_attitude(model, s, *eta)
    set_body_rates(model, s, rng.uniform(-2, 2, 3))
    vel(model, s)[:] = rng.uniform(-3, 3, 3)
    rotors(model, s)[:] = hover_radps * rng.uniform(0.8, 1.2, 4)
    return s


def test_observe_rates_attitude_and_acceleration(model, P, hover_radps, rng):
    """observe(): body rates = W(eta) eta_dot, quaternion <-> Euler consistent, acceleration = rhs and equals the
    finite difference of the integrated velocity."""
    for _ in range(20):
        s = _random_state(model, rng, hover_radps)
        U = inputs(0.0)
        U[0, dyn.U_CMD:dyn.U_CMD + 4] = hover_radps * rng.uniform(0.8, 1.2, 4)
        U[0, dyn.U_WIND:dyn.U_WIND + 3] = rng.uniform(-5, 5, 3)
        U[0, dyn.U_FEXT:dyn.U_FEXT + 3] = rng.uniform(-5, 5, 3)
        T = observe1(model, s, U, P)
        eta = T[dyn.T_ETA:dyn.T_ETA + 3]
        etad = T[dyn.T_ETAD:dyn.T_ETAD + 3]
        omega = T[dyn.T_RATES:dyn.T_RATES + 3]
        q = T[dyn.T_QUAT:dyn.T_QUAT + 4]
        # W(eta) (entries <= 1 / cos 0.8 = 1.4) on Euler rates <= 6: ~16 roundings on 3 x 1.4 x 6 = 25: 9e-14
        assert_allclose(fr.body_rates_from_euler_rates(eta, etad), omega, atol=1e-13)  # 16 roundings on 25
        assert_allclose(np.linalg.norm(q), 1.0, rtol=4e-15)      # the quaternion's and the norm's ~16 roundings
        assert_allclose(Rotation.from_quat([q[1], q[2], q[3], q[0]]).as_matrix(), attitude_matrix(model, s),
                        atol=2e-14)      # ~16 roundings per quaternion and ~16 per matrix, on unit values: 64 EPS
        assert_allclose(Rotation.from_euler("ZYX", eta[::-1]).as_matrix(), attitude_matrix(model, s), atol=2e-14)
        assert_allclose(T[dyn.T_POS:dyn.T_POS + 3], pos(model, s), atol=0)
        assert_allclose(T[dyn.T_VEL:dyn.T_VEL + 3], vel(model, s), atol=0)
        assert_allclose(T[dyn.T_OMEGA:dyn.T_OMEGA + 4], rotors(model, s), atol=0)
        acc = T[dyn.T_ACC:dyn.T_ACC + 3]
        assert_allclose(acc, vel(model, deriv(model, s, U, P)), atol=0)
        # independent oracle: central difference of the velocity integrated by step() (ground far below)
        h = 1e-6  # the rotor lag (T_c = 10 ms) makes the jerk large: keep h^2 * jerk well below the tolerance
        Sp, Sm = s[None, :].copy(), s[None, :].copy()
        dyn.step(model, Sp, P, U, h, 1)
        dyn.step(model, Sm, P, U, -h, 1)  # backward in time
        assert_allclose(acc, (vel(model, Sp[0]) - vel(model, Sm[0])) / (2 * h), rtol=1e-6, atol=1e-6)
        # Euler rates: central difference of the attitude
        if model == RIGID:
            e_p = np.array(fr.euler_from_quat(Sp[0, 6:10]))
            e_m = np.array(fr.euler_from_quat(Sm[0, 6:10]))
            d = np.array([fr.wrap_pi(a) for a in e_p - e_m])
            assert_allclose(etad, d / (2 * h), rtol=1e-6, atol=1e-6)


def test_rotation_kernel_matches_oracle(model, hover_radps, rng):
    """_rotation(): body FLU -> world NWU matrix, row-major, equals the scipy ZYX / quaternion matrix."""
    R = np.empty(9)
    for _ in range(20):
        s = _random_state(model, rng, hover_radps)
        dyn._rotation(model, s, R)
        assert_allclose(R.reshape(3, 3), attitude_matrix(model, s), atol=2e-14)    # as in the test above: 64 EPS


def test_paper_translation_uses_the_body_up_axis(hover_radps, P_free, vehicle, rng):
    """Eqs (1)-(3): the thrust direction (cphi sth cpsi + sphi spsi, ...) is R e3 (body up axis in the world)."""
    for model in (PAPER, RIGID):
        s = _random_state(model, rng, hover_radps)
        vel(model, s)[:] = 0.0
        ds = deriv(model, s, inputs(0.0), P_free)
        U1 = vehicle.lift_coeff * np.sum(rotors(model, s) ** 2)
        thrust_dir = attitude_matrix(model, s) @ np.array([0.0, 0.0, 1.0])
        assert_allclose(vel(model, ds), U1 / vehicle.mass_kg * thrust_dir - (0, 0, vehicle.gravity_mps2),
                        atol=4e-14)      # ~10 roundings on U1 / m <= 1.44 g = 14 m/s^2
