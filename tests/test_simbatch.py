"""sitl.sim.SimBatch: a batch of n vehicles is n vehicles flown alone, to the bit.

The sweep flies n vehicles in one `SimBatch`: the wind of every vehicle in one compiled call over the batch axis
(`sitl.sim.wind_inputs`, each vehicle's normals from its own Generator, drawn ahead in blocks), the period's held
inputs, the truth rows and the divergence check in one call each. The simulator process flies one vehicle through
`Simulation` (its normals drawn when each step is taken). The property: each vehicle's floating-point operations
and random numbers do not depend on the batch, so every array of vehicle i of the batch equals that of a
`Simulation` on seed i (np.array_equal: the claim is bit identity, a tolerance would hide a reordering). The
per-vehicle reference for the truth rows and the divergence check is the numpy formula they replace.
"""
from __future__ import annotations

import numpy as np
import pytest

from sitl.plant import dynamics as dyn
from sitl.environment.disturbances import DamageConfig, PeriodicConfig
from sitl.config import InitialConfig, SimConfig
from sitl.sim import SimBatch, Simulation, replace
from sitl.plant.vehicle import load_vehicle
from sitl.config import WindConfig

SEEDS = [11, 12, 13, 14, 15, 16, 17]
WINDS = {
    "drag": WindConfig(enabled=True, preset="moderate", mean_speed_mps=4.0, mean_from_deg=30.0),
    "channels": WindConfig(enabled=True, preset="severe", mean_speed_mps=3.0, coupling="channels",
                           mean_profile="log"),
}


def config(coupling: str) -> SimConfig:
    """A short flight under turbulence, the periodic wrench from 0.2 s and a damaged rotor from 0.5 s."""
    return SimConfig(wind=WINDS[coupling], periodic=PeriodicConfig(enabled=True, start_s=0.2),
                     damage=DamageConfig(enabled=True, time_s=0.5, rotor=2),
                     initial=InitialConfig(pos_m=(0.0, 0.0, 5.0)))


def truth_rows_reference(sim: SimBatch) -> np.ndarray:
    """The truth rows as numpy slices (what `fill_truth_rows` wrote before it was one kernel)."""
    T, U = sim.T, sim.U
    out = np.zeros((sim.n, 41))
    out[:, 0] = sim.time_usec
    out[:, 1:17] = T[:, 0:16]
    out[:, 17:21] = T[:, dyn.T_OMEGA:dyn.T_OMEGA + 4]
    out[:, 21:30] = T[:, dyn.T_ACC:dyn.T_ACC + 9]
    out[:, 30:33] = sim.wind_mps
    out[:, 33:37] = U[:, dyn.U_CMD:dyn.U_CMD + 4]
    out[:, 37:41] = U[:, dyn.U_EFF:dyn.U_EFF + 4]
    return out


def diverged_reference(S: np.ndarray, lim: float) -> np.ndarray:
    inside = (np.abs(S[:, 0]) <= lim) & (np.abs(S[:, 1]) <= lim) & (np.abs(S[:, 2]) <= lim)
    return ~(inside & np.isfinite(S.sum(axis=1)))


@pytest.mark.parametrize("coupling", sorted(WINDS))
@pytest.mark.parametrize("model", ["paper", "rigid-body"])
def test_batch_equals_each_vehicle_alone_bit_for_bit(coupling, model):
    """Every vehicle of a batch (wind drawn 256 steps ahead) against a `Simulation` on its seed (drawn per step),
    under rotor commands that differ per vehicle and step (so the airspeeds, the altitudes and the wind's cached
    discretizations differ too): the state, the inputs, the truth, the wind and the truth rows, every period."""
    cfg = replace(config(coupling), model=model)
    vehicle = load_vehicle()
    batch = SimBatch(cfg, vehicle, SEEDS)
    alone = [Simulation(replace(cfg, seed=s), vehicle) for s in SEEDS]
    drive = np.random.default_rng(0)
    hover = vehicle.hover_radps()
    rows, row = np.zeros((len(SEEDS), 41)), np.zeros(41)
    for _ in range(120):
        cmd = hover * (1.0 + 0.05 * drive.standard_normal((len(SEEDS), 4)))
        batch.fill_truth_rows(rows)
        assert np.array_equal(rows, truth_rows_reference(batch))
        for i, sim in enumerate(alone):
            sim.fill_truth(row)
            assert np.array_equal(rows[i], row)
            assert np.array_equal(batch.S[i], sim.S[0]) and np.array_equal(batch.U[i], sim.U[0])
            assert np.array_equal(batch.T[i], sim.T[0]) and np.array_equal(batch.wind_mps[i], sim.wind_mps[0])
            sim.command(cmd[i])
            sim.advance()
        batch.command_all(cmd)
        batch.advance()
    assert np.all(batch.U[:, dyn.U_EFF + 1] == 0.6) and np.any(batch.U[:, dyn.U_FEXT] != 0.0)  # both acted
    assert np.std(batch.wind_mps[:, 0]) > 0.0  # the vehicles' winds differ: their own streams


def test_divergence_check_is_the_numpy_formula():
    """`diverged_mask` (one kernel) against the numpy formula, on states inside, outside, NaN and infinite."""
    cfg = SimConfig(diverge_pos_m=100.0)
    sim = SimBatch(cfg, load_vehicle(), list(range(8)))
    rng = np.random.default_rng(1)
    sim.S[:] = rng.normal(0.0, 60.0, sim.S.shape)
    sim.S[2, 5] = np.nan
    sim.S[3, 12] = np.inf
    sim.S[4, 0] = -np.inf
    sim.S[5, :3] = (100.0, -100.0, 100.0)   # on the limit: inside
    want = diverged_reference(sim.S, 100.0)
    assert want.any() and not want.all()
    assert np.array_equal(sim.diverged_mask(), want)
    assert sim.any_diverged


def test_divergence_is_checked_on_the_state_each_step_integrated():
    """The kernel of `advance` checks the state it integrated: after every step `diverged_mask` and `diverged` are
    the numpy formula of the new state, as vehicles leave the region one after the other (10 m up, 20 m/s north
    from 5, 10, 15 and 19.9 m out of 20; one starts outside it)."""
    cfg = SimConfig(diverge_pos_m=20.0)
    sim = SimBatch(cfg, load_vehicle(), list(range(5)))
    iv = 6 if sim.model == dyn.MODEL_PAPER else 3  # the velocity's first column (`sitl.plant.dynamics`)
    sim.S[:, 0] = (5.0, 10.0, 15.0, 19.9, 25.0)
    sim.S[:, 2] = 10.0
    sim.S[:, iv] = 20.0
    seen = []
    for _ in range(100):
        want = diverged_reference(sim.S, 20.0)
        assert np.array_equal(sim.diverged_mask(), want) and sim.any_diverged == want.any()
        seen.append(int(want.sum()))
        sim.advance(np.zeros((5, 4)))
    assert set(seen) == {1, 2, 3, 4, 5}  # vehicles left one after the other
    alone = Simulation(replace(cfg, seed=0), load_vehicle())
    alone.S[0, 0], alone.S[0, 2], alone.S[0, iv] = 19.9, 10.0, 20.0
    first = alone.diverged()
    alone.advance()
    assert not first and alone.diverged() and bool(diverged_reference(alone.S, 20.0)[0])
