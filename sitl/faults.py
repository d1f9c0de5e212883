"""Faults the simulator injects (the scenario's `[faults]`, `l1quad.faults`): sensor noise, bias and GPS loss on
the messages to the autopilot, and the simulator link's impairment in vehicle time.

Sensors: the perturbation acts on the very field values the messages carry, in their frames and units, after the
simulator computed them from the exact truth (`sitl.messages.MessageBuilder` calls the hooks below); each message
draws its own Gaussian samples (one Generator per message and vehicle, `l1quad.netem.stream(seed,
"noise.<message>")`), a fixed number per message whatever is configured, so enabling one field's noise does not
change another's. sigma is per sample (per message instance): ODOMETRY and HIL_SENSOR every period, HIL_GPS at
its rate.

* ODOMETRY (`OdometryFaults`, over a batch axis: the simulator's one vehicle, and the n vehicles of the in-process
  path and the sweep, `ground.campaign.batch`, which so fly on the same perturbed measurements): position (local NED,
  m), velocity (body FRD, m/s), attitude (a rotation vector about the body FRD axes, rad: q <- q exp(theta / 2)), body
  rates (FRD, rad/s). The autopilot flies on this message.
* HIL_SENSOR (`SensorFaults.sensor`): specific force (m/s^2), gyro (rad/s), magnetometer (gauss), all body FRD;
  the barometric altitude (m), with abs_pressure recomputed from it through the ISA (temperature stays exact).
* HIL_GPS (`SensorFaults.gps`): position (NED offsets in m, applied to lat/lon/alt), velocity (NED, m/s; ground
  speed and course recomputed from it).
* GPS loss, [t0, t1) of the vehicle clock: no HIL_GPS is sent and ODOMETRY carries NaN x, y, z (no absolute
  position); attitude, velocity and rates stay valid, HIL_SENSOR continues.

HIL_STATE_QUATERNION stays exact (PX4's ground-truth message; the autopilot does not read it), and so does the Zenoh
truth that scoring reads.

The simulator link's loss and delay in vehicle time are `l1quad.vehicletime` over `l1quad.netem.VehicleTimeLink`
(docs/sitl-protocol.md).
"""
from __future__ import annotations

import math

import numpy as np
from numba import njit

from l1quad import frames, geo
from l1quad.faults import FaultsConfig, SensorErrors
from l1quad.mavlink.mav import clamp_i16, clamp_u16
from l1quad.netem import stream
from sitl import sensors

FIELDS = {  # SensorErrors fields drawn per message, in draw order
    "ODOMETRY": ("odometry_pos_m", "odometry_vel_mps", "odometry_att_rad", "odometry_rates_radps"),
    "HIL_SENSOR": ("accel_mps2", "gyro_radps", "mag_gauss", "baro_alt_m"),
    "HIL_GPS": ("gps_pos_m", "gps_vel_mps"),
}
BLOCK = 256  # rows of normals drawn at a time (the numbers do not depend on it)


def _flat(errors: SensorErrors, names) -> list:
    out = []
    for n in names:
        v = getattr(errors, n)
        out.extend(v if isinstance(v, tuple) else (v,))
    return out


def _window_us(window_s):
    return (int(round(window_s[0] * 1e6)), int(round(window_s[1] * 1e6))) if window_s else None


@njit(cache=True)
def perturb_odometry(odo, err, lost):
    """ODOMETRY rows (n, 13, `l1quad.frames.ODOMETRY_FIELDS`) perturbed in place by the error rows err (n, 12:
    position, velocity, attitude rotation vector, rates; see the module docstring); lost[i]: no position (NaN)."""
    for i in range(odo.shape[0]):
        o, e = odo[i], err[i]
        if lost[i]:
            o[0] = o[1] = o[2] = math.nan
        else:
            o[0] += e[0]
            o[1] += e[1]
            o[2] += e[2]
        o[3], o[4], o[5], o[6] = frames.quat_turned_body((o[3], o[4], o[5], o[6]), (e[6], e[7], e[8]))
        for j in range(3):
            o[7 + j] += e[3 + j]
            o[10 + j] += e[9 + j]


class OdometryFaults:
    """Noise, bias and GPS loss on the ODOMETRY of n vehicles, one seed each (`seeds`); `apply(time_usec, odo)`
    perturbs the rows (n, 13) of one instant and advances every vehicle's Generator by one draw (12 normals)."""

    def __init__(self, faults: FaultsConfig, seeds, block: int = BLOCK):
        names = FIELDS["ODOMETRY"]
        self.sigma = np.array(_flat(faults.noise, names))
        self.bias = np.array(_flat(faults.bias, names))
        self.noisy = bool(self.sigma.any() or self.bias.any())
        self.loss_us = _window_us(faults.gps_loss_s)
        self.rngs = [stream(s, "noise.ODOMETRY") for s in seeds]
        self.n = len(self.rngs)
        self._block = np.empty((self.n, block, len(self.sigma)))
        self._i = block
        self._err = np.zeros((self.n, len(self.sigma)))
        self._lost = np.zeros(self.n, dtype=np.bool_)

    @staticmethod
    def needed(faults: FaultsConfig | None) -> bool:
        """True when `faults` perturbs ODOMETRY at all."""
        if faults is None:
            return False
        names = FIELDS["ODOMETRY"]
        return bool(any(_flat(faults.noise, names)) or any(_flat(faults.bias, names)) or faults.gps_loss_s)

    def gps_lost(self, time_usec: int) -> bool:
        """True inside the GPS-loss window."""
        w = self.loss_us
        return w is not None and w[0] <= time_usec < w[1]

    def apply(self, time_usec: int, odo: np.ndarray) -> None:
        """Perturb the ODOMETRY rows (n, 13) of vehicle time `time_usec` in place."""
        if self._i == self._block.shape[1]:
            for v, rng in enumerate(self.rngs):
                self._block[v] = rng.standard_normal(self._block.shape[1:])
            self._i = 0
        np.multiply(self.sigma, self._block[:, self._i], out=self._err)
        np.add(self.bias, self._err, out=self._err)
        self._i += 1
        self._lost[:] = self.gps_lost(time_usec)
        perturb_odometry(odo, self._err, self._lost)


class _Draws:
    """(bias + sigma * normal) per axis for each instance of one message of one vehicle, drawn a block at a time."""

    def __init__(self, sigma, bias, rng, block: int = BLOCK):
        self.pairs = list(zip(bias, sigma))
        self.rng, self.block = rng, block
        self._rows: list = []
        self._i = 0

    def __call__(self) -> list:
        i = self._i
        if i >= len(self._rows):
            self._rows = self.rng.standard_normal((self.block, len(self.pairs))).tolist()
            i = 0
        self._i = i + 1
        return [b + s * v for (b, s), v in zip(self.pairs, self._rows[i])]


class SensorFaults:
    """Noise, bias and GPS loss on the simulator's HIL_SENSOR and HIL_GPS of one vehicle (module docstring): hooks
    `sitl.messages.MessageBuilder` calls on the values it packs."""

    def __init__(self, faults: FaultsConfig, seed: int):
        self.loss_us = _window_us(faults.gps_loss_s)
        self.draws = {}
        for message in ("HIL_SENSOR", "HIL_GPS"):
            sigma, bias = _flat(faults.noise, FIELDS[message]), _flat(faults.bias, FIELDS[message])
            if any(sigma) or any(bias):
                self.draws[message] = _Draws(sigma, bias, stream(seed, "noise." + message))

    @staticmethod
    def needed(faults: FaultsConfig | None) -> bool:
        """True when `faults` perturbs HIL_SENSOR or HIL_GPS (or suppresses HIL_GPS)."""
        if faults is None:
            return False
        names = FIELDS["HIL_SENSOR"] + FIELDS["HIL_GPS"]
        return bool(any(_flat(faults.noise, names)) or any(_flat(faults.bias, names)) or faults.gps_loss_s)

    def gps_lost(self, time_usec: int) -> bool:
        """True inside the GPS-loss window: no HIL_GPS is sent."""
        w = self.loss_us
        return w is not None and w[0] <= time_usec < w[1]

    def sensor(self, ax, ay, az, gx, gy, gz, mx, my, mz, p_hpa, p_alt, temp):
        """The HIL_SENSOR values with noise and bias (abs_pressure follows the perturbed altitude)."""
        draw = self.draws.get("HIL_SENSOR")
        if draw is None:
            return ax, ay, az, gx, gy, gz, mx, my, mz, p_hpa, p_alt, temp
        e = draw()
        if e[9] != 0.0:
            p_alt += e[9]
            p_hpa = sensors.baro_at(p_alt)[0]
        return (ax + e[0], ay + e[1], az + e[2], gx + e[3], gy + e[4], gz + e[5], mx + e[6], my + e[7], mz + e[8],
                p_hpa, p_alt, temp)

    def gps(self, lat_e7, lon_e7, alt_mm, vn_cm, ve_cm, vd_cm):
        """HIL_GPS (lat, lon, alt, vel, vn, ve, vd, cog) with noise and bias: NED offsets on the position, speed and
        course recomputed from the perturbed velocity (integers as on the wire)."""
        draw = self.draws.get("HIL_GPS")
        vn, ve, vd = vn_cm * 0.01, ve_cm * 0.01, vd_cm * 0.01
        if draw is not None:
            e = draw()
            la, lo, al = geo.ned_to_geodetic(e[0], e[1], e[2], (lat_e7 * 1e-7, lon_e7 * 1e-7, alt_mm * 1e-3))
            lat_e7, lon_e7, alt_mm = round(la * 1e7), round(lo * 1e7), round(al * 1e3)
            vn, ve, vd = vn + e[3], ve + e[4], vd + e[5]
            vn_cm, ve_cm, vd_cm = clamp_i16(vn * 100), clamp_i16(ve * 100), clamp_i16(vd * 100)
        speed, course = sensors.ground_speed_course((vn, ve, vd))
        return lat_e7, lon_e7, alt_mm, clamp_u16(speed * 100), vn_cm, ve_cm, vd_cm, clamp_u16(course * 100)
