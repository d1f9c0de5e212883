"""The hypothesis profiles of tests/conftest.py: CI=true selects the derandomized one, and a failing property prints
the same falsifying example on every run, with the blob that replays it."""
from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

from conftest import hypothesis_profile

HERE = Path(__file__).resolve().parent

# a property that fails for about half of the integers: the run must find it and report it
FAILING = """
import sys
sys.path.insert(0, {here!r})
import conftest  # noqa: F401  (loads the profile)
from hypothesis import given, settings, strategies as st
print("profile", settings.default.derandomize, settings.default.print_blob, settings.default.deadline)

@given(st.integers(), st.integers())
def prop(a, b):
    assert (a ^ b) % 7 != 3

prop()
"""


def _run(env_ci: str | None) -> str:
    env = {k: v for k, v in os.environ.items() if k not in ("CI", "HYPOTHESIS_PROFILE")}
    if env_ci is not None:
        env["CI"] = env_ci
    proc = subprocess.run([sys.executable, "-c", FAILING.format(here=str(HERE))], env=env, capture_output=True,
                          text=True, timeout=600)      # a hang guard only: the run takes a few seconds
    assert proc.returncode != 0, proc.stdout + proc.stderr
    return proc.stdout + proc.stderr


def test_profile_follows_ci():
    assert hypothesis_profile({"CI": "true"}) == "ci"
    assert hypothesis_profile({}) == "dev"
    assert hypothesis_profile({"CI": "false"}) == "dev"
    assert hypothesis_profile({"CI": "true", "HYPOTHESIS_PROFILE": "dev"}) == "dev"


def test_ci_failure_is_printed_the_same_every_run_with_its_replay_blob():
    first, second = _run("true"), _run("true")
    assert "profile True True None" in first
    for out in (first, second):
        # "Falsifying example:" before hypothesis 6.1xx, "Failing test case:" since
        assert ("Falsifying example: prop(" in out or "Failing test case: prop(" in out), out
        assert "@reproduce_failure(" in out, out
    example = [line for line in first.splitlines() if line.strip().startswith(("a=", "b="))]
    assert example and example == [line for line in second.splitlines() if line.strip().startswith(("a=", "b="))]


def test_dev_profile_is_randomized_and_prints_the_blob():
    out = _run(None)
    assert "profile False True None" in out and "@reproduce_failure(" in out, out
