"""The simulator's outgoing messages to the autopilot, encoded from the truth of one instant.

PX4's simulator API: ODOMETRY (the state the autopilot flies on, float local NED pose and body FRD twist),
HIL_STATE_QUATERNION (ground truth), HIL_GPS (at its rate) and HIL_SENSOR (whose `time_usec` is the vehicle clock),
plus the simulator's HEARTBEAT. Conversions to NED/FRD through `l1quad.frames`; the scenario's sensor faults through
the hooks of `sitl.faults`.
"""
from __future__ import annotations

import math

import numpy as np

from l1quad import geo
from l1quad.mavlink import mav
from l1quad.mavlink.mav import HIL_SENSOR_ALL, MAV, Endpoint, clamp_i16, clamp_u16
from sitl.plant import dynamics as dyn
from sitl import faults as sim_faults
from sitl import sensors
from sitl.sim import Simulation

T_ACC = dyn.T_ACC
if (dyn.T_POS, dyn.T_VEL, dyn.T_QUAT, dyn.T_RATES) != (0, 3, 9, 13):  # MessageBuilder unpacks n[:16] by position
    raise ImportError("sitl.plant.dynamics truth layout changed: update MessageBuilder.sensor_frames")
_MG_PER_MPS2 = 1000 / 9.80665  # HIL_STATE_QUATERNION accelerations are in mG


class MessageBuilder:
    """Encodes the simulator's outgoing messages from a truth row (conversion to NED/FRD here, via frames).

    ODOMETRY's fields come from `Simulation.odometry` (`l1quad.frames.odometry_from_zup`, the kernel the in-process
    path and the sweep use too) and go through `sitl.faults.OdometryFaults` when the scenario perturbs them;
    HIL_SENSOR and HIL_GPS values through the hooks of `sitl.faults.SensorFaults` (`faults`: the scenario's
    `l1quad.faults.FaultsConfig`, drawn from the simulator's seed).

    Hot path: the truth row is converted to NED/FRD in one multiply by `sensors.ned_signs()` (the sign pattern of
    the `l1quad.frames` conversions) and read once as Python floats (numpy scalars are several times slower in
    scalar math); every message is packed with a precomputed `l1quad.mavlink.mav.FastCodec` struct (constant fields
    packed
    once) and framed by `Endpoint.frame`. The bytes equal pymavlink's encoding of the same values
    (tests/test_mavlink.py).
    """

    def __init__(self, sim: Simulation, endpoint: Endpoint, faults=None):
        self.sim = sim
        self.ep = endpoint
        self.g = sim.vehicle.gravity_mps2
        self.home = sim.cfg.home
        self.zero_cov = [float("nan")] + [0.0] * 20  # NaN first element: covariance unknown (MAVLink spec)
        self._odo = mav.codec(MAV.MAVLINK_MSG_ID_ODOMETRY)
        self._hsq = mav.codec(MAV.MAVLINK_MSG_ID_HIL_STATE_QUATERNION)
        self._gps = mav.codec(MAV.MAVLINK_MSG_ID_HIL_GPS)
        self._sensor = mav.codec(MAV.MAVLINK_MSG_ID_HIL_SENSOR)
        self._hb = mav.codec(MAV.MAVLINK_MSG_ID_HEARTBEAT)
        self._sync = mav.codec(MAV.MAVLINK_MSG_ID_TIMESYNC)
        # ODOMETRY: time_usec, x, y, z, q[4], vx, vy, vz, rollspeed, pitchspeed, yawspeed (wire order)
        self._pack_odo = self._odo.packer(
            pose_covariance=self.zero_cov, velocity_covariance=self.zero_cov, frame_id=MAV.MAV_FRAME_LOCAL_NED,
            child_frame_id=MAV.MAV_FRAME_BODY_FRD, reset_counter=0, estimator_type=MAV.MAV_ESTIMATOR_TYPE_NAIVE,
            quality=100)
        self._pack_hsq = self._hsq.struct.pack
        self._pack_gps = self._gps.struct.pack
        # HIL_SENSOR: time_usec, acc[3], gyro[3], mag[3], abs_pressure, pressure_alt, temperature (wire order)
        self._pack_sensor = self._sensor.packer(diff_pressure=0.0, fields_updated=HIL_SENSOR_ALL, id=0)
        # HEARTBEAT wire order: custom_mode, type, autopilot, base_mode, system_status, mavlink_version
        self._hb_payload = self._hb.struct.pack(0, MAV.MAV_TYPE_GENERIC, MAV.MAV_AUTOPILOT_INVALID, 0,
                                                MAV.MAV_STATE_ACTIVE, 3)
        self._signs = sensors.ned_signs()
        self._ned = np.empty(dyn.NT)
        self._odo_rows = np.empty((1, 13))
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
        g = self.g
        odo = self._odo_rows
        sim.odometry(odo)
        if self.odometry_faults is not None:
            self.odometry_faults.apply(tu, odo)
        # the truth row in NED / body FRD (signs from l1quad.frames, sensors.ned_signs), as Python floats
        n = np.multiply(sim.truth(), self._signs, out=self._ned).tolist()
        pn, pe, pd, vn, ve, vd, _, _, _, qw, qx, qy, qz, gx, gy, gz = n[:16]
        an, ae, ad = n[T_ACC:T_ACC + 3]
        ax, ay, az, mx, my, mz = sensors.body_frd(qw, qx, qy, qz, an, ae, ad, g)
        lat, lon, alt = geo.ned_to_geodetic(pn, pe, pd, self.home)
        ilat, ilon, ialt = int(lat * 1e7), int(lon * 1e7), int(alt * 1000)
        vn_cm, ve_cm, vd_cm = clamp_i16(vn * 100), clamp_i16(ve * 100), clamp_i16(vd * 100)
        frame = self.ep.frame
        sf = self.sensor_faults
        # built in the order sent: each frame takes the next sequence number as it is built
        out = [frame(self._sync, self._sync.struct.pack(max(1, tu * 1000), ts1)) for ts1 in timesync]
        out += [
            frame(self._odo, self._pack_odo(tu, *odo[0].tolist())),
            frame(self._hsq, self._pack_hsq(
                tu, qw, qx, qy, qz, gx, gy, gz, ilat, ilon, ialt, vn_cm, ve_cm, vd_cm,
                clamp_u16(math.sqrt(vn * vn + ve * ve + vd * vd) * 100), 0,
                clamp_i16(an * _MG_PER_MPS2), clamp_i16(ae * _MG_PER_MPS2), clamp_i16((ad - g) * _MG_PER_MPS2))),
        ]
        if with_gps and not (sf is not None and sf.gps_lost(tu)):
            if self._gps_faults:
                la, lo, al, vel, gn, ge, gd, cog = sf.gps(ilat, ilon, ialt, vn_cm, ve_cm, vd_cm)
            else:
                speed, course = sensors.ground_speed_course((vn, ve, vd))
                la, lo, al, vel, gn, ge, gd, cog = (ilat, ilon, ialt, clamp_u16(speed * 100), vn_cm, ve_cm, vd_cm,
                                                    clamp_u16(course * 100))
            # wire order: time_usec, lat, lon, alt, eph, epv, vel, vn, ve, vd, cog, fix_type, satellites, id, yaw
            out.append(frame(self._gps, self._pack_gps(tu, la, lo, al, 30, 50, vel, gn, ge, gd, cog, 3, 12, 0, 0)))
        values = (ax, ay, az, gx, gy, gz, mx, my, mz) + sensors.baro_at(alt)
        if sf is not None:
            values = sf.sensor(*values)
        out.append(frame(self._sensor, self._pack_sensor(tu, *values)))
        return b"".join(out)

    def heartbeat(self) -> bytes:
        return self.ep.frame(self._hb, self._hb_payload)
