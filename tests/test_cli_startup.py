"""Start-up: what a person types before anything flies (`--help`, a subcommand's --help, an argument error,
`l1quad-ground`) answers without loading the heavy packages. A property of the modules each command imports,
checked in a fresh interpreter (its sys.modules after the command), not a timing (benchmarks/startup.py times it)."""
from __future__ import annotations

import json
import subprocess
import sys

import pytest

HEAVY = ("scipy.stats", "numba", "matplotlib")
ENTRY = {"l1quad": "ground.cli", "l1quad-ground": "ground.__main__"}
# runs the console script's entry point, then prints the heavy modules it imported and its exit status
PROBE = """
import contextlib, io, json, sys
from {module} import main
err = io.StringIO()
try:
    with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(err):
        code = main({argv!r})
except SystemExit as exc:
    code = exc.code
print(json.dumps({{"code": code, "err": err.getvalue(), "heavy": [m for m in {heavy!r} if m in sys.modules]}}))
"""


def _imports(program: str, argv: list) -> dict:
    src = PROBE.format(module=ENTRY[program], argv=argv, heavy=HEAVY)
    p = subprocess.run([sys.executable, "-c", src], capture_output=True, text=True, timeout=120)
    assert p.returncode == 0, p.stderr
    return json.loads(p.stdout.strip().splitlines()[-1])


@pytest.mark.parametrize("program, argv, code", [
    ("l1quad", ["--help"], 0),
    ("l1quad", ["run", "--help"], 0),
    ("l1quad", ["sweep", "--help"], 0),
    ("l1quad", ["sitl", "--help"], 0),
    ("l1quad", ["calibrate", "--help"], 0),
    ("l1quad", ["report", "--help"], 0),
    ("l1quad", ["run", "circle", "--controller", "pid"], 2),            # argparse's: not a controller
    ("l1quad", ["run", "circle", "--seed", "1", "--seeds", "1-2"], 2),  # ours: before the scenario is read
    ("l1quad", ["run", "circle", "--in-process", "--speed", "2"], 2),
    ("l1quad", [], 2),
    ("l1quad-ground", ["--help"], 0),
    ("l1quad-ground", ["mission", "--help"], 0),
    ("l1quad-ground", ["params", "--help"], 0),
    ("l1quad-ground", ["--listen", "70000", "arm"], 2),
    ("l1quad-ground", ["mission", "upload"], 2),
])
def test_help_and_argument_errors_load_no_heavy_package(program, argv, code):
    """None of scipy.stats, numba, matplotlib is imported, and the command still answers as it should (the exit
    status; an error says `error:`)."""
    got = _imports(program, argv)
    assert got["code"] == code, got
    assert code == 0 or "error:" in got["err"], got
    assert got["heavy"] == [], f"{program} {' '.join(argv)} imported {got['heavy']}"


def test_the_probe_sees_a_command_that_does_load_them(tmp_path):
    """The same probe on a command that flies (in-process, 0.1 s) finds numba: the property above is not vacuous."""
    got = _imports("l1quad", ["run", "circle", "--in-process", "--duration", "0.1", "--quiet", "--out",
                              str(tmp_path)])
    assert got["code"] == 0, got
    assert "numba" in got["heavy"] and "matplotlib" not in got["heavy"]  # figures are opt-in (--plots)
