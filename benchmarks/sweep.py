"""Sweep throughput: simulated vehicle-seconds per wall second of `l1quad sweep`, and where a batch spends its time.

Run: .venv/bin/python benchmarks/sweep.py            (200 seeds of the 90 s wind scenario on 2 local workers)
     options: --seeds A-B, --duration S, --workers N, --controller NAME, --set KEY=VALUE (the scenario, e.g.
              another wind model), --no-profile, --json FILE

Figures:
* campaign: `ground.campaign.sweep.sweep` over the seeds (the work of `l1quad sweep` without its start-up, results
  file and figures): wall time, vehicle-seconds per wall second (target >= 1000 on two cores: 200 seeds of the 90 s
  wind scenario in under 18 s), and the same per process;
* profile (one process, one batch of 100 vehicles over 10 s of the scenario): µs per vehicle-step of each call a
  batch's period makes period by period (`batch.fly(..., fused=False)`: the plant with the wind, the autopilot's
  step, the ODOMETRY in, the recording; the rest: the period's own Python and the link), timed by wrapping them (a
  part no longer called is an error), and the same flight's total with its steady periods in one call each (the
  default, `ground.campaign.kernels._period`, whose parts no wrapper sees);
* batch size: single-process throughput at 1, 10 and 100 vehicles per batch (the vectorization's gain).
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))


def campaign(seeds, duration_s, workers, controller, sets=()) -> dict:
    from ground.campaign import executors, sweep
    from ground import scenario as scen
    sc = scen.load("wind", list(sets), duration_s=duration_s)
    executors.warm_up(sc, controller)
    t0 = time.perf_counter()
    rows, info = sweep.sweep(sc, [controller], seeds, workers=workers)
    wall = time.perf_counter() - t0
    vs = sum(r["sim_time_s"] for r in rows)
    return {"scenario": "wind", "controller": controller, "seeds": len(seeds), "duration_s": duration_s,
            "workers": workers, "batches": info["batches"], "wall_s": wall, "vehicle_s": vs,
            "vehicle_s_per_wall_s": vs / wall, "vehicle_s_per_wall_s_per_worker": vs / wall / workers,
            "diverged": sum(1 for r in rows if r["diverged"])}


def profile(n: int = 100, duration_s: float = 10.0, controller: str = "l1-nftstc", sets=()) -> dict:
    """µs per vehicle-step of each part of a batch's flight period by period (kernels wrapped with timers), and the
    total of the same flight fused (the module docstring)."""
    from autopilot.flight import Autopilot
    from ground.campaign import batch
    from ground import scenario as scen
    from sitl.sim import SimBatch

    sc = scen.load("wind", list(sets), duration_s=duration_s)
    seeds = list(range(1, n + 1))
    batch.fly(sc, controller, [1])
    t0 = time.perf_counter()
    batch.fly(sc, controller, seeds)
    fused = time.perf_counter() - t0
    # the calls a batch's period makes, each one kernel or the autopilot's step (`ground.campaign.batch._Batch`)
    parts = {"plant, wind, disturbances (SimBatch.advance)": (SimBatch, "advance"),
             "autopilot step: modes, reference, law (Autopilot.step)": (Autopilot, "step"),
             "ODOMETRY in (Autopilot.odometry)": (Autopilot, "odometry"),
             "truth recorded, ODOMETRY out (Recorder.record_truth)": (batch.Recorder, "record_truth"),
             "control recorded (Recorder.record_control)": (batch.Recorder, "record_control")}
    acc = dict.fromkeys(parts, 0.0)
    calls = dict.fromkeys(parts, 0)
    saved = {name: getattr(cls, attr) for name, (cls, attr) in parts.items()}

    def timed(name, fn):
        def wrapper(*a, **k):
            t0 = time.perf_counter()
            out = fn(*a, **k)
            acc[name] += time.perf_counter() - t0
            calls[name] += 1
            return out
        return wrapper

    for name, (cls, attr) in parts.items():
        setattr(cls, attr, timed(name, saved[name]))
    try:
        t0 = time.perf_counter()
        batch.fly(sc, controller, seeds, fused=False)
        total = time.perf_counter() - t0
    finally:
        for name, (cls, attr) in parts.items():
            setattr(cls, attr, saved[name])
    missing = [name for name, c in calls.items() if c == 0]
    if missing:  # a part the batch no longer calls would read as free
        raise RuntimeError(f"the batch did not call {', '.join(missing)}: update benchmarks/sweep.py's parts")
    vsteps = n * sc.sim.steps
    out = {k: v / vsteps * 1e6 for k, v in acc.items()}
    out["rest (the period's Python, link)"] = (total - sum(acc.values())) / vsteps * 1e6
    out["total"] = total / vsteps * 1e6
    out["total, the steady periods in one call each"] = fused / vsteps * 1e6
    return {"batch": n, "duration_s": duration_s, "us_per_vehicle_step": out}


def batch_scaling(duration_s: float = 5.0, controller: str = "l1-nftstc", sets=()) -> dict:
    from ground.campaign import batch
    from ground import scenario as scen
    sc = scen.load("wind", list(sets), duration_s=duration_s)
    batch.run_batch(sc, controller, [1])
    out = {}
    for n in (1, 10, 100):
        t0 = time.perf_counter()
        batch.run_batch(sc, controller, list(range(1, n + 1)))
        wall = time.perf_counter() - t0
        out[str(n)] = n * duration_s / wall
    return {"duration_s": duration_s, "vehicle_s_per_wall_s_one_process": out}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seeds", default="1-200", help="seeds of the campaign (default 1-200)")
    ap.add_argument("--duration", type=float, default=90.0, help="simulated seconds per run (default 90)")
    ap.add_argument("--workers", type=int, default=os.cpu_count() or 1, help="local worker processes")
    ap.add_argument("--controller", default="l1-nftstc")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                    help="override a value of the wind scenario, e.g. --set wind.coupling='\"drag\"'")
    ap.add_argument("--no-profile", action="store_true", help="only the campaign")
    ap.add_argument("--json", help="write the figures to this file")
    args = ap.parse_args(argv)
    from ground.scenario import parse_seeds
    seeds = parse_seeds(args.seeds)
    result = {}
    c = result["campaign"] = campaign(seeds, args.duration, args.workers, args.controller, args.set)
    print(f"sweep {c['scenario']} {c['controller']}: {c['seeds']} seeds x {c['duration_s']:g} s on {c['workers']} "
          f"workers ({c['batches']} batches): {c['wall_s']:.2f} s wall, {c['vehicle_s_per_wall_s']:.0f} "
          f"vehicle-s per s ({c['vehicle_s_per_wall_s_per_worker']:.0f} per worker), {c['diverged']} diverged")
    if not args.no_profile:
        p = result["profile"] = profile(controller=args.controller, sets=args.set)
        print(f"one batch of {p['batch']} vehicles, µs per vehicle-step:")
        for k, v in p["us_per_vehicle_step"].items():
            print(f"  {k:58s} {v:7.2f}")
        s = result["batch_scaling"] = batch_scaling(controller=args.controller, sets=args.set)
        print("one process, vehicle-s per s by batch size: " +
              ", ".join(f"{n}: {v:.0f}" for n, v in s["vehicle_s_per_wall_s_one_process"].items()))
    if args.json:
        Path(args.json).write_text(json.dumps(result, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
