"""Delay margins of the four laws from a linearized discrete-time model of the closed loop (no I/O).

The model is the law as `autopilot.control.step` implements it, the paper plant with its rotor lag, and a link
delay of D_up control periods on the measurement and D_down on the command, linearized about hover (and so about
the circle, whose 1.3 deg tilt and 1 m/s speed change none of the terms below to first order). About hover the
feedback linearization decouples the vehicle into three single-input channels, each a discrete state-space
system at the control period T_s with the plant discretized exactly (zero-order hold):

* `lateral`: X -> theta_d = u_X / g -> the pitch loop -> U3 (Y -> phi_d = -u_Y / g -> roll is the same channel);
* `vertical`: Z -> U1;
* `yaw`: psi -> U4 (psi_d = 0).

Each control input is a pseudo-acceleration (u_p in m/s^2, u_eta in rad/s^2), which the rotors deliver through
their first-order lag T_c (linearized: the wrench follows its command with the same lag).

Sliding-mode terms. |sigma|^(1/2) sgn(sigma), the sgn(sigma) of the super-twisting integral, and the NFT terms
|e|^lambda sgn e, |de|^mu sgn de, |de|^(2-mu) sgn de are not differentiable at 0, so they have no tangent model
about the equilibrium. Each is replaced by its describing function at an operating amplitude A (the sinusoidal-input
gain of |x|^p sgn x, N = c_p A^(p-1), `describing_gain`): `equivalent_sliding` builds the equivalent linear gains
of a loop from the amplitudes of e, de and sigma measured in a flight (`operating_amplitudes`). Every exponent
below 1 gives a gain that *falls* as the amplitude grows, so a loop that the equivalent gains destabilise settles
into a bounded oscillation at a larger amplitude (a limit cycle, where the falling gain restores the margin)
instead of diverging: the delay margin of STC and NFTSTC is not a stability boundary but an amplitude that grows
with the delay. The L1 part (state predictor, piecewise-constant adaptation, low-pass filter) and the feedback
linearization are linear and have no such amplitude dependence: when the delay destabilises them, the
oscillation grows until the rotors saturate. `large_amplitude` gives the limit A -> infinity (every sliding gain
of exponent < 1 at zero), which decides between the two outcomes.

Conventions: every "delay" is in control periods; `total delay` = D_up + D_down (a command acts D_up + D_down
periods after the state it answers, on top of the hold of plain lockstep, which the model has as D = 0).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np
from scipy.linalg import expm
from scipy.special import gamma

CHANNELS = ("lateral", "vertical", "yaw")


# ------------------------------------------------------------------------------------------ describing functions

def df_coefficient(p: float) -> float:
    """c_p of the describing function of |x|^p sgn(x): its first harmonic for x = A sin(wt) is c_p A^p sin(wt).
    c_p = (4 / pi) int_0^(pi/2) sin^(p+1) = (2 / sqrt(pi)) Gamma(p/2 + 1) / Gamma(p/2 + 3/2); c_1 = 1, c_0 = 4/pi."""
    return 2.0 / math.sqrt(math.pi) * gamma(0.5 * p + 1.0) / gamma(0.5 * p + 1.5)


def describing_gain(p: float, amplitude: float) -> float:
    """Equivalent gain c_p A^(p-1) of |x|^p sgn(x) at amplitude A > 0 (0 for p < 1 as A -> inf)."""
    if amplitude == math.inf:
        return 0.0 if p < 1.0 else (1.0 if p == 1.0 else math.inf)
    return df_coefficient(p) * amplitude ** (p - 1.0)


@dataclass(frozen=True)
class SlidingLinear:
    """Linear surrogate of one loop's sliding terms: sigma = g_e e + g_ed de, u_eq = -h_e e - h_ed de + acc_d,
    u_st = -k_sigma sigma + nu, nu+ = nu - k_nu T_s sigma."""
    g_e: float
    g_ed: float
    h_e: float
    h_ed: float
    k_sigma: float
    k_nu: float


@dataclass(frozen=True)
class Amplitudes:
    """Operating amplitudes of one loop (sinusoid-equivalent: sqrt(2) x RMS): e, de, sigma."""
    e: float
    ed: float
    sigma: float


LARGE = Amplitudes(math.inf, math.inf, math.inf)


def operating_amplitudes(e, ed, sigma) -> Amplitudes:
    """Amplitudes (sqrt(2) RMS) of the error, its rate and the sliding variable of one loop from flight samples
    (arrays of any shape; all axes of the loop pooled)."""
    rms = [float(np.sqrt(np.mean(np.square(np.asarray(x, dtype=float))))) for x in (e, ed, sigma)]
    return Amplitudes(*(math.sqrt(2.0) * r for r in rms))


def equivalent_sliding(loop, nft: bool, amp: Amplitudes) -> SlidingLinear:
    """Describing-function gains of one loop (`autopilot.params.LoopGains`) at the amplitudes `amp`.

    STC: the surface and u_eq are linear (g_e = s_l, g_ed = 1, h_ed = s_l). NFTSTC: g_e = 1 + alpha N_lambda(A_e),
    g_ed = beta N_mu(A_de), h_ed = (1 + alpha lambda A_e^(lambda-1) c) N_(2-mu)(A_de) / (beta mu) with c the mean
    of |sin|^(lambda-1). Both: k_sigma = k1 N_1/2(A_sigma), k_nu = k2 N_0(A_sigma)."""
    if nft:
        mean_pow = 0.0 if amp.e == 0.0 else (
            (amp.e ** (loop.lam - 1.0) if amp.e < math.inf else math.inf)
            * gamma(0.5 * loop.lam) / (math.sqrt(math.pi) * gamma(0.5 * loop.lam + 0.5)))
        grow = 1.0 + loop.alpha * loop.lam * mean_pow
        n_ed = describing_gain(2.0 - loop.mu, amp.ed)
        h_ed = 0.0 if n_ed == 0.0 else grow * n_ed / (loop.beta * loop.mu)
        sl = SlidingLinear(1.0 + loop.alpha * describing_gain(loop.lam, amp.e), loop.beta * describing_gain(loop.mu, amp.ed),
                           0.0, h_ed, 0.0, 0.0)
    else:
        sl = SlidingLinear(loop.s_l, 1.0, 0.0, loop.s_l, 0.0, 0.0)
    return replace(sl, k_sigma=loop.k1 * describing_gain(0.5, amp.sigma), k_nu=loop.k2 * describing_gain(0.0, amp.sigma))


def tangent_sliding(loop, nft: bool, e0: float, ed0: float) -> SlidingLinear:
    """Tangent (Jacobian) gains of `autopilot.control.sliding_axis` at a point e0, ed0 != 0 where it is smooth
    (the super-twisting sgn has zero slope there): the oracle for the surrogate's structure."""
    if nft:
        al, be, la, mu = loop.alpha, loop.beta, loop.lam, loop.mu
        ae, aed = abs(e0), abs(ed0)
        g_e = 1.0 + al * la * ae ** (la - 1.0)
        g_ed = be * mu * aed ** (mu - 1.0)
        grow = 1.0 + al * la * ae ** (la - 1.0)
        h_ed = grow * (2.0 - mu) * aed ** (1.0 - mu) / (be * mu)
        h_e = al * la * (la - 1.0) * ae ** (la - 2.0) * math.copysign(1.0, e0) * math.copysign(aed ** (2.0 - mu), ed0) / (be * mu)
        sigma0 = e0 + al * math.copysign(ae ** la, e0) + be * math.copysign(aed ** mu, ed0)
    else:
        g_e, g_ed, h_e, h_ed = loop.s_l, 1.0, 0.0, loop.s_l
        sigma0 = loop.s_l * e0 + ed0
    return SlidingLinear(g_e, g_ed, h_e, h_ed, 0.5 * loop.k1 * abs(sigma0) ** -0.5, 0.0)


# ------------------------------------------------------------------------------------------------ the model

@dataclass(frozen=True)
class LoopModel:
    """One loop axis of the controller as linear gains: the sliding surrogate, the L1 predictor pole a_s and
    filter bandwidth omega_c, and whether L1 acts (`l1`)."""
    sliding: SlidingLinear
    a_s: float
    omega_c: float
    l1: bool
    order: int = 1


def loop_model(loop, nft: bool, l1: bool, amp: Amplitudes) -> LoopModel:
    """A `LoopModel` of `autopilot.params.LoopGains` at the operating amplitudes `amp`."""
    return LoopModel(equivalent_sliding(loop, nft, amp), loop.a_s, loop.omega_c, l1)


def _l1_constants(lm: LoopModel, ts: float):
    a = lm.a_s
    ea = math.exp(-a * ts)
    return a, ea, a * ea / (1.0 - ea), (1.0 - ea) / a, math.exp(-lm.omega_c * ts)


class _Vec:
    """A state vector addressed by name (the model's steps read and write it like the kernel its arrays)."""

    def __init__(self, names, values):
        self.ix = {n: i for i, n in enumerate(names)}
        self.v = values

    def __getitem__(self, name):
        return self.v[self.ix[name]]

    def __setitem__(self, name, value):
        self.v[self.ix[name]] = value


def _smc(lm: LoopModel, ts: float, s: _Vec, o: _Vec, pre: str, e, ed, acc_d):
    """u_eq + u_st of one loop axis (`control.sliding_axis`, linearly), nu updated."""
    sl = lm.sliding
    sigma = sl.g_e * e + sl.g_ed * ed
    o[pre + "nu"] = s[pre + "nu"] - sl.k_nu * ts * sigma
    return -sl.h_e * e - sl.h_ed * ed + acc_d - sl.k_sigma * sigma + s[pre + "nu"]


def _l1(lm: LoopModel, ts: float, s: _Vec, o: _Vec, pre: str, pos, vel):
    """The piecewise-constant adaptation (`control._l1_loop`): (d_hat_m, d_hat_um, u_L1), filter updated."""
    _, _, kgain, _, el = _l1_constants(lm, ts)
    dm = -kgain * (s[pre + "xv"] - vel)
    dum = -kgain * (s[pre + "xp"] - pos)
    lpf = el * s[pre + "lpf"] + (1.0 - el) * dm
    o[pre + "lpf"] = lpf
    if lm.order == 2:
        lpf = el * s[pre + "lpf2"] + (1.0 - el) * lpf
        o[pre + "lpf2"] = lpf
    return dm, dum, (-lpf if lm.l1 else 0.0)


def _dist(lm: LoopModel | None, s: _Vec, pre: str) -> float:
    """The filtered L1 disturbance estimate of a loop (computed, if not applied, by the laws without L1 too)."""
    if lm is None:
        return 0.0
    return s[pre + ("lpf2" if lm.order == 2 else "lpf")]


def _l1_advance(lm: LoopModel, ts: float, s: _Vec, o: _Vec, pre: str, pos, vel, u_in, dm, dum):
    """The state predictor over T_s with input u_in (`control._l1_predict`)."""
    a, ea, _, phi, _ = _l1_constants(lm, ts)
    o[pre + "xp"] = ea * s[pre + "xp"] + phi * (vel + dum + a * pos)
    o[pre + "xv"] = ea * s[pre + "xv"] + phi * (u_in + dm + a * vel)


def lag_period(a0, u, ts: float, tc: float):
    """A first-order lag a' = (u - a) / tc over one period with u held, from a0: (a at the end, the mean of a over
    the period (what the rate gains), the weighted mean 2/T^2 int (T - t) a dt (what the angle gains))."""
    el = math.exp(-ts / tc)
    mean_v = tc / ts * (1.0 - el)
    mean_p = 2.0 * (tc * ts - tc * tc * (1.0 - el)) / (ts * ts)
    return u + (a0 - u) * el, u + (a0 - u) * mean_v, u + (a0 - u) * mean_p


_LOOP_STATES = ("xp", "xv", "nu", "lpf")


@dataclass(frozen=True)
class ChannelModel:
    """One decoupled channel (`CHANNELS`): the translation loop (lateral, vertical), the rotation loop (lateral,
    yaw), the attitude-command feed-forward mode ff (0, 1, 2 as `G_FF`), the plant's rotor lag tc_s, gravity, T_s,
    and the robust profile's elements (`autopilot.control`): rate_tau_s, the time constant of the filtered
    attitude-command rate (0: the raw backward difference); l1_input, what the L1 predictors are fed with
    (`control.L1_INPUT_*`: 0 this period's command as in the paper, 1 the command that acted on the measured
    state, comp_delay periods ago, 2 that command through the rotor lag tc_model_s and, for the translation loop,
    the acceleration of the measured attitude); smith, the sliding terms on the state predicted comp_delay periods
    ahead with the buffered commands (double integrators for l1_input 0 and 1, the rotor lag and attitude for 2)."""
    channel: str
    translation: LoopModel | None
    rotation: LoopModel | None
    ff: int = 1
    rate_tau_s: float = 0.0
    l1_input: int = 0
    l1_input_t: int | None = None
    smith: bool = False
    cmd_wn: float = 0.0
    blend_wb: float = 0.0
    comp_delay: int = 0
    tc_model_s: float = 0.01
    tc_s: float = 0.01
    g: float = 9.81
    ts_s: float = 0.01

    # -- plant
    def plant(self):
        """(names, Ad, Bd, measured) of the plant discretized with a zero-order hold over T_s: the states (position
        or angle, its rate, ..., the lagged actual acceleration 'acc'), input the commanded pseudo-acceleration,
        `measured` the names of [p, v, angle, rate] read by the controller (None where the channel has none)."""
        tc = self.tc_s
        if self.channel == "lateral":
            names = ("x", "v", "th", "q", "acc")
            A = np.zeros((5, 5))
            A[0, 1], A[1, 2], A[2, 3], A[3, 4], A[4, 4] = 1.0, self.g, 1.0, 1.0, -1.0 / tc
            B = np.array([0.0, 0.0, 0.0, 0.0, 1.0 / tc])
            measured = ("x", "v", "th", "q")
        else:
            names = ("p", "v", "acc") if self.channel == "vertical" else ("th", "q", "acc")
            A = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [0.0, 0.0, -1.0 / tc]])
            B = np.array([0.0, 0.0, 1.0 / tc])
            measured = ("p", "v", None, None) if self.channel == "vertical" else (None, None, "th", "q")
        n = len(names)
        M = np.zeros((n + 1, n + 1))
        M[:n, :n], M[:n, n] = A, B
        E = expm(M * self.ts_s)
        return names, E[:n, :n], E[:n, n], measured

    @property
    def _buffered(self) -> bool:
        return self.l1_input > 0 or bool(self.l1_input_t) or self.smith

    @property
    def _t_input(self) -> int:
        return self.l1_input if self.l1_input_t is None else self.l1_input_t

    def controller_states(self):
        out = []
        if self.translation is not None:
            out += ["t" + s for s in _LOOP_STATES] + (["tlpf2"] if self.translation.order == 2 else [])
        if self.rotation is not None:
            out += ["r" + s for s in _LOOP_STATES] + ["etad", "etadd"] + (
                ["rlpf2"] if self.rotation.order == 2 else [])
            if self.cmd_wn > 0.0:
                out += ["cfp", "cfv"]
        if self.blend_wb > 0.0:
            out += ["blend"]
        if self._buffered:
            out += ["lag"] + [f"b{i}" for i in range(self.comp_delay)]
            if self.channel == "lateral":
                out += [f"bt{i}" for i in range(self.comp_delay)]
        return tuple(out)

    def _predict(self, s: _Vec, y):
        """The measured state carried comp_delay periods ahead with the buffered commands (oldest first) and the
        filtered disturbance estimates (the kernel's `_carry`)."""
        ts, tc = self.ts_s, self.tc_model_s
        p, v, ang, rate = y
        a = s["lag"]
        dt_ = _dist(self.translation, s, "t")
        dr = _dist(self.rotation, s, "r")
        lagged = self.l1_input == 2
        att = self._t_input == 2
        for i in range(self.comp_delay - 1, -1, -1):
            if lagged:
                a, mv, mp = lag_period(a, s[f"b{i}"], ts, tc)
            else:
                mv = mp = s[f"b{i}"]
            if self.channel == "vertical":
                if not att:
                    mv = mp = s[f"b{i}"]
                p, v = p + v * ts + (mp + dt_) * 0.5 * ts * ts, v + (mv + dt_) * ts
                continue
            ang_new = ang + rate * ts + (mp + dr) * 0.5 * ts * ts
            rate = rate + (mv + dr) * ts
            if self.channel == "lateral":
                if att:
                    acc_v, acc_p = self.g * 0.5 * (ang + ang_new), self.g * (2.0 * ang + ang_new) / 3.0
                else:
                    acc_v = acc_p = s[f"bt{i}"]
                p = p + v * ts + (acc_p + dt_) * 0.5 * ts * ts
                v = v + (acc_v + dt_) * ts
            ang = ang_new
        return p, v, ang, rate

    def control(self, s: _Vec, o: _Vec, y) -> float:
        """The controller's step on the measurement y = (p, v, angle, rate): the command (pseudo-acceleration)."""
        ts = self.ts_s
        p, v, ang, rate = self._predict(s, y) if self.smith and self.comp_delay else y
        u = 0.0
        eta_d = 0.0
        tr, ro = self.translation, self.rotation
        if tr is not None:
            u = _smc(tr, ts, s, o, "t", p, v, 0.0)
            t_dm, t_dum, ul1 = _l1(tr, ts, s, o, "t", y[0], y[1])
            u += ul1
            eta_d = u / self.g
            u_t = u
        if ro is not None:
            if self.channel == "yaw":
                eta_d = 0.0
            if self.cmd_wn > 0.0 and self.channel == "lateral":
                fp, fv = self._cmd_filter(s["cfp"], s["cfv"], eta_d)
                o["cfp"], o["cfv"] = fp, fv
                eta_d = fp
                rate_d = fv if self.ff >= 1 else 0.0
            else:
                rate_d = (eta_d - s["etad"]) / ts if self.ff >= 1 else 0.0
            if self.rate_tau_s > 0.0:
                ef = math.exp(-ts / self.rate_tau_s)
                rate_d = ef * s["etadd"] + (1.0 - ef) * rate_d
            acc_d = (rate_d - s["etadd"]) / ts if self.ff >= 2 else 0.0
            o["etad"], o["etadd"] = eta_d, rate_d
            u = _smc(ro, ts, s, o, "r", ang - eta_d, rate - rate_d, acc_d)
            r_dm, r_dum, ul1 = _l1(ro, ts, s, o, "r", y[2], y[3])
            u += ul1
        # the predictors advance over the period the measurement starts, with the input that acted in it
        nd = self.comp_delay
        acting, acting_t = u, (u_t if tr is not None else 0.0)
        lag_mv = 0.0
        if self._buffered:
            if nd:
                acting = s[f"b{nd - 1}"]
                acting_t = s[f"bt{nd - 1}"] if self.channel == "lateral" else acting
            lag_end, lag_mv, _ = lag_period(s["lag"], acting, ts, self.tc_model_s)
            o["lag"] = lag_end
            for i in range(nd - 1, 0, -1):
                o[f"b{i}"] = s[f"b{i - 1}"]
                if self.channel == "lateral":
                    o[f"bt{i}"] = s[f"bt{i - 1}"]
            if nd:
                o["b0"] = u
                if self.channel == "lateral":
                    o["bt0"] = u_t
        if tr is not None:
            if self._t_input == 0:
                t_in = u_t
            elif self._t_input == 1:
                t_in = acting_t
            elif self.channel == "lateral":
                t_in = self.g * (y[2] + 0.5 * ts * y[3])
            else:
                t_in = lag_mv
            if self.blend_wb > 0.0 and self._t_input == 2:
                eb = math.exp(-self.blend_wb * ts)
                blend = eb * s["blend"] + (1.0 - eb) * (acting_t - t_in)
                o["blend"] = blend
                t_in = t_in + blend
            _l1_advance(tr, ts, s, o, "t", y[0], y[1], t_in, t_dm, t_dum)
        if ro is not None:
            r_in = (u, acting, lag_mv)[self.l1_input]
            _l1_advance(ro, ts, s, o, "r", y[2], y[3], r_in, r_dm, r_dum)
        return u

    def _cmd_filter(self, fp, fv, cmd):
        """The attitude-command filter over one period, command held: critically damped, natural frequency cmd_wn
        (`control._command_filter`)."""
        w = self.cmd_wn
        A = np.array([[0.0, 1.0, 0.0], [-w * w, -2.0 * w, w * w], [0.0, 0.0, 0.0]])
        E = expm(A * self.ts_s)
        return E[0, 0] * fp + E[0, 1] * fv + E[0, 2] * cmd, E[1, 0] * fp + E[1, 1] * fv + E[1, 2] * cmd

    # -- closed loop
    def closed_loop(self, d_up: int, d_down: int = 0):
        """(names, A, Bn, Cu, Du) of the closed loop with d_up periods of delay on the measurement and d_down on the
        command: z(k+1) = A z(k) + Bn n(k), u(k) = Cu z(k) + Du n(k), z = [plant, controller, measurement buffer,
        command buffer], n the noise on the measurement (p, v, angle, rate) and u the command the controller
        computes (pseudo-acceleration)."""
        pn, Ad, Bd, measured = self.plant()
        cn = self.controller_states()
        yb = tuple(f"y{j}_{i}" for j in range(d_up) for i in range(4))
        ub = tuple(f"u{j}" for j in range(d_down))
        names = tuple(pn) + cn + yb + ub
        n = len(names)
        npl = len(pn)

        def step(z, noise):
            s, o = _Vec(names, z), _Vec(names, z.copy())
            meas = [(s[m] if m is not None else 0.0) + noise[i] for i, m in enumerate(measured)]
            y = [s[f"y{d_up - 1}_{i}"] for i in range(4)] if d_up else meas
            u = self.control(s, o, y)
            applied = s[f"u{d_down - 1}"] if d_down else u
            o.v[:npl] = Ad @ z[:npl] + Bd * applied
            for j in range(d_up - 1, 0, -1):
                for i in range(4):
                    o[f"y{j}_{i}"] = s[f"y{j - 1}_{i}"]
            if d_up:
                for i in range(4):
                    o[f"y0_{i}"] = meas[i]
            for j in range(d_down - 1, 0, -1):
                o[f"u{j}"] = s[f"u{j - 1}"]
            if d_down:
                o["u0"] = u
            return o.v, u

        A, Bn, Cu, Du = np.empty((n, n)), np.empty((n, 4)), np.empty(n), np.empty(4)
        eye, zero4 = np.eye(n), np.zeros(4)
        for i in range(n):
            A[:, i], Cu[i] = step(eye[i].copy(), zero4)
        for i in range(4):
            Bn[:, i], Du[i] = step(np.zeros(n), np.eye(4)[i])
        return names, A, Bn, Cu, Du

    def open_loop(self):
        """(A, B, C, D) of the loop broken at the plant input: input the applied command, output the command the
        controller computes (no delay). The loop closes with u_applied = z^-D u_computed."""
        pn, Ad, Bd, measured = self.plant()
        cn = self.controller_states()
        names = tuple(pn) + cn
        n, npl = len(names), len(pn)

        def step(z, ua):
            s, o = _Vec(names, z), _Vec(names, z.copy())
            u = self.control(s, o, [s[m] if m is not None else 0.0 for m in measured])
            o.v[:npl] = Ad @ z[:npl] + Bd * ua
            return o.v, u

        A = np.empty((n, n))
        C = np.empty(n)
        eye = np.eye(n)
        for i in range(n):
            A[:, i], C[i] = step(eye[i].copy(), 0.0)
        B, D = step(np.zeros(n), 1.0)
        return A, B[:, None], C[None, :], np.array([[D]])


def spectral_radius(model: ChannelModel, total_delay: int) -> float:
    """Largest eigenvalue modulus of the closed loop with `total_delay` periods (all on the measurement side: only
    the sum matters for the eigenvalues)."""
    return float(np.max(np.abs(np.linalg.eigvals(model.closed_loop(total_delay)[1]))))


def noise_response(model: ChannelModel, total_delay: int, sigma) -> dict:
    """Steady-state standard deviations caused by white measurement noise of standard deviation sigma = (p, v,
    angle, rate) per sample (0 where the channel has no such measurement): of the command u (pseudo-acceleration)
    and of every state of the closed loop, by name (`closed_loop`, discrete Lyapunov equation). Requires a stable
    loop."""
    from scipy.linalg import solve_discrete_lyapunov
    names, A, Bn, Cu, Du = model.closed_loop(total_delay)
    S = np.diag(np.square(np.asarray(sigma, dtype=float)))
    X = solve_discrete_lyapunov(A, Bn @ S @ Bn.T)
    out = {nm: float(math.sqrt(max(X[i, i], 0.0))) for i, nm in enumerate(names)}
    out["u"] = float(math.sqrt(max(Cu @ X @ Cu + Du @ S @ Du, 0.0)))
    return out


def delay_margin(model: ChannelModel, max_delay: int = 60, tol: float = 1e-9) -> int:
    """Largest total delay D (periods) such that the loop is stable (spectral radius < 1) for every delay 0..D;
    -1 when it is unstable without delay, max_delay when it never loses stability up to there."""
    for d in range(max_delay + 1):
        if spectral_radius(model, d) >= 1.0 - tol:
            return d - 1
    return max_delay


def loop_frequency_response(model: ChannelModel, n: int = 4000):
    """(omega (rad/s), L) of the loop gain L = -G(e^{j omega T_s}) broken at the plant input (the closed loop is
    1 + L z^-D = 0), on a log grid up to the Nyquist frequency."""
    A, B, C, D = model.open_loop()
    ts = model.ts_s
    w = np.logspace(-2, math.log10(math.pi / ts), n)
    I = np.eye(A.shape[0])
    L = np.array([-(C @ np.linalg.solve(np.exp(1j * wi * ts) * I - A, B) + D)[0, 0] for wi in w])
    return w, L


def phase_delay_margin(model: ChannelModel, n: int = 4000):
    """(gain crossover omega (rad/s), phase margin (rad), delay margin (periods, fractional)) of the loop at its
    plant input: the smallest delay PM / (omega T_s) over every gain crossover (|L| = 1). None when |L| never
    crosses 1 on the grid."""
    w, L = loop_frequency_response(model, n)
    mag = np.abs(L)
    cross = np.nonzero(np.diff(np.sign(mag - 1.0)) != 0)[0]
    best = None
    for i in cross:
        f = (1.0 - mag[i]) / (mag[i + 1] - mag[i])
        wc = w[i] + f * (w[i + 1] - w[i])
        ph = np.angle(L[i] + f * (L[i + 1] - L[i]))
        pm = (math.pi + ph) % (2.0 * math.pi)
        dm = pm / (wc * model.ts_s)
        if best is None or dm < best[2]:
            best = (wc, pm, dm)
    return best
