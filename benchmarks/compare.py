"""The same benchmarks on two trees in one session (`benchmarks/run_all.py --base REV`): the trees, the runs
interleaved, the best of each figure, and the table of both with their ratio.

A tree is a checkout of the project whose code its benchmarks import: every benchmark runs as a subprocess with
`PYTHONPATH` set to the tree and its working directory in it (`tree_env`). The base revision is checked out in a
temporary git worktree (`git worktree add --detach`), removed afterwards (`checkout`).

Each benchmark is run on the trees in turn, round after round (base, head, base, head, ...), so that both meet the
machine's load of the same minutes; a figure's value is the best of its rounds: the largest for a rate (unit `x` or
`.../s`), the smallest for a time or a count (the slowest rounds are the ones others' load slowed). The ratio is
head / base; the speed-up is the same ratio turned so that above 1 means the head is faster (base / head for a time).
"""
from __future__ import annotations

import contextlib
import dataclasses
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Callable, Iterator

# a benchmark's rows: (figure, value, unit); value None when the tree has no such figure
Row = tuple[str, "float | None", str]


@dataclasses.dataclass(frozen=True)
class Tree:
    """A checkout the benchmarks import: its label in the table (base/head), folder, revision and commit."""
    label: str
    path: Path
    rev: str
    commit: str


@dataclasses.dataclass(frozen=True)
class Benchmark:
    """A named benchmark: `run(tree, quick)` -> its rows on that tree (raises on failure)."""
    name: str
    run: Callable[[Tree, bool], list]


def tree_env(tree: Tree) -> dict:
    """The environment of a benchmark's subprocess on `tree`: its packages first on the path (they shadow the
    editable install's), unbuffered output."""
    env = dict(os.environ, PYTHONPATH=str(tree.path), PYTHONUNBUFFERED="1", MPLBACKEND="Agg")
    env.pop("PYTHONDONTWRITEBYTECODE", None)  # as users run: bytecode cached, not compiled again by every run
    return env


def higher_is_better(unit: str) -> bool:
    """A rate (real-time factor `x`, `vehicle-s/s`, `.../s`) is better higher; a time, latency or count lower."""
    return unit == "x" or unit.endswith("/s")


def _git(repo: Path, *args: str) -> str:
    p = subprocess.run(["git", "-C", str(repo), *args], capture_output=True, text=True, timeout=120)
    if p.returncode != 0:
        raise RuntimeError(f"git {' '.join(args)}: {p.stderr.strip() or p.stdout.strip()}")
    return p.stdout.strip()


def working_tree(label: str, path: Path) -> Tree:
    """The checkout at `path` as it is (uncommitted changes included)."""
    commit = _git(path, "rev-parse", "HEAD")
    dirty = bool(_git(path, "status", "--porcelain", "--untracked-files=no"))
    return Tree(label, path, "working tree" + (" (modified)" if dirty else ""), commit)


@contextlib.contextmanager
def checkout(label: str, rev: str, repo: Path) -> Iterator[Tree]:
    """`rev` of `repo` checked out in a temporary detached worktree for the duration of the block (removed
    afterwards, also on an error or Ctrl-C); an existing folder is taken as it is instead."""
    if Path(rev).is_dir():
        yield working_tree(label, Path(rev).resolve())
        return
    commit = _git(repo, "rev-parse", "--verify", f"{rev}^{{commit}}")
    tmp = Path(tempfile.mkdtemp(prefix=f"l1quad-{label}-"))
    path = tmp / "tree"
    _git(repo, "worktree", "add", "--detach", str(path), commit)
    try:
        yield Tree(label, path, rev, commit)
    finally:
        try:
            _git(repo, "worktree", "remove", "--force", str(path))
        finally:
            shutil.rmtree(tmp, ignore_errors=True)
            _git(repo, "worktree", "prune")


def run_rounds(benchmarks: list, trees: list, repeat: int, quick: bool, log=print, done=None) -> tuple[dict, list]:
    """Run every benchmark `repeat` rounds on each tree, interleaved (trees in order within a round).
    Returns ({(benchmark, figure): {"unit", tree label: [values]}}, errors: [{benchmark, tree, round, error}]),
    figures in the order they first appeared; `done(samples, errors)` is called after each benchmark."""
    samples: dict = {}
    errors: list = []
    total = len(benchmarks) * repeat * len(trees)
    k = 0
    for b in benchmarks:
        for rnd in range(repeat):
            for tree in trees:
                k += 1
                log(f"[{k}/{total}] {b.name} on {tree.label} (round {rnd + 1}/{repeat})...")
                t0 = time.perf_counter()
                try:
                    rows = b.run(tree, quick)
                except Exception as exc:  # noqa: BLE001 - one tree's failure is a row of the report, not the end
                    errors.append({"benchmark": b.name, "tree": tree.label, "round": rnd + 1, "error": str(exc)})
                    log(f"    failed: {str(exc).splitlines()[0] if str(exc) else type(exc).__name__}")
                    continue
                log(f"    done in {time.perf_counter() - t0:.1f} s")
                for figure, value, unit in rows:
                    entry = samples.setdefault((b.name, figure), {"unit": unit})
                    entry.setdefault(tree.label, []).append(value)
        if done is not None:
            done(samples, errors)
    return samples, errors


def best(values, unit: str):
    """The best of a figure's rounds (module docstring); None when no round gave it."""
    vals = [v for v in values or () if v is not None]
    if not vals:
        return None
    return max(vals) if higher_is_better(unit) else min(vals)


def figures(samples: dict, labels: tuple = ("base", "head")) -> list[dict]:
    """One record per figure: its best on each tree, ratio (head / base) and speed-up (> 1: head better)."""
    out = []
    base_label, head_label = labels
    for (bench, figure), entry in samples.items():
        unit = entry["unit"]
        rec = {"benchmark": bench, "figure": figure, "unit": unit, "higher_is_better": higher_is_better(unit)}
        for label in labels:
            rec[label] = best(entry.get(label), unit)
            rec[f"{label}_rounds"] = entry.get(label, [])
        b, h = rec[base_label], rec[head_label]
        rec["ratio"] = h / b if b and h is not None else None
        rec["speedup"] = None
        if rec["ratio"]:
            rec["speedup"] = rec["ratio"] if rec["higher_is_better"] else 1.0 / rec["ratio"]
        out.append(rec)
    return out


def _num(v, width: int, fmt: str = ".4g") -> str:
    if v is None:
        return f"{'-':>{width}s}"
    if isinstance(v, float):
        return f"{v:{width}{fmt}}" if abs(v) < 1e5 else f"{v:{width}.0f}"
    return f"{v!s:>{width}s}"


def print_table(records: list, labels: tuple = ("base", "head"), file=None) -> None:
    """figure | unit | base | head | ratio (head/base) | speed-up (> 1: head better), one line a figure."""
    file = file or sys.stdout
    w = max([len(r["figure"]) for r in records] + [10])
    bw = max([len(r["benchmark"]) for r in records] + [9])
    head = f"{'benchmark':{bw}s}  {'figure':{w}s}  {'unit':11s}  {labels[0]:>10s}  {labels[1]:>10s}  " \
           f"{'ratio':>7s}  {'speed-up':>8s}"
    print(head, file=file)
    print("-" * len(head), file=file)
    for r in records:
        print(f"{r['benchmark']:{bw}s}  {r['figure']:{w}s}  {r['unit']:11s}  {_num(r[labels[0]], 10)}  "
              f"{_num(r[labels[1]], 10)}  {_num(r['ratio'], 7, '.2f')}  {_num(r['speedup'], 8, '.2f')}", file=file)
