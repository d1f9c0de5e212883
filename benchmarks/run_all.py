"""All benchmarks, one table; with --base REV, each figure beside the same figure on REV, measured in the same
session (the runs interleaved), with their ratio.

Run: .venv/bin/python benchmarks/run_all.py                (everything once on this tree: the whole commands and
                                                            the scripts, tens of minutes; `make bench`)
     .venv/bin/python benchmarks/run_all.py --base 3136d38 (the speed selection on REV and on this tree, best of 3)
     .venv/bin/python benchmarks/run_all.py --base 3136d38 --quick   (the same, smaller: a smoke run)
     options: --only NAME (repeatable; the names below), --repeat N (rounds on each tree; default 3 with --base,
              else 1), --head REV (instead of this working tree), --quick, --json FILE (default
              out/benchmarks.json; with --base out/benchmarks-vs-base.json)

Benchmarks (benchmarks/commands.py says what each measures):
  whole commands: sweep_circle, sweep_wind (`l1quad sweep ... --controller all --seeds 1-100 --workers 2`),
                  sweep_circle_substeps4, sweep_wind_substeps4 (the same with `--set sim.substeps=4`),
                  inprocess (`l1quad run circle --in-process`), help (`l1quad --help`), campaign
                  (`l1quad run wind --controller all --seeds 1-5` across the processes);
  scripts: kernels, lockstep, realtime, sweep, mission_transfer (benchmarks/NAME.py, each on its own documents its
           figures).
  The speed selection (the default with --base): the whole commands, kernels and lockstep. --quick: sweeps of
  seeds 1-10, the campaign on seed 1, lockstep --quick, realtime 20 s.

With --base, REV is checked out in a temporary git worktree (removed afterwards; an existing folder is used as it
is), and every benchmark runs as a subprocess on one tree at a time, with PYTHONPATH set to that tree and its
working directory in it, so each tree's own code is what runs (checked before anything is timed); the scripts are
each tree's own. Each tree is warmed up first (numba's cache of a fresh checkout). The benchmarks run one after
the other, rounds interleaved (base, head, base, head, ...): a figure is the best of its rounds, the ratio is
head / base and the speed-up above 1 means the head is faster (benchmarks/compare.py). The machine has two cores:
other load slows both trees in the same minutes, so read the ratios rather than the figures.
"""
from __future__ import annotations

import argparse
import contextlib
import json
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
sys.path.insert(0, str(HERE))

import commands  # noqa: E402
import compare  # noqa: E402

ORDER = ("sweep_circle", "sweep_wind", "sweep_circle_substeps4", "sweep_wind_substeps4", "inprocess", "help",
         "campaign", "kernels", "lockstep", "realtime", "sweep", "mission_transfer")
SPEED = ("sweep_circle", "sweep_wind", "sweep_circle_substeps4", "sweep_wind_substeps4", "inprocess", "help",
         "campaign", "kernels", "lockstep")


def rows_of(name: str, fig: dict) -> list[tuple[str, str, float | None, str]]:
    """(benchmark, figure, value, unit) rows of one benchmark's JSON."""
    rows = []
    if name == "kernels":
        for k, v in fig.get("kernels_us_per_call", {}).items():
            n = int(k.rsplit("n=", 1)[1]) if "n=" in k else 1
            rows.append((name, k, v, "µs/call"))
            if n > 1:
                rows.append((name, k.replace(f", n={n}", f", per vehicle (n={n})"), v / n, "µs"))
    elif name == "lockstep":
        for k, v in fig.get("per_call_us", {}).items():
            rows.append((name, k, v, "µs/call"))
        for kind in ("plain", "zenoh"):
            best = fig.get(f"lockstep_{kind}", {}).get("best")
            if best:
                label = "with Zenoh" if kind == "zenoh" else "without Zenoh"
                rows.append((name, f"lockstep 90 s {best.get('scenario', 'circle')} {label}: loop RTF",
                             best["loop_rtf"], "x"))
                rows.append((name, f"lockstep {label}: loop time per step", best["loop_us_per_step"], "µs"))
                if "steady_us_per_step" in best:
                    rows.append((name, f"lockstep {label}: steady time per step", best["steady_us_per_step"],
                                 "µs"))
        for scenario, runs in fig.get("l1quad_run", {}).items():
            cli = runs["best"]
            rows.append((name, f"l1quad run {scenario}: flight RTF (steady state)", cli["flight_rtf"], "x"))
            rows.append((name, f"l1quad run {scenario}: run RTF (processes spawned -> exited)", cli["run_rtf"], "x"))
            rows.append((name, f"l1quad run {scenario}: command wall (exec -> exit)", cli["command_wall_s"], "s"))
    elif name == "realtime":
        r = fig.get("realtime", {})
        for key, label in (("autopilot_period_error_us", "autopilot 100 Hz loop period error"),
                           ("autopilot_step_latency_us", "autopilot step, sensor in -> actuator out"),
                           ("sensor_to_actuator_latency_us", "sensor-to-actuator latency (at the simulator)"),
                           ("sim_to_autopilot_us", "  part: sensors sent -> in at the autopilot"),
                           ("autopilot_to_sim_us", "  part: actuator sent -> read by the simulator"),
                           ("sim_period_error_us", "simulator period error"),
                           ("sim_step_us", "simulator step wall time")):
            d = r.get(key) or {}
            for q in ("p50", "p99", "max"):
                if d.get(q) is not None:
                    rows.append((name, f"{label} {q}", d[q], "µs"))
        if r:
            rows.append((name, f"missed deadlines (of {r['periods']} periods)", r["missed_deadlines"], ""))
            rows.append((name, "autopilot periods > 1.5 T_s", r["autopilot_overruns"], ""))
            if r.get("steal_pct") is not None:
                rows.append((name, "CPU steal during the run", r["steal_pct"], "%"))
    elif name == "sweep":
        c = fig.get("campaign")
        if c:
            rows.append((name, f"{c['seeds']} seeds x {c['duration_s']:g} s wind on {c['workers']} workers: wall",
                         c["wall_s"], "s"))
            rows.append((name, "throughput", c["vehicle_s_per_wall_s"], "vehicle-s/s"))
        for k, v in (fig.get("profile") or {}).get("us_per_vehicle_step", {}).items():
            rows.append((name, f"batch of 100, per vehicle-step: {k}", v, "µs"))
        for n, v in (fig.get("batch_scaling") or {}).get("vehicle_s_per_wall_s_one_process", {}).items():
            rows.append((name, f"one process, batch of {n}", v, "vehicle-s/s"))
    elif name == "mission_transfer":
        for key, label in (("lossy_upload_s", "6-item upload, 3 messages lost once"),
                           ("cancelled_upload_s", "upload whose item 1 never arrives: the cancel")):
            for q in ("median", "max"):
                if key in fig:
                    rows.append((name, f"{label} {q}", fig[key][q], "s"))
    return rows


def print_values(records, file=None) -> None:
    """The table of one tree: benchmark | figure | value | unit."""
    file = file or sys.stdout
    w = max([len(r["figure"]) for r in records] + [10])
    bw = max([len(r["benchmark"]) for r in records] + [9])
    print(f"{'benchmark':{bw}s}  {'figure':{w}s}  {'value':>11s}  unit", file=file)
    print("-" * (w + bw + 25), file=file)
    for r in records:
        v = r["head"]
        v = f"{v:11.2f}" if isinstance(v, float) else f"{'-' if v is None else v!s:>11s}"
        print(f"{r['benchmark']:{bw}s}  {r['figure']:{w}s}  {v}  {r['unit']}", file=file)


def log(msg: str) -> None:
    print(msg, file=sys.stderr, flush=True)


def parse_args(argv):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--base", metavar="REV", help="the revision (or folder) to measure beside this tree")
    ap.add_argument("--head", metavar="REV", help="measure REV (or a folder) instead of this working tree")
    ap.add_argument("--quick", action="store_true", help="the smoke-run sizes (module docstring)")
    ap.add_argument("--only", choices=ORDER, action="append", metavar="NAME",
                    help=f"run only these (repeatable): {', '.join(ORDER)}")
    ap.add_argument("--repeat", type=int, help="rounds on each tree, best kept (default 3 with --base, else 1)")
    ap.add_argument("--json", help="combined figures file (default out/benchmarks.json, with --base "
                    "out/benchmarks-vs-base.json)")
    args = ap.parse_args(argv)
    if args.repeat is not None and args.repeat < 1:
        ap.error(f"--repeat {args.repeat}: expected a whole number >= 1")
    return args


def _tree_info(t: compare.Tree) -> dict:
    return {"rev": t.rev, "commit": t.commit, "path": str(t.path)}


def measure(args, path: Path) -> dict:
    """Check out the trees, check what they import, warm them up, run the rounds; the figures as a dict, also
    written to `path` after each benchmark (`"complete": false` until the last)."""
    names = [n for n in ORDER if n in (args.only or (SPEED if args.base else ORDER))]
    repeat = args.repeat or (3 if args.base else 1)
    table = commands.benchmarks(rows_of, log)
    with contextlib.ExitStack() as stack:
        trees = []
        if args.base:
            trees.append(stack.enter_context(compare.checkout("base", args.base, ROOT)))
        trees.append(stack.enter_context(compare.checkout("head", args.head, ROOT)) if args.head
                     else compare.working_tree("head", ROOT))
        result = {"quick": args.quick, "repeat": repeat, "benchmarks": names, "complete": False,
                  "trees": {t.label: _tree_info(t) for t in trees}, "figures": [], "errors": []}

        def save(samples, errors):
            result.update(figures=compare.figures(samples, ("base" if args.base else "head", "head")), errors=errors)
            path.write_text(json.dumps(result, indent=2))

        for t in trees:
            log(f"{t.label}: {t.rev} at {t.commit[:10]} ({t.path}): checking imports, warming up...")
            commands.check_imports(t)
            commands.warm_up(t)
        save(*compare.run_rounds([table[n] for n in names], trees, repeat, args.quick, log, done=save))
    return result


def main(argv=None) -> int:
    args = parse_args(argv)
    path = Path(args.json or ROOT / "out" / ("benchmarks-vs-base.json" if args.base else "benchmarks.json"))
    path.parent.mkdir(parents=True, exist_ok=True)
    result = measure(args, path)
    result["complete"] = True
    path.write_text(json.dumps(result, indent=2))
    if args.base:
        compare.print_table(result["figures"])
    else:
        print_values(result["figures"])
    for e in result["errors"]:
        print(f"failed: {e['benchmark']} on {e['tree']} (round {e['round']}): {e['error'].splitlines()[0]}")
    print(f"\nfigures: {path}")
    return 1 if result["errors"] else 0


if __name__ == "__main__":
    sys.exit(main())
