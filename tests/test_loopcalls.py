"""benchmarks/loopcalls.py names the period's calls by module and attribute: each must exist, or the benchmark
would time nothing for it (a renamed call is an error here, not a missing row there)."""
from __future__ import annotations

import importlib
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "benchmarks"))

import loopcalls  # noqa: E402


@pytest.mark.parametrize("role", sorted(loopcalls.CALLS))
def test_every_timed_call_exists(role):
    trigger, calls = loopcalls.CALLS[role]
    importlib.import_module(trigger)
    for module, path, label, _serial in calls:
        owner = importlib.import_module(module)
        for part in path.split("."):
            assert hasattr(owner, part), f"{role}: {module}.{path} ({label!r}) does not exist"
            owner = getattr(owner, part)
        assert callable(owner), f"{module}.{path} is not callable"


def test_hook_compiles():
    compile(loopcalls.HOOK, "sitecustomize.py", "exec")
