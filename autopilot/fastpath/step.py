"""A steady control step in one compiled call: the kernels `Autopilot.odometry` and `Autopilot.step` call for the
vehicles on the fast path (`autopilot.fastpath.steady`), called in the same order on the same arrays, so the same
bits.

`steady_law` is that sequence: this instant's ODOMETRY accepted (`flight._accept`), the law inputs gathered and the
steady checks made (`flight._gather`, `steady._steady_rows`), the group's reference flown (`steady._fly_reference`),
the law and the allocation (`flight._law_commands`). It stops where the per-vehicle code has work: an ODOMETRY row
left to it (invalid, or without a position) or a vehicle the steady checks do not keep. What it wrote until then (the
instant's estimates and law inputs, the steady rows' measurement, tilt and charge) the usual step writes again with
the same values. Two callers compose it: a batch's steady period (`ground.campaign.kernels._period`, with the
simulator's side) and the process's steady step (`ProcessStep`, for `autopilot.link.ControlLoop`: the bundle's
bytes read by the same call, `_bundle_step`).

Why one call: numba's dispatch types and unboxes a call's arrays one at a time (about 0.1 µs an array). The step's
six kernels and the reader took about 50 arrays between them, and the Python around them as much again; with one
vehicle (the autopilot process) that fixed cost was most of the lockstep's critical path on the autopilot's side.
The arrays go in one structure (`StepArrays`). The one thing the call cannot do is the mission's sample, Python
that needs the step's time: the process samples it for the next tick before the bundle comes (after its last
answer, while the simulator works: `_Group.look_ahead`), and a bundle of another time (one lost on the way) is read
and stepped message by message.
"""
from __future__ import annotations

from numba import njit, types
from numba.experimental import structref

from autopilot.flight import _accept, _gather, _law_commands
from l1quad.mavlink.reader import _read
from autopilot.fastpath.steady import _fly_reference, _steady_rows

STOPPED = -1  # `steady_law`'s answer: not steady after all, nothing done that the usual step will not do again
NOT_STEADY = -2  # `_bundle_step`'s: the bundle is not a steady flight's of the expected time (it was only read)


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
    """`steady_law`'s three tuples and the bundle reader's arrays (`FrameReader.arrays`) as one argument (passed as
    one pointer, where numba unboxes fifty arrays one at a time): built by `step_arrays` when one of them is new
    (`ProcessStep` keeps it)."""


structref.define_proxy(StepArrays, StepArraysType, ["apt", "fpt", "lawt", "reader"])


@njit(cache=True)
def step_arrays(apt, fpt, lawt, reader):
    """`StepArrays` of the four tuples (compiled and cached: the proxy's own constructor is compiled in every
    process)."""
    return StepArrays(apt, fpt, lawt, reader)


@njit(cache=True)
def _bundle_step(data, tu, row, version, odo_kind, sensor_kind, arrays):
    """The simulator's bundle `data` read (`l1quad.mavlink.reader._read` on `arrays.reader`) and, when it is a
    steady flight's bundle of time tu (its wanted messages an ODOMETRY then a HIL_SENSOR, both of tu), its steady
    step (`steady_law` with the reference `row`, sample `version`): (frames read, or -1 when the reader left
    the bytes to the parser, nothing read; NOT_STEADY, or `steady_law`'s answer)."""
    kind_of, extra, full, int_cols, float_cols, pad, kinds, ints, floats, counts = arrays.reader
    k = _read(data, kind_of, extra, full, int_cols, float_cols, pad, kinds, ints, floats, counts)
    if k < 0:
        return k, NOT_STEADY
    j_odo = j_sensor = -1
    for j in range(k):
        kind = kinds[j]
        if kind < 0:
            continue
        if kind == odo_kind and j_odo < 0:
            j_odo = j
        elif kind == sensor_kind and j_odo >= 0 and j_sensor < 0:
            j_sensor = j
        else:
            return k, NOT_STEADY
    if j_sensor < 0 or ints[j_odo, 0] != tu or ints[j_sensor, 0] != tu:
        return k, NOT_STEADY
    return k, steady_law(tu, floats[j_odo:j_odo + 1], row, version, arrays.apt, arrays.fpt, arrays.lawt)


class ProcessStep:
    """The steady step of the autopilot process's vehicle (vehicle 0 of `ap`, an `autopilot.flight.Autopilot`): the
    simulator's bundle read and stepped in one compiled call (`_bundle_step`), where the reader, then
    `Autopilot.odometry` and `Autopilot.step` make seven and their Python. The reference is sampled before the
    bundle comes, for the next tick (`look_ahead`, after the last answer, or `bundle`): a bundle of another time is
    no steady step. `odo_kind` and `sensor_kind`: the reader's kinds of ODOMETRY and HIL_SENSOR."""

    def __init__(self, ap, odo_kind: int, sensor_kind: int):
        self.ap = ap
        self.kinds = (odo_kind, sensor_kind)
        self._arrays = None  # (apt, fpt, lawt, reader, their StepArrays)

    def warm_up(self, reader) -> None:
        """Load the kernels from numba's cache now (before a lockstep's watchdog runs): the structure built and the
        step called on no bytes (nothing read, nothing written)."""
        ap = self.ap
        if _bundle_step(b"", 0, ap.reference[0], 0, *self.kinds, self.arrays(reader)) != (0, NOT_STEADY):
            raise AssertionError("no bytes were read as a bundle")  # pragma: no cover - the kernel's own check

    def arrays(self, reader) -> StepArrays:
        """`StepArrays` of the vehicle's tuples and `reader`'s: the last one while each is the same object
        (`set_params` builds `Autopilot.steady_arrays`'s anew, a new run its reader)."""
        ap = self.ap
        apt, lawt = ap.steady_arrays()
        fpt, rt = ap.fast.arrays_of_step, reader.arrays
        last = self._arrays
        if last is None or not (last[0] is apt and last[1] is fpt and last[2] is lawt and last[3] is rt):
            last = self._arrays = (apt, fpt, lawt, rt, step_arrays(apt, fpt, lawt, rt))
        return last[4]

    def bundle(self, data, reader, t_us: int, gcs_silence_s):
        """The simulator's bytes `data` expected to be the bundle of the next tick t_us: (k, stepped). k: the frames
        `reader` read (their kinds and values there, as `FrameReader.read` leaves them), or None when nothing was
        read (not tried, or bytes the parser must judge); stepped: the bundle was a steady step's, done, the
        commands in `ap.out` (`FastPath._step_group`'s checks: the vehicle on the fast path, its group still at
        t_us, the reference sampled, the vehicle kept). When not, nothing was done that `Autopilot.odometry` and
        `Autopilot.step` will not do again with the same values."""
        ap = self.ap
        fp = ap.fast
        if not fp.fast[0] or not reader.plain(data):
            return None, False
        g = int(fp.group_of[0])
        group = fp.groups[g]
        t_s = t_us * 1e-6
        if not group.still(t_s, gcs_silence_s):
            return None, False
        row = group.ahead_row(t_s)
        if row is None:
            return None, False
        k, r = _bundle_step(data, t_us, row, group.version + 1, *self.kinds, self.arrays(reader))
        if k < 0:
            return None, False
        reader.counted()
        if r < 0:
            return k, False
        group.take_ahead(t_s)
        fp.cut_history(g)
        if r:
            ap.saturated(ap._all_rows)
        return k, True

    def look_ahead(self, t_us: int) -> None:
        """After a steady step's answer: the group's reference at t_us (the next tick) sampled ahead, while the
        simulator works (`_Group.look_ahead`; the step of t_us then takes it, or samples anew)."""
        fp = self.ap.fast
        if fp.fast[0]:
            fp.groups[int(fp.group_of[0])].look_ahead(t_us * 1e-6)
