"""Whole `l1quad` commands timed from outside, as a user waits for them (the speed issue's acceptance figures), and
the benchmark scripts of a tree, each run as a subprocess on that tree (`compare.tree_env`).

* sweep_circle / sweep_wind: `l1quad sweep SCENARIO --controller all --seeds 1-100 --workers 2` (--quick: seeds
  1-10): vehicle-seconds (runs x the scenario's 90 s) per wall second of the whole command, start-up and figures
  included; its wall time; and the sweep's own figure (results.json: its flights alone).
* sweep_circle_substeps4 / sweep_wind_substeps4: the same with `--set sim.substeps=4`, the disclosed option of
  fewer RK4 substeps (docs/speed.md, "Fewer RK4 substeps"; the default's 10 keeps every published row's bits).
* inprocess: `l1quad run circle --in-process --controller l1-nftstc`: the flight's real-time factor (results.json's
  `real_time_factor`: simulated time / the flight's wall time) and the whole command's wall time.
* help: `l1quad --help`, its wall time.
* campaign: `l1quad run wind --controller all --seeds 1-5` across the processes (--quick: seed 1): 20 runs x 90 s
  over the whole command's wall time (end-to-end real-time factor), its wall time, and the mean real-time factor
  of the flights alone.
* kernels, lockstep, realtime, sweep, mission_transfer: the tree's own benchmarks/NAME.py --json (its own, since
  they import the tree's internals), rows as `run_all.rows_of` reads them.
Every command writes into a temporary folder (`--out`), nothing into the tree.
"""
from __future__ import annotations

import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from compare import Benchmark, Tree, tree_env

PY = sys.executable
# the console script of the environment (`from ground.cli import main`): PYTHONPATH decides which tree it imports
L1QUAD = Path(PY).parent / "l1quad"
HEARTBEAT_S = 30.0  # a long run says it is still running this often


def l1quad_argv(*args: str) -> list[str]:
    """`l1quad ARGS` as the user types it (the environment's console script; its code if the script is absent)."""
    if L1QUAD.exists():
        return [str(L1QUAD), *args]
    return [PY, "-c", "import sys; from ground.cli import main; sys.exit(main(sys.argv[1:]))", *args]


def timed(argv: list[str], tree: Tree, timeout_s: float = 3600.0, log=None) -> tuple[float, str, str]:
    """Run argv on `tree` (its PYTHONPATH, its folder); (wall seconds exec -> exit, stdout, stderr). With `log`,
    a line every HEARTBEAT_S while it runs. Raises with the output's tail when it fails."""
    with tempfile.TemporaryFile("w+") as out, tempfile.TemporaryFile("w+") as err:
        t0 = time.perf_counter()
        p = subprocess.Popen(argv, cwd=tree.path, env=tree_env(tree), stdout=out, stderr=err, text=True)
        try:
            while True:
                try:
                    p.wait(timeout=HEARTBEAT_S if log else timeout_s)
                    break
                except subprocess.TimeoutExpired:
                    el = time.perf_counter() - t0
                    if el > timeout_s:
                        raise RuntimeError(f"{' '.join(argv[:4])}...: still running after {el:.0f} s") from None
                    if log:
                        log(f"    ... still running ({el:.0f} s)")
        finally:
            if p.poll() is None:
                p.kill()
                p.wait()
        wall = time.perf_counter() - t0
        out.seek(0)
        err.seek(0)
        stdout, stderr = out.read(), err.read()
    if p.returncode != 0:
        raise RuntimeError(f"{' '.join(argv)} failed ({p.returncode}):\n{stdout[-1500:]}\n{stderr[-1500:]}")
    return wall, stdout, stderr


def check_imports(tree: Tree) -> None:
    """The packages a subprocess on `tree` imports are the tree's own (not the editable install's)."""
    code = "import ground.cli, sitl, autopilot, l1quad; print(ground.cli.__file__); print(sitl.__file__)"
    _, out, _ = timed([PY, "-c", code], tree, 120)
    for f in out.split():
        if not Path(f).resolve().is_relative_to(tree.path.resolve()):
            raise RuntimeError(f"{tree.label}: imported {f}, not from {tree.path}")


def warm_up(tree: Tree) -> None:
    """A short in-process flight and a one-vehicle sweep on `tree`, so that numba's cache of that tree is written
    before anything is timed (a fresh worktree compiles every kernel once)."""
    with tempfile.TemporaryDirectory(prefix="l1quad-bench-") as out:
        timed(l1quad_argv("run", "circle", "--in-process", "--duration", "2", "--quiet", "--no-plots",
                          "--out", f"{out}/run"), tree, 900)
        timed(l1quad_argv("sweep", "wind", "--seeds", "1", "--duration", "2", "--workers", "1", "--quiet",
                          "--no-plots", "--out", f"{out}/sweep"), tree, 900)


def _results(out: str) -> dict:
    return json.loads((Path(out) / "results.json").read_text())


def _vehicle_s(runs: list) -> float:
    """The campaign's planned vehicle time: runs x the scenario's duration (a diverged run's time counts whole,
    as a user's campaign planned it)."""
    return len(runs) * max(r["sim_time_s"] for r in runs)


def sweep_command(scenario: str, log=None, sets: tuple[str, ...] = ()):
    """The benchmark of `l1quad sweep SCENARIO --controller all --seeds S --workers 2`, each of `sets` passed as
    `--set KEY=VALUE` (module docstring)."""
    def run(tree: Tree, quick: bool) -> list:
        seeds = "1-10" if quick else "1-100"
        args = ("sweep", scenario, "--controller", "all", "--seeds", seeds, "--workers", "2")
        args += tuple(a for kv in sets for a in ("--set", kv))
        label = "l1quad " + " ".join(args)
        with tempfile.TemporaryDirectory(prefix="l1quad-bench-") as out:
            wall, _, _ = timed(l1quad_argv(*args, "--out", out), tree, log=log)
            res = _results(out)
        runs = res["runs"]
        own = (res.get("sweep") or {}).get("vehicle_seconds_per_wall_s")
        return [(f"{label}: whole command", _vehicle_s(runs) / wall, "vehicle-s/s"),
                (f"{label}: wall", wall, "s"),
                (f"{label}: the sweep's own figure (its flights)", own, "vehicle-s/s")]
    return run


def inprocess_command(tree: Tree, quick: bool) -> list:
    """`l1quad run circle --in-process --controller l1-nftstc`: the flight's RTF and the command's wall time."""
    args = ("run", "circle", "--in-process", "--controller", "l1-nftstc")
    label = "l1quad " + " ".join(args)
    with tempfile.TemporaryDirectory(prefix="l1quad-bench-") as out:
        wall, _, _ = timed(l1quad_argv(*args, "--out", out), tree, 900)
        row = _results(out)["runs"][0]
    return [(f"{label}: flight RTF", row["real_time_factor"], "x"),
            (f"{label}: whole command", wall, "s")]


def help_command(tree: Tree, quick: bool) -> list:
    """`l1quad --help`: the wall time from exec to exit."""
    wall, _, _ = timed(l1quad_argv("--help"), tree, 300)
    return [("l1quad --help", wall, "s")]


def campaign_command(log=None):
    """`l1quad run wind --controller all --seeds 1-5` across the processes: end to end and the flights alone."""
    def run(tree: Tree, quick: bool) -> list:
        seeds = "1" if quick else "1-5"
        args = ("run", "wind", "--controller", "all", "--seeds", seeds)
        label = "l1quad " + " ".join(args)
        with tempfile.TemporaryDirectory(prefix="l1quad-bench-") as out:
            wall, _, _ = timed(l1quad_argv(*args, "--out", out), tree, log=log)
            runs = _results(out)["runs"]
        rtfs = [r["real_time_factor"] for r in runs if r.get("real_time_factor")]
        return [(f"{label}: {len(runs)} runs end to end", _vehicle_s(runs) / wall, "x"),
                (f"{label}: wall", wall, "s"),
                (f"{label}: flights' mean RTF", sum(rtfs) / len(rtfs) if rtfs else None, "x")]
    return run


# the tree's own benchmark scripts: name -> (arguments, arguments with --quick)
SCRIPTS = {
    "kernels": ([], []),
    "lockstep": ([], ["--quick"]),
    "realtime": ([], ["--duration", "20"]),
    "sweep": ([], []),
    "mission_transfer": ([], []),
}


# figures an earlier script named otherwise: benchmark -> {its name then: its name now} (prefixes of the figure),
# so that the same measurement is one row of the table (3136d38's controller rows are the paper profile's)
RENAMED = {"kernels": {"controller l1-nftstc step,": "controller l1-nftstc paper step,",
                       "controller stc step,": "controller stc paper step,"}}


def renamed(name: str, figure: str) -> str:
    """The figure's name now (RENAMED), for a row of an earlier script."""
    for old, new in RENAMED.get(name, {}).items():
        if figure.startswith(old):
            return new + figure[len(old):]
    return figure


def script_benchmark(name: str, rows_of, log=None):
    """The tree's benchmarks/NAME.py --json run on the tree; its rows by `rows_of(name, figures)`. A tree without
    the script has no rows (its figures show as missing)."""
    def run(tree: Tree, quick: bool) -> list:
        script = tree.path / "benchmarks" / f"{name}.py"
        if not script.exists():
            return []
        full, short = SCRIPTS[name]
        with tempfile.TemporaryDirectory(prefix="l1quad-bench-") as tmp:
            out = Path(tmp) / f"{name}.json"
            timed([PY, str(script), "--json", str(out)] + (short if quick else full), tree, log=log)
            fig = json.loads(out.read_text())
        return [(renamed(name, figure), value, unit) for _, figure, value, unit in rows_of(name, fig)]
    return run


def benchmarks(rows_of, log=None) -> dict:
    """Every benchmark by name, in the order they run: the whole commands, then the scripts."""
    out = [Benchmark("sweep_circle", sweep_command("circle", log)),
           Benchmark("sweep_wind", sweep_command("wind", log)),
           Benchmark("sweep_circle_substeps4", sweep_command("circle", log, ("sim.substeps=4",))),
           Benchmark("sweep_wind_substeps4", sweep_command("wind", log, ("sim.substeps=4",))),
           Benchmark("inprocess", inprocess_command),
           Benchmark("help", help_command),
           Benchmark("campaign", campaign_command(log))]
    out += [Benchmark(name, script_benchmark(name, rows_of, log)) for name in SCRIPTS]
    return {b.name: b for b in out}
