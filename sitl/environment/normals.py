"""Standard normals for a batch of vehicles, each from its own `numpy.random.Generator`, drawn ahead in blocks.

A Generator fills an array in order, so a vehicle gets the same numbers whatever the block (block = 1 draws each
step's numbers when the step is taken): a batch of vehicles on seeds s1..sn sees exactly the numbers n single
vehicles on those seeds would. Used by the wind (`sitl.environment.wind`) and the angular gusts
(`sitl.environment.gusts`).
"""
from __future__ import annotations

import numpy as np


class NormalBlocks:
    """Standard normals for n vehicles, `width` per step, each vehicle from its own Generator, drawn `block` steps
    ahead (a Generator fills an array in order, so the numbers do not depend on the block). Inactive: zeros, and
    nothing is drawn."""

    def __init__(self, rngs, width: int, block: int = 256, active: bool = True):
        self.rngs = list(rngs)
        self.n = len(self.rngs)
        self.width = int(width)
        self.block = max(1, int(block))
        self.active = bool(active)
        self._buf = np.zeros((self.n, self.block, self.width))
        self._used = self.block                          # the buffer is empty
        self._zero = self._buf[:, 0, :]

    def initial(self) -> np.ndarray:
        """(n, width) normals drawn now (the stationary initial states), before any step's."""
        z0 = np.zeros((self.n, self.width))
        if self.active:
            for i, g in enumerate(self.rngs):
                g.standard_normal(out=z0[i])
        return z0

    def next(self) -> np.ndarray:
        """The (n, width) normals of the next step."""
        if not self.active:
            return self._zero
        if self._used == self.block:
            buf = self._buf
            for i, g in enumerate(self.rngs):
                g.standard_normal(out=buf[i])
            self._used = 0
        j = self._used
        self._used = j + 1
        return self._buf[:, j, :]
