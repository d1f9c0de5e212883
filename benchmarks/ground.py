"""The ground campaign (ground.campaign.groundcampaign): for every law and both profiles, seeded cycles of arm -> wait
-> takeoff -> a leg in light wind -> land or RTL -> auto-disarm -> arm -> wait -> auto-disarm, flown by the batch
engine; prints, per law and profile, the flips, the largest tilt and drift on the ground and the auto-disarms'
lateness against their parameters (vehicle time), and writes them to out/ground_campaign.json.

    .venv/bin/python benchmarks/ground.py [--seeds 1-100] [--model rigid-body]
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from autopilot.laws.params import CONTROLLERS  # noqa: E402
from ground.campaign import groundcampaign as gc  # noqa: E402
from ground.scenario import parse_seeds  # noqa: E402


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--seeds", default="1-100", help="seeds, one cycle each (default 1-100)")
    p.add_argument("--model", default="rigid-body", choices=("paper", "rigid-body"))
    p.add_argument("--out", default=str(ROOT / "out" / "ground_campaign.json"))
    args = p.parse_args(argv)
    seeds = parse_seeds(args.seeds)
    rows = []
    print(f"{'law':10s} {'profile':7s} {'cycles':>6s} {'done':>5s} {'flips':>5s} {'tilt_gnd_deg':>12s} "
          f"{'drift_gnd_m':>11s} {'disarms':>7s} {'late_min_s':>10s} {'late_max_s':>10s} {'wall_s':>7s}")
    for profile in ("paper", "robust"):
        for law in CONTROLLERS:
            t0 = time.perf_counter()
            s = gc.summary(gc.run(law, profile, seeds, model=args.model))
            s.update(law=law, profile=profile, wall_s=time.perf_counter() - t0)
            rows.append(s)
            print(f"{law:10s} {profile:7s} {s['cycles']:6d} {s['finished']:5d} {s['flips']:5d} "
                  f"{s['max_ground_tilt_deg']:12.3f} {s['max_ground_drift_m']:11.4f} {s['disarms']:7d} "
                  f"{s['disarm_late_min_s']:10.2e} {s['disarm_late_max_s']:10.2e} {s['wall_s']:7.1f}", flush=True)
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps({"seeds": args.seeds, "model": args.model, "rows": rows}, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
