"""tools/latest.py (`make test-latest`): reading the lock, the drift from it, and naming the newer package that
breaks a step (with the installs and reruns replaced by records: nothing is installed here)."""
from __future__ import annotations

import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tools"))

import latest  # noqa: E402


def test_reads_the_committed_lock_and_pins_ruff_and_mavproxy():
    pins = latest.read_lock(ROOT / "requirements-lock.txt")
    for name in ("numpy", "scipy", "ruff", "hypothesis", "pytest", "mavproxy", "pip", "setuptools"):
        assert name in pins, name
    assert "l1quad" not in pins and all(v[0].isdigit() for v in pins.values()), pins   # exact versions only


def test_drift_lists_only_the_versions_that_differ():
    lock = {"numpy": "2.4.6", "scipy": "1.17.1", "tqdm": "4.70.2"}
    have = {"numpy": "2.5.0", "scipy": "1.17.1", "other": "1.0"}
    assert latest.drift(lock, have) == [("numpy", "2.4.6", "2.5.0")]


def test_blame_names_the_package_whose_lock_version_passes_and_restores_it(monkeypatch):
    installed = {"numpy": "2.5.0", "scipy": "1.18.0"}
    calls = []

    def pip_install(spec):
        name, version = spec.split("==")
        installed[name] = version
        calls.append(spec)

    monkeypatch.setattr(latest, "pip_install", pip_install)
    monkeypatch.setattr(latest, "run", lambda cmd: 0 if installed["scipy"] == "1.17.1" else 1)
    newer = [("numpy", "2.4.6", "2.5.0"), ("scipy", "1.17.1", "1.18.0")]
    found = latest.blame("pytest", ["pytest", "--lf"], newer, "tests/test_x.py::test_y")
    assert found == ["scipy 1.18.0 breaks tests/test_x.py::test_y (passes with 1.17.1, the lock's)"]
    assert installed == {"numpy": "2.5.0", "scipy": "1.18.0"}          # each put back to the newest
    assert calls == ["numpy==2.4.6", "numpy==2.5.0", "scipy==1.17.1", "scipy==1.18.0"]
    monkeypatch.setattr(latest, "run", lambda cmd: 1)
    assert "no single newer package" in latest.blame("ruff", ["ruff"], newer, "`ruff check .`")[0]
