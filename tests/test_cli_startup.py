"""Start-up: what a person types before anything flies (`--help`, a subcommand's --help, an argument error,
`l1quad-ground`'s commands: parameters, mission uploads) answers without loading the heavy packages. A property of
the modules each command imports, checked in a fresh interpreter (its sys.modules after the command), not a timing
(benchmarks/startup.py times it)."""
from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from testing.sitlproc import SitlProcess, free_udp_port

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


ROOT = Path(__file__).resolve().parents[1]
AVOIDANCE = str(ROOT / "scenarios" / "avoidance.toml")  # a scenario file with a fence


def _imports(program: str, argv: list, heavy=HEAVY) -> dict:
    src = PROBE.format(module=ENTRY[program], argv=argv, heavy=heavy)
    p = subprocess.run([sys.executable, "-c", src], capture_output=True, text=True, timeout=120, cwd=ROOT)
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
    # the scenario is read and resolved (its [sim] and [vehicle] tables: `sitl.config`, `sitl.plant.vehicle`) and
    # a value is out of range: reading a scenario loads no kernel
    ("l1quad", ["run", "circle", "--set", "sim.ts_s=5"], 2),
    ("l1quad", ["run", "wind", "--set", "vehicle.mass_kg=-1"], 2),
    ("l1quad", [], 2),
    ("l1quad-ground", ["--help"], 0),
    ("l1quad-ground", ["mission", "--help"], 0),
    ("l1quad-ground", ["params", "--help"], 0),
    ("l1quad-ground", ["--listen", "70000", "arm"], 2),
    ("l1quad-ground", ["mission", "upload"], 2),
    # no vehicle on the port: each does its own work (the parameter table, the plan read and checked) up to the
    # vehicle's heartbeat, then says none was heard (the whole exchange: test_ground_commands_load_no_heavy_package)
    ("l1quad-ground", ["--listen", "PORT", "--timeout", "0.2", "params", "get", "MIS_TIMED"], 1),
    ("l1quad-ground", ["--listen", "PORT", "--timeout", "0.2", "params", "set", "MIS_TIMED", "1"], 1),
    ("l1quad-ground", ["--listen", "PORT", "--timeout", "0.2", "params", "get"], 1),
    ("l1quad-ground", ["--listen", "PORT", "--timeout", "0.2", "mission", "upload", AVOIDANCE], 1),
    ("l1quad-ground", ["--listen", "PORT", "--timeout", "0.2", "fence", "upload", AVOIDANCE], 1),
])
def test_help_and_argument_errors_load_no_heavy_package(program, argv, code):
    """None of scipy.stats, numba, matplotlib is imported, and the command still answers as it should (the exit
    status; an error says `error:`)."""
    port = str(free_udp_port())
    got = _imports(program, [port if a == "PORT" else a for a in argv])
    assert got["code"] == code, got
    assert code == 0 or "error:" in got["err"], got
    assert got["heavy"] == [], f"{program} {' '.join(argv)} imported {got['heavy']}"


def test_the_probe_sees_a_command_that_does_load_them(tmp_path):
    """The same probe on a command that flies (in-process, two seeds of 0.1 s, so a summary over seeds) finds
    numba: the property above is not vacuous. The summary's intervals load scipy.special, not scipy.stats
    (`ground.campaign.stats`), and figures are opt-in (--plots)."""
    got = _imports("l1quad", ["run", "circle", "--in-process", "--duration", "0.1", "--seeds", "1-2", "--quiet",
                              "--out", str(tmp_path)])
    assert got["code"] == 0, got
    assert got["heavy"] == ["numba"], got
    assert "summary" in json.loads((tmp_path / "results.json").read_text())


def test_a_flying_command_loads_its_kernels_without_scipy_linalg(tmp_path):
    """numba looks for scipy's BLAS when it first loads a kernel, and the look imports all of scipy.linalg (0.13 s of
    a start-up); the commands that fly hide it from that look (`l1quad.procs.numba_without_blas_probe`): the
    in-process run imports numba and not scipy.linalg."""
    got = _imports("l1quad", ["run", "circle", "--in-process", "--duration", "0.1", "--quiet", "--out", str(tmp_path)],
                   heavy=("numba", "scipy.linalg"))
    assert got["code"] == 0, got
    assert got["heavy"] == ["numba"], got


def test_scipy_linalg_imports_as_usual_after_the_blas_probe_was_skipped():
    """After `numba_without_blas_probe`, in a fresh interpreter: numba took BLAS for absent, a kernel compiles and
    runs, and scipy.linalg imports with its BLAS (the hiding entry is gone from sys.modules)."""
    src = """
import sys
from l1quad.procs import numba_without_blas_probe
numba_without_blas_probe()
import numba.np.arraymath as am
from numba import njit
assert not am._HAVE_BLAS and "scipy.linalg" not in sys.modules
assert njit(lambda x: 2.0 * x)(1.5) == 3.0
import scipy.linalg, scipy.linalg.cython_blas
assert scipy.linalg.cython_blas.__file__
print("ok")
"""
    p = subprocess.run([sys.executable, "-c", src], capture_output=True, text=True, timeout=120, cwd=ROOT)
    assert p.returncode == 0 and p.stdout.strip() == "ok", p.stderr


@pytest.mark.integration
def test_ground_commands_load_no_heavy_package(tmp_path):
    """Against `l1quad sitl`: `params get`, `params set` and `mission upload` of a scenario file do their whole
    exchange with the vehicle (exit 0) and import none of scipy.stats, numba, matplotlib."""
    port = free_udp_port()
    with SitlProcess([port], speed=6.0, log=tmp_path / "sitl.log"):
        base = ["--listen", str(port), "--timeout", "20"]
        for argv in (["params", "get", "MIS_TIMED"], ["params", "set", "MIS_TIMED", "1"], ["params", "get"],
                     ["mission", "upload", AVOIDANCE]):
            got = _imports("l1quad-ground", base + argv)
            assert got["code"] == 0, (argv, got, (tmp_path / "sitl.log").read_text()[-2000:])
            assert got["heavy"] == [], f"l1quad-ground {' '.join(argv)} imported {got['heavy']}"


@pytest.mark.integration
def test_a_run_across_the_processes_loads_no_heavy_package_in_the_ground(tmp_path):
    """`l1quad run` across the processes (a 0.5 s wind run, two seeds: the pair reused, a summary): the simulator
    and the autopilot fly and load numba in their own processes; the ground reads the scenario, starts them, scores
    and summarizes without it, so it starts the pair without waiting for the compiler's import."""
    got = _imports("l1quad", ["run", "wind", "--duration", "0.5", "--seeds", "1-2", "--quiet", "--out", str(tmp_path)])
    assert got["code"] == 0, got
    assert got["heavy"] == [], got
    runs = json.loads((tmp_path / "results.json").read_text())["runs"]
    assert [r["seed"] for r in runs] == [1, 2] and all(r["ise"] > 0.0 for r in runs), runs
