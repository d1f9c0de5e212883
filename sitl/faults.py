"""Faults the simulator injects (the scenario's `[faults]`, `l1quad.faults`): sensor noise, bias and GPS loss on
the messages to the autopilot, and the simulator link's impairment in vehicle time.

Sensors (`SensorFaults.install` on a `sitl.link.MessageBuilder`): the builder's ODOMETRY, HIL_GPS and HIL_SENSOR
packers are wrapped, so the perturbation acts on the very field values those messages carry, in their frames and
units, after the builder computed them from the exact truth; each message draws its own Gaussian samples (one
Generator per message, `l1quad.netem.stream(seed, "noise.<message>")`), a fixed number per message whatever is
configured, so enabling one field's noise does not change another's. sigma is per sample (per message instance):
ODOMETRY and HIL_SENSOR every period, HIL_GPS at its rate.

* ODOMETRY: position (local NED, m), velocity (body FRD, m/s), attitude (a rotation vector about the body FRD
  axes, rad: q <- q * exp(theta / 2)), body rates (FRD, rad/s). The autopilot flies on this message.
* HIL_SENSOR: specific force (m/s^2), gyro (rad/s), magnetometer (gauss), all body FRD; the barometric altitude
  (m), with abs_pressure recomputed from it through the ISA (temperature stays exact).
* HIL_GPS: position (NED offsets in m, applied to lat/lon/alt), velocity (NED, m/s; ground speed and course
  recomputed from it).
* GPS loss, [t0, t1) of the vehicle clock: no HIL_GPS is sent and ODOMETRY carries NaN x, y, z (no absolute
  position); attitude, velocity and rates stay valid, HIL_SENSOR continues.

HIL_STATE_QUATERNION stays exact (PX4's ground-truth message; the autopilot does not read it), and so does the Zenoh
truth that scoring reads.

Link (`SimLinkShaper`, driven by `sitl.link.run`): one `l1quad.netem.Impairment` each way, on the vehicle clock, so
a lockstep run stays deterministic and as fast as without faults. Up: all messages of one step travel as one
packet (the bundle); a lost bundle is never sent and no answer is awaited for it (the rotors hold the last command,
a zero-order hold as ESCs do); a delayed bundle is sent at the first step whose time reaches its delivery time, and
in lockstep the simulator then waits for the HIL_ACTUATOR_CONTROLS answering that bundle's `time_usec`. Down:
each answer is lost, applied at once or held back and applied at the step its delivery time reaches. Delays are
therefore quantized up to whole simulator periods (10 ms by default): a 15 ms latency acts as 20 ms.
"""
from __future__ import annotations

import math
from collections import deque

from l1quad import geo
from l1quad.faults import FaultsConfig, SensorErrors
from l1quad.mav import clamp_i16, clamp_u16
from l1quad.netem import Impairment, LinkFaults, stream
from . import sensors

# the packers' arguments (wire order, `sitl.link.MessageBuilder`'s fixed fields left out), checked on install
PACKER_ARGS = {
    "ODOMETRY": ("time_usec", "x", "y", "z", "q", "vx", "vy", "vz", "rollspeed", "pitchspeed", "yawspeed"),
    "HIL_SENSOR": ("time_usec", "xacc", "yacc", "zacc", "xgyro", "ygyro", "zgyro", "xmag", "ymag", "zmag",
                   "abs_pressure", "pressure_alt", "temperature"),
    "HIL_GPS": ("time_usec", "lat", "lon", "alt", "eph", "epv", "vel", "vn", "ve", "vd", "cog", "fix_type",
                "satellites_visible", "id", "yaw"),
}
BUILDER_FIXED = {"ODOMETRY": ("pose_covariance", "velocity_covariance", "frame_id", "child_frame_id", "reset_counter",
                              "estimator_type", "quality"),
                 "HIL_SENSOR": ("diff_pressure", "fields_updated", "id"), "HIL_GPS": ()}
FIELDS = {  # SensorErrors fields drawn per message, in draw order
    "ODOMETRY": ("odometry_pos_m", "odometry_vel_mps", "odometry_att_rad", "odometry_rates_radps"),
    "HIL_SENSOR": ("accel_mps2", "gyro_radps", "mag_gauss", "baro_alt_m"),
    "HIL_GPS": ("gps_pos_m", "gps_vel_mps"),
}


class _Normals:
    """Rows of `width` standard normals from `rng`, drawn `block` rows at a time (the same numbers)."""

    def __init__(self, rng, width: int, block: int = 256):
        self.rng, self.width, self.block = rng, width, block
        self._rows: list = []
        self._i = 0

    def __call__(self) -> list:
        i = self._i
        if i >= len(self._rows):
            self._rows = self.rng.standard_normal((self.block, self.width)).tolist()
            i = 0
        self._i = i + 1
        return self._rows[i]


def _flat(errors: SensorErrors, names) -> list:
    out = []
    for n in names:
        v = getattr(errors, n)
        out.extend(v if isinstance(v, tuple) else (v,))
    return out


def rotate_body(q, theta):
    """q * exp(theta / 2): quaternion q = (w, x, y, z) turned by the rotation vector theta about its body axes."""
    ax, ay, az = theta
    a = math.sqrt(ax * ax + ay * ay + az * az)
    if a == 0.0:
        return q
    s = math.sin(0.5 * a) / a
    dw, dx, dy, dz = math.cos(0.5 * a), ax * s, ay * s, az * s
    w, x, y, z = q
    return (w * dw - x * dx - y * dy - z * dz, w * dx + x * dw + y * dz - z * dy,
            w * dy - x * dz + y * dw + z * dx, w * dz + x * dy - y * dx + z * dw)


class SensorFaults:
    """Noise, bias and GPS loss on the simulator's messages (module docstring)."""

    def __init__(self, faults: FaultsConfig, seed: int, block: int = 256):
        self.noise = faults.noise
        self.bias = faults.bias
        g = faults.gps_loss_s
        self.gps_loss_us = (int(round(g[0] * 1e6)), int(round(g[1] * 1e6))) if g else None
        self.seed = seed
        self.block = block

    def errors(self, message: str):
        """(sigma, bias, draw) of a message: flat per-axis lists in FIELDS order and its normal-row source, or
        None when neither noise nor bias touches the message."""
        names = FIELDS[message]
        sigma, bias = _flat(self.noise, names), _flat(self.bias, names)
        if not any(sigma) and not any(bias):
            return None
        return sigma, bias, _Normals(stream(self.seed, "noise." + message), len(sigma), self.block)

    def _perturb(self, message: str):
        """A function () -> the list of per-axis errors of the next sample (zeros when the message is exact)."""
        e = self.errors(message)
        if e is None:
            zeros = [0.0] * len(_flat(self.noise, FIELDS[message]))
            return lambda: zeros
        sigma, bias, draw = e
        pairs = list(zip(bias, sigma))
        return lambda: [b + s * v for (b, s), v in zip(pairs, draw())]

    def install(self, builder) -> None:
        """Wrap the builder's packers (and its GPS decision, for the loss window)."""
        from l1quad import mav
        from l1quad.mav import MAV
        for name, args in PACKER_ARGS.items():
            wire = tuple(w[0] for w in mav.codec(getattr(MAV, f"MAVLINK_MSG_ID_{name}")).wire
                         if w[0] not in BUILDER_FIXED[name])
            if wire != args:  # pragma: no cover - a dialect change must be noticed
                raise RuntimeError(f"{name} wire order changed: update sitl.faults.PACKER_ARGS")
        loss = self.gps_loss_us
        if loss is not None or self.errors("ODOMETRY") is not None:
            builder._pack_odo = self.odometry(builder._pack_odo)
        if self.errors("HIL_SENSOR") is not None:
            builder._pack_sensor = self.sensor(builder._pack_sensor)
        if self.errors("HIL_GPS") is not None:
            builder._pack_gps = self.gps(builder._pack_gps)
        if loss is not None:
            frames, sim = builder.sensor_frames, builder.sim
            t0, t1 = loss
            builder.sensor_frames = lambda with_gps: frames(with_gps and not t0 <= sim.time_usec < t1)

    def gps_lost(self, time_usec: int) -> bool:
        """True inside the GPS-loss window."""
        w = self.gps_loss_us
        return w is not None and w[0] <= time_usec < w[1]

    def odometry(self, pack):
        """ODOMETRY packer with noise, bias and the GPS-loss NaN position."""
        err = self._perturb("ODOMETRY")
        lost = self.gps_lost
        nan = math.nan

        def packed(tu, x, y, z, qw, qx, qy, qz, vx, vy, vz, p, q, r):
            e = err()
            if lost(tu):
                x = y = z = nan
            else:
                x, y, z = x + e[0], y + e[1], z + e[2]
            qw, qx, qy, qz = rotate_body((qw, qx, qy, qz), e[6:9])
            return pack(tu, x, y, z, qw, qx, qy, qz, vx + e[3], vy + e[4], vz + e[5], p + e[9], q + e[10],
                        r + e[11])
        return packed

    def sensor(self, pack):
        """HIL_SENSOR packer with noise and bias (abs_pressure follows the perturbed altitude)."""
        err = self._perturb("HIL_SENSOR")

        def packed(tu, ax, ay, az, gx, gy, gz, mx, my, mz, p_hpa, p_alt, temp):
            e = err()
            if e[9] != 0.0:
                p_alt += e[9]
                p_hpa = sensors.baro_at(p_alt)[0]
            return pack(tu, ax + e[0], ay + e[1], az + e[2], gx + e[3], gy + e[4], gz + e[5], mx + e[6],
                        my + e[7], mz + e[8], p_hpa, p_alt, temp)
        return packed

    def gps(self, pack):
        """HIL_GPS packer with noise and bias (NED offsets on lat/lon/alt; speed and course recomputed)."""
        err = self._perturb("HIL_GPS")

        def packed(tu, lat, lon, alt, eph, epv, vel, vn, ve, vd, cog, *rest):
            e = err()
            la, lo, al = geo.ned_to_geodetic(e[0], e[1], e[2], (lat * 1e-7, lon * 1e-7, alt * 1e-3))
            wn, we, wd = vn * 0.01 + e[3], ve * 0.01 + e[4], vd * 0.01 + e[5]
            speed, course = sensors.ground_speed_course((wn, we, wd))
            return pack(tu, round(la * 1e7), round(lo * 1e7), round(al * 1e3), eph, epv, clamp_u16(speed * 100),
                        clamp_i16(wn * 100), clamp_i16(we * 100), clamp_i16(wd * 100), clamp_u16(course * 100), *rest)
        return packed


class SimLinkShaper:
    """The simulator link's impairment on the vehicle clock (module docstring), driven by `sitl.link.run`: each
    step `send` (after the bundle is built) and `settle` (after the truth sample is published), then `answer` for
    each actuator message in lockstep or `downlink` for each in real time."""

    def __init__(self, cfg: LinkFaults, seed: int, ts_s: float):
        self.up = Impairment(cfg, stream(seed, "sim_link.up"))
        self.down = Impairment(cfg, stream(seed, "sim_link.down"))
        self.ts_s = ts_s
        self.k = 0
        self.awaited: set = set()  # time_usec of the bundles sent this step and not answered yet
        self._bundles: deque = deque()  # (due step, time_usec, bytes)
        self._commands: deque = deque()  # (due step, HIL_ACTUATOR_CONTROLS)
        self.sent = self.up_late = self.down_late = 0

    def due_step(self, t_s: float) -> int:
        """The first step whose time reaches t_s (delays are quantized up to whole periods)."""
        return math.ceil(t_s / self.ts_s - 1e-6)

    def send(self, k: int, time_usec: int, bundle: bytes, link) -> None:
        """Step k: offer this step's bundle, send the bundles due now (one write)."""
        self.k = k
        d = self.up.offer(time_usec * 1e-6)
        if d is not None:
            due = self.due_step(d)
            if due > k:
                self.up_late += 1
            self._bundles.append((due, time_usec, bundle))
        q = self._bundles
        self.awaited = awaited = set()
        if q and q[0][0] <= k:
            out = []
            while q and q[0][0] <= k:
                _, t, b = q.popleft()
                out.append(b)
                awaited.add(t)
            self.sent += len(out)
            link.send(b"".join(out))

    def settle(self, act, sim) -> None:
        """Apply the held-back commands due at this step (before this step's answers: FIFO)."""
        cq, k = self._commands, self.k
        while cq and cq[0][0] <= k:
            act.apply(cq.popleft()[1], sim)

    def answer(self, msg, act, sim) -> bool:
        """Lockstep: an actuator message arrived; True once every bundle sent this step is answered."""
        t = msg.time_usec
        if t in self.awaited:
            self.awaited.discard(t)
            self.downlink(msg, act, sim)
        else:
            act.stale += 1
        return not self.awaited

    def downlink(self, msg, act, sim) -> None:
        """An actuator message through the down direction: lost, applied now, or held back."""
        k = self.k
        d = self.down.offer(k * self.ts_s)
        if d is None:
            return
        due = self.due_step(d)
        if due > k:  # FIFO: nothing held back is due before it, so applying now never overtakes
            self.down_late += 1
            self._commands.append((due, msg))
        else:
            act.apply(msg, sim)

    def counters(self) -> dict:
        """Counters of both directions (for the summary and the `done` status event)."""
        up, down = self.up, self.down
        return {"up": {"offered": up.offered, "dropped": up.dropped, "delayed": self.up_late, "sent": self.sent,
                       "in_flight_at_end": len(self._bundles)},
                "down": {"offered": down.offered, "dropped": down.dropped, "delayed": self.down_late,
                         "in_flight_at_end": len(self._commands)}}


def setup(faults: FaultsConfig | None, builder, seed: int, ts_s: float):
    """Install the sensor faults on `builder`; the link shaper, or None when the link is not impaired."""
    if faults is None:
        return None
    if faults.sensors_active:
        SensorFaults(faults, seed).install(builder)
    return SimLinkShaper(faults.sim_link, seed, ts_s) if faults.sim_link.active else None
