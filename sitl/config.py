"""The simulator's configuration: what a scenario's `[sim]` table holds (the run, where the vehicle starts, the
wind, the periodic disturbance and the damage). Plain frozen dataclasses with units and ranges and no kernels, so a
ground station that reads a scenario to start the processes does not load the compiler; the simulation that flies
them is `sitl.sim`, the wind `sitl.environment.wind`."""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

from l1quad.config import ConfigError, param
from sitl.environment.disturbances import DamageConfig, PeriodicConfig
from sitl.plant import layout

FT_M = 0.3048                      # metres per foot
KT_MPS = 1852.0 / 3600.0           # metres per second per knot
PRESETS_W20_MPS = {"light": 15.0 * KT_MPS, "moderate": 30.0 * KT_MPS, "severe": 45.0 * KT_MPS}
PRESET_CHOICES = ("", "light", "moderate", "severe")
COUPLINGS = ("drag", "channels")
PROFILES = ("constant", "log")
Z0_TERMINAL_M = 0.15 * FT_M        # MIL-F-8785C surface roughness z0 for the terminal (category C) flight phases


def _choice(default: str, choices: tuple, doc: str):
    """A string field restricted to `choices` (checked by `l1quad.config.build` and `validate`)."""
    return dataclasses.field(default=default, metadata={"choices": choices, "unit": "", "lo": None, "hi": None,
                                                        "doc": doc})


@dataclass(frozen=True)
class WindConfig:
    """Mean wind and Dryden turbulence (MIL-F-8785C low altitude). Disabled by default."""
    enabled: bool = param(False, doc="wind on; when off the wind is zero and no random numbers are drawn")
    w20_mps: float = param(0.0, 0.0, 60.0, "m/s", "wind speed at 20 ft setting the turbulence intensity; "
                           "wins over preset when non-zero")
    preset: str = _choice("", PRESET_CHOICES, "turbulence intensity preset: W20 = 15/30/45 kt (light/moderate/"
                          "severe); used only when w20_mps is 0")
    mean_speed_mps: float = param(0.0, 0.0, 60.0, "m/s", "mean wind at the vehicle altitude (constant profile) or "
                                  "at 20 ft (log profile)")
    mean_from_deg: float = param(0.0, 0.0, 360.0, "deg", "direction the mean wind blows FROM, clockwise from north")
    min_airspeed_mps: float = param(1.0, 0.1, 50.0, "m/s", "floor of the frozen-turbulence speed V of the filters")
    turbulence: bool = param(True, doc="Dryden gusts on top of the mean wind")
    min_altitude_m: float = param(3.0, 0.1, 300.0, "m", "floor of the altitude used for the length scales")
    mean_profile: str = _choice("constant", PROFILES, "constant: mean_speed_mps at every altitude; log: "
                                "MIL-F-8785C's W(h) = mean_speed_mps ln(h/z0) / ln(20 ft/z0)")
    roughness_m: float = param(Z0_TERMINAL_M, 1e-4, 1.0, "m", "surface roughness z0 of the log profile "
                               "(MIL-F-8785C: 0.15 ft terminal flight phases, 2.0 ft the others)")
    coupling: str = _choice("drag", COUPLINGS, "drag: the total wind through the plant's quadratic drag; "
                            "channels: the mean wind through the drag, the gusts as the model's disturbances "
                            "d_p = k v_gust, d_eta = k omega_gust (sitl.environment.gusts)")
    gain_per_s: float = param(1.0, 0.0, 100.0, "1/s", "channels: k of d_p = k v_gust (m/s^2) and "
                              "d_eta = k omega_gust (rad/s^2); 1 feeds the Dryden outputs in as they are")
    angular: bool = param(True, doc="channels: MIL-F-8785C's angular gusts p, q, r in d_eta")
    span_m: float = param(1.0, 0.01, 100.0, "m", "span b of the angular gusts (the rotor-to-rotor span 2 L "
                          "of Table 1)")

    def validate(self) -> None:
        """Raise ConfigError on a preset, profile or coupling that is not one of its choices."""
        for name, choices in (("preset", PRESET_CHOICES), ("mean_profile", PROFILES), ("coupling", COUPLINGS)):
            if getattr(self, name) not in choices:
                raise ConfigError(f"{name} = {getattr(self, name)!r} is not one of "
                                  f"{', '.join(map(repr, choices))}")

    @property
    def w20_effective_mps(self) -> float:
        """W20 in m/s: `w20_mps` if non-zero, else the preset's value, else 0."""
        if self.w20_mps > 0.0:
            return float(self.w20_mps)
        return PRESETS_W20_MPS.get(self.preset, 0.0)

    @property
    def turbulent(self) -> bool:
        """True when gusts are simulated (and so random numbers drawn): enabled, turbulence on and W20 > 0."""
        return bool(self.enabled) and bool(self.turbulence) and self.w20_effective_mps > 0.0

    @property
    def channels(self) -> bool:
        """True when the wind acts through the disturbance channels (enabled, coupling "channels")."""
        return bool(self.enabled) and self.coupling == "channels"

    @property
    def angular_gusts(self) -> bool:
        """True when the angular gusts p, q, r are simulated (channels, angular on, turbulent)."""
        return self.channels and bool(self.angular) and self.turbulent


@dataclass(frozen=True)
class InitialConfig:
    """Where the vehicle starts (paper frame: X north, Y west, Z up). On the contact ground (`vehicle.ground`) a
    CG height at or below the gear height means standing on the feet: the vehicle starts at rest at
    `VehicleConfig.rest_z_m` (the gear height less the static deflection)."""
    pos_m: tuple = param((0.0, 0.0, 0.0), -1e4, 1e4, "m", "initial CG position, Z-up")
    yaw_rad: float = param(0.0, -3.1416, 3.1416, "rad")
    rotors: str = field(default="hover", metadata={"choices": ("hover", "stopped"),
                                                   "doc": "initial rotor speeds: hover speed or at rest"})


@dataclass(frozen=True)
class SimConfig:
    """Everything the simulator process needs besides the vehicle."""
    model: str = field(default="paper", metadata={"choices": tuple(layout.MODELS), "doc": "plant model"})
    ts_s: float = param(0.01, 1e-4, 0.1, "s", "control period (one lockstep step)")
    substeps: int = param(10, 1, 1000, "", "RK4 substeps per control period (10 -> 1 kHz)")
    duration_s: float = param(90.0, 0.0, 1e6, "s")
    seed: int = param(1, 0, 2**32 - 1, "", "seed of every random source of the simulator")
    initial: InitialConfig = InitialConfig()
    wind: WindConfig = WindConfig()
    periodic: PeriodicConfig = PeriodicConfig()
    damage: DamageConfig = DamageConfig()
    home: tuple = param((47.397742, 8.545594, 488.0), -1e4, 1e4, "deg, deg, m", "home lat, lon, alt AMSL")
    gps_rate_hz: float = param(10.0, 0.0, 1000.0, "Hz", "HIL_GPS rate (0 = none)")
    diverge_pos_m: float = param(1e4, 1.0, 1e9, "m", "stop the run when the vehicle is this far from home")

    def validate(self) -> None:
        """Raise ConfigError on a plant model that is not one of `sitl.plant.layout.MODELS`."""
        if self.model not in layout.MODELS:
            raise ConfigError(f"model = {self.model!r} is not one of {', '.join(layout.MODELS)}")

    @property
    def steps(self) -> int:
        """Number of control periods in the run."""
        return int(round(self.duration_s / self.ts_s))
