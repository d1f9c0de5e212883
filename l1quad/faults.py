"""The `[faults]` table of a scenario: link impairments, sensor noise and bias, a GPS-loss window.

One schema for the three processes (docs/scenarios.md): the ground validates it with the rest of the scenario and
writes it into the resolved configuration every process reads (`--config`); the simulator applies `sim_link`,
`noise`, `bias` and `gps_loss_s` (`sitl.faults`), the autopilot applies `gcs_link` (`autopilot.gcs.server`). Every
random source is a Generator of its own named stream of the scenario seed (`l1quad.netem.stream`). A link's
impairment (`LinkFaults`) is modelled by `l1quad.netem`; the schema is here, so that reading a scenario loads no
compiled code (numba).

Noise and bias are per axis, in the frame and units of the message field they perturb; sigma is the standard
deviation of each sample, whatever the message rate (it does not scale with the period).
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

from l1quad.config import ConfigError, param

_Z3 = (0.0, 0.0, 0.0)


@dataclass(frozen=True)
class LinkFaults:
    """Impairment of one link, applied to each direction on its own (latency is one-way)."""
    loss: float = param(0.0, 0.0, 1.0, "", "probability that a packet is lost (independent per packet)")
    latency_ms: float = param(0.0, 0.0, 10_000.0, "ms", "one-way delay of every packet")
    jitter_ms: float = param(0.0, 0.0, 10_000.0, "ms", "extra delay per packet, uniform on [0, jitter_ms]")
    outage_s: tuple = param((), 0.0, 1e7, "s", "windows [[t0, t1], ...] in which every packet is lost")

    def validate(self) -> None:
        for w in self.outage_s:
            if not isinstance(w, tuple) or len(w) != 2:
                raise ConfigError(f"outage_s must be a list of [t0, t1] windows, e.g. [[10.0, 12.0]]; got "
                                  f"{list(self.outage_s)}")
            t0, t1 = w
            if not (math.isfinite(t0) and math.isfinite(t1) and 0.0 <= t0 < t1):
                raise ConfigError(f"outage_s window {list(w)}: expected 0 <= t0 < t1 (seconds)")

    @property
    def active(self) -> bool:
        """True when the link is impaired at all."""
        return self.loss > 0 or self.latency_ms > 0 or self.jitter_ms > 0 or bool(self.outage_s)


@dataclass(frozen=True)
class SensorErrors:
    """Per-axis values (noise sigma or bias) for each perturbed message field."""
    accel_mps2: tuple = param(_Z3, -1e3, 1e3, "m/s^2", "HIL_SENSOR specific force, body FRD")
    gyro_radps: tuple = param(_Z3, -100.0, 100.0, "rad/s", "HIL_SENSOR angular rate, body FRD")
    mag_gauss: tuple = param(_Z3, -10.0, 10.0, "gauss", "HIL_SENSOR magnetic field, body FRD")
    baro_alt_m: float = param(0.0, -1e4, 1e4, "m", "HIL_SENSOR pressure altitude (abs_pressure follows, ISA)")
    gps_pos_m: tuple = param(_Z3, -1e4, 1e4, "m", "HIL_GPS position, north/east/down")
    gps_vel_mps: tuple = param(_Z3, -100.0, 100.0, "m/s", "HIL_GPS velocity, north/east/down")
    odometry_pos_m: tuple = param(_Z3, -1e4, 1e4, "m", "ODOMETRY position, local NED")
    odometry_vel_mps: tuple = param(_Z3, -100.0, 100.0, "m/s", "ODOMETRY velocity, body FRD")
    odometry_att_rad: tuple = param(_Z3, -3.1416, 3.1416, "rad", "ODOMETRY attitude: rotation about body FRD")
    odometry_rates_radps: tuple = param(_Z3, -100.0, 100.0, "rad/s", "ODOMETRY body rates, FRD")

    def any(self) -> bool:
        """True when any value is non-zero."""
        return any(v != 0.0 for f in dataclasses.fields(self) for v in _values(getattr(self, f.name)))


@dataclass(frozen=True)
class NoiseConfig(SensorErrors):
    """Standard deviation of zero-mean Gaussian noise, per sample and axis (values >= 0)."""

    def validate(self) -> None:
        for f in dataclasses.fields(self):
            if any(v < 0.0 for v in _values(getattr(self, f.name))):
                raise ConfigError(f"{f.name} is a standard deviation: it cannot be negative")


@dataclass(frozen=True)
class BiasConfig(SensorErrors):
    """Constant offset added to every sample, per axis."""


@dataclass(frozen=True)
class FaultsConfig:
    """Faults the user injects (none by default)."""
    sim_link: LinkFaults = LinkFaults()
    gcs_link: LinkFaults = LinkFaults()
    noise: NoiseConfig = NoiseConfig()
    bias: BiasConfig = BiasConfig()
    gps_loss_s: tuple = param((), 0.0, 1e7, "s",
                              "vehicle-time window [t0, t1): no HIL_GPS, ODOMETRY position NaN")

    def validate(self) -> None:
        w = self.gps_loss_s
        if w and (len(w) != 2 or not w[0] < w[1]):
            raise ConfigError(f"gps_loss_s must be one window [t0, t1] with t0 < t1 (seconds); got {list(w)}")

    @property
    def sensors_active(self) -> bool:
        """True when the simulator perturbs its messages (noise, bias or GPS loss)."""
        return self.noise.any() or self.bias.any() or bool(self.gps_loss_s)

    @property
    def sim_active(self) -> bool:
        """True when the simulator has anything to do."""
        return self.sensors_active or self.sim_link.active

    @property
    def active(self) -> bool:
        """True when any fault is configured."""
        return self.sim_active or self.gcs_link.active

    def describe(self, which=("sim_link", "gcs_link", "sensors")) -> str:
        """The configured faults (of `which`) in one line, for logs and errors; '' when none."""
        parts = []
        for name in ("sim_link", "gcs_link"):
            cfg = getattr(self, name)
            if name in which and cfg.active:
                parts.append(f"{name} loss {cfg.loss:g}, latency {cfg.latency_ms:g} ms, jitter {cfg.jitter_ms:g} ms"
                             + (f", {len(cfg.outage_s)} outage(s)" if cfg.outage_s else ""))
        if "sensors" in which:
            parts += [n for n, on in (("noise", self.noise.any()), ("bias", self.bias.any())) if on]
            if self.gps_loss_s:
                parts.append(f"GPS loss {self.gps_loss_s[0]:g}-{self.gps_loss_s[1]:g} s")
        return "; ".join(parts)


def _values(v):
    return v if isinstance(v, tuple) else (v,)


def seed_of(process_config: dict) -> int:
    """The scenario seed in a resolved process configuration (the simulator's seed; 1 when absent)."""
    return int(process_config.get("sim", {}).get("seed", 1))
