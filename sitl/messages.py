"""The simulator's outgoing messages to the autopilot, encoded from the truth of one instant.

PX4's simulator API: ODOMETRY (the state the autopilot flies on, float local NED pose and body FRD twist),
HIL_STATE_QUATERNION (ground truth), HIL_GPS (at its rate) and HIL_SENSOR (whose `time_usec` is the vehicle clock),
plus the simulator's HEARTBEAT. Conversions to NED/FRD through `l1quad.frames`; the scenario's sensor faults through
the hooks of `sitl.faults`.

The bundle of an instant is computed and framed by compiled kernels (the lockstep's hot path: one call per period
without faults): its four messages are numpy records side by side (`l1quad.mavlink.records`, generated from
pymavlink's metadata), filled by field name (`_fill`) and framed with their checksums (`_frame`). With sensor faults
the hooks of `sitl.faults` act between the two, on the values before they are rounded to the wire's types.
"""
from __future__ import annotations

import math

import numpy as np
from numba import njit, types
from numba.experimental import structref

from l1quad import frames, geo
from l1quad.mavlink import mav, records
from l1quad.mavlink.mav import HIL_SENSOR_ALL, MAV, Endpoint
from sitl.plant import dynamics as dyn
from sitl import faults as sim_faults
from sitl import sensors
from sitl.sim import Simulation, _advance

T_POS, T_VEL, T_QUAT, T_RATES, T_ACC = dyn.T_POS, dyn.T_VEL, dyn.T_QUAT, dyn.T_RATES, dyn.T_ACC
_MG_PER_MPS2 = 1000 / 9.80665  # HIL_STATE_QUATERNION accelerations are in mG
# the bundle's messages in the order they are sent (the TIMESYNC answers before them): record name, message id
BUNDLE = (("odometry", MAV.MAVLINK_MSG_ID_ODOMETRY), ("hsq", MAV.MAVLINK_MSG_ID_HIL_STATE_QUATERNION),
          ("gps", MAV.MAVLINK_MSG_ID_HIL_GPS), ("sensor", MAV.MAVLINK_MSG_ID_HIL_SENSOR))
GPS_ROW = 2  # BUNDLE's row of HIL_GPS (sent at its rate only)
# HIL_SENSOR's values, as `_fill` leaves them (float64, before the wire's float32) for the faults' hooks
SENSOR_VALUES = ("xacc", "yacc", "zacc", "xgyro", "ygyro", "zgyro", "xmag", "ymag", "zmag", "abs_pressure",
                 "pressure_alt", "temperature")
BUFFER_BYTES = 1024  # the frames of one bundle (4 messages, at most 245 bytes each) and its TIMESYNC answers

# the library's scalar functions, compiled as they are (one home for each formula)
_geodetic = njit(cache=True)(geo.ned_to_geodetic)
_clamp_i16 = njit(cache=True)(mav.clamp_i16)
_clamp_u16 = njit(cache=True)(mav.clamp_u16)


def bundle_dtype() -> np.dtype:
    """The bundle's payloads as one packed record: a sub-record per message of `BUNDLE` (`records.record_dtype`)."""
    return np.dtype([(name, records.record_dtype(mav.codec(mid))) for name, mid in BUNDLE])


def bundle_layout(dt: np.dtype) -> np.ndarray:
    """(len(BUNDLE), 4) int64 rows of (byte offset in the bundle record, payload size, message id, crc_extra)."""
    rows = []
    for name, mid in BUNDLE:
        sub, offset = dt.fields[name][:2]
        c = mav.codec(mid)
        rows.append((offset, sub.itemsize, c.msgid, c.crc_extra))
    return np.array(rows, dtype=np.int64)


@njit(cache=True)
def _fill(T, odo, signs, g, home, tu, speed, course, m, sv):
    """The bundle's values of the instant of truth row T[0] (Z-up): ODOMETRY from `odo` (1, 13), `ODOMETRY_FIELDS`
    order; the rest from the truth in NED / body FRD (signs: `sensors.ned_signs`), HIL_GPS's speed (m/s) and course
    (deg) given. Written by field name into the records of m[0]; HIL_SENSOR's values into sv (12,), `SENSOR_VALUES`
    order, as float64 (`_put_sensor` writes them into their record)."""
    t = T[0]
    pn, pe, pd = t[T_POS] * signs[T_POS], t[T_POS + 1] * signs[T_POS + 1], t[T_POS + 2] * signs[T_POS + 2]
    vn, ve, vd = t[T_VEL] * signs[T_VEL], t[T_VEL + 1] * signs[T_VEL + 1], t[T_VEL + 2] * signs[T_VEL + 2]
    qw, qx = t[T_QUAT] * signs[T_QUAT], t[T_QUAT + 1] * signs[T_QUAT + 1]
    qy, qz = t[T_QUAT + 2] * signs[T_QUAT + 2], t[T_QUAT + 3] * signs[T_QUAT + 3]
    gx, gy, gz = t[T_RATES] * signs[T_RATES], t[T_RATES + 1] * signs[T_RATES + 1], t[T_RATES + 2] * signs[T_RATES + 2]
    an, ae, ad = t[T_ACC] * signs[T_ACC], t[T_ACC + 1] * signs[T_ACC + 1], t[T_ACC + 2] * signs[T_ACC + 2]
    ax, ay, az, mx, my, mz = sensors.body_frd(qw, qx, qy, qz, an, ae, ad, g)
    lat, lon, alt = _geodetic(pn, pe, pd, home)
    ilat, ilon, ialt = int(lat * 1e7), int(lon * 1e7), int(alt * 1000)
    vn_cm, ve_cm, vd_cm = _clamp_i16(vn * 100), _clamp_i16(ve * 100), _clamp_i16(vd * 100)
    r = m[0]
    o = r.odometry
    o.time_usec = tu
    o.x, o.y, o.z = odo[0, 0], odo[0, 1], odo[0, 2]
    for k in range(4):
        o.q[k] = odo[0, 3 + k]
    o.vx, o.vy, o.vz = odo[0, 7], odo[0, 8], odo[0, 9]
    o.rollspeed, o.pitchspeed, o.yawspeed = odo[0, 10], odo[0, 11], odo[0, 12]
    h = r.hsq
    h.time_usec = tu
    h.attitude_quaternion[0], h.attitude_quaternion[1] = qw, qx
    h.attitude_quaternion[2], h.attitude_quaternion[3] = qy, qz
    h.rollspeed, h.pitchspeed, h.yawspeed = gx, gy, gz
    h.lat, h.lon, h.alt = ilat, ilon, ialt
    h.vx, h.vy, h.vz = vn_cm, ve_cm, vd_cm
    h.ind_airspeed = _clamp_u16(math.sqrt(vn * vn + ve * ve + vd * vd) * 100)
    h.xacc, h.yacc = _clamp_i16(an * _MG_PER_MPS2), _clamp_i16(ae * _MG_PER_MPS2)
    h.zacc = _clamp_i16((ad - g) * _MG_PER_MPS2)
    p = r.gps
    p.time_usec = tu
    p.lat, p.lon, p.alt = ilat, ilon, ialt
    p.vel, p.cog = _clamp_u16(speed * 100), _clamp_u16(course * 100)
    p.vn, p.ve, p.vd = vn_cm, ve_cm, vd_cm
    r.sensor.time_usec = tu
    p_hpa, p_alt, temp = sensors.baro_at(alt)
    sv[0], sv[1], sv[2], sv[3], sv[4], sv[5] = ax, ay, az, gx, gy, gz
    sv[6], sv[7], sv[8], sv[9], sv[10], sv[11] = mx, my, mz, p_hpa, p_alt, temp


@njit(cache=True)
def _put_sensor(m, sv):
    """HIL_SENSOR's values sv (12,), `SENSOR_VALUES` order, into its record (rounded to float32 there)."""
    s = m[0].sensor
    s.xacc, s.yacc, s.zacc, s.xgyro, s.ygyro, s.zgyro = sv[0], sv[1], sv[2], sv[3], sv[4], sv[5]
    s.xmag, s.ymag, s.zmag = sv[6], sv[7], sv[8]
    s.abs_pressure, s.pressure_alt, s.temperature = sv[9], sv[10], sv[11]


@njit(cache=True)
def _frame(raw, layout, with_gps, buf, pos, seq, sysid, compid):
    """Frame the bundle's messages (raw: the bundle record's bytes; layout: `bundle_layout`) at buf[pos:], HIL_GPS
    only `with_gps`, with sequence numbers from `seq`: (the position after the last frame, the next sequence
    number)."""
    for i in range(layout.shape[0]):
        if i == GPS_ROW and not with_gps:
            continue
        pos = records.frame_payload(buf, pos, raw, layout[i, 0], layout[i, 1], seq, sysid, compid, layout[i, 2],
                                    layout[i, 3])
        seq = (seq + 1) & 0xFF
    return pos, seq


@njit(cache=True)
def _encode(T, odo, signs, g, home, tu, speed, course, m, sv, raw, layout, with_gps, buf, pos, seq, sysid, compid):
    """The bundle without faults in one call: ODOMETRY from the truth (`l1quad.frames.odometry_from_zup`), `_fill`,
    `_put_sensor`, `_frame`."""
    frames.odometry_from_zup(T, T_POS, T_VEL, T_QUAT, T_RATES, odo)
    _fill(T, odo, signs, g, home, tu, speed, course, m, sv)
    _put_sensor(m, sv)
    return _frame(raw, layout, with_gps, buf, pos, seq, sysid, compid)


@structref.register
class AdvanceArraysType(types.StructRef):
    """numba's type of `AdvanceArrays`."""

    def preprocess_fields(self, fields):
        return tuple((name, types.unliteral(typ)) for name, typ in fields)


class AdvanceArrays(structref.StructRefProxy):
    """`_advance_encode`'s arrays as one argument: the period's (`SimBatch.period_arrays`) and the bundle's (the
    builder's records and buffers, `MessageBuilder._enct`). numba unboxes a call's arrays one at a time (about
    0.1 µs each, thirty here); a structure is passed as one pointer."""


structref.define_proxy(AdvanceArrays, AdvanceArraysType, ["simt", "enct"])


@njit(cache=True)
def advance_arrays(simt, enct):
    """`AdvanceArrays` of the two tuples (compiled and cached: the proxy's constructor is compiled in every
    process)."""
    return AdvanceArrays(simt, enct)


@njit(cache=True)
def _advance_encode(cmd, N, NA, tu, seq, arrays):
    """`SimBatch.advance`'s kernel (`_advance`, with the period's normals N and NA) and then the bundle of the
    instant it ends at (time tu us) without HIL_GPS (`_encode`), sequence numbers from `seq`, in one call:
    (whether the state diverged, the bundle's end in the buffer, the next sequence number)."""
    model, S, P, U, T, WIND, dt, nsub, lim, dead, eff, effd, force, torque, WP, W, WA = arrays.simt
    odo, signs, g, home, m, sv, raw, layout, buf, sysid, compid = arrays.enct
    diverged = _advance(model, S, P, U, cmd, dt, nsub, lim, dead, eff, effd, force, torque, WP, W, N, WA, NA,
                        WIND, T)
    end, seq = _encode(T, odo, signs, g, home, tu, 0.0, 0.0, m, sv, raw, layout, False, buf, 0, seq, sysid, compid)
    return diverged, end, seq


class MessageBuilder:
    """Encodes the simulator's outgoing messages from a truth row (conversion to NED/FRD here, via frames).

    ODOMETRY's fields come from the truth through `l1quad.frames.odometry_from_zup` (the kernel the in-process
    path and the sweep use too, `Simulation.odometry`) and go through `sitl.faults.OdometryFaults` when the
    scenario perturbs them; HIL_SENSOR and HIL_GPS values through the hooks of `sitl.faults.SensorFaults`
    (`faults`: the scenario's `l1quad.faults.FaultsConfig`, drawn from the simulator's seed).

    The truth row converts to NED/FRD with the sign pattern of the `l1quad.frames` conversions
    (`sensors.ned_signs()`); the bundle's records and their frames are the module docstring's kernels. The bytes
    equal pymavlink's encoding of the same values (tests/test_mavlink.py).
    """

    def __init__(self, sim: Simulation, endpoint: Endpoint, faults=None):
        self.sim = sim
        self.ep = endpoint
        self.g = sim.vehicle.gravity_mps2
        self.home = tuple(float(x) for x in sim.cfg.home)
        self._sync = mav.codec(MAV.MAVLINK_MSG_ID_TIMESYNC)
        self._hb = mav.codec(MAV.MAVLINK_MSG_ID_HEARTBEAT)
        # HEARTBEAT wire order: custom_mode, type, autopilot, base_mode, system_status, mavlink_version
        self._hb_payload = self._hb.struct.pack(0, MAV.MAV_TYPE_GENERIC, MAV.MAV_AUTOPILOT_INVALID, 0,
                                                MAV.MAV_STATE_ACTIVE, 3)
        dt = bundle_dtype()
        self.records = np.zeros(1, dt)  # the bundle's payloads; the fields below are the same at every instant
        r = self.records[0]
        r["odometry"]["pose_covariance"][0] = np.nan  # NaN first element: covariance unknown (MAVLink spec)
        r["odometry"]["velocity_covariance"][0] = np.nan
        r["odometry"]["frame_id"] = MAV.MAV_FRAME_LOCAL_NED
        r["odometry"]["child_frame_id"] = MAV.MAV_FRAME_BODY_FRD
        r["odometry"]["estimator_type"] = MAV.MAV_ESTIMATOR_TYPE_NAIVE
        r["odometry"]["quality"] = 100
        r["gps"]["eph"], r["gps"]["epv"] = 30, 50
        r["gps"]["fix_type"], r["gps"]["satellites_visible"] = 3, 12
        r["sensor"]["fields_updated"] = HIL_SENSOR_ALL
        self._raw = self.records.view(np.uint8)
        self._layout = bundle_layout(dt)
        self._sv = np.zeros(len(SENSOR_VALUES))
        self._buf = np.zeros(BUFFER_BYTES, dtype=np.uint8)
        self._signs = sensors.ned_signs()
        self._odo_rows = np.empty((1, 13))
        # `_encode`'s arrays and constants besides the instant's, in its order (`advance`'s one call)
        self._enct = (self._odo_rows, self._signs, self.g, self.home, self.records, self._sv, self._raw, self._layout,
                      self._buf, endpoint.system_id, endpoint.component_id)
        self._adv = None  # (the period's tuple, `AdvanceArrays` of it and `_enct`)
        self._next = None  # `advance`'s bundle: (its time us, its end in the buffer, the sequence numbers then, after)
        seed = sim.cfg.seed
        self.odometry_faults = sim_faults.OdometryFaults(faults, [seed]) \
            if sim_faults.OdometryFaults.needed(faults) else None
        sf = sim_faults.SensorFaults(faults, seed) if sim_faults.SensorFaults.needed(faults) else None
        self.sensor_faults = sf
        self._gps_faults = sf is not None and "HIL_GPS" in sf.draws

    def sensor_frames(self, with_gps: bool, timesync=()) -> bytes:
        """(TIMESYNC answers +) ODOMETRY + HIL_STATE_QUATERNION (+ HIL_GPS) + HIL_SENSOR of the current instant.
        `timesync`: the ts1 of the autopilot's TIMESYNC requests that arrived since the last bundle, answered with
        tc1 = this instant (ns; at least 1: 0 means a request)."""
        sim = self.sim
        tu = sim.time_usec
        ep = self.ep
        # built in the order sent: each frame takes the next sequence number as it is built
        head = b"".join(ep.frame(self._sync, self._sync.struct.pack(max(1, tu * 1000), ts1)) for ts1 in timesync) \
            if timesync else b""
        speed = course = 0.0
        if with_gps:  # CPython's math.hypot (speed) is more accurate than the C library's a kernel would call
            vel = sim.T[0, T_VEL:T_VEL + 3] * self._signs[T_VEL:T_VEL + 3]
            speed, course = sensors.ground_speed_course(vel.tolist())
        if self.odometry_faults is None and self.sensor_faults is None and ep.signing is None:
            mv = ep.mav
            ready, self._next = self._next, None
            if ready is not None and ready[0] == tu and ready[2] == mv.seq and not with_gps and not head:
                mv.seq = ready[3]  # `advance` encoded this very bundle, nothing framed since
                return self._buf[:ready[1]].tobytes()
            end, mv.seq = _encode(sim.T, self._odo_rows, self._signs, self.g, self.home, tu, speed, course,
                                  self.records, self._sv, self._raw, self._layout, with_gps, self._buf, 0, mv.seq,
                                  ep.system_id, ep.component_id)
            out = self._buf[:end].tobytes()
            return head + out if head else out
        return head + self._faulted_frames(tu, with_gps, speed, course)

    def advance(self) -> None:
        """`sim.advance()`; without faults, damage or a periodic disturbance, in one compiled call with the bundle
        of the instant it ends at, without HIL_GPS (`_advance_encode`): `sensor_frames` then sends those bytes
        when that bundle is asked for and nothing was framed since (the same bytes it would encode: the truth and
        the records are what they were), and encodes anew otherwise. On the lockstep's critical path (the answer
        to the plant to the next bundle) this is one kernel where there were two and their Python."""
        sim, ep = self.sim, self.ep
        held = sim.held_inputs()
        if held is None or self.odometry_faults is not None or self.sensor_faults is not None or \
                ep.signing is not None:
            self._next = None
            sim.advance()
            return
        simt = sim.period_arrays(held)
        adv = self._adv
        if adv is None or adv[0] is not simt:
            adv = self._adv = (simt, advance_arrays(simt, self._enct))
        N, NA = sim.next_noise()
        tu, seq = sim.time_usec + sim.ts_us, ep.mav.seq
        diverged, end, after = _advance_encode(sim._no_command, N, NA, tu, seq, adv[1])
        sim.advanced(bool(diverged))
        self._next = (tu, end, seq, after)

    def _faulted_frames(self, tu: int, with_gps: bool, speed: float, course: float) -> bytes:
        """The bundle with the scenario's faults (or a signing endpoint): `_fill`, the hooks of `sitl.faults` on
        its values, then each frame (`Endpoint.frame`, which signs)."""
        sim, odo, sf = self.sim, self._odo_rows, self.sensor_faults
        sim.odometry(odo)
        if self.odometry_faults is not None:
            self.odometry_faults.apply(tu, odo)
        _fill(sim.T, odo, self._signs, self.g, self.home, tu, speed, course, self.records, self._sv)
        r = self.records[0]
        with_gps = with_gps and not (sf is not None and sf.gps_lost(tu))
        if with_gps and self._gps_faults:
            h, gps = r["hsq"], r["gps"]
            gps["lat"], gps["lon"], gps["alt"], gps["vel"], gps["vn"], gps["ve"], gps["vd"], gps["cog"] = sf.gps(
                int(h["lat"]), int(h["lon"]), int(h["alt"]), int(h["vx"]), int(h["vy"]), int(h["vz"]))
        if sf is not None:
            self._sv[:] = sf.sensor(*self._sv.tolist())
        _put_sensor(self.records, self._sv)
        raw, out = self._raw, []
        for i, (_name, mid) in enumerate(BUNDLE):
            if i != GPS_ROW or with_gps:
                offset, size = int(self._layout[i, 0]), int(self._layout[i, 1])
                out.append(self.ep.frame(mav.codec(mid), raw[offset:offset + size].tobytes()))
        return b"".join(out)

    def heartbeat(self) -> bytes:
        return self.ep.frame(self._hb, self._hb_payload)


def warm_up(sim: Simulation) -> None:
    """Load (or compile) the bundle's kernels, both paths, on a scratch builder: before the link opens, so that the
    first lockstep period is not the cache's load."""
    b = MessageBuilder(sim, Endpoint(mav.SYSTEM_ID, mav.SIM_COMPONENT))
    b.sensor_frames(True)
    held = sim.held_inputs()
    if held is not None:  # `advance`'s kernel, on copies of the period's arrays (the simulation does not move)
        simt = tuple(a.copy() if isinstance(a, np.ndarray) else a for a in sim.period_arrays(held))
        N, NA = (x.copy() for x in sim.next_noise())
        _advance_encode(sim._no_command, N, NA, sim.time_usec, 0, advance_arrays(simt, b._enct))
    b._faulted_frames(sim.time_usec, True, 0.0, 0.0)  # the faults' kernels: loaded now, used or not
