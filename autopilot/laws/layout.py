"""The law's arrays, declared once (`l1quad.config.Layout`): the gains G, the state C, the diagnostics D.

Every index the kernels use is a module constant taken from these layouts by field name (plain ints: numba folds
them); `autopilot.laws.params.gain_vector` packs G with `GAINS.pack`; the control sample of `l1quad.telemetry`
(CONTROL_SAMPLE) carries D's fields in D's order (tests/test_layout.py ties the two); docs/law-arrays.md is
`python -m autopilot.laws.layout` (`tables`). Frames are the paper's Z-up ones (world NWU, body FLU).
"""
from __future__ import annotations

from l1quad.config import Field, Layout, block

# ---- the gains G (read-only for the kernels)
LOOP_GAINS = Layout("loop gains", (
    Field("s_l", 1, "1/s", "linear surface slope (STC)"),
    Field("alpha", 1, "", "NFT surface: weight of |e|^lambda"),
    Field("beta", 1, "", "NFT surface: weight of |de|^mu"),
    Field("lam", 1, "", "NFT exponent lambda"),
    Field("mu", 1, "", "NFT exponent mu"),
    Field("k1", 1, "", "super-twisting proportional gain"),
    Field("k2", 1, "", "super-twisting integral gain"),
    Field("a_s", 1, "1/s", "L1 predictor pole: A_s = -a_s I"),
    Field("omega_c", 1, "rad/s", "L1 filter bandwidth (each stage)"),
), "one loop's sliding, super-twisting and L1 gains (`autopilot.laws.params.LoopGains`)")
VEHICLE_GAINS = Layout("nominal vehicle", (
    Field("mass_kg", 1, "kg"), Field("arm_m", 1, "m"),
    Field("ixx_kgm2", 1, "kg m^2"), Field("iyy_kgm2", 1, "kg m^2"), Field("izz_kgm2", 1, "kg m^2"),
    Field("jr_kgm2", 1, "kg m^2", "rotor inertia (gyroscopic term)"),
    Field("lift_coeff", 1, "N s^2", "b: f = b Omega^2"), Field("drag_coeff", 1, "N m s^2", "d: tau = d Omega^2"),
    Field("gravity_mps2", 1, "m/s^2"), Field("omega_max_radps", 1, "rad/s", "rotor speed at a command of 1"),
    Field("rotor_tc_s", 1, "s", "rotor-speed lag T_c (the robust profile's model)"),
), "what the law believes the vehicle is (`autopilot.laws.params.NominalVehicle`)")
LAW_GAINS = Layout("law", (
    Field("terminal_surface", 1, "", "1: the NFT surface (NFTSTC), 0: the linear one (STC)"),
    Field("l1_adaptive", 1, "", "1: u_L1 adds to the super-twisting command"),
), "the law's make-up (`autopilot.laws.catalog.Law`)")
ROBUST_GAINS = Layout("robust profile", (
    Field("rate_tau_s", 1, "s", "time constant of the filtered attitude-command rate (0: raw difference)"),
    Field("l1_input_translation", 1, "", "translation L1 predictor input (L1_INPUT_*)"),
    Field("l1_input_rotation", 1, "", "rotation L1 predictor input (L1_INPUT_*)"),
    Field("l1_blend_radps", 1, "rad/s", "blend bandwidth of the actuator-model input (0: none)"),
    Field("l1_filter_order", 1, "", "stages of the translation L1 filter (1 or 2)"),
    Field("delay_compensation", 1, "", "state prediction to the time the command acts (SMITH_*)"),
    Field("delay_periods", 1, "periods", "compensated loop delay; < 0: the input C delay_in"),
    Field("l1_lead_s", 1, "s", "lead of the two-stage translation filter (0: none)"),
    Field("lead_noise_mps", 1, "m/s", "velocity noise at which the lead has faded out"),
), "the robust profile's elements, all off in the paper profile (`autopilot.laws.params.RobustParams`)")
GAINS = Layout("G", (
    block("translation", LOOP_GAINS), block("rotation", LOOP_GAINS), block("vehicle", VEHICLE_GAINS),
    Field("ts_s", 1, "s", "control period T_s"),
    Field("ff_mode", 1, "", "attitude-command feed-forward: 0 none, 1 rate, 2 rate and acceleration"),
    Field("uz_min_frac", 1, "", "floor of U_Z as a fraction of m g"),
    block("law", LAW_GAINS), block("robust", ROBUST_GAINS),
), "gains and nominal vehicle, shape (NG,)")
NG = GAINS.size

# offsets within a loop block, and the blocks: G[G_TRANSLATION + G_K1], G[G_ROT + G_K1]
G_SL, G_ALPHA, G_BETA, G_LAM, G_MU, G_K1, G_K2, G_AS, G_WC = LOOP_GAINS.offsets(
    "s_l", "alpha", "beta", "lam", "mu", "k1", "k2", "a_s", "omega_c")
G_TRANSLATION, G_ROT, G_VEHICLE, G_ROBUST = GAINS.offsets("translation", "rotation", "vehicle", "robust")
G_M, G_L, G_IXX, G_IYY, G_IZZ, G_JR, G_B, G_D, G_G, G_OMAX, G_TC = (G_VEHICLE + o for o in VEHICLE_GAINS.offsets(
    "mass_kg", "arm_m", "ixx_kgm2", "iyy_kgm2", "izz_kgm2", "jr_kgm2", "lift_coeff", "drag_coeff", "gravity_mps2",
    "omega_max_radps", "rotor_tc_s"))
G_TS, G_FF, G_UZMIN, G_SURFACE, G_L1 = GAINS.offsets(
    "ts_s", "ff_mode", "uz_min_frac", "law.terminal_surface", "law.l1_adaptive")
(G_RATE_TAU, G_L1IN_P, G_L1IN_E, G_BLEND_WB, G_L1ORD_P, G_SMITH, G_DELAY, G_LEAD_P, G_LEAD_NOISE) = (
    G_ROBUST + o for o in ROBUST_GAINS.offsets(
        "rate_tau_s", "l1_input_translation", "l1_input_rotation", "l1_blend_radps", "l1_filter_order",
        "delay_compensation", "delay_periods", "l1_lead_s", "lead_noise_mps"))

SURFACE_LINEAR, SURFACE_NFT = 0, 1  # G_SURFACE
L1_INPUT_COMMAND, L1_INPUT_DELAYED, L1_INPUT_ACTUATOR = 0, 1, 2  # G_L1IN_P, G_L1IN_E
SMITH_OFF, SMITH_INTEGRATOR, SMITH_ACTUATOR = 0, 1, 2  # G_SMITH

# ---- the state C (the law's whole memory, and one input)
NBUF = 32  # periods of achieved-input history: compensates loop delays up to NBUF - 1 periods
BUFFER_ENTRY = Layout("buffer entry", (
    Field("u_p", 3, "m/s^2", "translation pseudo-input"),
    Field("thrust_acc", 1, "m/s^2", "thrust acceleration U1/m of the clipped rotor forces"),
    Field("u_eta", 3, "rad/s^2", "rotation pseudo-input less what the clipping of the rotor forces took"),
), "one period's achieved inputs")
B_UP, B_T, B_UE = BUFFER_ENTRY.offsets("u_p", "thrust_acc", "u_eta")
BUF_W = BUFFER_ENTRY.size
NOISE = Layout("velocity noise", (
    Field("vel_last", 3, "m/s", "the last measured velocity"),
    Field("vel_before", 3, "m/s", "the one before"),
    Field("variance", 1, "(m/s)^2", "the noise estimate, per axis and sample"),
), "`autopilot.laws.noiseest` state")
NOISE_STATE = NOISE.size
STATE = Layout("C", (
    Field("xhat_p", 6, "m, m/s", "translation L1 state predictor (position, velocity)"),
    Field("xhat_eta", 6, "rad, rad/s", "rotation L1 state predictor (angles, rates)"),
    Field("nu_p", 3, "m/s^2", "translation super-twisting integrals"),
    Field("nu_eta", 3, "rad/s^2", "rotation super-twisting integrals"),
    Field("lpf_p", 3, "m/s^2", "translation L1 filter (its first stage)"),
    Field("lpf_eta", 3, "rad/s^2", "rotation L1 filter"),
    Field("eta_cmd", 3, "rad", "the previous attitude command"),
    Field("eta_cmd_rate", 3, "rad/s", "the previous attitude-command rate"),
    Field("started", 1, "", "1 after the first step (which seeds the predictors from the measurement)"),
    Field("rotor_cmd", 4, "rad/s", "the previous rotor commands (gyroscopic term)"),
    Field("robust_started", 1, "", "1 while the robust profile's memory below runs"),
    Field("delay_in", 1, "periods", "input: the measured loop delay, written by the caller before each step"),
    Field("lag", 4, "m/s^2, rad/s^2", "rotor-lag model: thrust acceleration, u_eta"),
    Field("buffer_index", 1, "", "the ring buffer's next entry"),
    Field("lpf2_p", 3, "m/s^2", "second stage of the translation L1 filter"),
    Field("blend", 3, "m/s^2", "low-passed command less the actuator model's acceleration"),
    block("velocity_noise", NOISE),
    Field("inputs", NBUF * BUF_W, "", f"ring buffer of the last {NBUF} periods' achieved inputs ({BUFFER_ENTRY.name})"),
), "the law's state, shape (n, NC)")
NC = STATE.size
(C_XHAT_P, C_XHAT_E, C_NU_P, C_NU_E, C_LPF_P, C_LPF_E, C_ETAD, C_ETADD, C_INIT, C_WPREV, C_RINIT, C_DELAY, C_LAG,
 C_BIDX, C_LPF2_P, C_BLEND, C_VNOISE, C_BUF) = STATE.offsets(
    "xhat_p", "xhat_eta", "nu_p", "nu_eta", "lpf_p", "lpf_eta", "eta_cmd", "eta_cmd_rate", "started", "rotor_cmd",
    "robust_started", "delay_in", "lag", "buffer_index", "lpf2_p", "blend", "velocity_noise", "inputs")

# ---- the diagnostics D (outputs; the control sample's middle, `l1quad.telemetry.CONTROL_SAMPLE`)
DIAGNOSTICS = Layout("D", (
    Field("err_pos_m", 3, "m", "position error (of the predicted state with delay compensation)"),
    Field("err_vel_mps", 3, "m/s", "velocity error"),
    Field("sigma_p", 3, "", "translation sliding variables (STC: m/s, NFTSTC: m)"),
    Field("sigma_eta", 3, "", "rotation sliding variables (STC: rad/s, NFTSTC: rad)"),
    Field("ueq_p", 3, "m/s^2", "translation equivalent control"),
    Field("ust_p", 3, "m/s^2", "translation super-twisting control"),
    Field("ul1_p", 3, "m/s^2", "translation L1 control"),
    Field("ueq_eta", 3, "rad/s^2", "rotation equivalent control"),
    Field("ust_eta", 3, "rad/s^2", "rotation super-twisting control"),
    Field("ul1_eta", 3, "rad/s^2", "rotation L1 control"),
    Field("dhat_p", 3, "m/s^2", "translation L1 matched disturbance estimate"),
    Field("dhat_eta", 3, "rad/s^2", "rotation L1 matched disturbance estimate"),
    Field("wrench", 4, "N, N m", "U1 total thrust, U2..U4 body torques"),
    Field("eta_cmd_rad", 3, "rad", "attitude command"),
    Field("eta_cmd_rate_radps", 3, "rad/s", "attitude-command rate"),
    Field("err_eta_rad", 3, "rad", "attitude error"),
    Field("rotor_force_n", 4, "N", "rotor forces after the mixing"),
    Field("saturated_rotors", 1, "count", "rotors whose demanded force was out of range"),
), "the law's diagnostics, shape (n, ND)")
ND = DIAGNOSTICS.size
(D_EP, D_EV, D_SIGP, D_SIGE, D_UEQP, D_USTP, D_UL1P, D_UEQE, D_USTE, D_UL1E, D_DHP, D_DHE, D_UWRENCH, D_ETAD,
 D_ETADOT, D_EE, D_F, D_SAT) = DIAGNOSTICS.offsets(
    "err_pos_m", "err_vel_mps", "sigma_p", "sigma_eta", "ueq_p", "ust_p", "ul1_p", "ueq_eta", "ust_eta", "ul1_eta",
    "dhat_p", "dhat_eta", "wrench", "eta_cmd_rad", "eta_cmd_rate_radps", "err_eta_rad", "rotor_force_n",
    "saturated_rotors")

ARRAYS = (GAINS, LOOP_GAINS, VEHICLE_GAINS, LAW_GAINS, ROBUST_GAINS, STATE, BUFFER_ENTRY, NOISE, DIAGNOSTICS)


def tables() -> str:
    """docs/law-arrays.md: every layout of the law as a table."""
    out = ["# The control law's arrays", "",
           "Generated from `autopilot/laws/layout.py` by `python -m autopilot.laws.layout > docs/law-arrays.md`; "
           "the measurement Y (n, 12: position m, velocity m/s, Euler angles rad, their rates rad/s), the "
           "reference R (n, 10: p_d m, v_d m/s, a_d m/s^2, psi_d rad) and the rotor commands W (n, 4, rad/s) are "
           "fixed by the paper's equations (docs/equations.md)."]
    for lay in ARRAYS:
        out += ["", f"## {lay.name} ({lay.size} floats): {lay.doc}", "", lay.table()]
    return "\n".join(out) + "\n"


if __name__ == "__main__":
    print(tables(), end="")
