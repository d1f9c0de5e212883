"""Start-up: the wall time of the commands a user types before anything flies (`l1quad --help`, a subcommand's
--help, an argument error, `l1quad-ground --help`; `l1quad-ground params get` and `mission upload` of a scenario
file with no vehicle on the port: their work up to the vehicle's heartbeat, plus 0.1 s of waiting for it) and of a
whole short command (`l1quad run circle --in-process`, its flight beside it), on this tree and, with --base, on
another checkout of the project, interleaved (base, this, base, this, ...) in the same minutes; the best of
--repeat runs each. It prints figures and asserts nothing.

    .venv/bin/python benchmarks/startup.py [--base DIR] [--repeat 5] [--json FILE]

DIR is another revision's tree, e.g. `git worktree add /tmp/l1quad-base REV`. Each tree runs with its own bytecode
and numba caches in the temporary folder (PYTHONPYCACHEPREFIX, NUMBA_CACHE_DIR: a read-only checkout gets warm
caches as an installed one has), warmed by one untimed run of every command first. The commands run as the console
scripts do (`from ground.cli import main`), with PYTHONPATH=TREE.
"""
from __future__ import annotations

import argparse
import hashlib
import json
import os
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
ENTRY = {"l1quad": "ground.cli", "l1quad-ground": "ground.__main__"}
# (label, program, arguments); OUT is replaced by a fresh output folder, PORT by a free UDP port
NO_VEHICLE = ["--listen", "PORT", "--timeout", "0.1"]  # l1quad-ground's work up to the heartbeat, then 0.1 s of wait
COMMANDS = (
    ("l1quad --help", "l1quad", ["--help"]),
    ("l1quad run --help", "l1quad", ["run", "--help"]),
    ("l1quad sweep --help", "l1quad", ["sweep", "--help"]),
    ("argument error (--seed with --seeds)", "l1quad", ["run", "circle", "--seed", "1", "--seeds", "1-2"]),
    ("l1quad-ground --help", "l1quad-ground", ["--help"]),
    ("l1quad-ground mission --help", "l1quad-ground", ["mission", "--help"]),
    ("ground params get X (no vehicle, 0.1 s)", "l1quad-ground", NO_VEHICLE + ["params", "get", "MIS_TIMED"]),
    ("ground mission upload SCENARIO (idem)", "l1quad-ground", NO_VEHICLE + ["mission", "upload", "AVOIDANCE"]),
    ("run circle --in-process (default)", "l1quad", ["run", "circle", "--in-process", "--quiet", "--out", "OUT"]),
    ("run circle --in-process --no-plots", "l1quad",
     ["run", "circle", "--in-process", "--quiet", "--no-plots", "--out", "OUT"]),
)


def environment(tree: Path) -> dict:
    """The environment of a command on `tree`: its packages first, its own bytecode and numba caches."""
    key = hashlib.sha1(str(tree.resolve()).encode()).hexdigest()[:10]
    cache = Path(tempfile.gettempdir()) / f"l1quad-startup-{key}"
    env = dict(os.environ, PYTHONPATH=str(tree), PYTHONPYCACHEPREFIX=str(cache / "pyc"),
               NUMBA_CACHE_DIR=str(cache / "numba"))
    env.pop("PYTHONDONTWRITEBYTECODE", None)  # a user's install keeps its bytecode
    return env


def free_udp_port() -> int:
    """A free UDP port on 127.0.0.1 (bound and released)."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def run_once(tree: Path, program: str, args: list, workdir: Path) -> dict:
    """Run one command on `tree`: {"wall_s", "flight_s" (a run's results.json wall_time_s, else None), "rc"}."""
    out = workdir / f"out-{time.monotonic_ns()}"
    fill = {"OUT": str(out), "PORT": str(free_udp_port()), "AVOIDANCE": str(tree / "scenarios" / "avoidance.toml")}
    argv = [fill.get(a, a) for a in args]
    code = f"import sys; from {ENTRY[program]} import main; sys.argv[0] = {program!r}; sys.exit(main())"
    t0 = time.perf_counter()
    p = subprocess.run([sys.executable, "-c", code, *argv], cwd=workdir, env=environment(tree),
                       stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True, timeout=900)
    wall = time.perf_counter() - t0
    flight = None
    if (out / "results.json").exists():
        flight = sum(r["wall_time_s"] for r in json.loads((out / "results.json").read_text())["runs"])
    # --help, the argument error and no vehicle heard exit 0, 2 and 1; anything else is a failure
    if p.returncode not in (0, 2) and not (p.returncode == 1 and "no vehicle heard" in p.stderr):
        raise RuntimeError(f"{tree}: {program} {' '.join(argv)} exited {p.returncode}:\n{p.stderr[-1500:]}")
    return {"wall_s": wall, "flight_s": flight, "rc": p.returncode}


def measure(trees: dict, repeat: int) -> dict:
    """{label: {tree name: [runs]}}, the trees interleaved run by run after one untimed warm-up each."""
    res = {label: {name: [] for name in trees} for label, _, _ in COMMANDS}
    with tempfile.TemporaryDirectory(prefix="l1quad-startup-") as tmp:
        work = Path(tmp)
        for _, program, args in COMMANDS:  # bytecode and numba's cache written, not timed
            for tree in trees.values():
                run_once(tree, program, args, work)
        for _ in range(repeat):
            for label, program, args in COMMANDS:
                for name, tree in trees.items():
                    res[label][name].append(run_once(tree, program, args, work))
    return res


def best(runs: list, key: str):
    """The smallest `key` of the runs (None when no run has it)."""
    vals = [r[key] for r in runs if r[key] is not None]
    return min(vals) if vals else None


def report(res: dict, names: list) -> None:
    """Print one line per command: each tree's best wall time (and flight), and this tree's over the base's."""
    head = f"{'command':40s}" + "".join(f" {n + ' s':>10s} {'flight':>7s}" for n in names)
    print(head + ("  this/base" if len(names) > 1 else ""))
    for label, by_tree in res.items():
        line = f"{label:40s}"
        for n in names:
            w, f = best(by_tree[n], "wall_s"), best(by_tree[n], "flight_s")
            line += f" {w:10.3f} {'' if f is None else f'{f:.3f}':>7s}"
        if len(names) > 1:
            line += f"  {best(by_tree['this'], 'wall_s') / best(by_tree['base'], 'wall_s'):9.2f}"
        print(line)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--base", type=Path, help="another checkout of the project to compare with (interleaved)")
    p.add_argument("--repeat", type=int, default=5, help="timed runs of each command on each tree (default 5)")
    p.add_argument("--json", type=Path, help="also write every run's figures to this file")
    args = p.parse_args(argv)
    trees = {"base": args.base, "this": ROOT} if args.base else {"this": ROOT}
    res = measure(trees, max(1, args.repeat))
    print(f"best of {args.repeat}, wall seconds of the whole command (flight: the run's own wall_time_s)")
    report(res, list(trees))
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps({"repeat": args.repeat, "trees": {k: str(v) for k, v in trees.items()},
                                         "runs": res}, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
