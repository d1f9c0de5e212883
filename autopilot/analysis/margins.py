"""Delay margins and noise gains of the four laws, predicted from the linearized closed loop (no I/O).

`channel_model(G, channel, ...)` builds the `autopilot.analysis.linmodel.ChannelModel` of a gain vector (the law and the
profile exactly as `autopilot.laws.params.gain_vector` packs them for `autopilot.laws.control.step`); `delay_margin`
finds the largest link delay at which the spectral radius stays below 1, `phase_delay_margin` the same from the
phase margin of the loop broken at the plant input (a fractional number of periods), `noise_response` the
standard deviations that white measurement noise causes (discrete Lyapunov equation).

Sliding-mode terms. |sigma|^(1/2) sgn(sigma), the sgn(sigma) of the super-twisting integral, and the NFT terms
|e|^lambda sgn e, |de|^mu sgn de, |de|^(2-mu) sgn de are not differentiable at 0: about the equilibrium they have
no tangent model. Each is replaced by its describing function, the gain it has for a sinusoid of amplitude A,
N = c_p A^(p-1) (`describing_gain`), at the amplitudes of e, de and sigma measured in a flight
(`operating_amplitudes`; `equivalent_sliding`). Every exponent below 1 gives a gain that *falls* as the
amplitude grows, so where these gains destabilise a loop the oscillation grows only until the falling gain
restores the margin: a bounded limit cycle. The L1 part (state predictor, piecewise-constant adaptation, filter)
and the feedback linearization are linear: when the delay destabilises them no amplitude restores the margin and
the oscillation grows until the rotors saturate. `bounded_margin` (the largest margin over amplitudes) gives the
delay beyond which no amplitude is stable: what STC and NFTSTC survive.

Delays are in control periods; the "total" delay is D_up + D_down: a command acts that many periods after the
state it answers (plain lockstep is 0). A one-way sim-link latency L ms is ceil(L / 10) periods each way.
"""
from __future__ import annotations

import dataclasses
import math

import numpy as np
from scipy.linalg import solve_discrete_lyapunov
from scipy.special import gamma

from autopilot.laws import control as ctl
from autopilot.analysis.linmodel import CHANNELS, ChannelModel, LoopModel, SlidingLinear

__all__ = ["CHANNELS", "AMPLITUDE_SCALES", "Amplitudes", "df_coefficient", "describing_gain", "operating_amplitudes",
           "equivalent_sliding", "tangent_sliding", "lead_share", "channel_model", "spectral_radius", "delay_margin",
           "bounded_margin", "loop_frequency_response", "phase_delay_margin", "noise_response"]


def df_coefficient(p: float) -> float:
    """c_p of the describing function of |x|^p sgn(x): its first harmonic for x = A sin(wt) is c_p A^p sin(wt).
    c_p = (4 / pi) int_0^(pi/2) sin^(p+1) = (2 / sqrt(pi)) Gamma(p/2 + 1) / Gamma(p/2 + 3/2); c_1 = 1, c_0 = 4/pi."""
    return 2.0 / math.sqrt(math.pi) * gamma(0.5 * p + 1.0) / gamma(0.5 * p + 1.5)


def describing_gain(p: float, amplitude: float) -> float:
    """Equivalent gain c_p A^(p-1) of |x|^p sgn(x) for a sinusoid of amplitude A > 0."""
    return df_coefficient(p) * amplitude ** (p - 1.0)


class Amplitudes(tuple):
    """Operating amplitudes (e, de, sigma) of one loop, sinusoid-equivalent (sqrt(2) x RMS), in the loop's units."""

    def __new__(cls, e: float, ed: float, sigma: float):
        return super().__new__(cls, (float(e), float(ed), float(sigma)))

    e = property(lambda self: self[0])
    ed = property(lambda self: self[1])
    sigma = property(lambda self: self[2])

    def scaled(self, s: float) -> "Amplitudes":
        """All three amplitudes times s."""
        return Amplitudes(self[0] * s, self[1] * s, self[2] * s)


def operating_amplitudes(e, ed, sigma) -> Amplitudes:
    """Amplitudes (sqrt(2) x RMS) of a loop's error, error rate and sliding variable from flight samples (arrays
    of any shape: the loop's axes pooled)."""
    return Amplitudes(*(math.sqrt(2.0 * float(np.mean(np.square(np.asarray(x, dtype=float))))) for x in (e, ed, sigma)))


def _loop(G, o):
    g = {k: float(G[o + i]) for k, i in (("s_l", ctl.G_SL), ("alpha", ctl.G_ALPHA), ("beta", ctl.G_BETA),
                                         ("lam", ctl.G_LAM), ("mu", ctl.G_MU), ("k1", ctl.G_K1), ("k2", ctl.G_K2))}
    return type("Gains", (), g)


def equivalent_sliding(G, o: int, amp: Amplitudes) -> SlidingLinear:
    """Describing-function gains of the loop at offset o of G (0 translation, `G_ROT` rotation) at `amp`.

    STC: the surface and u_eq are linear (g_e = s_l, g_ed = 1, h_ed = s_l). NFTSTC: g_e = 1 + alpha N_lambda(A_e),
    g_ed = beta N_mu(A_de), h_ed = (1 + alpha lambda m) N_(2-mu)(A_de) / (beta mu), m the mean of |e|^(lambda-1)
    over the sinusoid. Both: k_sigma = k1 N_1/2(A_sigma), k_nu = k2 N_0(A_sigma)."""
    lg = _loop(G, o)
    if int(G[ctl.G_SURFACE]) == ctl.SURFACE_NFT:
        mean_pow = amp.e ** (lg.lam - 1.0) * gamma(0.5 * lg.lam) / (math.sqrt(math.pi) * gamma(0.5 * lg.lam + 0.5))
        g_e = 1.0 + lg.alpha * describing_gain(lg.lam, amp.e)
        g_ed = lg.beta * describing_gain(lg.mu, amp.ed)
        h_ed = (1.0 + lg.alpha * lg.lam * mean_pow) * describing_gain(2.0 - lg.mu, amp.ed) / (lg.beta * lg.mu)
    else:
        g_e, g_ed, h_ed = lg.s_l, 1.0, lg.s_l
    return SlidingLinear(g_e, g_ed, 0.0, h_ed, lg.k1 * describing_gain(0.5, amp.sigma),
                         lg.k2 * describing_gain(0.0, amp.sigma))


def tangent_sliding(G, o: int, e0: float, ed0: float) -> SlidingLinear:
    """Tangent gains of `autopilot.laws.control.sliding_axis` at e0, ed0 != 0, where it is smooth (the sgn of the
    super-twisting integral has zero slope there): the oracle for the surrogate's structure."""
    lg = _loop(G, o)
    if int(G[ctl.G_SURFACE]) == ctl.SURFACE_NFT:
        al, be, la, mu = lg.alpha, lg.beta, lg.lam, lg.mu
        ae, aed = abs(e0), abs(ed0)
        grow = 1.0 + al * la * ae ** (la - 1.0)
        h_e = al * la * (la - 1.0) * ae ** (la - 2.0) * math.copysign(1.0, e0 * ed0) * aed ** (2.0 - mu) / (be * mu)
        sl = SlidingLinear(grow, be * mu * aed ** (mu - 1.0), h_e, grow * (2.0 - mu) * aed ** (1.0 - mu) / (be * mu),
                           0.0, 0.0)
        sigma0 = e0 + al * math.copysign(ae ** la, e0) + be * math.copysign(aed ** mu, ed0)
    else:
        sl = SlidingLinear(lg.s_l, 1.0, 0.0, lg.s_l, 0.0, 0.0)
        sigma0 = lg.s_l * e0 + ed0
    return SlidingLinear(sl.g_e, sl.g_ed, sl.h_e, sl.h_ed, 0.5 * lg.k1 / math.sqrt(abs(sigma0)), 0.0)


def channel_model(G, channel: str, amp_translation: Amplitudes | None = None,
                  amp_rotation: Amplitudes | None = None, comp_delay: int = 0, tc_s: float = 0.01,
                  sliding=None, velocity_noise_mps: float = 0.0) -> ChannelModel:
    """The `ChannelModel` of gain vector G (a law and profile as `gain_vector` packs them) in `channel`: its
    sliding terms at the given operating amplitudes (or `sliding` = (translation, rotation) `SlidingLinear`
    given directly), the robust elements G selects with comp_delay periods compensated, the plant's rotor lag
    tc_s (s); the translation filter's lead as the kernel sets it for that velocity noise (m/s per sample)."""
    if channel not in CHANNELS:
        raise ValueError(f"channel {channel!r} is not one of {', '.join(CHANNELS)}")
    l1 = G[ctl.G_L1] > 0.5
    loops = []
    for o, amp, has, order in ((0, amp_translation, channel != "yaw", int(G[ctl.G_L1ORD_P])),
                               (ctl.G_ROT, amp_rotation, channel != "vertical", 1)):
        if not has:
            loops.append(None)
            continue
        sl = sliding[0 if o == 0 else 1] if sliding is not None else equivalent_sliding(G, o, amp)
        lead = lead_share(G, velocity_noise_mps) * float(G[ctl.G_LEAD_P]) if o == 0 and order == 2 else 0.0
        loops.append(LoopModel(sl, float(G[o + ctl.G_AS]), float(G[o + ctl.G_WC]), l1, max(order, 1), lead))
    return ChannelModel(channel, loops[0], loops[1], ff=int(G[ctl.G_FF]), rate_tau_s=float(G[ctl.G_RATE_TAU]),
                        l1_input_translation=int(G[ctl.G_L1IN_P]), l1_input_rotation=int(G[ctl.G_L1IN_E]),
                        blend_radps=float(G[ctl.G_BLEND_WB]), smith=int(G[ctl.G_SMITH]), comp_delay=comp_delay,
                        tc_model_s=float(G[ctl.G_TC]), tc_s=tc_s, g=float(G[ctl.G_G]), ts_s=float(G[ctl.G_TS]))


def lead_share(G, velocity_noise_mps: float) -> float:
    """The share of its lead `G_LEAD_P` the kernel's translation filter keeps at a velocity noise (m/s per axis
    and sample): 1 on a clean measurement, falling linearly to 0 at `G_LEAD_NOISE`."""
    if G[ctl.G_LEAD_P] <= 0.0:
        return 0.0
    return min(max(1.0 - velocity_noise_mps / float(G[ctl.G_LEAD_NOISE]), 0.0), 1.0)


def spectral_radius(model: ChannelModel, total_delay: int) -> float:
    """Largest eigenvalue modulus of the closed loop with `total_delay` periods of link delay. Eigenvalues at 1
    exactly (within 1e-9) are integrators that no feedback reaches (a position without position feedback, a
    super-twisting integral with k2 = 0): neutral whatever the delay, they are left out."""
    ev = np.linalg.eigvals(model.closed_loop(0, total_delay)[1])  # the delay on the command: fewer states
    ev = ev[np.abs(ev - 1.0) > 1e-9]
    return float(np.max(np.abs(ev))) if ev.size else 0.0


def _with_delay(model: ChannelModel, d: int, matched: bool) -> ChannelModel:
    return dataclasses.replace(model, comp_delay=min(d, ctl.NBUF - 1)) if matched else model


def delay_margin(model: ChannelModel, max_delay: int = 40, matched: bool = False, tol: float = 1e-9) -> int:
    """Largest total delay D (periods) such that the loop is stable (spectral radius < 1) for every delay 0..D;
    -1 when unstable without delay, max_delay when stable up to there. `matched`: the compensated delay follows
    the link delay (a delay measured exactly) up to the kernel's NBUF - 1, else it stays the model's comp_delay."""
    for d in range(max_delay + 1):
        if spectral_radius(_with_delay(model, d, matched), d) >= 1.0 - tol:
            return d - 1
    return max_delay


AMPLITUDE_SCALES = tuple(10.0 ** (k / 10.0) for k in range(31))
"""The scales `bounded_margin` tries on each loop's amplitudes: 1 to 1000 in tenths of a decade (a finer grid,
twentieths, gives the same margins for every law and profile of the report)."""


def bounded_margin(G, channel: str, amp_translation: Amplitudes, amp_rotation: Amplitudes,
                   scales=AMPLITUDE_SCALES, max_delay: int = 40, tc_s: float = 0.01,
                   limits=(math.inf, math.inf)) -> int:
    """The largest `delay_margin` over the loops' amplitudes scaled by `scales` (each loop on its own; a loop the
    channel does not have is not scanned): beyond it no amplitude of the oscillation is stable, so the sliding
    terms' falling gains cannot bound it. limits = (m, rad): the largest error amplitude of the translation and
    the rotation loop to try (beyond, a run counts as lost)."""
    st = [s for s in scales if s * amp_translation.e <= limits[0]] if channel != "yaw" else []
    sr = [s for s in scales if s * amp_rotation.e <= limits[1]] if channel != "vertical" else []
    best = -1
    for a in st or [1.0]:
        for b in sr or [1.0]:
            m = channel_model(G, channel, amp_translation.scaled(a), amp_rotation.scaled(b), tc_s=tc_s)
            if best >= 0 and spectral_radius(m, best + 1) >= 1.0 - 1e-9:
                continue  # its margin is at most the best so far
            best = max(best, delay_margin(m, max_delay))
    return best


def loop_frequency_response(model: ChannelModel, n: int = 4000):
    """(omega (rad/s), L) of the loop gain L = -G(e^{j omega T_s}) broken at the plant input (the closed loop is
    1 + L z^-D = 0), on a log grid up to the Nyquist frequency."""
    A, B, C, D = model.open_loop()
    ts = model.ts_s
    w = np.logspace(-2, math.log10(math.pi / ts), n)
    eye = np.eye(A.shape[0])
    L = np.array([-(C @ np.linalg.solve(np.exp(1j * wi * ts) * eye - A, B) + D)[0, 0] for wi in w])
    return w, L


def phase_delay_margin(model: ChannelModel, n: int = 4000):
    """(gain crossover omega (rad/s), phase margin (rad), delay margin (periods, fractional)) of the loop at its
    plant input: the smallest PM / (omega T_s) over the gain crossovers (|L| = 1); None without a crossover."""
    w, L = loop_frequency_response(model, n)
    mag = np.abs(L)
    best = None
    for i in np.nonzero(np.diff(np.sign(mag - 1.0)) != 0)[0]:
        f = (1.0 - mag[i]) / (mag[i + 1] - mag[i])
        wc = w[i] + f * (w[i + 1] - w[i])
        pm = (math.pi + np.angle(L[i] + f * (L[i + 1] - L[i]))) % (2.0 * math.pi)
        dm = pm / (wc * model.ts_s)
        if best is None or dm < best[2]:
            best = (float(wc), float(pm), float(dm))
    return best


def noise_response(model: ChannelModel, total_delay: int, sigma) -> dict:
    """Steady-state standard deviations that white measurement noise of standard deviation sigma = (p, v, angle,
    rate) per sample causes: of the command 'u' (pseudo-acceleration) and of every state of the closed loop by
    name (`ChannelModel.closed_loop`). The loop must be stable."""
    names, A, Bn, Cu, Du = model.closed_loop(0, total_delay)
    S = np.diag(np.square(np.asarray(sigma, dtype=float)))
    X = solve_discrete_lyapunov(A, Bn @ S @ Bn.T)
    out = {nm: float(math.sqrt(max(X[i, i], 0.0))) for i, nm in enumerate(names)}
    out["u"] = float(math.sqrt(max(Cu @ X @ Cu + Du @ S @ Du, 0.0)))
    return out
