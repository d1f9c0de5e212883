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
        # steps outermost, so that a step's (n, width) normals are one contiguous block (the kernels that take
        # them see a C array, cheaper to pass than a strided view); a vehicle's draws go through _draw, since a
        # Generator fills only a contiguous array
        self._buf = np.zeros((self.block, self.n, self.width))
        self._draw = self._buf[:, 0, :] if self.n == 1 else np.zeros((self.block, self.width))
        self._used = self.block                          # the buffer is empty
        self._zero = self._buf[0]

    def initial(self) -> np.ndarray:
        """(n, width) normals drawn now (the stationary initial states), before any step's."""
        z0 = np.zeros((self.n, self.width))
        if self.active:
            for i, g in enumerate(self.rngs):
                g.standard_normal(out=z0[i])
        return z0

    def next(self) -> np.ndarray:
        """The (n, width) normals of the next step (C-contiguous)."""
        if not self.active:
            return self._zero
        if self._used == self.block:
            self._refill()
        j = self._used
        self._used = j + 1
        return self._buf[j]

    def peek(self) -> np.ndarray:
        """The normals `next` returns next, without taking them (a block drawn now if none is left)."""
        if not self.active:
            return self._zero
        if self._used == self.block:
            self._refill()
        return self._buf[self._used]

    def _refill(self) -> None:
        buf, draw = self._buf, self._draw
        for i, g in enumerate(self.rngs):
            g.standard_normal(out=draw)
            if self.n > 1:
                buf[:, i, :] = draw
        self._used = 0
