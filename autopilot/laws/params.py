"""Controller parameters: Table 2 gains, the autopilot's own nominal vehicle (Table 1) and options.

The autopilot never reads the simulator's configuration: its nominal vehicle is declared here. Each field has a
default, a valid range and a unit; `gain_vector` packs them into the array that `autopilot.laws.control.step` reads
(its layout: `autopilot.laws.layout.GAINS`).
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

import numpy as np

from l1quad.config import ConfigError, param
from autopilot.laws import layout as lay
from autopilot.laws.catalog import CONTROLLERS, LAWS, PROFILES


@dataclass(frozen=True)
class LoopGains:
    """Sliding-surface, super-twisting and L1 gains of one loop (translation or rotation)."""
    s_l: float = param(0.7, 0.01, 100.0, "1/s", "linear surface slope (STC)")
    alpha: float = param(1.0, 0.0, 100.0, "", "NFT surface: weight of |e|^lambda")
    beta: float = param(2.2, 1e-3, 100.0, "", "NFT surface: weight of |de|^mu")
    lam: float = param(1.6, 1.0, 5.0, "", "NFT exponent lambda (> mu)")
    mu: float = param(1.5, 1.0001, 1.9999, "", "NFT exponent mu, 1 < mu < 2")
    k1: float = param(1.0, 0.0, 100.0, "", "super-twisting proportional gain")
    k2: float = param(0.2, 0.0, 100.0, "", "super-twisting integral gain")
    a_s: float = param(5.0, 0.1, 1000.0, "1/s", "L1 predictor: A_s = -a_s I6")
    omega_c: float = param(10.0, 0.1, 1000.0, "rad/s", "L1 low-pass filter bandwidth")

    def validate(self) -> None:
        if self.lam <= self.mu:
            raise ConfigError(f"lam = {self.lam} must exceed mu = {self.mu} (nonsingular terminal surface)")


TRANSLATION_TABLE2 = LoopGains()
ROTATION_TABLE2 = LoopGains(s_l=10.0, alpha=10.0, beta=1.0, lam=1.2, mu=1.1, k1=2.0, k2=0.4, a_s=10.0, omega_c=10.0)


@dataclass(frozen=True)
class NominalVehicle:
    """What the controller believes the vehicle is (Table 1); the plant may differ."""
    mass_kg: float = param(5.0, 0.01, 1000.0, "kg")
    arm_m: float = param(0.5, 0.01, 10.0, "m")
    ixx_kgm2: float = param(0.3125, 1e-6, 1000.0, "kg m^2")
    iyy_kgm2: float = param(0.3125, 1e-6, 1000.0, "kg m^2")
    izz_kgm2: float = param(0.625, 1e-6, 1000.0, "kg m^2")
    jr_kgm2: float = param(1.0e-4, 0.0, 1.0, "kg m^2")
    lift_coeff: float = param(5.0e-5, 1e-9, 1.0, "N s^2", "f = b Omega^2")
    drag_coeff: float = param(1.0e-6, 1e-12, 1.0, "N m s^2", "tau = d Omega^2")
    gravity_mps2: float = param(9.81, 0.0, 30.0, "m/s^2")
    omega_max_radps: float = param(800.0, 1.0, 1e5, "rad/s", "rotor speed at a command of 1.0")
    rotor_tc_s: float = param(0.01, 1e-4, 1.0, "s", "rotor-speed lag T_c (the robust profile models it)")


@dataclass(frozen=True)
class RobustParams:
    """The robust profile's elements (docs/robustness.md, designed with `autopilot.analysis.margins`): each acts only
    with `profile = "robust"`, and each can be switched off alone (the ablation). The rotation loop keeps its Table 2 L1
    bandwidth; the translation loop's two-stage filter has its own (`translation_omega_c`)."""
    rate_tau_s: float = param(0.02, 0.0, 1.0, "s", "time constant of the filtered attitude-command rate (0: raw)")
    l1_input_translation: int = param(2, 0, 2, "", "translation L1 predictor input: 0 this period's command, "
                                      "1 the command that acted, 2 the measured attitude's acceleration")
    l1_input_rotation: int = param(2, 0, 2, "", "rotation L1 predictor input: 0 this period's command, "
                                   "1 the command that acted, 2 that command through the rotor lag")
    l1_blend_radps: float = param(3.0, 0.0, 100.0, "rad/s", "with l1_input_translation 2: below this bandwidth "
                                  "the translation predictor sees the command that acted (0: never)")
    l1_filter_order: int = param(2, 1, 2, "", "order of the translation loop's L1 filter (omega_c/(s+omega_c))^n")
    delay_compensation: int = param(2, 0, 2, "", "sliding terms on the state predicted to the time the command "
                                    "acts: 0 off, 1 double integrators, 2 rotor lag and attitude")
    delay_periods: float = param(-1.0, -1.0, lay.NBUF - 1, "periods",
                                 "compensated loop delay D_up + D_down; -1: the one measured on the link")
    translation_omega_c: float = param(25.0, 0.1, 1000.0, "rad/s", "L1 filter bandwidth of the translation loop "
                                       "(each stage)")
    l1_lead_s: float = param(0.08, 0.0, 1.0, "s", "with l1_filter_order 2: the translation L1 filter led by this "
                             "time, (1 + lead s) C(s), where the velocity measurement is clean (0: no lead)")
    lead_noise_mps: float = param(0.03, 1e-6, 10.0, "m/s", "velocity noise (per axis and sample) at which the "
                                  "lead has faded out")


@dataclass(frozen=True)
class ControllerParams:
    """Everything `control.step` needs."""
    controller: str = field(default="l1-nftstc", metadata={"choices": CONTROLLERS, "doc": "control law"})
    profile: str = field(default="paper", metadata={
        "choices": PROFILES, "doc": "paper: Table 2 and the laws as printed; robust: docs/robustness.md"})
    translation: LoopGains = TRANSLATION_TABLE2
    rotation: LoopGains = ROTATION_TABLE2
    vehicle: NominalVehicle = NominalVehicle()
    ts_s: float = param(0.01, 1e-4, 0.1, "s", "control period T_s")
    ff_mode: int = param(1, 0, 2, "", "attitude-command feed-forward: 0 none, 1 rate, 2 rate and acceleration")
    uz_min_frac: float = param(0.1, 0.01, 1.0, "", "floor of U_Z as a fraction of m g")
    robust: RobustParams = RobustParams()

    def validate(self) -> None:
        if self.controller not in CONTROLLERS:
            raise ConfigError(f"controller = {self.controller!r} is not one of {', '.join(CONTROLLERS)}")
        if self.profile not in PROFILES:
            raise ConfigError(f"profile = {self.profile!r} is not one of {', '.join(PROFILES)}")


# the robust block of the paper profile: every element off (the lead's noise bound unused without a lead)
ROBUST_OFF = {"rate_tau_s": 0.0, "l1_input_translation": lay.L1_INPUT_COMMAND,
              "l1_input_rotation": lay.L1_INPUT_COMMAND, "l1_blend_radps": 0.0, "l1_filter_order": 1,
              "delay_compensation": lay.SMITH_OFF, "delay_periods": -1.0, "l1_lead_s": 0.0, "lead_noise_mps": 0.0}


def gain_vector(p: ControllerParams) -> np.ndarray:
    """Pack `p` into the (NG,) array read by `control.step` (`autopilot.laws.layout.GAINS`)."""
    robust = p.profile == "robust"
    translation = dataclasses.replace(p.translation, omega_c=p.robust.translation_omega_c) if robust else p.translation
    G = np.zeros(lay.NG)
    lay.GAINS.pack(G, {"translation": translation, "rotation": p.rotation, "vehicle": p.vehicle, "ts_s": p.ts_s,
                       "ff_mode": p.ff_mode, "uz_min_frac": p.uz_min_frac, "law": LAWS[p.controller],
                       "robust": p.robust if robust else ROBUST_OFF})
    return G


def with_controller(p: ControllerParams, name: str) -> ControllerParams:
    """A copy of `p` flying control law `name`."""
    if name not in CONTROLLERS:
        raise ConfigError(f"unknown controller {name!r}; choose one of {', '.join(CONTROLLERS)}")
    return dataclasses.replace(p, controller=name)
