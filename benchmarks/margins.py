"""Delay margins and noise tolerance of the four laws in both profiles, predicted and measured; the fault cases and
the ablation of the robust profile (`ground.research.robustness`, the section "Robustness beyond the paper" of the
report).

Run: .venv/bin/python benchmarks/margins.py [--runner sweep|processes] [--seeds 1-100] [--only PARTS]
         [--laws stc,...] [--profiles paper,robust] [--json FILE] [--figures DIR]
     PARTS (comma list, default all): predict, delay, noise, faults, ablation, figures

`sweep` (default) flies the batched sweep, the processes' flight in this process (ground.campaign.batch: the same pure
parts, the link model, the wire's rounding), on the CPUs' worker processes; `processes` flies `l1quad run`, one seed
after the other (for a spot check: the rows equal the sweep's). The figures go to --figures (docs/figures).
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from autopilot.laws.params import CONTROLLERS, PROFILES  # noqa: E402
from ground.research import plots_robustness, robustness as rb  # noqa: E402
from ground.scenario import parse_seeds  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--runner", choices=tuple(rb.RUNNERS), default="sweep")
    ap.add_argument("--seeds", default="1-100")
    ap.add_argument("--laws", default=",".join(CONTROLLERS))
    ap.add_argument("--profiles", default=",".join(PROFILES))
    ap.add_argument("--only", default="predict,delay,noise,faults,ablation,figures")
    ap.add_argument("--json", help="write the figures to this file")
    ap.add_argument("--figures", default=str(ROOT / "docs" / "figures"))
    args = ap.parse_args()
    parts = args.only.split(",")
    t0 = time.perf_counter()
    doc = rb.measure(parse_seeds(args.seeds), rb.RUNNERS[args.runner], args.laws.split(","),
                     args.profiles.split(","), parts, log=lambda s: print(s, flush=True))
    if "figures" in parts:
        out = Path(args.figures)
        doc["figures"] = [str(p) for p in plots_robustness.figures(out)]
        if "faults" in doc:
            doc["figures"].append(str(plots_robustness.faults_figure(doc["faults"], out)))
    doc["wall_s"] = time.perf_counter() - t0
    print("\n".join(rb.section(doc, doc.get("figures", ()), wall_s=doc["wall_s"])))
    if args.json:
        Path(args.json).write_text(json.dumps(doc, indent=1, default=float))


if __name__ == "__main__":
    main()
