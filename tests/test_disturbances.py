"""Scenario 2 periodic wrench and scenario 3 propeller damage (sitl.environment.disturbances)."""
from __future__ import annotations

import math

import numpy as np
import pytest

from l1quad.config import ConfigError, build
from sitl.environment.disturbances import DamageConfig, PeriodicConfig, periodic_wrench, rotor_effectiveness

from numerics import roundings

M = 5.0
I_DIAG = (0.3125, 0.3125, 0.625)


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(878)


def test_periodic_wrench_at_known_times():
    cfg = PeriodicConfig(enabled=True, amplitude_p_mps2=2.0, amplitude_eta_radps2=0.5)
    f, tq = periodic_wrench(cfg, math.pi / 2, M, I_DIAG)
    # amplitude x sin / cos, the argument rounded (sin(pi) = 1e-16, not 0): ~4 roundings on each amplitude
    assert f == pytest.approx((M * 2.0, M * 2.0, 0.0), abs=roundings(4, M * 2.0))
    assert tq == pytest.approx((0.3125 * 0.5, 0.3125 * 0.5, 0.0), abs=roundings(4, 0.625 * 0.5))
    f, tq = periodic_wrench(cfg, 0.0, M, I_DIAG)
    assert f == pytest.approx((0.0, 0.0, M * 2.0), abs=roundings(4, M * 2.0))
    assert tq == pytest.approx((0.0, 0.0, 0.625 * 0.5), abs=roundings(4, 0.625 * 0.5))
    f, tq = periodic_wrench(cfg, math.pi, M, I_DIAG)
    assert f == pytest.approx((0.0, 0.0, -M * 2.0), abs=roundings(4, M * 2.0))


def test_periodic_wrench_matches_formula(rng):
    cfg = PeriodicConfig(enabled=True, amplitude_p_mps2=1.3, amplitude_eta_radps2=0.7)
    for t in rng.uniform(0.0, 30.0, 50):
        f, tq = periodic_wrench(cfg, float(t), M, np.array(I_DIAG))
        basis = np.array([math.sin(t), math.sin(t), math.cos(t)])
        assert np.array(f) == pytest.approx(M * 1.3 * basis)
        assert np.array(tq) == pytest.approx(np.array(I_DIAG) * 0.7 * basis)
        assert all(type(x) is float for x in f + tq)


def test_periodic_default_amplitudes_are_the_papers():
    f, tq = periodic_wrench(PeriodicConfig(enabled=True), math.pi / 2, M, I_DIAG)
    assert f == pytest.approx((M, M, 0.0), abs=roundings(4, M))                # as above
    assert tq == pytest.approx((0.3125, 0.3125, 0.0), abs=roundings(4, 0.625))


def test_periodic_zero_before_start_and_when_disabled():
    cfg = PeriodicConfig(enabled=True, start_s=5.0)
    zero = ((0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
    assert periodic_wrench(cfg, 0.0, M, I_DIAG) == zero
    assert periodic_wrench(cfg, math.nextafter(5.0, 0.0), M, I_DIAG) == zero
    f, _ = periodic_wrench(cfg, 5.0, M, I_DIAG)              # on from start_s, in absolute time t
    assert f == pytest.approx((M * math.sin(5.0), M * math.sin(5.0), M * math.cos(5.0)))
    assert periodic_wrench(PeriodicConfig(), math.pi / 2, M, I_DIAG) == zero


@pytest.mark.parametrize("rotor", [1, 2, 3, 4])
def test_damage_from_time_on(rotor):
    cfg = DamageConfig(enabled=True, rotor=rotor, time_s=15.0, factor=0.6)
    healthy = (1.0, 1.0, 1.0, 1.0)
    assert rotor_effectiveness(cfg, 0.0) == (healthy, healthy)
    assert rotor_effectiveness(cfg, math.nextafter(15.0, 0.0)) == (healthy, healthy)
    expected = tuple(0.6 if i == rotor - 1 else 1.0 for i in range(4))
    for t in (15.0, 15.01, 29.99):
        thrust, drag = rotor_effectiveness(cfg, t)
        assert thrust == expected
        assert drag == expected
        assert all(type(x) is float for x in thrust + drag)


def test_damage_without_drag_scaling_and_disabled():
    cfg = DamageConfig(enabled=True, rotor=3, factor=0.25, scale_drag_torque=False)
    thrust, drag = rotor_effectiveness(cfg, 20.0)
    assert thrust == (1.0, 1.0, 0.25, 1.0)
    assert drag == (1.0, 1.0, 1.0, 1.0)
    healthy = (1.0, 1.0, 1.0, 1.0)
    assert rotor_effectiveness(DamageConfig(), 100.0) == (healthy, healthy)


def test_damage_defaults_are_the_papers():
    cfg = DamageConfig(enabled=True)
    assert (cfg.rotor, cfg.time_s, cfg.factor) == (1, 15.0, 0.6)
    assert rotor_effectiveness(cfg, 15.0)[0] == (0.6, 1.0, 1.0, 1.0)


def test_config_validation():
    assert build(DamageConfig, {"enabled": True, "rotor": 2.0}, "t.toml").rotor == 2
    for bad in ({"rotor": 5}, {"rotor": 0}, {"rotor": 2.5}, {"factor": 1.5}, {"time_s": -1.0}):
        with pytest.raises(ConfigError):
            build(DamageConfig, bad, "t.toml")
    for bad in ({"amplitude_p_mps2": -1.0}, {"amplitude_eta_radps2": 51.0}, {"start": 1.0}):
        with pytest.raises(ConfigError):
            build(PeriodicConfig, bad, "t.toml")
