"""sitl.plant.dynamics ground contact (vehicle.ground = "contact", docs/ground.md) against analytic oracles: rest on the
static deflection, the creep bound of the regularized friction, the Coulomb skid distance, the tipping torque
m g d, the contact wrench of one foot computed independently, RK4's stability region; in free flight the step is
the paper ground's, bit for bit. Both plant models throughout.
"""
from __future__ import annotations

import math

import numpy as np
import pytest
from numpy.testing import assert_allclose
from scipy.spatial.transform import Rotation

from ground import scenario as scen
from ground.sitl_cmd import sitl_config
from l1quad import frames as fr
from l1quad.config import ConfigError, build
from sitl.plant import dynamics as dyn
from sitl import sensors
from sitl.config import SimConfig
from sitl.sim import Simulation
from sitl.plant.vehicle import VehicleConfig, load_vehicle

PAPER, RIGID = dyn.MODEL_PAPER, dyn.MODEL_RIGID
DT, NSUB = 0.01, 10  # the simulator's control period and substeps (h = 1 ms)
HEADINGS = (0.0, 1.0, math.radians(325.0), -2.5)  # 325 deg: the heading of the slide
# Round-off of the rest: Z moves in ulps of 0.15 m (2.8e-17 m), each worth 4 k ulp / m = 2e-13 m/s^2 of spring
# force; velocities at rest dither at that times a few ms, i.e. ~1e-15 m/s
V_ROUNDOFF = 1e-13


@pytest.fixture(scope="module")
def veh() -> VehicleConfig:
    return load_vehicle()


@pytest.fixture
def Pc(veh) -> np.ndarray:
    """Contact ground, no aerodynamic drag (drag would only slow the motions the oracles below describe)."""
    P = veh.to_array()
    assert P[dyn.P_GROUND] == dyn.GROUND_CONTACT
    P[dyn.P_KDRAG] = 0.0
    return P


def iv(model):
    return slice(6, 9) if model == PAPER else slice(3, 6)


def rot(model, s):
    R = np.empty(9)
    dyn._rotation(model, s, R)
    return R.reshape(3, 3)


def tilt_rad(model, s):
    return math.acos(min(1.0, rot(model, s)[2, 2]))


def set_euler(model, s, phi, theta, psi):
    if model == PAPER:
        s[3:6] = (phi, theta, psi)
    else:
        s[6:10] = fr.quat_from_euler(phi, theta, psi)


def run(model, S, P, U, seconds, each=None):
    for k in range(int(round(seconds / DT))):
        dyn.step(model, S, P, U, DT, NSUB)
        if each is not None:
            each(k, S[0])


def idle_inputs(w):
    U = dyn.healthy_inputs(1)
    U[0, dyn.U_CMD:dyn.U_CMD + 4] = w
    return U


# ---------------------------------------------------------------- configuration

def test_vehicle_file_selects_contact_and_old_files_keep_flying(veh):
    """The vehicle file's default is the contact model; an older file's `ground = true / false` reads as the
    paper's ground / none (it flies as before); anything else is refused naming the choices."""
    assert veh.ground == "contact"
    assert veh.to_array()[dyn.P_GROUND] == dyn.GROUND_CONTACT
    assert build(VehicleConfig, {"ground": True}).ground == "paper"
    assert build(VehicleConfig, {"ground": False}).ground == "none"
    assert build(VehicleConfig, {"ground": True}).to_array()[dyn.P_GROUND] == dyn.GROUND_PAPER
    with pytest.raises(ConfigError, match="contact, paper, none"):
        build(VehicleConfig, {"ground": "rubber"}, "v.toml")
    with pytest.raises(ConfigError, match="must be a string"):
        build(VehicleConfig, {"ground": 1}, "v.toml")


@pytest.mark.parametrize("name", ["circle", "wind", "avoidance", "damage"])
def test_paper_scenarios_fly_on_the_paper_ground(name):
    """The paper starts at Z = 0 with the rotors at hover: its scenarios select the paper's ground explicitly."""
    sc = scen.load(name)
    assert sc.raw["vehicle"]["ground"] == "paper"
    assert sc.vehicle.ground == "paper"


def test_contact_points_on_the_diagonals_between_the_arms(veh):
    """Feet at the gear radius on the diagonals (45, 135, 225, 315 deg: between the "+" arms), the gear height
    below the CG; then the arm tips at the arm length; the reach is the farthest point."""
    pts = veh.contact_points_m()
    feet, arms = pts[:4], pts[4:]
    assert_allclose(np.hypot(feet[:, 0], feet[:, 1]), veh.gear_radius_m, rtol=1e-15)  # r/sqrt2 back: 3 roundings
    angles = np.sort(np.degrees(np.arctan2(feet[:, 1], feet[:, 0])) % 360)
    assert_allclose(angles, (45, 135, 225, 315), rtol=1e-14)  # atan2, degrees, mod: a few roundings of 360 deg
    assert_allclose(feet[:, 2], -veh.gear_height_m, rtol=0)
    assert_allclose(np.linalg.norm(arms, axis=1), veh.arm_m, rtol=0)
    P = veh.to_array()
    reach = max(veh.arm_m, math.hypot(veh.gear_radius_m, veh.gear_height_m))
    assert_allclose(P[dyn.P_GREACH], reach, rtol=1e-15)  # the same hypot of the same points: a rounding or two


# ---------------------------------------------------------------- at rest

@pytest.mark.parametrize("idle", [0.0, 0.1], ids=["stopped", "idle10"])
@pytest.mark.parametrize("yaw", HEADINGS)
def test_level_vehicle_at_rest_stays_at_rest_for_60_s(model, Pc, veh, idle, yaw):
    """Level on its feet, rotors stopped or at 10 % of omega_max: for 60 s the CG stays at the gear height less
    the static deflection (m g - T) / (4 k), the heading and position do not move and the attitude stays level.
    No horizontal force acts, so the creep bound v_slip F_h / (mu N) is zero: any drift is round-off."""
    w = idle * veh.omega_max_radps
    z_rest = veh.gear_height_m - (veh.mass_kg * veh.gravity_mps2 - 4 * veh.lift_coeff * w * w) / (
        4 * veh.gear_stiffness_npm)
    s0 = dyn.initial_state(model, (1.0, -2.0, z_rest), yaw, w)
    S = s0[None, :].copy()
    run(model, S, Pc, idle_inputs(w), 60.0)
    s = S[0]
    # spring equilibrium k d = W / 4 in floating point: a few ulps of z (0.15 m) and of the velocity
    assert_allclose(s[2], z_rest, rtol=0, atol=1e-15)  # ulps of 0.15 m (2.8e-17 each): k d = W / 4 rounds
    assert_allclose(s[0:2], s0[0:2], rtol=0, atol=1e-15)  # no horizontal force: the position's own ulps
    assert_allclose(s[iv(model)], 0.0, rtol=0, atol=V_ROUNDOFF)
    assert tilt_rad(model, s) <= 1e-12
    T = np.zeros((1, dyn.NT))
    dyn.observe(model, S, Pc, idle_inputs(w), T)
    assert_allclose(fr.wrap_pi(T[0, dyn.T_ETA + 2] - yaw), 0.0, atol=1e-12)  # 6000 steps of ulp-sized yaw rates


@pytest.mark.parametrize("idle", [0.0, 0.1], ids=["stopped", "idle10"])
@pytest.mark.parametrize("tilt_deg", [1.0, 3.0, 5.0])
def test_tilted_vehicle_settles_level_on_the_static_deflection(model, Pc, veh, idle, tilt_deg):
    """Set down tilted (roll t, pitch -0.6 t, heading 325 deg) on its lowest foot: it rocks level, the CG settles to
    the static deflection, and it stays put. The CG's drift is the levelling's own geometry (at most a rotation by
    the tilt about the lowest foot) plus the feet's slip while they hold (a holding foot slips at
    <= v_slip; the drop onto the other feet and the rocking last < 0.1 s: the slowest contact mode decays at
    ~28 /s, docs/ground.md). After 10 s the creep bound v_slip F_h T / (mu N) holds, F_h = thrust sin(tilt)."""
    w = idle * veh.omega_max_radps
    s = dyn.initial_state(model, (0.0, 0.0, 0.0), math.radians(325.0), w)
    t0 = math.radians(tilt_deg)
    set_euler(model, s, t0, -0.6 * t0, math.radians(325.0))
    R0 = rot(model, s)
    s[2] = -min((R0 @ p)[2] for p in veh.contact_points_m()[:4])  # the lowest foot on the ground
    tilt0 = math.acos(R0[2, 2])
    S = s[None, :].copy()
    U = idle_inputs(w)
    track = {"drift": 0.0, "tilt10": 0.0}

    def each(k, s):
        track["drift"] = max(track["drift"], math.hypot(s[0], s[1]))
        if k == 999:
            track["x10"] = s[0:2].copy()
        if k >= 999:
            track["tilt10"] = max(track["tilt10"], tilt_rad(model, s))

    run(model, S, Pc, U, 60.0, each)
    s = S[0]
    assert tilt_rad(model, s) <= 1e-12
    assert_allclose(s[2], veh.rest_z_m(w), rtol=0, atol=1e-14)  # equilibrium to a few ulps of 0.15 m
    # rocking level about the lowest foot moves the CG by at most |r_foot| sin(tilt) (the foot a pivot)
    pivot = math.hypot(veh.gear_radius_m, veh.gear_height_m)
    assert track["drift"] <= pivot * math.sin(tilt0) + veh.gear_slip_mps * 0.1
    thrust = 4 * veh.lift_coeff * w * w
    normal = veh.mass_kg * veh.gravity_mps2 - thrust
    creep = veh.gear_slip_mps * thrust * math.sin(track["tilt10"]) * 50.0 / (veh.gear_friction_coeff * normal)
    assert np.linalg.norm(s[0:2] - track["x10"]) <= creep + 1e-15


@pytest.mark.parametrize("frac", [0.1, 0.5])
def test_force_below_breakaway_creeps_at_the_regularization_speed(model, Pc, veh, frac):
    """A steady horizontal force F < mu N (N = m g) makes the regularized friction creep at v = v_slip F / (mu N):
    the creep bound, reached after the transient (time constant m v_slip / (mu N) = 10 ms)."""
    mg = veh.mass_kg * veh.gravity_mps2
    mu, vs = veh.gear_friction_coeff, veh.gear_slip_mps
    direction = np.array([math.cos(0.7), math.sin(0.7), 0.0])
    S = dyn.initial_state(model, (0.0, 0.0, veh.rest_z_m()), math.radians(325.0))[None, :].copy()
    U = idle_inputs(0.0)
    U[0, dyn.U_FEXT:dyn.U_FEXT + 3] = frac * mu * mg * direction
    run(model, S, Pc, U, 60.0)
    v_creep = vs * frac
    assert_allclose(S[0, iv(model)], v_creep * direction, rtol=0,
                    atol=1e-12 * v_creep + V_ROUNDOFF)  # the transient's e^(-6000) is gone: round-off only
    drift = np.linalg.norm(S[0, 0:2])
    # the bound v T, less the transient's lag v tau; the CG leans over the feet by h_g x the tilt under the moment
    # F h_g against the roll stiffness 4 k a^2 (a = r / sqrt 2; a factor 2 for the feet's own deflection)
    tau = veh.mass_kg * vs / (mu * mg)
    a = veh.gear_radius_m / math.sqrt(2)
    lean = 2 * veh.gear_height_m * frac * mu * mg * veh.gear_height_m / (4 * veh.gear_stiffness_npm * a * a)
    assert v_creep * (60.0 - tau) - lean <= drift <= v_creep * 60.0 + lean


def test_force_above_breakaway_slides_at_the_coulomb_deceleration(model, Pc, veh):
    """F = 1.5 mu m g: every foot slips faster than v_slip, so friction is mu N exactly and the vehicle accelerates
    at (F - mu m g) / m (measured between 1 s and 2 s, after the rocking transient)."""
    mg = veh.mass_kg * veh.gravity_mps2
    mu = veh.gear_friction_coeff
    S = dyn.initial_state(model, (0.0, 0.0, veh.rest_z_m()), 0.4)[None, :].copy()
    U = idle_inputs(0.0)
    U[0, dyn.U_FEXT] = 1.5 * mu * mg
    run(model, S, Pc, U, 1.0)
    v1 = S[0, iv(model)].copy()
    run(model, S, Pc, U, 1.0)
    dv = S[0, iv(model)] - v1
    # the rocking mode (decay ~28 /s) leaves e^-28 of its start in the normal load: relative 1e-9 is generous
    assert_allclose(dv[0], 0.5 * mu * mg / veh.mass_kg, rtol=1e-9)  # e^-28 of the rocking left
    # sideways: the paper model's rotation (body torque / I as Euler-angle accelerations) is exact at zero tilt
    # only; at the lean under the force (2e-3 rad) its error is of the order lean^2 = 4e-6
    assert_allclose(dv[1:], 0.0, atol=4e-6 * dv[0] if model == PAPER else V_ROUNDOFF)


# ---------------------------------------------------------------- skid

@pytest.mark.parametrize("yaw", [0.0, math.radians(325.0)])
def test_landing_with_horizontal_speed_skids_and_stops(model, Pc, veh, yaw):
    """Dropped (rotors off) from 1 cm with v0 = 3 m/s along 40 deg: it skids and stops. With m dv/dt = -mu N and
    the normal impulse int N dt = m g t + m (v_z(t) - v_z0) (at least m g t, at most m g t + 2 m |v_z0|: a bounce
    returns no faster than it landed), the skid from touchdown lies in [(v0 - 2 mu |v_z0|)^2, v0^2 + v_slip^2] /
    (2 mu g), the last term the regularized tail's extra v_slip^2 / (2 mu g)."""
    g, mu, vs = veh.gravity_mps2, veh.gear_friction_coeff, veh.gear_slip_mps
    v0, drop = 3.0, 0.01
    e = np.array([math.cos(0.7), math.sin(0.7)])
    s = dyn.initial_state(model, (0.0, 0.0, veh.gear_height_m + drop), yaw)
    s[iv(model)][0:2] = v0 * e
    S = s[None, :].copy()
    run(model, S, Pc, idle_inputs(0.0), 4.0)
    t_td, vz0 = math.sqrt(2 * drop / g), math.sqrt(2 * g * drop)  # free fall to touchdown
    skid = S[0, 0:2] - v0 * t_td * e
    d = float(skid @ e)
    assert (v0 - 2 * mu * vz0) ** 2 / (2 * mu * g) <= d <= (v0 ** 2 + vs ** 2) / (2 * mu * g)
    # along the initial velocity: the friction's pitch-roll coupling at a heading bends the path by < 0.1 %
    assert abs(skid @ (-e[1], e[0])) <= 1e-3 * d
    assert_allclose(S[0, iv(model)], 0.0, atol=1e-9)  # stopped: the regularized tail decays at mu g / v_slip
    assert tilt_rad(model, S[0]) <= 1e-9
    assert_allclose(S[0, 2], veh.rest_z_m(), atol=1e-12)  # the bounce decayed (zeta 0.49 for 60 s): round-off


# ---------------------------------------------------------------- tipping

# (torque direction in body axes, the horizontal distance d from the CG to the tipping edge or corner)
TIP_CASES = {"roll": ((1.0, 0.0), "edge"), "pitch": ((0.0, -1.0), "edge"),
             "diagonal": ((1 / math.sqrt(2), 1 / math.sqrt(2)), "corner")}


@pytest.mark.parametrize("case", sorted(TIP_CASES))
@pytest.mark.parametrize("frac,tips", [(0.8, False), (1.2, True)])
def test_tips_over_only_above_m_g_d(model, Pc, veh, case, frac, tips):
    """A constant body torque tau at rest: statics (the friction's moments cancel when its sum is zero) give
    tau = sum of y_i N_i <= m g d, d = the CG's horizontal distance to the tipping edge (r / sqrt 2, between two
    feet) or corner (r, one foot). Below, it stays on its feet: 0.8 m g d even as a step, whose overshoot of the
    rocking mode is exp(-pi zeta / sqrt(1 - zeta^2)) = 17 % (zeta = 0.49); tilt only the gear's compliance, under
    2 deg. Above (1.2 m g d) it tips over: past 20 deg, onto an arm tip or its back."""
    axis, kind = TIP_CASES[case]
    d = veh.gear_radius_m / math.sqrt(2) if kind == "edge" else veh.gear_radius_m
    tau = frac * veh.mass_kg * veh.gravity_mps2 * d
    S = dyn.initial_state(model, (0.0, 0.0, veh.rest_z_m()), 0.3)[None, :].copy()
    U = idle_inputs(0.0)
    U[0, dyn.U_TEXT:dyn.U_TEXT + 2] = tau * np.array(axis)
    peak = [0.0]
    run(model, S, Pc, U, 5.0, lambda k, s: peak.__setitem__(0, max(peak[0], tilt_rad(model, s))))
    if tips:
        assert math.degrees(peak[0]) > 20.0
    else:
        assert math.degrees(peak[0]) < 2.0


# ---------------------------------------------------------------- the wrench, independently

def _state_with_one_foot_down(model, rng, veh):
    s = dyn.initial_state(model, (0.0, 0.0, 0.0), rng.uniform(-3, 3))
    set_euler(model, s, rng.uniform(-0.2, 0.2), rng.uniform(-0.2, 0.2), rng.uniform(-3, 3))
    omega = rng.uniform(-1, 1, 3)
    if model == PAPER:
        s[9:12] = fr.euler_rates_from_body_rates(s[3:6], omega)
    else:
        s[10:13] = omega
    s[iv(model)] = rng.uniform(-0.5, 0.5, 3)
    R = rot(model, s)
    z = [(R @ p)[2] for p in veh.contact_points_m()]
    low = int(np.argmin(z))
    others = sorted(z)[1]
    s[2] = -0.5 * (z[low] + others)  # the lowest point below the ground, every other one above it
    return s, low, omega


def test_contact_wrench_matches_an_independent_computation(model, Pc, veh, rng):
    """One point below Z = 0: N = max(0, k d - c v_z), friction -mu N v_t / max(|v_t|, v_slip), the foot's
    velocity v + R (omega x r), the moment r x (R^T F): recomputed with scipy's rotation and compared with the
    acceleration the contact adds to rhs (force / m; torque / I, the body torque of both models)."""
    P_air = Pc.copy()
    P_air[dyn.P_GROUND] = dyn.GROUND_NONE
    k, c, mu, vs = veh.gear_stiffness_npm, veh.gear_damping_nspm, veh.gear_friction_coeff, veh.gear_slip_mps
    inertia = np.array([veh.ixx_kgm2, veh.iyy_kgm2, veh.izz_kgm2])
    U = idle_inputs(0.0)[0]
    pushed = 0
    for _ in range(40):
        s, low, omega = _state_with_one_foot_down(model, rng, veh)
        if model == PAPER:
            R = Rotation.from_euler("ZYX", s[5:2:-1]).as_matrix()
        else:
            R = Rotation.from_quat([s[7], s[8], s[9], s[6]]).as_matrix()
        r = veh.contact_points_m()[low]
        depth = -(s[2] + (R @ r)[2])
        u = s[iv(model)] + R @ np.cross(omega, r)
        n = max(0.0, k * depth - c * u[2])
        slip = math.hypot(u[0], u[1])
        F = np.array([-mu * n * u[0] / max(slip, vs), -mu * n * u[1] / max(slip, vs), n])
        tau = np.cross(r, R.T @ F)
        da, db = np.empty(s.size), np.empty(s.size)
        dyn.rhs(model, s, U, Pc, da)
        dyn.rhs(model, s, U, P_air, db)
        ir = slice(9, 12) if model == PAPER else slice(10, 13)
        # ~1e3 N of spring force against 1e-16 relative round-off in both paths
        assert_allclose((da - db)[iv(model)], F / veh.mass_kg, rtol=1e-12, atol=1e-12)  # 1e3 N vs eps
        assert_allclose((da - db)[ir], tau / inertia, rtol=1e-12, atol=1e-12)  # (as above)
        pushed += n > 0
    assert pushed >= 10  # the cases did push (and some did not: a point leaving faster than it springs back)


def test_contact_is_in_the_acceleration_not_in_the_disturbance(model, Pc, veh):
    """At rest on its feet: T_ACC (the accelerometer's input) is zero, so the IMU reads the ground's reaction,
    +g up (FRD z = -g); T_FDIST / T_TDIST, the disturbance truth, stay zero."""
    S = dyn.initial_state(model, (0.0, 0.0, veh.rest_z_m()), 1.2)[None, :].copy()
    U = idle_inputs(0.0)
    T = np.zeros((1, dyn.NT))
    dyn.observe(model, S, Pc, U, T)
    assert_allclose(T[0, dyn.T_ACC:dyn.T_ACC + 3], 0.0, atol=1e-12)  # k d = m g / 4 to round-off (~1e-15 g)
    assert np.all(T[0, dyn.T_FDIST:dyn.T_TDIST + 3] == 0.0)
    accel, _, _ = sensors.imu(T[0], veh.gravity_mps2)
    assert_allclose(accel, (0.0, 0.0, -veh.gravity_mps2), atol=1e-12)  # 4 k d = m g to roundings of 49 N / m


# ---------------------------------------------------------------- free flight: nothing changes

@pytest.mark.parametrize("z_lo,z_hi,max_tilt", [(0.51, 5.0, 1.0), (0.2, 0.3, 0.05)],
                         ids=["above-reach", "near-ground"])
def test_free_flight_step_is_the_paper_grounds_bit_for_bit(model, veh, rng, z_lo, z_hi, max_tilt):
    """Above the reach (the kernel's early exit) and between the gear height and the reach with every point above
    the ground (the loop finds nothing): the contact wrench is exactly zero and step() / observe() give the paper
    ground's numbers bit for bit."""
    P_contact, P_paper = veh.to_array(), veh.to_array()
    P_paper[dyn.P_GROUND] = dyn.GROUND_PAPER
    hover = veh.hover_radps()
    for _ in range(20):
        s = dyn.initial_state(model, (*rng.uniform(-5, 5, 2), rng.uniform(z_lo, z_hi)), 0.0, hover)
        set_euler(model, s, *rng.uniform(-max_tilt, max_tilt, 2), rng.uniform(-3, 3))
        if model == PAPER:
            s[9:12] = rng.uniform(-0.1, 0.1, 3)
        else:
            s[10:13] = rng.uniform(-0.1, 0.1, 3)
        s[iv(model)] = (*rng.uniform(-1, 1, 2), rng.uniform(0.0, 1.0))  # rising: stays clear for the step
        trig = dyn._trig(s) if model == PAPER else (0.0,) * 6
        wrench = dyn._contact(model, s, P_contact, dyn._rot(model, s, trig), trig)
        assert wrench == (0.0, 0.0, 0.0, 0.0, 0.0, 0.0, False)
        U = idle_inputs(hover * 1.01)
        a, b = s[None, :].copy(), s[None, :].copy()
        dyn.step(model, a, P_contact, U, DT, NSUB)
        dyn.step(model, b, P_paper, U, DT, NSUB)
        assert np.array_equal(a, b)
        Ta, Tb = np.zeros((1, dyn.NT)), np.zeros((1, dyn.NT))
        dyn.observe(model, a, P_contact, U, Ta)
        dyn.observe(model, b, P_paper, U, Tb)
        assert np.array_equal(Ta, Tb)


# ---------------------------------------------------------------- numerics

def test_rk4_at_1_ms_is_well_inside_its_stability_region(model, Pc, veh):
    """Eigenvalues lambda of the rhs Jacobian at rest on the feet (vertical, rocking, friction and yaw modes of the
    contact; rotor lag), times h = 1 ms: RK4's amplification |1 + z + z^2/2 + z^3/6 + z^4/24| <= 1 on every mode,
    and |lambda h| below half RK4's real-axis limit 2.785 (docs/ground.md: 1.35 the largest, the friction's
    coupled slip and rock mode), so a foot may carry twice its share of the weight before a slow slip chatters."""
    h = DT / NSUB
    s0 = dyn.initial_state(model, (0.0, 0.0, veh.rest_z_m()), 0.5)
    U = idle_inputs(0.0)[0]
    n = s0.size
    J = np.zeros((n, n))
    eps = 1e-7  # central differences: truncation ~eps^2, round-off ~1e-16 k / eps, both far below the figures
    for i in range(n):
        sp, sm = s0.copy(), s0.copy()
        sp[i] += eps
        sm[i] -= eps
        dp, dm = np.empty(n), np.empty(n)
        dyn.rhs(model, sp, U, Pc, dp)
        dyn.rhs(model, sm, U, Pc, dm)
        J[:, i] = (dp - dm) / (2 * eps)
    z = np.linalg.eigvals(J) * h
    amp = np.abs(1 + z + z ** 2 / 2 + z ** 3 / 6 + z ** 4 / 24)
    assert amp.max() <= 1.0 + 1e-9  # the zero modes (position, heading) have |R| = 1
    assert np.abs(z).max() < 2.785 / 2
    assert np.abs(z).max() > 0.1  # the contact's modes are in the Jacobian (the rotor lag alone is 0.1)


# ---------------------------------------------------------------- the simulator's start

def test_sitl_vehicle_starts_at_rest_on_its_gear(veh):
    """`l1quad sitl` (position [0, 0, 0], rotors stopped) on the vehicle file: the CG starts at the gear height less
    the static deflection m g / (4 k) and stays there, not launched; a start above the gear height is untouched,
    and the paper's ground keeps Z = 0."""
    for model in dyn.MODELS:
        cfg = build(SimConfig, sitl_config(model, (47.4, 8.5, 488.0))["sim"])
        sim = Simulation(cfg, veh)
        z0 = veh.gear_height_m - veh.mass_kg * veh.gravity_mps2 / (4 * veh.gear_stiffness_npm)
        assert_allclose(sim.truth()[dyn.T_POS + 2], z0, rtol=1e-15)  # the same formula: one rounding
        for _ in range(1000):
            sim.advance()
        assert_allclose(sim.truth()[dyn.T_POS:dyn.T_POS + 3], (0.0, 0.0, z0), atol=1e-15)  # at equilibrium: ulps
        assert_allclose(sim.truth()[dyn.T_VEL:dyn.T_VEL + 3], 0.0, atol=V_ROUNDOFF)
        air = build(SimConfig, {"model": model, "initial": {"pos_m": [0.0, 0.0, 2.0]}})
        assert Simulation(air, veh).truth()[dyn.T_POS + 2] == 2.0
        paper = Simulation(cfg, build(VehicleConfig, {"ground": "paper"}))
        assert paper.truth()[dyn.T_POS + 2] == 0.0
