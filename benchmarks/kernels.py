"""Per-call cost of the hot kernels at one vehicle and on a batch: controller step (the paper profile, and the
robust profile compensating a 12-period loop delay), plant step (10 RK4 substeps; on the paper's ground in flight
level and tilted, on the contact ground in flight and at rest on its feet) at n = 1, 100 and 1000 vehicles (the
plant is vectorized across vehicles, so its cost per vehicle falls with n); and the Dryden wind's step of one
vehicle (the simulator's per-step budget: well under 20 us).

Run: .venv/bin/python benchmarks/kernels.py   (prints a table; --json FILE writes the figures)
Measured with time.perf_counter over many calls after a warm-up call (numba compiled and cached).
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import time

import numpy as np

from autopilot.laws import control as ctl
from autopilot.laws.params import ControllerParams, gain_vector, with_controller
from sitl.plant import dynamics as dyn
from sitl.plant.vehicle import load_vehicle
from sitl.config import WindConfig
from sitl.environment.wind import DrydenWind


# plant cases: row suffix -> (vehicle ground, CG height m, rotors, roll = pitch rad). The first is the row of earlier
# versions (the paper's ground, hovering level at 5 m: sin/cos of zero cost libm next to nothing); tilted by 0.2 rad
# in roll and pitch (libm's sines and cosines at their cost in flight); the contact ground in flight (its early exit)
# and at rest on its four feet with the rotors stopped (every stage computes four feet's forces; the arm tips are
# looked at and skipped).
PLANT_CASES = {"": ("paper", 5.0, "hover", 0.0),
               ", tilted": ("paper", 5.0, "hover", 0.2),
               ", contact ground in flight": ("contact", 5.0, "hover", 0.0),
               ", contact ground at rest": ("contact", load_vehicle().rest_z_m(), "stopped", 0.0)}


def tilted_state(model: int, z: float, rotor_radps: float, tilt: float) -> np.ndarray:
    """One vehicle at height z (m) rolled and pitched by `tilt` (rad), heading 0.3 rad, rotors at rotor_radps."""
    s = dyn.initial_state(model, (0.0, 0.0, z), 0.3, rotor_radps)
    if model == dyn.MODEL_PAPER:
        s[3] = s[4] = tilt
    else:  # the quaternion of ZYX Euler angles (tilt, tilt, 0.3)
        cr, sr, cy, sy = np.cos(tilt / 2), np.sin(tilt / 2), np.cos(0.15), np.sin(0.15)
        s[6:10] = (cr * cr * cy + sr * sr * sy, sr * cr * cy - cr * sr * sy, cr * sr * cy + sr * cr * sy,
                   cr * cr * sy - sr * sr * cy)
    return s


def per_call_us(fn, n: int) -> float:
    fn()
    t0 = time.perf_counter()
    for _ in range(n):
        fn()
    return (time.perf_counter() - t0) / n * 1e6


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--json", help="write the figures to this file")
    args = ap.parse_args()
    veh = load_vehicle()
    P = veh.to_array()
    rows = {}
    for nveh in (1, 100, 1000):
        for name, profile in (("l1-nftstc", "paper"), ("stc", "paper"), ("l1-nftstc", "robust")):
            p = dataclasses.replace(with_controller(ControllerParams(), name), profile=profile)
            G = gain_vector(p)
            C = ctl.new_state(nveh)
            C[:, ctl.C_DELAY] = 12.0
            Y = np.zeros((nveh, 12))
            R = np.zeros((nveh, 10))
            R[:, 2] = 1.0
            W = np.zeros((nveh, 4))
            D = np.zeros((nveh, ctl.ND))
            us = per_call_us(lambda G=G, C=C, Y=Y, R=R, W=W, D=D: ctl.step(G, C, Y, R, W, D),
                             max(20, 20000 // nveh))
            rows[f"controller {name} {profile} step, n={nveh}"] = us
        for model_name, model in dyn.MODELS.items():
            for case, (ground, z, rotor, tilt) in PLANT_CASES.items():
                Pg = P.copy()
                Pg[dyn.P_GROUND] = dyn.GROUNDS[ground]
                w = veh.hover_radps() if rotor == "hover" else 0.0
                s0 = tilted_state(model, z, w, tilt) if tilt else dyn.initial_state(model, (0, 0, z), 0, w)
                S = np.repeat(s0[None, :], nveh, axis=0)
                U = dyn.healthy_inputs(nveh)
                U[:, 0:4] = w
                us = min(per_call_us(lambda model=model, S=S, Pg=Pg, U=U: dyn.step(model, S, Pg, U, 0.01, 10),
                                     max(3, 5000 // nveh)) for _ in range(3))  # best of 3: a shared machine
                rows[f"plant {model_name} step (10 RK4 substeps){case}, n={nveh}"] = us
    wind = DrydenWind(WindConfig(enabled=True, w20_mps=15.0), np.random.default_rng(1))
    ticks = iter(range(10 ** 9))  # the airspeed varies from call to call, as in flight
    rows["Dryden wind step, n=1"] = min(per_call_us(lambda: wind.step(0.01, 5.0, 1.0 + 0.001 * (next(ticks) % 3)),
                                                    2000) for _ in range(5))
    width = max(len(k) for k in rows)
    print(f"{'kernel':{width}s}  {'us/call':>10s}  {'us/vehicle':>10s}")
    for k, v in rows.items():
        n = int(k.rsplit("n=", 1)[1])
        print(f"{k:{width}s}  {v:10.2f}  {v / n:10.3f}")
    if args.json:
        with open(args.json, "w") as fh:
            json.dump({"kernels_us_per_call": rows}, fh, indent=2)


if __name__ == "__main__":
    main()
