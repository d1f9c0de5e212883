"""The kernels compiled without numba's reference counting (`_nrt=False`: the law's loop over the vehicles, the
plant's chunks, the wind's rows, the ODOMETRY conversions; docs/speed.md) borrow their callers' arrays and allocate
nothing: a flight through each of them frees every array numba allocated in it, by NRT's own counters (the check
numba's test suite makes of its kernels). A kernel among them that kept an array a callee returned would never free
it; one that freed what it borrowed would crash or corrupt the flight, which the bit-for-bit oracles of the batch and
the processes would see (tests/test_fused.py, tests/test_steadystep.py, tests/test_bundle.py)."""
from __future__ import annotations

import gc

import pytest
from numba.core.runtime import _nrt_python, rtsys

from ground import scenario as scen
from ground.campaign import batch


@pytest.fixture
def nrt_counted():
    """NRT's allocation counters on for the test (they are off by default: they cost an atomic each)."""
    _nrt_python.memsys_enable_stats()
    yield
    _nrt_python.memsys_disable_stats()


def outstanding() -> tuple[int, int]:
    """(data blocks, meminfos) numba allocated and has not freed yet."""
    gc.collect()
    s = rtsys.get_allocation_stats()
    return s.alloc - s.free, s.mi_alloc - s.mi_free


# each case reaches a part of the kernels: the paper ground and the channels' gusts (wind), the drag coupling, the
# robust profile's memory, delay compensation and lead (`robust`, `noiseest`), the rigid-body model, the contact
# ground from the pad with its feet on it, the damage's changing inputs
CASES = [
    ("wind", [], "l1-nftstc"),
    ("wind", ["sim.wind.coupling=drag"], "stc"),
    ("circle", ["autopilot.profile=robust"], "l1-nftstc"),
    ("circle", ["sim.model=rigid-body"], "l1-stc"),
    ("circle", ["vehicle.ground=contact", "sim.initial.rotors=stopped"], "nftstc"),
    ("damage", [], "l1-nftstc"),
]


@pytest.mark.parametrize("name, sets, controller", CASES)
def test_a_batch_flight_frees_every_array_numba_allocates(nrt_counted, name, sets, controller):
    sc = scen.load(name, sets, duration_s=3.0)
    batch.fly(sc, controller, [1])  # the kernels loaded, and whatever a first call keeps for later
    before = outstanding()
    rec, end, _ = batch.fly(sc, controller, list(range(1, 20)))  # two chunks of the plant, the second partial
    assert (end == sc.sim.steps).all()  # flown to the end: every period's kernels ran
    del rec
    assert outstanding() == before
