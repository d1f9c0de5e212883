"""The compiled kernels of a batch (`ground.campaign.batch`): the recording's and the commands', and a steady period
in one call (`_period`): the kernels `batch._Batch.period` calls in a period of the steady fast path
(`autopilot.fastpath.steady`), called in the same order on the same arrays, so the same bits.

A period of a batch costs its kernels' work and a fixed cost: a dozen compiled calls, each paying numba's dispatch
(about 0.1 µs per array argument), and the Python between them. With one vehicle (`l1quad run --in-process`) the
fixed cost is most of the period. When nothing but the steady flight happens in a period, its kernels run as one
call: the instant's truth recorded and its ODOMETRY rounded as the wire rounds them (`SimBatch.fill_instant`,
`_truth_and_wire`), the autopilot's steady step (`autopilot.fastpath.step.steady_law`: the ODOMETRY accepted, the law
inputs gathered and the steady checks made, the group's reference flown, the law and the allocation), the control
sample recorded, the commands held and the period integrated (`SimBatch.advance`).

Which periods qualify, and why a period the kernel stops is flown as before, bit for bit: `batch._Batch.fused`.
"""
from __future__ import annotations

import numpy as np
from numba import njit, types
from numba.experimental import structref

from autopilot.samples import _control_columns
from autopilot.fastpath.step import STOPPED, steady_law
from sitl.sim import _advance, _instant_rows

# the kernel's answer: STOPPED (`autopilot.fastpath.step`'s: not steady after all, nothing done that the period will
# not do again), or these bits when the period was flown
DIVERGED, SATURATED = 1, 2


@njit(cache=True)
def _select(src, cols, dst):
    """dst[j, c] = src[j, cols[c]]: the recorded columns of a sample row (no temporary, one call)."""
    for j in range(src.shape[0]):
        for c in range(cols.shape[0]):
            dst[j, c] = src[j, cols[c]]


@njit(cache=True)
def _wire_rows(a):
    """`l1quad.mavlink.mav.wire_float32` of a 2-d array in one call, no temporary: each value rounded in place to
    the IEEE float32 a MAVLink float field carries."""
    for j in range(a.shape[0]):
        for c in range(a.shape[1]):
            a[j, c] = np.float32(a[j, c])


@njit(cache=True)
def _truth_and_wire(buf, cols, truth, k, odo, wire):
    """`_select(buf, cols, truth[k])`, the recorded truth of step k, and with `wire` the ODOMETRY rows `odo` rounded
    as the wire rounds them (`_wire_rows`), in one call."""
    _select(buf, cols, truth[k])
    if wire:
        _wire_rows(odo)


@njit(cache=True)
def _rotor_commands(rows, out, omax, cmd):
    """cmd[i] = the normalised commands out[i] of `rows` as the wire carries them (float32), times omax (rad/s)."""
    for j in range(rows.shape[0]):
        i = rows[j]
        for c in range(out.shape[1]):
            cmd[i, c] = np.float64(np.float32(out[i, c])) * omax


@structref.register
class PeriodArraysType(types.StructRef):
    """numba's type of `PeriodArrays`."""

    def preprocess_fields(self, fields):
        return tuple((name, types.unliteral(typ)) for name, typ in fields)


class PeriodArrays(structref.StructRefProxy):
    """The arrays and numbers `_period` works on, as one argument: the simulator's `simt`
    (`SimBatch.period_arrays`), the recording's `rect` (`batch.Recorder`), the batch's ODOMETRY rows, rotor
    commands and their scale `bt`, the autopilot's `apt` and `lawt` (`Autopilot.steady_arrays`) and the fast path's
    `fpt` (`FastPath.arrays_of_step`). numba unboxes a call's arguments one array at a time (about 5 µs a call for
    these sixty, a quarter of a one-vehicle period); a structure is passed as one pointer. Built by `period_arrays`
    when one of the tuples is new (`batch._Batch._arrays` keeps it)."""


structref.define_proxy(PeriodArrays, PeriodArraysType, ["simt", "rect", "bt", "apt", "fpt", "lawt"])


@njit(cache=True)
def period_arrays(simt, rect, bt, apt, fpt, lawt):
    """`PeriodArrays` of the six tuples (compiled and cached: the proxy's own constructor is compiled in every
    process)."""
    return PeriodArrays(simt, rect, bt, apt, fpt, lawt)


@njit(cache=True)
def _period(k, tu, row, version, N, NA, arrays):
    """Period k (vehicle time tu us) of a steady batch, every vehicle flying the group's reference `row` (its sample
    `version`), with the wind's normals N and NA of the period, on `arrays` (`PeriodArrays`): STOPPED, or the
    DIVERGED and SATURATED bits."""
    model, S, P, U, T, WIND, dt, nsub, lim, dead, eff, effd, force, torque, WP, W, WA = arrays.simt
    tbuf, tsel, truth, csel, ts_us, control, present = arrays.rect
    odo, cmd, omax = arrays.bt
    apt = arrays.apt
    idx, times, R, D, W_rotor, law_armed, code = apt[0], apt[1], apt[12], apt[9], apt[15], apt[16], apt[17]
    _instant_rows(T, U, WIND, float(tu), tbuf, odo)
    _truth_and_wire(tbuf, tsel, truth, k, odo, True)
    saturated = steady_law(tu, odo, row, version, apt, arrays.fpt, arrays.lawt)
    if saturated == STOPPED:
        return STOPPED
    _control_columns(idx, times, R, D, W_rotor, law_armed, code, csel, ts_us, control, present)
    _rotor_commands(idx, arrays.lawt[8], omax, cmd)
    diverged = _advance(model, S, P, U, cmd, dt, nsub, lim, dead, eff, effd, force, torque, WP, W, N, WA, NA,
                        WIND, T)
    return (DIVERGED if diverged else 0) | (SATURATED if saturated else 0)
