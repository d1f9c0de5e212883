"""benchmarks/run_all.py --base: the rounds interleaved, the best of each figure, the ratio and the table, on a fake
benchmark whose figures are given (no timing measured or asserted); the base's temporary worktree."""
from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest
from numpy.testing import assert_allclose

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "benchmarks"))

import compare  # noqa: E402
import run_all  # noqa: E402

# a quotient of two doubles: a few eps relative
EPS_REL = 1e-15

# the fake's figures by (tree, round): a rate (higher is better), a time (lower is better), one only the head has
FAKE = {("base", 0): {"rate": 100.0, "time": 2.0}, ("head", 0): {"rate": 150.0, "time": 1.2, "new": 5.0},
        ("base", 1): {"rate": 120.0, "time": 1.6}, ("head", 1): {"rate": 90.0, "time": 0.9, "new": 4.0}}
UNITS = {"rate": "vehicle-s/s", "time": "s", "new": "x"}


class Fake:
    """A benchmark that returns FAKE's figures and records the order it was run in."""

    def __init__(self, fail_on=None):
        self.calls = []
        self.fail_on = fail_on

    def __call__(self, tree, quick):
        rnd = sum(1 for label, _ in self.calls if label == tree.label)
        self.calls.append((tree.label, quick))
        if (tree.label, rnd) == self.fail_on:
            raise RuntimeError("the fake failed\nsecond line")
        return [(name, value, UNITS[name]) for name, value in FAKE[(tree.label, rnd)].items()]


def _trees(tmp_path):
    return [compare.Tree("base", tmp_path / "b", "REV", "0" * 40), compare.Tree("head", tmp_path / "h", "wt", "1" * 40)]


def test_rounds_interleave_and_the_best_of_each_figure_gives_the_ratio(tmp_path):
    fake = Fake()
    samples, errors = compare.run_rounds([compare.Benchmark("fake", fake)], _trees(tmp_path), 2, True,
                                         log=lambda s: None)
    assert fake.calls == [("base", True), ("head", True), ("base", True), ("head", True)] and errors == []
    recs = {r["figure"]: r for r in compare.figures(samples)}
    rate, time_, new = recs["rate"], recs["time"], recs["new"]
    assert (rate["base"], rate["head"]) == (120.0, 150.0)   # a rate: the largest round
    assert (time_["base"], time_["head"]) == (1.6, 0.9)     # a time: the smallest round
    assert rate["base_rounds"] == [100.0, 120.0] and time_["head_rounds"] == [1.2, 0.9]
    assert_allclose([rate["ratio"], rate["speedup"]], [150 / 120, 150 / 120], rtol=EPS_REL)
    assert_allclose([time_["ratio"], time_["speedup"]], [0.9 / 1.6, 1.6 / 0.9], rtol=EPS_REL)
    assert new["base"] is None and new["head"] == 5.0 and new["ratio"] is None and new["speedup"] is None


def test_a_failing_round_is_reported_and_the_others_still_count(tmp_path):
    samples, errors = compare.run_rounds([compare.Benchmark("fake", Fake(fail_on=("base", 1)))], _trees(tmp_path),
                                         2, False, log=lambda s: None)
    assert errors == [{"benchmark": "fake", "tree": "base", "round": 2, "error": "the fake failed\nsecond line"}]
    recs = {r["figure"]: r for r in compare.figures(samples)}
    assert recs["rate"]["base_rounds"] == [100.0] and recs["rate"]["base"] == 100.0


def test_run_all_prints_the_table_and_writes_the_json(tmp_path, monkeypatch, capsys):
    fake = Fake()
    trees = _trees(tmp_path)
    monkeypatch.setattr(run_all.commands, "benchmarks", lambda rows_of, log: {"help": compare.Benchmark("help", fake)})
    monkeypatch.setattr(run_all.commands, "check_imports", lambda tree: None)
    monkeypatch.setattr(run_all.commands, "warm_up", lambda tree: None)
    monkeypatch.setattr(run_all.compare, "checkout", lambda label, rev, repo: _Given(trees[0]))
    monkeypatch.setattr(run_all.compare, "working_tree", lambda label, path: trees[1])
    out = tmp_path / "figures.json"
    assert run_all.main(["--base", "REV", "--only", "help", "--repeat", "2", "--json", str(out)]) == 0
    # benchmark, figure, unit, base, head, ratio, speed-up (the fake's figures have no spaces)
    lines = {f[1]: f[2:] for f in map(str.split, capsys.readouterr().out.splitlines()[2:]) if f and f[0] == "help"}
    assert lines == {"rate": ["vehicle-s/s", "120", "150", "1.25", "1.25"], "time": ["s", "1.6", "0.9", "0.56", "1.78"],
                     "new": ["x", "-", "5", "-", "-"]}
    data = json.loads(out.read_text())
    assert data["repeat"] == 2 and data["benchmarks"] == ["help"] and data["errors"] == [] and data["complete"]
    assert data["trees"]["base"]["rev"] == "REV" and len(data["figures"]) == 3


class _Given:
    """A context manager that yields a given tree (checkout's stand-in)."""

    def __init__(self, tree):
        self.tree = tree

    def __enter__(self):
        return self.tree

    def __exit__(self, *exc):
        return False


def _git(repo, *args):
    return subprocess.run(["git", "-C", str(repo), *args], capture_output=True, text=True, check=True,
                          timeout=60).stdout.strip()


@pytest.mark.integration
def test_checkout_gives_the_revision_in_a_temporary_worktree_and_removes_it(tmp_path):
    repo = tmp_path / "repo"
    repo.mkdir()
    _git(repo, "init", "-q")
    for text in ("first", "second"):
        (repo / "f.txt").write_text(text)
        _git(repo, "add", "f.txt")
        _git(repo, "-c", "user.name=t", "-c", "user.email=t@localhost", "commit", "-qm", text)
    first = _git(repo, "rev-parse", "HEAD~1")
    with compare.checkout("base", "HEAD~1", repo) as tree:
        assert tree.commit == first and (tree.path / "f.txt").read_text() == "first"
        assert str(tree.path) in _git(repo, "worktree", "list")
        path = tree.path
    assert not path.exists() and str(path) not in _git(repo, "worktree", "list")
    assert (repo / "f.txt").read_text() == "second"
