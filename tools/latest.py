"""`make test-latest`: lint and test on the newest versions the floors allow, and name what breaks.

Run with the interpreter of the venv that holds the newest versions (.venv-latest). It prints each package whose
version differs from the lock, runs `ruff check .` and the suite, and, if a step fails, puts each newer package
back to its lock version alone (pip --no-deps) and reruns that step's failures: a package whose lock version makes
them pass is named as the one that breaks them ("numpy 2.5.0 breaks tests/test_x.py::test_y (passes with 2.4.6)").
Exit status: 0 when both steps pass, 1 otherwise.
"""
from __future__ import annotations

import argparse
import json
import re
import subprocess
import sys
from importlib import metadata
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
BIN = Path(sys.executable).parent
CACHE = Path(sys.prefix) / "pytest-cache"


def _norm(name: str) -> str:
    """PEP 503 normalized project name."""
    return re.sub(r"[-_.]+", "-", name).lower()


def read_lock(path: Path) -> dict[str, str]:
    """{normalized name: version} of the lock's `name==version` lines."""
    pins = {}
    for line in path.read_text().splitlines():
        m = re.match(r"^([A-Za-z0-9_.\-]+)==([^\s;#]+)", line.strip())
        if m:
            pins[_norm(m.group(1))] = m.group(2)
    return pins


def installed() -> dict[str, str]:
    """{normalized name: version} of this interpreter's distributions (the project itself left out)."""
    out = {_norm(d.metadata["Name"]): d.version for d in metadata.distributions()}
    out.pop("l1quad", None)
    return out


def drift(lock: dict[str, str], have: dict[str, str]) -> list[tuple[str, str, str]]:
    """(name, lock version, installed version) of every locked package installed at another version."""
    return sorted((n, v, have[n]) for n, v in lock.items() if n in have and have[n] != v)


def run(cmd: list[str]) -> int:
    """Run cmd from the repository root, its output passed through; the exit status."""
    print("+", " ".join(cmd), flush=True)
    return subprocess.run(cmd, cwd=ROOT).returncode


def pytest_cmd(*extra: str) -> list[str]:
    """The suite as `make test` runs it, with a cache of this venv's own (for --lf)."""
    return [str(BIN / "python"), "-m", "pytest", "-q", "-n", "2", "--dist", "loadfile",
            "-o", f"cache_dir={CACHE}", *extra]


def failed_tests() -> list[str]:
    """Node ids of the last pytest run's failures (its cache)."""
    path = CACHE / "v" / "cache" / "lastfailed"
    return sorted(json.loads(path.read_text())) if path.exists() else []


def pip_install(spec: str) -> None:
    """Install one exact version, without touching its dependencies."""
    subprocess.run([str(BIN / "python"), "-m", "pip", "install", "-q", "--no-deps", spec], check=True)


def blame(step: str, rerun: list[str], newer: list[tuple[str, str, str]], what: str) -> list[str]:
    """Each newer package whose lock version alone makes `rerun` pass: 'NAME NEW breaks WHAT (passes with OLD)'."""
    found = []
    for name, old, new in newer:
        pip_install(f"{name}=={old}")
        try:
            if run(rerun) == 0:
                found.append(f"{name} {new} breaks {what} (passes with {old}, the lock's)")
                print(found[-1], flush=True)
        finally:
            pip_install(f"{name}=={new}")
    if not found:
        found.append(f"{step}: no single newer package is to blame for {what} (each put back alone, it still fails)")
    return found


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--lock", default="requirements-lock.txt")
    args = ap.parse_args()
    newer = drift(read_lock(ROOT / args.lock), installed())
    print(f"{len(newer)} packages differ from {args.lock}:")
    for name, old, new in newer:
        print(f"  {name:24} {old:>14} -> {new}")
    verdicts = []
    if run([str(BIN / "ruff"), "check", "."]) != 0:
        verdicts += blame("ruff", [str(BIN / "ruff"), "check", "."], newer, "`ruff check .`")
    if run(pytest_cmd()) != 0:
        failures = failed_tests()
        verdicts += blame("pytest", pytest_cmd("--lf"), newer, ", ".join(failures) or "the suite")
    print("test-latest:", "passes on the newest versions" if not verdicts else "FAILS")
    for line in verdicts:
        print("  " + line)
    return 1 if verdicts else 0


if __name__ == "__main__":
    sys.exit(main())
