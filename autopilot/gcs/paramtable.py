"""The vehicle's parameter table: the parameters the GCS server owns (missions, guidance, navigation as PX4 names
it, failsafes, the ground phase, the battery) with their defaults and metadata, built from the configurations alone.

Apart from `autopilot.gcs.server` (which re-exports both functions), so that a tool reads the table without the
server's imports: `l1quad-ground params` labels values with it and loads no numba (tests/test_cli_startup.py).
"""
from __future__ import annotations

import dataclasses

from autopilot.battery import PARAMS as BATTERY_PARAMS, BatteryConfig
from autopilot.failsafe import PARAMS as FAILSAFE_PARAMS, FailsafeConfig
from autopilot.gcs.paramserver import INT32, REAL32, ParamServer
from autopilot.groundphase import PARAMS as GROUND_PARAMS, GroundConfig
from autopilot.navigator.guidance import GuidanceConfig
from autopilot.navigator.navigation import NAV_PARAMS, NavConfig


def register_vehicle_params(params: ParamServer, nav: NavConfig | None = None,
                            failsafe: FailsafeConfig | None = None, ground: GroundConfig | None = None,
                            battery: BatteryConfig | None = None) -> ParamServer:
    """Register the parameters the GCS server owns (missions, guidance, navigation as PX4 names it, failsafes, the
    ground phase, the battery) on `params`, with their defaults from `nav`, `failsafe`, `ground` and `battery`."""
    g = GuidanceConfig()
    nav = nav if nav is not None else NavConfig()
    failsafe = failsafe if failsafe is not None else FailsafeConfig()
    ground = ground if ground is not None else GroundConfig()
    reg = params.register
    reg("MIS_TIMED", 0, 0, 1, "", "mission as a timed reference from its first item (paper scenarios)", INT32)
    reg("MIS_TAKEOFF_ALT", 2.5, 0.5, 100.0, "m", "takeoff altitude when none is given")
    reg("GUID_ENABLE", 1, 0, 1, "", "potential-field guidance around exclusion fences", INT32)
    reg("GUID_CS", g.c_s_mps, 0.01, 50.0, "m/s", "attractive gradient C_s")
    reg("GUID_LS", g.l_s_m2, 1e-4, 100.0, "m^2", "attractive smoothing L_s")
    reg("GUID_CR", g.c_r_m2ps, 0.0, 1000.0, "m^2/s", "repulsive magnitude C_r")
    reg("GUID_LR", g.l_r_m2, 1e-3, 100.0, "m^2", "repulsive width L_r")
    reg("GUID_AT_VEH", int(g.gradient_at == "vehicle"), 0, 1, "", "potential gradients at the vehicle's position "
        "(1, the paper's words) or at the guide point (0)", INT32)
    meta = {f.name: f.metadata for f in dataclasses.fields(NavConfig)}
    for name, fname in NAV_PARAMS.items():
        md, value = meta[fname], getattr(nav, fname)
        reg(name, value, md["lo"], md["hi"], md["unit"], md["doc"], INT32 if isinstance(value, int) else REAL32)
    battery = battery if battery is not None else BatteryConfig()
    for table, cfg in ((FAILSAFE_PARAMS, failsafe), (BATTERY_PARAMS, battery)):
        meta = {f.name: f.metadata for f in dataclasses.fields(cfg)}
        for name, (fname, is_int) in table.items():
            md = meta[fname]
            reg(name, getattr(cfg, fname), md["lo"], md["hi"], md["unit"], md["doc"], INT32 if is_int else REAL32)
    meta = {f.name: f.metadata for f in dataclasses.fields(GroundConfig)}
    for name, fname in GROUND_PARAMS.items():
        md = meta[fname]
        reg(name, getattr(ground, fname), md["lo"], md["hi"], md["unit"], md["doc"], REAL32)
    return params


def parameter_table() -> ParamServer:
    """Every parameter of this vehicle with its defaults and metadata (for tools; no links, no core)."""
    return register_vehicle_params(ParamServer())
