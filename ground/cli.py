"""`l1quad`: the product's front door. `l1quad run SCENARIO` flies and scores a scenario across the processes."""
from __future__ import annotations

import argparse
import statistics
import sys
from pathlib import Path

from l1quad import procs as _deps
_deps.require("l1quad")  # before the imports below need them: a clear error, not a traceback
from autopilot.params import CONTROLLERS  # noqa: E402
from l1quad.config import ConfigError  # noqa: E402
from . import inprocess, plots, scenario as scen, sitl_cmd  # noqa: E402
from .run import RunError, print_table, run_processes, score_run, write_results  # noqa: E402


def parse_seeds(text: str) -> list[int]:
    """'3' -> [3]; '1-10' -> [1..10]; '1,4,7' -> [1, 4, 7]."""
    out: list[int] = []
    try:
        for part in text.split(","):
            if "-" in part:
                a, b = part.split("-", 1)
                out.extend(range(int(a), int(b) + 1))
            else:
                out.append(int(part))
    except ValueError:
        raise ConfigError(f"--seeds {text!r}: expected N, A-B or a comma list, e.g. --seeds 1-10") from None
    if not out:
        raise ConfigError(f"--seeds {text!r}: no seed")
    return out


def _progress_printer(label: str):
    def show(k, n):
        pct = 100.0 * k / n if n else 0.0
        print(f"\r  {label}: {k}/{n} steps ({pct:5.1f} %)", end="", file=sys.stderr, flush=True)
    return show


def cmd_run(args) -> int:
    controllers = list(CONTROLLERS) if args.controller == "all" else [args.controller]
    seeds = parse_seeds(args.seeds) if args.seeds else [args.seed]
    scenarios = []
    for seed in seeds:
        scenarios.append(scen.load(args.scenario, args.set, seed=seed if (args.seeds or args.seed is not None)
                                   else None, duration_s=args.duration))
    out = Path(args.out or f"out/{scenarios[0].name}")
    rows = []
    planned = len(scenarios) * len(controllers)
    try:
        _fly_all(args, scenarios, controllers, out, rows, planned)
    except (KeyboardInterrupt, RunError) as exc:
        # keep what finished: an honest results file that says the campaign did not complete
        why = "interrupted" if isinstance(exc, KeyboardInterrupt) else f"failed: {str(exc).splitlines()[0]}"
        path = write_results(out, rows, {"complete": False, "status": why, "planned_runs": planned})
        print(f"\nl1quad: {why}; {len(rows)}/{planned} runs kept in {path}", file=sys.stderr)
        raise
    print_table(rows)
    summary = {}
    if len(seeds) > 1:
        summary = summarize(rows)
        print("\nmean +- std over seeds " + args.seeds)
        for c, s in summary.items():
            print(f"  {c:10s} ISE {s['ise_mean']:9.2f} +- {s['ise_std']:7.2f}   IAE {s['iae_mean']:8.2f} +- "
                  f"{s['iae_std']:6.2f}   diverged {s['diverged']}/{s['runs']}")
    extra = {"complete": True, "status": "done", "planned_runs": planned}
    if summary:
        extra["summary"] = summary
    path = write_results(out, rows, extra)
    print(f"\nresults: {path}")
    return 0


def _fly_all(args, scenarios, controllers, out, rows, planned) -> None:
    """Fly every (scenario, controller); rows are appended as runs finish, results.json rewritten each time."""
    for sc in scenarios:
        telemetry_by_controller = {}
        for c in controllers:
            label = f"{sc.name} {c} seed {sc.seed}"
            progress = _progress_printer(label) if not args.quiet else None
            if args.in_process:
                truth, control, summ = inprocess.run(sc, c, progress=progress)
                telemetry_by_controller[c] = (truth, control)
                row = score_run(sc, c, truth, control, summ["status"])
                row.update(wall_time_s=summ["wall_time_s"], mode="in-process",
                           real_time_factor=row["sim_time_s"] / summ["wall_time_s"])
            else:
                row, truth, control = run_processes(sc, c, out / f"{sc.name}-{c}-s{sc.seed}",
                                                    speed=args.speed or 0.0, zenoh_connect=args.zenoh_connect,
                                                    progress=progress, pin=not args.no_pin)
                telemetry_by_controller[c] = (truth, control)
            if progress is not None:
                print("", file=sys.stderr)
            row["parameters"] = sc.resolved()
            rows.append(row)
            write_results(out, rows, {"complete": False, "status": "running", "planned_runs": planned})
        if not args.no_plots and sc is scenarios[0]:
            files = plots.figures(telemetry_by_controller, out, sc.name,
                                  obstacles=[(o.center_m, o.radius_m) for o in sc.obstacles],
                                  mass_kg=sc.vehicle.mass_kg,
                                  inertia=(sc.vehicle.ixx_kgm2, sc.vehicle.iyy_kgm2, sc.vehicle.izz_kgm2))
            print(f"figures: {len(files)} PNG files in {out}/", file=sys.stderr)


def summarize(rows: list[dict]) -> dict:
    """Mean and standard deviation of ISE and IAE per controller."""
    out = {}
    for c in dict.fromkeys(r["controller"] for r in rows):
        rs = [r for r in rows if r["controller"] == c and r.get("ise") is not None]
        ise = [r["ise"] for r in rs]
        iae = [r["iae"] for r in rs]
        out[c] = {"runs": len(rs), "ise_mean": statistics.fmean(ise), "iae_mean": statistics.fmean(iae),
                  "ise_std": statistics.stdev(ise) if len(ise) > 1 else 0.0,
                  "iae_std": statistics.stdev(iae) if len(iae) > 1 else 0.0,
                  "diverged": sum(1 for r in rs if r["diverged"])}
    return out


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="l1quad", description=__doc__)
    sub = p.add_subparsers(dest="command", required=True)
    r = sub.add_parser("run", help="fly a scenario across the processes and score it")
    r.add_argument("scenario", help="a name from scenarios/ (circle, wind, avoidance, damage) or a .toml path")
    r.add_argument("--controller", default="l1-nftstc", choices=list(CONTROLLERS) + ["all"])
    r.add_argument("--duration", type=float, help="override the scenario's duration (s)")
    r.add_argument("--seed", type=int, help="override the scenario's seed")
    r.add_argument("--seeds", help="several seeds: A-B or a comma list; reports mean and std")
    r.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="override a scenario value, e.g. --set wind.w20_mps=15.4 (repeatable)")
    r.add_argument("--out", help="output folder (default out/SCENARIO)")
    r.add_argument("--speed", type=float, help="real time at this factor instead of lockstep")
    r.add_argument("--in-process", action="store_true", help="compose the pure parts in this process (fast path)")
    r.add_argument("--no-pin", action="store_true",
                   help="leave the CPU placement of the simulator and the autopilot to the OS (default: one CPU each)")
    r.add_argument("--zenoh-connect", action="append", metavar="ENDPOINT",
                   help="use your Zenoh router instead of our loopback peer, e.g. tcp/127.0.0.1:7447")
    r.add_argument("--quiet", action="store_true", help="no progress output")
    r.add_argument("--no-plots", action="store_true", help="write no figures")
    r.set_defaults(func=cmd_run)
    sitl_cmd.add_parser(sub)
    try:
        from . import sweep as sweep_cmd
    except ImportError:  # pragma: no cover - the sweep's optional pieces are missing
        sweep_cmd = None
    if sweep_cmd is not None and hasattr(sweep_cmd, "add_parser"):
        sweep_cmd.add_parser(sub)
        from . import calibrate as calibrate_cmd
        calibrate_cmd.add_parser(sub)
    rp = sub.add_parser("report", help="fly the paper's scenarios and write the reproduction report")
    rp.add_argument("--out", default="docs", help="folder of reproduction.md and its figures (default docs)")
    rp.add_argument("--seeds", type=int, default=10, help="seeds for the scenario-1 statistics (default 10)")
    rp.add_argument("--in-process", action="store_true", help="fly scenario 1's default seed in-process too")
    rp.add_argument("--only", choices=("faults",),
                    help="regenerate one section in the existing report: faults = ISE against latency and noise")
    rp.set_defaults(func=lambda a: __import__("ground.report", fromlist=["main_report"]).main_report(a))
    return p


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return args.func(args)
    except ConfigError as exc:
        print(f"l1quad: error: {exc}", file=sys.stderr)
        return 2
    except RunError as exc:
        print(f"\nl1quad: run failed: {exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print("\nl1quad: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
