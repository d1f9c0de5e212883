"""A steady control step in one compiled call: the kernels `Autopilot.odometry` and `Autopilot.step` call for the
vehicles on the fast path (`autopilot.fastpath.steady`), called in the same order on the same arrays, so the same
bits.

`steady_law` is that sequence: this instant's ODOMETRY accepted (`flight._accept`), the law inputs gathered and the
steady checks made (`flight._gather`, `steady._steady_rows`), the group's reference flown (`steady._fly_reference`),
the law and the allocation (`flight._law_commands`). It stops where the per-vehicle code has work: an ODOMETRY row
left to it (invalid, or without a position) or a vehicle the steady checks do not keep. What it wrote until then (the
instant's estimates and law inputs, the steady rows' measurement, tilt and charge) the usual step writes again with
the same values. Two callers compose it: a batch's steady period (`ground.campaign.kernels._period`, with the
simulator's side) and the process's steady step (`ProcessStep`, for `autopilot.link.ControlLoop`).

Why one call: numba's dispatch types and unboxes a call's arrays one at a time (about 0.1 µs an array). The step's
six kernels took about 40 arrays between them, and the Python around them as much again; with one vehicle (the
autopilot process) that fixed cost was most of the control step. The arrays go in one structure (`StepArrays`).
"""
from __future__ import annotations

import numpy as np
from numba import njit, types
from numba.experimental import structref

from autopilot.flight import _accept, _gather, _law_commands
from autopilot.fastpath.steady import _fly_reference, _steady_rows

STOPPED = -1  # `steady_law`'s answer: not steady after all, nothing done that the usual step will not do again


@njit(cache=True)
def steady_law(tu, odo, row, version, apt, fpt, lawt):
    """The steady step of every vehicle of `apt` at vehicle time tu (us) on its ODOMETRY rows `odo` (n, 13), each
    flying the group's reference `row` (its sample `version`), on the tuples of `Autopilot.steady_arrays` (apt,
    lawt) and `FastPath.arrays_of_step` (fpt): STOPPED, 1 when a rotor was out of range, else 0."""
    (idx, times, meas, status, E, E_time, odo_time, has_est, valid, D, Y, scratch, R, armed, set_frac, W_rotor,
     _law_armed, _code) = apt
    every, fast, limits, held, charge, charge_t, keep, ver = fpt
    G, C, sC, sY, sR, sW, sD, omega_max, out, sat = lawt
    for j in range(times.shape[0]):
        times[j] = tu
    if _accept(idx, times, odo, meas, status, E, E_time, odo_time, has_est, valid):
        return STOPPED
    _gather(idx, times, E, odo_time, D, Y, scratch)
    if _steady_rows(idx, fast, scratch, valid, limits, held, charge, charge_t, keep) < idx.shape[0]:
        return STOPPED
    _fly_reference(idx, every, row, R, armed, set_frac, ver, version)
    return 1 if _law_commands(idx, G, C, Y, R, W_rotor, D, sC, sY, sR, sW, sD, armed, set_frac, omega_max, out,
                              sat) else 0


@structref.register
class StepArraysType(types.StructRef):
    """numba's type of `StepArrays`."""

    def preprocess_fields(self, fields):
        return tuple((name, types.unliteral(typ)) for name, typ in fields)


class StepArrays(structref.StructRefProxy):
    """`steady_law`'s three tuples as one argument (passed as one pointer, where numba unboxes forty arrays one at a
    time): built by `step_arrays` when one of them is new (`ProcessStep` keeps it)."""


structref.define_proxy(StepArrays, StepArraysType, ["apt", "fpt", "lawt"])


@njit(cache=True)
def step_arrays(apt, fpt, lawt):
    """`StepArrays` of the three tuples (compiled and cached: the proxy's own constructor is compiled in every
    process)."""
    return StepArrays(apt, fpt, lawt)


@njit(cache=True)
def _process_step(tu, odo, row, version, arrays):
    """`steady_law` on `arrays` (`StepArrays`)."""
    return steady_law(tu, odo, row, version, arrays.apt, arrays.fpt, arrays.lawt)


class ProcessStep:
    """The steady step of the autopilot process's vehicle (vehicle 0 of `ap`, an `autopilot.flight.Autopilot`), in
    one compiled call where `Autopilot.odometry` then `Autopilot.step` make six and their Python."""

    def __init__(self, ap):
        self.ap = ap
        self._arrays = None  # (apt, fpt, lawt, their StepArrays)

    def warm_up(self) -> None:
        """Load the kernels from numba's cache now (before a lockstep's watchdog runs): the structure built, and the
        step called where it stops at once (a row of zeros is no ODOMETRY, so nothing is accepted or written but the
        measurement scratch the next ODOMETRY overwrites). The step's times are restored after."""
        ap = self.ap
        times = ap._times.copy()
        if _process_step(0, np.zeros((ap.n, 13)), ap.reference[0], 0, self.arrays()) != STOPPED:
            raise AssertionError("a zero quaternion was accepted")  # pragma: no cover - the kernel's own check
        ap._times[:] = times

    def arrays(self) -> StepArrays:
        """`StepArrays` of the vehicle's tuples: the last one while each tuple is the same object (`set_params`
        builds `Autopilot.steady_arrays`'s anew)."""
        ap = self.ap
        apt, lawt = ap.steady_arrays()
        fpt = ap.fast.arrays_of_step
        last = self._arrays
        if last is None or not (last[0] is apt and last[1] is fpt and last[2] is lawt):
            last = self._arrays = (apt, fpt, lawt, step_arrays(apt, fpt, lawt))
        return last[3]

    def step(self, t_us: int, odo, gcs_silence_s) -> bool:
        """The ODOMETRY `odo` (1, 13) of vehicle time t_us and the control step of that instant, when the vehicle is
        on the fast path and the step is a steady one (`FastPath._step_group`'s checks: the group still, its
        reference sampled, the vehicle kept); its commands are then in `ap.out`. False, nothing done that
        `Autopilot.odometry` and `Autopilot.step` will not do again with the same values, when it is not: the
        reference's sample taken here is the trajectory's remembered one when the usual step samples the same
        instant again, in a version of its own."""
        ap = self.ap
        fp = ap.fast
        if not fp.fast[0]:
            return False
        g = int(fp.group_of[0])
        group = fp.groups[g]
        t_s = t_us * 1e-6
        if not group.still(t_s, gcs_silence_s):
            return False
        row = group.sample(t_s)
        if row is None:
            return False
        r = _process_step(t_us, odo, row, group.version, self.arrays())
        if r == STOPPED:
            return False
        fp.cut_history(g)
        if r:
            ap.saturated(ap._all_rows)
        return True

    def look_ahead(self, t_us: int) -> None:
        """After a steady step's answer: the group's reference at t_us (the next tick) sampled ahead, while the
        simulator works (`_Group.look_ahead`; the step of t_us then takes it, or samples anew)."""
        fp = self.ap.fast
        if fp.fast[0]:
            fp.groups[int(fp.group_of[0])].look_ahead(t_us * 1e-6)
