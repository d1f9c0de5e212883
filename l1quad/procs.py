"""Shared command-line plumbing of the three processes: config files, Zenoh options, clean shutdown on signals."""
from __future__ import annotations

import argparse
import gc
import json
import signal
import sys

from .config import ConfigError, load_toml


def load_config_file(path: str) -> dict:
    """A resolved scenario (JSON) or a TOML file, as a dict; errors name the file."""
    if path.endswith(".json"):
        try:
            with open(path) as fh:
                return json.load(fh)
        except FileNotFoundError:
            raise ConfigError(f"{path}: no such file") from None
        except json.JSONDecodeError as exc:
            raise ConfigError(f"{path}: not valid JSON: {exc}") from None
    return load_toml(path)


def add_zenoh_args(p: argparse.ArgumentParser) -> None:
    """--zenoh-connect/--zenoh-listen/--zenoh-wait/--no-zenoh/--vehicle-id."""
    g = p.add_argument_group("telemetry (Zenoh)")
    g.add_argument("--zenoh-connect", action="append", default=[], metavar="ENDPOINT",
                   help="Zenoh endpoint to connect to, e.g. tcp/127.0.0.1:7447 (a ground station or your zenohd)")
    g.add_argument("--zenoh-listen", action="append", default=[], metavar="ENDPOINT",
                   help="Zenoh endpoint to listen on (default: none)")
    g.add_argument("--zenoh-wait", type=float, default=0.0, metavar="S",
                   help="wait up to S seconds for a telemetry subscriber before starting (so none is lost)")
    g.add_argument("--no-zenoh", action="store_true", help="publish no telemetry")
    g.add_argument("--vehicle-id", default="v1", help="vehicle name in the Zenoh key space (default v1)")


# import name -> the distribution that provides it (pyproject.toml's dependencies)
DEPENDENCIES = {"numpy": "numpy", "scipy": "scipy", "numba": "numba", "pymavlink": "pymavlink",
                "zenoh": "eclipse-zenoh"}


def missing_dependencies(names=tuple(DEPENDENCIES)) -> list[str]:
    """The distributions of `names` that cannot be imported here (checked without importing them)."""
    import importlib.util
    return [DEPENDENCIES.get(n, n) for n in names if importlib.util.find_spec(n) is None]


def require(prog: str, names=tuple(DEPENDENCIES)) -> None:
    """Exit with an error naming the missing packages and how to install them, before anything starts."""
    missing = missing_dependencies(names)
    if missing:
        fail(prog, f"missing Python packages: {', '.join(missing)}. Install the project with `make test` (which "
                   f"bootstraps .venv) or `pip install -e .`, and run the .venv/bin/ commands")
        sys.exit(2)


def startup_done() -> None:
    """End of a process's start-up, whose entry module switched the cyclic GC off before its imports (numpy,
    numba, pymavlink and numba's cache loads allocate ~10^5 objects and no garbage worth collecting: the
    collections they trigger cost ~0.2 s of CPU): what is alive now is frozen (never scanned again) and the GC
    is back on for the loop."""
    gc.freeze()
    gc.enable()


def install_signal_handlers() -> None:
    """SIGTERM raises KeyboardInterrupt, so that a terminated child unwinds like Ctrl-C (finally blocks run)."""
    def _raise(signum, frame):
        raise KeyboardInterrupt
    signal.signal(signal.SIGTERM, _raise)


def fail(prog: str, message: str, code: int = 2) -> int:
    """Print an error the user can act on and return an exit code."""
    print(f"{prog}: error: {message}", file=sys.stderr, flush=True)
    return code
