"""Fewer RK4 substeps: what the vehicle's `sim.substeps` (default 10 per 10 ms period, 1 kHz) costs in accuracy and
buys in speed, measured against the default integrator on the same seeds.

Run: .venv/bin/python benchmarks/substeps.py                  (circle and wind, 4 laws x 20 seeds, s = 20 10 5 4 2 1)
     options: --scenario NAME (repeatable), --seeds A-B, --substeps LIST (e.g. 10,5,2), --repeat N (timing rounds,
              interleaved, best of N), --json FILE

Figures, per scenario and substep count s, every law and seed flown as one batch per law (`ground.campaign.batch`):
* `max |dp|`: the largest distance, over every step, seed and law, between the vehicle's position with s substeps
  and with the default's (m); `s = 20` against 10 is the floor below which a distance is not the integrator's: the
  closed loop turns any change of the last bits (the float32 wire, the terminal surface's fractional powers) into
  millimetre-scale differences, while RK4's own error at 1 kHz is far below them (tests/test_dynamics.py checks its
  fourth order);
* `ISE max rel`: the largest |ISE_s - ISE_10| / ISE_10 over the runs (the paper's score, `ground.scoring`);
* `us/v-step` and `speed-up`: the flights' wall time per vehicle-step, best of --repeat rounds interleaved
  across s, and the default's time over it (the whole batch: plant, wind, autopilot, recording; not the scoring).
A diverged run's remainder is not compared (it counts in `diverged`). The default stays s = 10: a scenario's
`--set substeps=N` is the option (`docs/speed.md`).
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

DEFAULT = 10


def _fly(sc, controllers, seeds):
    """{controller: (positions (steps, n, 3), ISE per seed, end step per seed)} and the wall time of the batches."""
    from ground.campaign import batch
    out, wall = {}, 0.0
    p = batch.TRUTH_SCORED.index(batch.TI["pos_m_x"])
    for c in controllers:
        t0 = time.perf_counter()
        rec, end, _ = batch.fly(sc, c, seeds)
        wall += time.perf_counter() - t0
        ise = [row["ise"] for row in batch.score_batch(sc, c, seeds, rec, end)]  # as a sweep scores its runs
        out[c] = (rec.truth[:, :, p:p + 3].copy(), ise, end.copy())
    return out, wall


def measure(name: str, seeds, substeps, repeat: int) -> list[dict]:
    """The figures of one scenario (module docstring), one dict per substep count."""
    import numpy as np
    from autopilot.laws.catalog import CONTROLLERS
    from ground import scenario as scen
    from ground.campaign import batch
    scs = {s: scen.load(name, [f"substeps={s}"]) for s in sorted(set(substeps) | {DEFAULT})}
    for sc in scs.values():  # numba's kernels loaded before anything is timed
        batch.run_batch(sc, "stc", [seeds[0]])
    flights, best = {}, {s: float("inf") for s in scs}
    for _ in range(max(1, repeat)):
        for s, sc in scs.items():  # rounds interleaved: other load slows every s alike
            flights[s], wall = _fly(sc, list(CONTROLLERS), seeds)
            best[s] = min(best[s], wall)
    steps = scs[DEFAULT].sim.steps * len(seeds) * len(CONTROLLERS)
    ref = flights[DEFAULT]
    rows = []
    for s in scs:
        dp, rel, diverged = 0.0, 0.0, 0
        for c, (pos, ise, end) in flights[s].items():
            rpos, rise, rend = ref[c]
            for i in range(len(seeds)):
                k = int(min(end[i], rend[i]))
                diverged += int(end[i] < scs[s].sim.steps)
                if k:
                    dp = max(dp, float(np.max(np.linalg.norm(pos[:k, i] - rpos[:k, i], axis=1))))
                if np.isfinite(ise[i]) and np.isfinite(rise[i]) and rise[i] > 0:
                    rel = max(rel, abs(ise[i] - rise[i]) / rise[i])
        rows.append({"scenario": name, "substeps": s, "max_dp_m": dp, "ise_max_rel": rel, "diverged": diverged,
                     "us_per_vehicle_step": best[s] / steps * 1e6, "speed_up": best[DEFAULT] / best[s]})
    return rows


def main(argv=None) -> int:
    from ground import scenario as scen
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--scenario", action="append", help="scenario name (repeatable; default circle and wind)")
    ap.add_argument("--seeds", default="1-20")
    ap.add_argument("--substeps", default="20,10,5,4,2,1")
    ap.add_argument("--repeat", type=int, default=2)
    ap.add_argument("--json", type=Path)
    args = ap.parse_args(argv)
    seeds = scen.parse_seeds(args.seeds)
    substeps = [int(x) for x in args.substeps.split(",")]
    rows = []
    for name in args.scenario or ["circle", "wind"]:
        rows += measure(name, seeds, substeps, args.repeat)
    print(f"{'scenario':9s} {'substeps':>8s} {'max |dp| m':>12s} {'ISE max rel':>12s} {'diverged':>8s} "
          f"{'us/v-step':>10s} {'speed-up':>8s}")
    for r in rows:
        print(f"{r['scenario']:9s} {r['substeps']:8d} {r['max_dp_m']:12.3e} {r['ise_max_rel']:12.3e} "
              f"{r['diverged']:8d} {r['us_per_vehicle_step']:10.2f} {r['speed_up']:8.2f}")
    if args.json:
        args.json.write_text(json.dumps(rows, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
