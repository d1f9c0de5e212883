"""The simulated vehicle's physical parameters (Table 1 by default), loaded from TOML with units and ranges (no
kernels: reading a scenario does not load the compiler)."""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from importlib import resources

import numpy as np

from l1quad.config import build, load_toml, param
from sitl.plant import layout


@dataclass(frozen=True)
class VehicleConfig:
    """Physical vehicle of the plant. Defaults are the paper's Table 1."""
    mass_kg: float = param(5.0, 0.01, 1000.0, "kg")
    arm_m: float = param(0.5, 0.01, 10.0, "m", "centre to rotor")
    ixx_kgm2: float = param(0.3125, 1e-6, 1000.0, "kg m^2")
    iyy_kgm2: float = param(0.3125, 1e-6, 1000.0, "kg m^2")
    izz_kgm2: float = param(0.625, 1e-6, 1000.0, "kg m^2")
    jr_kgm2: float = param(1.0e-4, 0.0, 1.0, "kg m^2", "rotor inertia")
    lift_coeff: float = param(5.0e-5, 1e-9, 1.0, "N s^2", "f_i = b Omega_i^2")
    drag_coeff: float = param(1.0e-6, 1e-12, 1.0, "N m s^2", "rotor drag torque d Omega_i^2")
    rotor_tc_s: float = param(0.01, 1e-4, 1.0, "s", "first-order rotor-speed lag")
    gravity_mps2: float = param(9.81, 0.0, 30.0, "m/s^2")
    omega_max_radps: float = param(800.0, 1.0, 1e5, "rad/s", "rotor speed at a command of 1.0 (paper: open)")
    drag_cda_m2: float = param(0.1, 0.0, 100.0, "m^2", "body drag coefficient x area, quadratic drag")
    air_density_kgpm3: float = param(1.225, 0.0, 5.0, "kg/m^3")
    cp_height_m: float = param(0.05, -1.0, 1.0, "m", "centre of pressure above the CG (wind torque arm)")
    # the ground at Z = 0 (docs/ground.md): "contact" the landing gear's spring-damper and friction contact, "paper"
    # the paper's clamp (stops a descending vehicle, attitude free), "none"; older files' true/false: paper/none
    ground: str = field(default="contact", metadata={
        "choices": tuple(layout.GROUNDS), "legacy": ((True, "paper"), (False, "none")),
        "doc": "ground model at Z = 0: contact (landing gear), paper (the paper's clamp) or none"})
    gear_radius_m: float = param(0.3, 0.0, 10.0, "m", "CG to foot, horizontal, on the diagonals between the arms")
    gear_height_m: float = param(0.15, 0.0, 10.0, "m", "feet below the CG")
    gear_stiffness_npm: float = param(1.0e4, 1.0, 1e8, "N/m", "normal stiffness of one contact point")
    gear_damping_nspm: float = param(110.0, 0.0, 1e6, "N s/m", "normal damping of one contact point")
    gear_friction_coeff: float = param(0.5, 0.0, 5.0, "", "Coulomb friction coefficient mu of the feet")
    gear_slip_mps: float = param(0.005, 1e-4, 10.0, "m/s", "slip speed below which friction is linear (creep)")

    def hover_radps(self) -> float:
        """Rotor speed at which four healthy rotors carry the weight."""
        return float(np.sqrt(self.mass_kg * self.gravity_mps2 / (4.0 * self.lift_coeff)))

    def contact_points_m(self) -> np.ndarray:
        """(NC, 3) body (FLU) contact points, m: the four feet on the diagonals between the "+" arms, then the four
        arm tips (rotor hubs, at the CG's height)."""
        a, h, L = self.gear_radius_m / math.sqrt(2.0), self.gear_height_m, self.arm_m
        feet = [(a, -a, -h), (-a, -a, -h), (-a, a, -h), (a, a, -h)]
        arms = [(L, 0.0, 0.0), (0.0, -L, 0.0), (-L, 0.0, 0.0), (0.0, L, 0.0)]
        return np.array(feet + arms)

    def rest_z_m(self, rotor_radps: float = 0.0) -> float:
        """CG height (m, Z-up) of the level vehicle resting on its feet on the contact ground with all rotors at
        `rotor_radps`: the gear height less the static deflection (m g - thrust) / (4 k), never above it."""
        load = self.mass_kg * self.gravity_mps2 - 4.0 * self.lift_coeff * rotor_radps ** 2
        return self.gear_height_m - max(load, 0.0) / (4.0 * self.gear_stiffness_npm)

    def to_array(self) -> np.ndarray:
        """The (NP,) parameter array of `sitl.plant.dynamics`."""
        P = np.zeros(layout.NP)
        P[layout.P_M], P[layout.P_L] = self.mass_kg, self.arm_m
        P[layout.P_IXX], P[layout.P_IYY], P[layout.P_IZZ] = self.ixx_kgm2, self.iyy_kgm2, self.izz_kgm2
        P[layout.P_JR], P[layout.P_B], P[layout.P_D] = self.jr_kgm2, self.lift_coeff, self.drag_coeff
        P[layout.P_TC], P[layout.P_G], P[layout.P_OMAX] = self.rotor_tc_s, self.gravity_mps2, self.omega_max_radps
        P[layout.P_KDRAG] = 0.5 * self.air_density_kgpm3 * self.drag_cda_m2
        P[layout.P_GROUND] = layout.GROUNDS[self.ground]
        P[layout.P_ZCP] = self.cp_height_m
        P[layout.P_GK], P[layout.P_GC] = self.gear_stiffness_npm, self.gear_damping_nspm
        P[layout.P_GMU], P[layout.P_GVS] = self.gear_friction_coeff, self.gear_slip_mps
        pts = self.contact_points_m()
        P[layout.P_GREACH] = float(np.sqrt((pts ** 2).sum(axis=1)).max())
        P[layout.P_GPTS:layout.P_GPTS + 3 * layout.NC] = pts.ravel()
        return P


def load_vehicle(path: str | None = None, overrides: dict | None = None) -> VehicleConfig:
    """Vehicle from a TOML file ([vehicle] table or top level), default Table 1, with optional overrides."""
    if path is None:
        with resources.as_file(resources.files("sitl") / "vehicles" / "table1.toml") as p:
            data, source = load_toml(str(p)), "table1.toml"
    else:
        data, source = load_toml(path), path
    data = dict(data.get("vehicle", data))
    data.update(overrides or {})
    return build(VehicleConfig, data, source)
