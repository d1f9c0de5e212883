"""Shared fixtures: random generator, the Table 1 vehicle as the plant's parameter array, the Table 2 gains.

Numba kernels are compiled with cache=True, so only the first run on a machine pays the compile time.
"""
from __future__ import annotations

import os

import numpy as np
import pytest
from hypothesis import HealthCheck, settings

# Hypothesis profiles. Both: no wall-clock deadline and no too-slow health check (a loaded 2-core machine, the first
# numba load, other engineers' processes make any time limit flaky), and a failing example is printed with the
# @reproduce_failure blob that replays it. "ci" (CI=true, as .ci/run is run) is derandomized: the same examples on
# every run and machine, so a CI failure reproduces with `CI=true pytest ...`; "dev" draws new examples each run
# and keeps failures in the local example database. HYPOTHESIS_PROFILE=ci|dev chooses one explicitly.
_COMMON = dict(deadline=None, print_blob=True, suppress_health_check=[HealthCheck.too_slow])
settings.register_profile("ci", derandomize=True, database=None, **_COMMON)
settings.register_profile("dev", **_COMMON)


def hypothesis_profile(env=os.environ) -> str:
    """The profile for an environment: HYPOTHESIS_PROFILE if set, else "ci" where CI is true, else "dev"."""
    ci = env.get("CI", "").strip().lower() in ("1", "true", "yes")
    return env.get("HYPOTHESIS_PROFILE") or ("ci" if ci else "dev")


settings.load_profile(hypothesis_profile())

from autopilot.laws import control as ctl  # noqa: E402
from autopilot.laws import params as prm  # noqa: E402
from sitl.plant import dynamics as dyn  # noqa: E402
from sitl.plant.vehicle import load_vehicle  # noqa: E402

MODEL_NAMES = tuple(dyn.MODELS)  # ("paper", "rigid-body")


@pytest.fixture
def rng() -> np.random.Generator:
    """Seeded generator: every randomized test is reproducible."""
    return np.random.default_rng(12345)


@pytest.fixture(scope="session")
def vehicle():
    """The paper's vehicle (Table 1 plus the documented open values), as a VehicleConfig."""
    return load_vehicle()


@pytest.fixture
def P(vehicle) -> np.ndarray:
    """Plant parameter array (NP,), a fresh copy per test (tests may switch ground/drag off)."""
    return vehicle.to_array()


@pytest.fixture
def P_free(vehicle) -> np.ndarray:
    """Plant parameters without ground and without aerodynamic drag: the idealized rigid body."""
    P = vehicle.to_array()
    P[dyn.P_GROUND] = dyn.GROUND_NONE
    P[dyn.P_KDRAG] = 0.0
    return P


@pytest.fixture(scope="session")
def hover_radps(vehicle) -> float:
    """sqrt(m g / (4 b)): each rotor carries a quarter of the weight."""
    return vehicle.hover_radps()


@pytest.fixture(scope="session")
def gains() -> dict:
    """Gain vectors (NG,) of the four controllers, Table 2 defaults, keyed by controller name."""
    return {name: prm.gain_vector(prm.with_controller(prm.ControllerParams(), name)) for name in prm.CONTROLLERS}


@pytest.fixture(params=MODEL_NAMES)
def model(request) -> int:
    """Each plant model in turn."""
    return dyn.MODELS[request.param]


def measurement_from_truth(T: np.ndarray, Y: np.ndarray) -> None:
    """Controller measurement Y (n, 12) = position, velocity, Euler angles, Euler rates from truth T (n, NT)."""
    Y[:, 0:3] = T[:, dyn.T_POS:dyn.T_POS + 3]
    Y[:, 3:6] = T[:, dyn.T_VEL:dyn.T_VEL + 3]
    Y[:, 6:9] = T[:, dyn.T_ETA:dyn.T_ETA + 3]
    Y[:, 9:12] = T[:, dyn.T_ETAD:dyn.T_ETAD + 3]


def controller_buffers(n: int = 1):
    """Fresh (C, Y, R, W, D) arrays for `control.step`."""
    return ctl.new_state(n), np.zeros((n, 12)), np.zeros((n, 10)), np.zeros((n, 4)), np.zeros((n, ctl.ND))


def count_answers(monkeypatch, owner, name: str, part=None):
    """A Counter of the answers of `owner.name` (a function) in the calls that follow (monkeypatch undoes it);
    `part`: of that item of each answer (a tuple) only."""
    import collections

    seen = collections.Counter()
    real = getattr(owner, name)

    def counting(*args):
        r = real(*args)
        seen[r if part is None else r[part]] += 1
        return r

    monkeypatch.setattr(owner, name, counting)
    return seen
