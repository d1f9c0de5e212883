"""What the robustness study's fault cases cost a batch: the flights' wall time per vehicle-step of the wind scenario
with each case of `ground.research.robustness` (link latency, jitter and loss, ODOMETRY noise), against the same
batch without faults, in one process.

Run: .venv/bin/python benchmarks/faulted.py               (l1-nftstc, paper and robust profiles, seeds 1-100, 20 s)
     options: --controller NAME, --profile paper|robust (repeatable), --seeds A-B, --duration S, --repeat N
              (rounds interleaved across the cases, best of N), --json FILE

Figures, per profile and case: `us/v-step`, the batch's flights (`ground.campaign.batch.fly`: plant, wind, link
model, autopilot, recording; not the scoring, not start-up) per vehicle-step, and `x nominal`, that over the
profile's case without faults; `diverged`, the runs the simulator ended early (a diverged vehicle flies no more
steps, so its batch's time per vehicle-step is over the steps flown). Why a case costs more: docs/speed.md ("The
report's faulted flights").
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

# the study's acceptance cases, and one latency beyond the paper profile's L1 delay margins
EXTRA_CASES = {"60 ms": (60, 0, 0.0, 0)}


def measure(controller: str, profiles, seeds, duration_s: float, repeat: int) -> list[dict]:
    """One dict per (profile, case) (module docstring)."""
    from ground import scenario as scen
    from ground.campaign import batch
    from ground.research import robustness as rob
    cases = dict(rob.CASES, **EXTRA_CASES)
    scs = {(p, name): scen.load(rob.SCENARIO, rob.case_sets(lat, jit, loss, k, profile=p)
                                + [f"duration_s={duration_s:g}"])
           for p in profiles for name, (lat, jit, loss, k) in cases.items()}
    for sc in scs.values():  # numba's kernels loaded before anything is timed
        batch.fly(sc, controller, [seeds[0]])
    best = {key: float("inf") for key in scs}
    steps = {}
    for _ in range(max(1, repeat)):
        for key, sc in scs.items():  # rounds interleaved: other load slows every case alike
            t0 = time.perf_counter()
            _, end, _ = batch.fly(sc, controller, seeds)
            best[key] = min(best[key], time.perf_counter() - t0)
            steps[key] = (int(end.sum()), int((end < sc.sim.steps).sum()))
    out = []
    for (p, name), wall in best.items():
        flown, diverged = steps[(p, name)]
        us = wall / flown * 1e6
        nominal = best[(p, "nominal")] / steps[(p, "nominal")][0] * 1e6
        out.append({"profile": p, "case": name, "us_per_vehicle_step": us, "x_nominal": us / nominal,
                    "diverged": diverged, "runs": len(seeds)})
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--controller", default="l1-nftstc")
    ap.add_argument("--profile", action="append", choices=("paper", "robust"))
    ap.add_argument("--seeds", default="1-100")
    ap.add_argument("--duration", type=float, default=20.0)
    ap.add_argument("--repeat", type=int, default=2)
    ap.add_argument("--json", type=Path)
    args = ap.parse_args(argv)
    from ground.scenario import parse_seeds
    seeds = parse_seeds(args.seeds)
    rows = measure(args.controller, args.profile or ["paper", "robust"], seeds, args.duration, args.repeat)
    print(f"{args.controller}, wind, {len(seeds)} vehicles x {args.duration:g} s, one process, best of {args.repeat}")
    print(f"{'profile':8s} {'case':28s} {'us/v-step':>10s} {'x nominal':>10s} {'diverged':>9s}")
    for r in rows:
        print(f"{r['profile']:8s} {r['case']:28s} {r['us_per_vehicle_step']:10.2f} {r['x_nominal']:10.2f} "
              f"{r['diverged']:>4d}/{r['runs']}")
    if args.json:
        args.json.write_text(json.dumps(rows, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
