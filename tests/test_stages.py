"""Each stage of the cascade alone (`autopilot.laws.stages`) against its oracle: the allocator inverts the mixing
map when nothing saturates, clips and gives up yaw first when something does; the attitude command points the
thrust along the demanded force (its closed form); the command rates are the backward differences; the
translation stage's u_eq for the linear surface and the rotation's torques for a still vehicle are the
analytic ones."""
from __future__ import annotations

import math

import numpy as np
import pytest
from numpy.testing import assert_allclose

from autopilot.laws import control as ctl
from autopilot.laws import layout as lay
from autopilot.laws.l1 import l1_constants
from autopilot.laws.robust import thrust_dir
from autopilot.laws.stages import allocate, attitude_command, command_rates, rotation, translation
from autopilot.laws.noiseest import noise_gains
from autopilot.laws.params import ControllerParams, gain_vector, with_controller

EPS = np.finfo(float).eps
G = gain_vector(ControllerParams())
B, L, DC, FMAX = G[lay.G_B], G[lay.G_L], G[lay.G_D], G[lay.G_B] * G[lay.G_OMAX] ** 2


def _wrench(f):
    """The mixing map (the plant's): rotor forces (4) -> (U1, U2, U3, U4)."""
    return np.array([f.sum(), L * (f[3] - f[1]), L * (f[2] - f[0]), DC / B * (f[1] + f[3] - f[0] - f[2])])


def _allocate(U):
    forces, omega = np.zeros(4), np.zeros((1, 4))
    sat = allocate(G, *U, forces, 0, omega, 0)
    return sat, forces, omega[0]


def test_unsaturated_allocation_inverts_the_mixing_map(rng):
    for _ in range(200):
        f = rng.uniform(0.05, 0.95, 4) * FMAX
        U = _wrench(f)
        sat, forces, omega = _allocate(U)
        assert sat == 0.0
        assert_allclose(forces, f, rtol=0, atol=64 * EPS * FMAX)  # a few roundings of sums of FMAX-sized terms
        assert_allclose(omega, np.sqrt(forces / B), rtol=EPS)  # one sqrt


def test_a_yaw_demand_beyond_the_headroom_gives_up_yaw_and_keeps_thrust_roll_and_pitch(rng):
    for _ in range(200):
        f = rng.uniform(0.2, 0.8, 4) * FMAX
        U = _wrench(f)
        U[3] = rng.choice([-1.0, 1.0]) * rng.uniform(1.5, 5.0) * 2.0 * DC / B * FMAX  # beyond 2 d/b fmax, the most
        sat, forces, _ = _allocate(U)
        assert sat > 0.0
        got = _wrench(forces)
        assert_allclose(got[:3], U[:3], rtol=0, atol=64 * EPS * FMAX)  # as in the unsaturated case
        assert np.sign(got[3]) == np.sign(U[3]) and abs(got[3]) < abs(U[3])
        at_bound = np.minimum(forces, FMAX - forces).min()
        assert at_bound <= 64 * EPS * FMAX  # yaw went as far as the rotors allow: one rotor at a bound


def test_a_demand_out_of_range_is_clipped_and_counted():
    sat, forces, omega = _allocate(np.array([10.0 * FMAX, 0.0, 0.0, 0.0]))
    assert sat == 4.0 and forces.tolist() == [FMAX] * 4
    sat, forces, omega = _allocate(np.array([-1.0, 0.0, 0.0, 0.0]))
    assert sat == 4.0 and forces.tolist() == [0.0] * 4 and omega.tolist() == [0.0] * 4
    sat, forces, omega = _allocate(np.array([math.inf, 0.0, 0.0, math.inf]))
    assert np.all(np.isfinite(forces)) and np.all(np.isfinite(omega))  # inf - inf: no thrust, never a NaN command


def test_the_attitude_command_points_the_thrust_along_the_demanded_force(rng):
    m, g = G[lay.G_M], G[lay.G_G]
    for _ in range(200):
        u_p = np.array([rng.normal(0.0, 3.0), rng.normal(0.0, 3.0), rng.uniform(-5.0, 5.0)])  # U_Z above its floor
        psi = rng.uniform(-math.pi, math.pi)
        eta = np.zeros(3)
        thrust = attitude_command(G, u_p, psi, 0.3, eta)
        force = m * (u_p + np.array([0.0, 0.0, g]))
        assert eta[2] == 0.3
        direction = np.array(thrust_dir(eta[0], eta[1], psi))
        assert_allclose(thrust * direction, force, rtol=0, atol=32 * EPS * np.abs(force).max())  # trig roundings
        assert_allclose(thrust, np.linalg.norm(force), rtol=4 * EPS)


def test_the_attitude_command_floors_the_vertical_force():
    eta = np.zeros(3)
    thrust = attitude_command(G, np.array([0.0, 0.0, -2.0 * G[lay.G_G]]), 0.0, 0.0, eta)
    assert thrust == G[lay.G_UZMIN] * G[lay.G_M] * G[lay.G_G] and eta.tolist() == [0.0, 0.0, 0.0]


@pytest.mark.parametrize("ff", [0, 1, 2])
def test_command_rates_are_backward_differences_with_yaw_wrapped(ff):
    Gf = G.copy()
    Gf[lay.G_FF] = ff
    ts = Gf[lay.G_TS]
    c, d = ctl.new_state(1)[0], np.zeros(lay.ND)
    rate, acc = np.zeros(3), np.zeros(3)
    command_rates(Gf, c, 0.0, np.array([0.1, -0.2, math.pi - 0.01]), rate, acc, d)  # first step: at rest
    assert rate.tolist() == [0.0] * 3 and acc.tolist() == [0.0] * 3
    c[lay.C_INIT] = 1.0
    command_rates(Gf, c, 0.0, np.array([0.15, -0.2, -math.pi + 0.01]), rate, acc, d)
    want = np.array([0.05, 0.0, 0.02]) / ts if ff >= 1 else np.zeros(3)
    assert_allclose(rate, want, rtol=1e-12)  # 0.05, 0.02 from differences of O(1..pi) values: ~1e-15 each, / 0.05
    # acc = (rate - 0) / ts: rate's relative error (eps pi / 0.02 ~ 3.5e-14 for the yaw difference) plus one
    # rounding of the division; 1e-12 holds that 30 times over on any IEEE-754 double machine
    assert_allclose(acc, want / ts if ff == 2 else np.zeros(3), rtol=1e-12)  # bound: the two lines above
    assert_allclose(d[lay.D_ETADOT:lay.D_ETADOT + 3], rate, rtol=0)


def test_the_rate_filter_is_a_first_order_lag_of_the_difference():
    c, d = ctl.new_state(1)[0], np.zeros(lay.ND)
    c[lay.C_INIT] = 1.0
    c[lay.C_ETADD:lay.C_ETADD + 3] = (1.0, 2.0, 3.0)
    rate, acc = np.zeros(3), np.zeros(3)
    pole = 0.6
    command_rates(G, c, pole, np.zeros(3), rate, acc, d)  # command unchanged: the raw difference is 0
    assert_allclose(rate, pole * np.array([1.0, 2.0, 3.0]), rtol=EPS)


def test_translation_on_the_linear_surface_gives_the_analytic_u_eq(rng):
    Gs = gain_vector(with_controller(ControllerParams(), "stc"))
    sl, k1 = Gs[lay.G_SL], Gs[lay.G_K1]
    c, d = ctl.new_state(1)[0], np.zeros(lay.ND)
    x, ref = rng.normal(size=12), rng.normal(size=10)
    c[lay.C_NU_P:lay.C_NU_P + 3] = nu = rng.normal(size=3)
    u_p, dh, kept = np.zeros(3), np.zeros(9), np.zeros(9)
    translation(Gs, l1_constants(Gs, 0, Gs[lay.G_TS]), c, x, ref, x, d, noise_gains(Gs[lay.G_TS]), u_p, dh, kept)
    e, ed = x[0:3] - ref[0:3], x[3:6] - ref[3:6]
    sigma = sl * e + ed
    ueq = -sl * ed + ref[6:9]
    ust = -k1 * np.sign(sigma) * np.sqrt(np.abs(sigma)) + nu
    assert_allclose(d[lay.D_SIGP:lay.D_SIGP + 3], sigma, rtol=4 * EPS)
    assert_allclose(d[lay.D_UEQP:lay.D_UEQP + 3], ueq, rtol=0, atol=8 * EPS * np.abs(ueq).max())
    assert_allclose(u_p, ueq + ust, rtol=0, atol=16 * EPS * np.abs(ueq + ust).max())  # STC: no u_L1
    assert d[lay.D_UL1P:lay.D_UL1P + 3].tolist() == [0.0] * 3


def test_rotation_torques_of_a_still_vehicle_are_the_inertia_times_the_pseudo_input(rng):
    c, d = ctl.new_state(1)[0], np.zeros(lay.ND)
    x = np.zeros(12)
    x[6:9] = rng.normal(0.0, 0.2, 3)
    cmd = rng.normal(0.0, 0.2, 3)
    u_eta, dh = np.zeros(3), np.zeros(9)
    U = rotation(G, l1_constants(G, lay.G_ROT, G[lay.G_TS]), c, x, x, cmd, np.zeros(3), np.zeros(3), d, u_eta, dh)
    inertia = G[lay.G_IXX:lay.G_IZZ + 1]
    assert_allclose(U, inertia * u_eta, rtol=EPS)  # the rates are zero: no coupling, no gyroscopic term
    assert_allclose(d[lay.D_EE:lay.D_EE + 3], x[6:9] - cmd, rtol=0, atol=EPS)
