"""sitl.plant.dynamics over a batch: the structure-of-arrays kernels give every vehicle the bits it would get alone.

The plant is integrated in chunks of `dyn.CHUNK` vehicles with the vehicles innermost (vectorized across them).
The property: each vehicle's floating-point operations do not depend on its neighbours, so a batch of n equals n
batches of one, and both equal the per-vehicle kernels as they were (`tests/plant_oracle.py`, plain Python: the
same IEEE-754 operations in the same order). Equality is exact (np.array_equal), not a tolerance: the claim is
bit identity, and any reordering of the arithmetic would break it by an ulp somewhere in these random states.
"""
from __future__ import annotations

import numpy as np
import pytest

from sitl.plant import dynamics as dyn
import plant_oracle as oracle

GROUNDS = tuple(dyn.GROUNDS.items())


def random_batch(model, vehicle, rng, n):
    """n vehicles near the ground (some touching it on the contact or paper ground), tilted and moving, with
    random rotor commands (some out of [0, omega_max]), a damaged rotor now and then, an external wrench and wind."""
    hover = vehicle.hover_radps()
    S = np.repeat(dyn.initial_state(model, (0.0, 0.0, 0.0), 0.0, hover)[None, :], n, axis=0)
    S[:, 0:2] = rng.normal(0.0, 1.0, (n, 2))
    S[:, 2] = rng.uniform(-0.05, 0.8, n)
    iv = 6 if model == dyn.MODEL_PAPER else 3
    S[:, iv:iv + 3] = rng.normal(0.0, 1.0, (n, 3))
    if model == dyn.MODEL_PAPER:
        S[:, 3:6] = rng.normal(0.0, 0.3, (n, 3))
        S[:, 9:12] = rng.normal(0.0, 0.5, (n, 3))
    else:
        q = S[:, 6:10] + rng.normal(0.0, 0.2, (n, 4))
        S[:, 6:10] = q / np.linalg.norm(q, axis=1)[:, None]
        S[:, 10:13] = rng.normal(0.0, 0.5, (n, 3))
    return S


def random_inputs(vehicle, rng, n):
    U = dyn.healthy_inputs(n)
    U[:, dyn.U_CMD:dyn.U_CMD + 4] = vehicle.hover_radps() * rng.uniform(0.0, 1.9, (n, 4)) - 50.0
    damaged = rng.random((n, 8)) < 0.2
    U[:, dyn.U_EFF:dyn.U_EFF + 8] = np.where(damaged, rng.uniform(0.3, 1.0, (n, 8)), 1.0)
    U[:, dyn.U_FEXT:dyn.U_FEXT + 6] = rng.normal(0.0, 3.0, (n, 6))
    U[:, dyn.U_WIND:dyn.U_WIND + 3] = rng.normal(0.0, 4.0, (n, 3))
    return U


@pytest.mark.parametrize("ground_name,ground", GROUNDS)
@pytest.mark.parametrize("model", (dyn.MODEL_PAPER, dyn.MODEL_RIGID))
def test_a_batch_of_n_is_n_batches_of_one(model, ground_name, ground, vehicle, rng):
    """37 vehicles (two full chunks and a partial one) for 100 periods of fresh random inputs: state and truth
    equal those of each vehicle stepped alone (a batch of one takes its own path, `dyn.N_ONE`: in its row of S,
    not in a chunk; the same bits)."""
    P = vehicle.to_array()
    P[dyn.P_GROUND] = ground
    n = 2 * dyn.CHUNK + 5
    assert 1 < dyn.N_ONE <= n  # each vehicle alone goes the one-vehicle path, the batch the chunks
    S = random_batch(model, vehicle, rng, n)
    alone = S.copy()
    T, T1 = np.zeros((n, dyn.NT)), np.zeros((1, dyn.NT))
    mixed = False
    for _ in range(100):
        U = random_inputs(vehicle, rng, n)
        dyn.step(model, S, P, U, 0.01, 10)
        dyn.observe(model, S, P, U, T)
        for v in range(n):
            one = alone[v:v + 1]
            dyn.step(model, one, P, U[v:v + 1], 0.01, 10)
            dyn.observe(model, one, P, U[v:v + 1], T1)
            assert np.array_equal(T1[0], T[v])
        low = S[:, 2] < vehicle.gear_height_m
        mixed |= low.any() and not low.all()
    assert np.array_equal(S, alone)
    assert mixed  # at some period the batch held vehicles on the ground and in the air together


@pytest.mark.parametrize("ground_name,ground", GROUNDS)
@pytest.mark.parametrize("model", (dyn.MODEL_PAPER, dyn.MODEL_RIGID))
def test_the_batch_equals_the_per_vehicle_kernels(model, ground_name, ground, vehicle, rng):
    """20 vehicles (a full chunk and a partial one), 20 periods: `dyn.step` equals the per-vehicle loop of
    `plant_oracle.step` bit for bit, and `dyn.observe`'s acceleration and disturbance wrench equal the
    oracle's right-hand side and `_forces` wrench."""
    P = vehicle.to_array()
    P[dyn.P_GROUND] = ground
    n = dyn.CHUNK + 4
    S = random_batch(model, vehicle, rng, n)
    ref = S.copy()
    T = np.zeros((n, dyn.NT))
    iv = 6 if model == dyn.MODEL_PAPER else 3
    for _ in range(20):
        U = random_inputs(vehicle, rng, n)
        dyn.step(model, S, P, U, 0.01, 10)
        oracle.step(model, ref, P, U, 0.01, 10)
        assert np.array_equal(S, ref)
        dyn.observe(model, S, P, U, T)
        for v in range(n):
            ds = [0.0] * S.shape[1]
            w = oracle._rhs(model, [float(x) for x in S[v]], [float(x) for x in U[v]], [float(x) for x in P], ds)
            assert np.array_equal(T[v, dyn.T_ACC:dyn.T_ACC + 3], ds[iv:iv + 3])
            assert np.array_equal(T[v, dyn.T_FDIST:dyn.T_FDIST + 6], w[5:11])
            one = np.empty(S.shape[1])
            dyn.rhs(model, S[v], U[v], P, one)
            assert np.array_equal(one, ds)
