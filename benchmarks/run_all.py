"""All benchmarks, one table: kernels, lockstep, real time, sweep, mission transfer (each script run as a
subprocess with --json).

Run: .venv/bin/python benchmarks/run_all.py                (everything: several minutes, two 90 s real-time-ish
                                                            parts; `make bench`)
     .venv/bin/python benchmarks/run_all.py --quick        (lockstep --quick, 20 s real time, same sweep)
     options: --only kernels|lockstep|realtime|sweep|mission_transfer (repeatable),
              --json FILE (default out/benchmarks.json)

Each script also runs on its own and documents its figures: benchmarks/kernels.py, lockstep.py, realtime.py,
sweep.py and mission_transfer.py. The benchmarks run one after the other (the machine has two cores; nothing else
should run meanwhile).
"""
from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
PY = sys.executable
ORDER = ("kernels", "lockstep", "realtime", "sweep", "mission_transfer")


def commands(quick: bool) -> dict:
    return {
        "kernels": [],
        "lockstep": ["--quick"] if quick else [],
        "realtime": ["--duration", "20"] if quick else [],
        "sweep": [],
        "mission_transfer": [],
    }


def run_one(name: str, extra: list[str], timeout_s: float = 1800.0) -> tuple[dict, float, str]:
    """Run benchmarks/NAME.py with --json; (its figures, wall seconds, its printed output)."""
    with tempfile.TemporaryDirectory(prefix="l1quad-bench-") as tmp:
        out = Path(tmp) / f"{name}.json"
        t0 = time.perf_counter()
        p = subprocess.run([PY, str(HERE / f"{name}.py"), "--json", str(out)] + extra, cwd=ROOT,
                           capture_output=True, text=True, timeout=timeout_s)
        wall = time.perf_counter() - t0
        if p.returncode != 0 or not out.exists():
            raise RuntimeError(f"benchmarks/{name}.py failed ({p.returncode}):\n{p.stdout[-1500:]}\n"
                               f"{p.stderr[-1500:]}")
        return json.loads(out.read_text()), wall, p.stdout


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


def print_table(rows, file=sys.stdout) -> None:
    w = max([len(r[1]) for r in rows] + [10])
    print(f"{'benchmark':9s}  {'figure':{w}s}  {'value':>11s}  unit", file=file)
    print("-" * (w + 32), file=file)
    for bench, figure, value, unit in rows:
        v = f"{value:11.2f}" if isinstance(value, float) else f"{value!s:>11s}"
        print(f"{bench:9s}  {figure:{w}s}  {v}  {unit}", file=file)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true", help="shorter lockstep and real-time parts")
    ap.add_argument("--only", choices=ORDER, action="append", help="run only these (repeatable)")
    ap.add_argument("--json", default=str(ROOT / "out" / "benchmarks.json"), help="combined figures file")
    args = ap.parse_args(argv)
    cmds = commands(args.quick)
    result = {"quick": args.quick, "benchmarks": {}, "wall_s": {}}
    rows = []
    for name in ORDER:
        if args.only and name not in args.only:
            continue
        print(f"running benchmarks/{name}.py {' '.join(cmds[name])}...", file=sys.stderr, flush=True)
        fig, wall, _ = run_one(name, cmds[name])
        result["benchmarks"][name] = fig
        result["wall_s"][name] = wall
        rows += rows_of(name, fig)
    result["table"] = [{"benchmark": b, "figure": f, "value": v, "unit": u} for b, f, v, u in rows]
    print_table(rows)
    path = Path(args.json)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(result, indent=2))
    print(f"\nfigures: {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
