"""The closed loop linearized about hover as discrete-time state-space systems, one per decoupled channel.

About hover (and so about the circle, whose 1.3 deg tilt and 1 m/s change none of the terms below to first order)
the feedback linearization of `autopilot.laws.control` decouples the vehicle into three single-input channels:

* `lateral`: X -> theta_d = u_X / g -> the pitch loop -> U3 (Y -> phi_d = -u_Y / g -> roll is the same channel);
* `vertical`: Z -> U1;
* `yaw`: psi -> U4 (psi_d held).

Each channel's controller step is written here as the kernel computes it, with the sliding terms replaced by
linear gains (`SlidingLinear`, from `autopilot.analysis.margins`), and the plant (the paper model: double integrators,
x'' = g theta, the rotor lag T_c on the commanded pseudo-acceleration) discretized exactly with a zero-order hold.
Being linear, each step is turned into matrices by applying it to unit vectors. The link delays D_up periods on
the measurement and D_down on the command; only their sum matters for the eigenvalues.

Units: pseudo-accelerations in m/s^2 (translation) and rad/s^2 (rotation); T_s, tc in s. The steps are applied to
many probe vectors at once (each value a numpy row): no value is ever updated in place.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.linalg import expm

CHANNELS = ("lateral", "vertical", "yaw")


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
class LoopModel:
    """One loop axis as linear gains: the sliding surrogate, the L1 predictor pole a_s (1/s), the filter
    bandwidth omega_c (rad/s) and order (stages), whether u_L1 acts (`l1`; the estimate runs regardless), and the
    lead of the two-stage filter (s; `G_LEAD_P` times the share the velocity noise leaves it)."""
    sliding: SlidingLinear
    a_s: float
    omega_c: float
    l1: bool
    order: int = 1
    lead_s: float = 0.0


class _Vec:
    """A state vector addressed by name (the model's steps read and write it as the kernel its arrays)."""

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
    """The piecewise-constant adaptation and filter (`autopilot.laws.l1.l1_estimate`): (d_hat_m, d_hat_um, u_L1)."""
    a = lm.a_s
    ea = math.exp(-a * ts)
    kgain = a * ea / (1.0 - ea)
    el = math.exp(-lm.omega_c * ts)
    dm = -kgain * (s[pre + "xv"] - vel)
    dum = -kgain * (s[pre + "xp"] - pos)
    lpf = el * s[pre + "lpf"] + (1.0 - el) * dm
    o[pre + "lpf"] = lpf
    if lm.order == 2:
        first = lpf
        lpf = el * s[pre + "lpf2"] + (1.0 - el) * first
        o[pre + "lpf2"] = lpf
        lpf = lpf + lm.lead_s * lm.omega_c * (first - lpf)
    return dm, dum, (-lpf if lm.l1 else 0.0)


def _estimate(lm: LoopModel | None, s: _Vec, pre: str) -> float:
    """The filtered L1 disturbance estimate of a loop (what the delay compensation adds as an acceleration)."""
    if lm is None:
        return 0.0
    return s[pre + ("lpf2" if lm.order == 2 else "lpf")]


def _l1_advance(lm: LoopModel, ts: float, s: _Vec, o: _Vec, pre: str, pos, vel, u_in, dm, dum):
    """The state predictor over T_s with input u_in, measurement held (`autopilot.laws.l1.l1_predict`)."""
    a = lm.a_s
    ea = math.exp(-a * ts)
    phi = (1.0 - ea) / a
    o[pre + "xp"] = ea * s[pre + "xp"] + phi * (vel + dum + a * pos)
    o[pre + "xv"] = ea * s[pre + "xv"] + phi * (u_in + dm + a * vel)


def lag_period(a0, u, ts: float, tc: float):
    """A first-order lag a' = (u - a) / tc over one period with u held, from a0: (a at the end, its mean over the
    period (what a rate gains), its weighted mean 2/T^2 int (T - t) a dt (what an angle gains))."""
    el = math.exp(-ts / tc)
    mean_v = tc / ts * (1.0 - el)
    mean_p = 2.0 * (tc * ts - tc * tc * (1.0 - el)) / (ts * ts)
    return u + (a0 - u) * el, u + (a0 - u) * mean_v, u + (a0 - u) * mean_p


_LOOP_STATES = ("xp", "xv", "nu", "lpf")


@dataclass(frozen=True)
class ChannelModel:
    """One channel (`CHANNELS`) of the controller and plant. translation / rotation: the loop models (None where
    the channel has no such loop); ff: `G_FF`; the robust elements as `autopilot.laws.control` names them: rate_tau_s
    (`G_RATE_TAU`), l1_input_translation / l1_input_rotation (`G_L1IN_P` / `G_L1IN_E`: 0 this period's command,
    1 the command that acted, 2 the actuator model), blend_radps (`G_BLEND_WB`), smith (`G_SMITH`: 0 off,
    1 double integrators, 2 rotor lag and attitude), comp_delay (the compensated delay, periods) and tc_model_s
    (`G_TC`); the plant: its rotor lag tc_s, gravity g, and the control period ts_s."""
    channel: str
    translation: LoopModel | None
    rotation: LoopModel | None
    ff: int = 1
    rate_tau_s: float = 0.0
    l1_input_translation: int = 0
    l1_input_rotation: int = 0
    blend_radps: float = 0.0
    smith: int = 0
    comp_delay: int = 0
    tc_model_s: float = 0.01
    tc_s: float = 0.01
    g: float = 9.81
    ts_s: float = 0.01

    # -- plant
    def plant(self):
        """(names, Ad, Bd, measured): the plant over T_s with a zero-order hold, input the commanded
        pseudo-acceleration; states position or angle, rate(s), and the lagged actual acceleration 'acc';
        `measured` the state names the controller reads as (p, v, angle, rate), None where it has none."""
        tc = self.tc_s
        if self.channel == "lateral":
            names = ("x", "v", "th", "q", "acc")
            A = np.zeros((5, 5))
            A[0, 1], A[1, 2], A[2, 3], A[3, 4], A[4, 4] = 1.0, self.g, 1.0, 1.0, -1.0 / tc
            measured = ("x", "v", "th", "q")
        else:
            names = ("p", "v", "acc") if self.channel == "vertical" else ("th", "q", "acc")
            A = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [0.0, 0.0, -1.0 / tc]])
            measured = ("p", "v", None, None) if self.channel == "vertical" else (None, None, "th", "q")
        n = len(names)
        M = np.zeros((n + 1, n + 1))
        M[:n, :n] = A
        M[n - 1, n] = 1.0 / tc
        E = expm(M * self.ts_s)
        return names, E[:n, :n], E[:n, n], measured

    @property
    def buffered(self) -> bool:
        """Whether the controller keeps the command history (any robust element but the rate filter)."""
        return bool(self.l1_input_translation or self.l1_input_rotation or self.smith)

    def controller_states(self):
        """Names of the controller's states in this channel."""
        out = []
        if self.translation is not None:
            out += ["t" + s for s in _LOOP_STATES] + (["tlpf2"] if self.translation.order == 2 else [])
            if self.blend_radps > 0.0 and self.l1_input_translation == 2:
                out += ["blend"]
        if self.rotation is not None:
            out += ["r" + s for s in _LOOP_STATES] + ["etad", "etadd"]
        if self.buffered:
            out += ["lag"] + [f"b{i}" for i in range(self.comp_delay)]
            if self.channel == "lateral":
                out += [f"bt{i}" for i in range(self.comp_delay)]
        return tuple(out)

    def _predict(self, s: _Vec, y):
        """The measurement carried comp_delay periods ahead (`autopilot.laws.robust.predict_state`), oldest buffered
        command first."""
        ts, tc = self.ts_s, self.tc_model_s
        p, v, ang, rate = y
        a = s["lag"]
        d_t = _estimate(self.translation, s, "t")
        if "blend" in s.ix:
            d_t = d_t + s["blend"]
        d_r = _estimate(self.rotation, s, "r")
        lagged = self.smith == 2
        h2 = 0.5 * ts * ts
        for i in range(self.comp_delay - 1, -1, -1):
            if lagged:
                a, mv, mp = lag_period(a, s[f"b{i}"], ts, tc)
            else:
                mv = mp = s[f"b{i}"]
            if self.channel == "vertical":
                p, v = p + v * ts + (mp + d_t) * h2, v + (mv + d_t) * ts
                continue
            ang_new = ang + rate * ts + (mp + d_r) * h2
            rate = rate + (mv + d_r) * ts
            if self.channel == "lateral":
                if lagged:
                    acc_v, acc_p = self.g * 0.5 * (ang + ang_new), self.g * (2.0 * ang + ang_new) / 3.0
                else:
                    acc_v = acc_p = s[f"bt{i}"]
                p, v = p + v * ts + (acc_p + d_t) * h2, v + (acc_v + d_t) * ts
            ang = ang_new
        return p, v, ang, rate

    def control(self, s: _Vec, o: _Vec, y) -> float:
        """The controller's step on the measurement y = (p, v, angle, rate): the command (pseudo-acceleration)."""
        ts = self.ts_s
        nd = self.comp_delay
        p, v, ang, rate = self._predict(s, y) if self.smith and nd else y
        tr, ro = self.translation, self.rotation
        u = u_t = eta_d = 0.0
        if tr is not None:
            u = _smc(tr, ts, s, o, "t", p, v, 0.0)
            t_dm, t_dum, ul1 = _l1(tr, ts, s, o, "t", y[0], y[1])
            u_t = u = u + ul1
            eta_d = u / self.g if self.channel == "lateral" else 0.0
        if ro is not None:
            rate_d = (eta_d - s["etad"]) / ts if self.ff >= 1 else 0.0
            if self.rate_tau_s > 0.0:
                ef = math.exp(-ts / self.rate_tau_s)
                rate_d = ef * s["etadd"] + (1.0 - ef) * rate_d
            acc_d = (rate_d - s["etadd"]) / ts if self.ff >= 2 else 0.0
            o["etad"], o["etadd"] = eta_d, rate_d
            u = _smc(ro, ts, s, o, "r", ang - eta_d, rate - rate_d, acc_d)
            r_dm, r_dum, ul1 = _l1(ro, ts, s, o, "r", y[2], y[3])
            u = u + ul1
        # the predictors advance over the period the measurement starts, with the input that acted in it
        acting, acting_t, lag_mv = u, u_t, 0.0
        if self.buffered:
            if nd:
                acting = s[f"b{nd - 1}"]
                acting_t = s[f"bt{nd - 1}"] if self.channel == "lateral" else acting
            o["lag"], lag_mv, _ = lag_period(s["lag"], acting, ts, self.tc_model_s)
            for i in range(nd - 1, 0, -1):
                o[f"b{i}"] = s[f"b{i - 1}"]
                if self.channel == "lateral":
                    o[f"bt{i}"] = s[f"bt{i - 1}"]
            if nd:
                o["b0"] = u
                if self.channel == "lateral":
                    o["bt0"] = u_t
        if tr is not None:
            t_in = (u_t, acting_t, None)[self.l1_input_translation]
            if t_in is None:  # the actuator model: the measured attitude's acceleration, or the lagged thrust
                t_in = self.g * (y[2] + 0.5 * ts * y[3]) if self.channel == "lateral" else lag_mv
                if self.blend_radps > 0.0:
                    eb = math.exp(-self.blend_radps * ts)
                    o["blend"] = eb * s["blend"] + (1.0 - eb) * (acting_t - t_in)
                    t_in = t_in + o["blend"]
            _l1_advance(tr, ts, s, o, "t", y[0], y[1], t_in, t_dm, t_dum)
        if ro is not None:
            r_in = (u, acting, lag_mv)[self.l1_input_rotation]
            _l1_advance(ro, ts, s, o, "r", y[2], y[3], r_in, r_dm, r_dum)
        return u

    # -- closed loop
    def closed_loop(self, d_up: int, d_down: int = 0):
        """(names, A, Bn, Cu, Du) of the closed loop with d_up periods of delay on the measurement and d_down on the
        command: z(k+1) = A z(k) + Bn n(k), u(k) = Cu z(k) + Du n(k), z = [plant, controller, measurement buffer,
        command buffer], n the noise on the measurement (p, v, angle, rate), u the command computed. The step is
        linear, so it is applied to every unit vector at once (the columns of an identity)."""
        pn, Ad, Bd, measured = self.plant()
        yb = tuple(f"y{j}_{i}" for j in range(d_up) for i in range(4))
        ub = tuple(f"u{j}" for j in range(d_down))
        names = tuple(pn) + self.controller_states() + yb + ub
        n, npl = len(names), len(pn)

        def step(Z, noise):
            s, o = _Vec(names, Z), _Vec(names, Z.copy())
            meas = [(s[m] if m is not None else 0.0) + noise[i] for i, m in enumerate(measured)]
            y = [s[f"y{d_up - 1}_{i}"] for i in range(4)] if d_up else meas
            u = self.control(s, o, y)
            o.v[:npl] = Ad @ Z[:npl] + np.outer(Bd, s[f"u{d_down - 1}"] if d_down else u)
            for j in range(d_up - 1, -1, -1):
                for i in range(4):
                    o[f"y{j}_{i}"] = s[f"y{j - 1}_{i}"] if j else meas[i]
            for j in range(d_down - 1, -1, -1):
                o[f"u{j}"] = s[f"u{j - 1}"] if j else u
            return o.v, u

        A, Cu = step(np.eye(n), np.zeros((4, n)))
        Bn, Du = step(np.zeros((n, 4)), np.eye(4))
        return names, A, Bn, np.asarray(Cu, dtype=float) + np.zeros(n), np.asarray(Du, dtype=float) + np.zeros(4)

    def open_loop(self):
        """(A, B, C, D) of the loop broken at the plant input: input the applied command, output the command the
        controller computes, no link delay (the loop closes with u_applied = z^-D u_computed)."""
        pn, Ad, Bd, measured = self.plant()
        names = tuple(pn) + self.controller_states()
        n, npl = len(names), len(pn)

        def step(Z, ua):
            s, o = _Vec(names, Z), _Vec(names, Z.copy())
            u = self.control(s, o, [s[m] if m is not None else 0.0 for m in measured])
            o.v[:npl] = Ad @ Z[:npl] + np.outer(Bd, ua)
            return o.v, np.asarray(u, dtype=float) + np.zeros(Z.shape[1])

        A, C = step(np.eye(n), np.zeros(n))
        B, D = step(np.zeros((n, 1)), np.ones(1))
        return A, B, C[None, :], D[None, :]
