"""Injected faults: the link impairment model, sensor noise and bias, the GPS-loss window, the [faults] schema, and
the simulator link impaired across the real processes (loss, latency, determinism, counters, `--set`)."""
from __future__ import annotations

import dataclasses
import json
import math
import subprocess
import sys
import time

import numpy as np
import pytest

from ground.campaign import inprocess
from ground import run as grun, scenario as scen, scoring
from l1quad import netem
from l1quad.config import ConfigError
from l1quad.faults import BiasConfig, FaultsConfig, NoiseConfig
from l1quad.mavlink.mav import Endpoint
from l1quad.netem import DatagramLink, Impairment, LinkFaults
from l1quad.telemetry import CONTROL_FIELDS, CONTROL_INDEX as CI, TRUTH_FIELDS, TRUTH_INDEX as TI
from sitl import messages
from sitl.config import SimConfig
from sitl.sim import Simulation
from sitl.plant.vehicle import load_vehicle

from numerics import roundings

TS = 0.01


def _schedule(cfg: LinkFaults, seed: int = 1, n: int = 20000, name: str = "test"):
    imp = Impairment(cfg, netem.stream(seed, name))
    t = np.arange(n) * TS
    return t, [imp.offer(x) for x in t], imp


# ------------------------------------------------------------------------------------------- impairment model

def test_loss_rate_within_a_binomial_bound():
    p, n = 0.05, 20000
    _, d, imp = _schedule(LinkFaults(loss=p), n=n)
    lost = sum(x is None for x in d)
    assert lost == imp.dropped and imp.offered == n
    assert abs(lost / n - p) < 4.0 * math.sqrt(p * (1 - p) / n)  # 4 sigma of the binomial
    _, d, _ = _schedule(LinkFaults(loss=1.0), n=100)
    assert all(x is None for x in d)


def test_latency_and_jitter_bound_the_delay_and_order_is_kept():
    lat, jit = 20.0, 35.0  # jitter beyond the packet spacing: without FIFO packets would overtake
    t, d, imp = _schedule(LinkFaults(latency_ms=lat, jitter_ms=jit))
    delay = np.array(d) - t
    slack = roundings(2, t.max())      # delay = (t + delay) - t: two roundings on t
    assert delay.min() >= lat * 1e-3 - slack
    assert delay.max() <= (lat + jit) * 1e-3 + slack
    assert np.all(np.diff(d) >= 0.0)  # FIFO: never reordered
    assert imp.delayed == len(t)
    # the jitter spans its range (uniform): some packets near the minimum delay, some near the maximum
    assert delay.min() < (lat + 0.05 * jit) * 1e-3 and delay.max() > (lat + 0.95 * jit) * 1e-3
    # with spacing larger than the jitter no packet waits behind another: delays are the uniform samples
    _, d, _ = _schedule(LinkFaults(latency_ms=lat, jitter_ms=5.0), n=20000)
    delay = np.array(d) - np.arange(20000) * TS - lat * 1e-3
    assert delay.mean() == pytest.approx(2.5e-3, abs=4 * 5e-3 / math.sqrt(12 * 20000))


def test_outage_windows_drop_every_packet_inside():
    t, d, _ = _schedule(LinkFaults(outage_s=((1.0, 1.5), (3.0, 3.01))), n=500)
    lost = {round(x, 2) for x, y in zip(t, d) if y is None}
    assert lost == {round(x, 2) for x in t if 1.0 <= x < 1.5 or 3.0 <= x < 3.01}


def test_same_seed_same_schedule_other_seed_other_schedule():
    cfg = LinkFaults(loss=0.1, latency_ms=10.0, jitter_ms=20.0)
    assert _schedule(cfg, seed=3)[1] == _schedule(cfg, seed=3)[1]
    assert _schedule(cfg, seed=3)[1] != _schedule(cfg, seed=4)[1]
    assert _schedule(cfg, seed=3, name="a")[1] != _schedule(cfg, seed=3, name="b")[1]  # streams are independent
    # the fault streams are not the wind's (default_rng(seed)): enabling faults leaves the wind unchanged
    assert netem.stream(3, "sim_link.up").random(4).tolist() != np.random.default_rng(3).random(4).tolist()


def test_loss_pattern_does_not_depend_on_the_delay():
    lost = [[x is None for x in _schedule(LinkFaults(loss=0.2, latency_ms=lat), n=2000)[1]] for lat in (0, 50)]
    assert lost[0] == lost[1]


def test_datagram_link_delays_and_drops_on_its_clock():
    now = [100.0]
    sent = []
    link = DatagramLink(LinkFaults(latency_ms=50.0), 1, "gcs", lambda d, a: sent.append(d), clock=lambda: now[0])
    link.send(b"a", ("127.0.0.1", 1))
    link.send(b"b", ("127.0.0.1", 1))
    assert sent == []
    now[0] += 0.049
    link.flush()
    assert sent == []
    now[0] += 0.002
    link.flush()
    assert sent == [b"a", b"b"]
    link.arrive(b"c", ("127.0.0.1", 2))
    assert link.due_in() == []
    now[0] += 0.051
    assert link.due_in() == [(b"c", ("127.0.0.1", 2))]
    lossy = DatagramLink(LinkFaults(loss=1.0), 1, "gcs", lambda d, a: sent.append(d), clock=lambda: now[0])
    lossy.send(b"x", ("127.0.0.1", 1))
    lossy.arrive(b"y", ("127.0.0.1", 1))
    now[0] += 1.0
    lossy.flush()
    assert sent[-1] != b"x" and lossy.due_in() == [] and lossy.counters()["out"]["dropped"] == 1


# ------------------------------------------------------------------------------------------- sensor noise

def _builder(faults=None, seed=1, cfg=None):
    sim = Simulation(cfg if cfg is not None else SimConfig(), load_vehicle())
    if faults is not None:
        sim.cfg = dataclasses.replace(sim.cfg, seed=seed)  # the builder's streams are the simulator's seed
    return sim, messages.MessageBuilder(sim, Endpoint(), faults)


def _messages(b, n):
    out = {"ODOMETRY": [], "HIL_SENSOR": [], "HIL_GPS": []}
    ep = Endpoint()
    for _ in range(n):
        for m in ep.parse(b.sensor_frames(True)):
            if m.get_type() in out:
                out[m.get_type()].append(m)
    return out


def _check_stats(samples, exact, sigma, bias, what):
    """Mean within 5 standard errors of exact + bias; variance within 5 standard errors of sigma^2."""
    x = np.asarray(samples, dtype=float) - np.asarray(exact, dtype=float)
    n = len(x)
    for i in range(x.shape[1]):
        s, b = sigma[i], bias[i]
        assert abs(x[:, i].mean() - b) < 5 * s / math.sqrt(n) + 1e-4, f"{what}[{i}] mean"
        assert abs(x[:, i].var(ddof=1) - s * s) < 5 * s * s * math.sqrt(2.0 / (n - 1)) + 1e-8, f"{what}[{i}] var"


def _rotation_vector(q0, q):
    """theta such that q = q0 * exp(theta / 2) (small angles)."""
    w0, x0, y0, z0 = q0
    w, x, y, z = q
    # conj(q0) * q
    dw = w0 * w + x0 * x + y0 * y + z0 * z
    v = (w0 * x - x0 * w - y0 * z + z0 * y, w0 * y + x0 * z - y0 * w - z0 * x, w0 * z - x0 * y + y0 * x - z0 * w)
    return [2.0 * c * math.copysign(1.0, dw) for c in v]


def test_noise_variance_and_bias_match_the_configuration():
    n = 4000
    noise = NoiseConfig(accel_mps2=(0.3, 0.2, 0.1), gyro_radps=(0.01, 0.02, 0.03), mag_gauss=(0.005, 0.005, 0.01),
                        baro_alt_m=0.5, gps_pos_m=(1.0, 1.5, 2.0), gps_vel_mps=(0.3, 0.3, 0.5),
                        odometry_pos_m=(0.05, 0.1, 0.02), odometry_vel_mps=(0.1, 0.05, 0.02),
                        odometry_att_rad=(0.01, 0.02, 0.005), odometry_rates_radps=(0.02, 0.01, 0.03))
    bias = BiasConfig(accel_mps2=(0.1, 0.0, -0.2), gyro_radps=(0.001, 0.0, 0.0), baro_alt_m=-1.0,
                      gps_pos_m=(2.0, -1.0, 0.5), odometry_pos_m=(0.0, 0.3, 0.0), odometry_att_rad=(0.0, 0.0, 0.02),
                      odometry_rates_radps=(0.0, -0.01, 0.0))
    cfg = SimConfig(gps_rate_hz=100.0)
    sim, exact = _builder(cfg=cfg)
    sim.command([450.0, 460.0, 440.0, 455.0])
    for _ in range(50):  # moving and turning a little, so no field is trivially zero
        sim.advance()
    ref = _messages(exact, 1)
    noisy = messages.MessageBuilder(sim, Endpoint(), FaultsConfig(noise=noise, bias=bias))
    got = _messages(noisy, n)  # the same instant n times: the spread is the noise alone
    o0, s0, g0 = ref["ODOMETRY"][0], ref["HIL_SENSOR"][0], ref["HIL_GPS"][0]
    odo = got["ODOMETRY"]
    _check_stats([(m.x, m.y, m.z) for m in odo], (o0.x, o0.y, o0.z), noise.odometry_pos_m, bias.odometry_pos_m,
                 "odometry pos")
    _check_stats([(m.vx, m.vy, m.vz) for m in odo], (o0.vx, o0.vy, o0.vz), noise.odometry_vel_mps,
                 bias.odometry_vel_mps, "odometry vel")
    _check_stats([(m.rollspeed, m.pitchspeed, m.yawspeed) for m in odo],
                 (o0.rollspeed, o0.pitchspeed, o0.yawspeed), noise.odometry_rates_radps, bias.odometry_rates_radps,
                 "odometry rates")
    _check_stats([_rotation_vector(o0.q, m.q) for m in odo], (0.0, 0.0, 0.0), noise.odometry_att_rad,
                 bias.odometry_att_rad, "odometry attitude")
    sen = got["HIL_SENSOR"]
    _check_stats([(m.xacc, m.yacc, m.zacc, m.xgyro, m.ygyro, m.zgyro, m.xmag, m.ymag, m.zmag, m.pressure_alt)
                  for m in sen],
                 (s0.xacc, s0.yacc, s0.zacc, s0.xgyro, s0.ygyro, s0.zgyro, s0.xmag, s0.ymag, s0.zmag, s0.pressure_alt),
                 noise.accel_mps2 + noise.gyro_radps + noise.mag_gauss + (noise.baro_alt_m,),
                 bias.accel_mps2 + bias.gyro_radps + bias.mag_gauss + (bias.baro_alt_m,), "HIL_SENSOR")
    from sitl.sensors import baro_at
    assert all(abs(m.abs_pressure - baro_at(m.pressure_alt)[0]) < 1e-3 for m in sen[:50])  # the ISA holds
    from l1quad import geo
    ned = [geo.geodetic_to_ned(m.lat * 1e-7, m.lon * 1e-7, m.alt * 1e-3, (g0.lat * 1e-7, g0.lon * 1e-7, g0.alt * 1e-3))
           for m in got["HIL_GPS"]]
    _check_stats(ned, (0.0, 0.0, 0.0), noise.gps_pos_m, bias.gps_pos_m, "GPS position")
    _check_stats([(m.vn * 0.01, m.ve * 0.01, m.vd * 0.01) for m in got["HIL_GPS"]],
                 (g0.vn * 0.01, g0.ve * 0.01, g0.vd * 0.01), noise.gps_vel_mps, bias.gps_vel_mps, "GPS velocity")


def test_noise_is_deterministic_for_a_seed_and_leaves_exact_fields_alone():
    faults = FaultsConfig(noise=NoiseConfig(odometry_pos_m=(0.1, 0.1, 0.1)))
    a = [m.x for m in _messages(_builder(faults, seed=2)[1], 20)["ODOMETRY"]]
    b = [m.x for m in _messages(_builder(faults, seed=2)[1], 20)["ODOMETRY"]]
    c = [m.x for m in _messages(_builder(faults, seed=3)[1], 20)["ODOMETRY"]]
    assert a == b and a != c
    got = _messages(_builder(faults)[1], 3)
    exact = _messages(_builder()[1], 3)
    for name in ("HIL_SENSOR", "HIL_GPS"):  # no noise configured there: byte-for-byte the exact values
        assert [m.to_dict() for m in got[name]] == [m.to_dict() for m in exact[name]]
    assert [m.q for m in got["ODOMETRY"]] == [m.q for m in exact["ODOMETRY"]]


def test_gps_loss_window_no_gps_and_nan_position_inside_only():
    sim, b = _builder(FaultsConfig(gps_loss_s=(0.2, 0.3)))
    ep = Endpoint()
    rows = []
    for k in range(50):
        msgs = {m.get_type(): m for m in ep.parse(b.sensor_frames(k % 10 == 0))}
        rows.append((sim.time_s, msgs))
        sim.advance()
    for t, msgs in rows:
        odo = msgs["ODOMETRY"]
        # which side of the window's edges each step is: 1e-9 s, far above t's rounding (1e-16 s per step summed
        # over 50) and far below a step (0.01 s)
        inside = 0.2 - 1e-9 <= t < 0.3 - 1e-9
        assert "HIL_SENSOR" in msgs
        assert all(math.isnan(v) for v in (odo.x, odo.y, odo.z)) == inside
        assert not any(math.isnan(v) for v in (odo.x, odo.y, odo.z)) == (not inside)
        assert all(math.isfinite(v) for v in list(odo.q) + [odo.vx, odo.vy, odo.vz, odo.rollspeed])
    gps_times = [round(t, 2) for t, msgs in rows if "HIL_GPS" in msgs]
    assert gps_times == [0.0, 0.1, 0.3, 0.4]  # 0.2 falls in the window


# ------------------------------------------------------------------------------------------- schema
# (bad [faults] keys and values: tests/test_scenario.py::test_bad_values_name_key_and_file)

def test_faults_reach_the_process_config_and_the_fast_paths_refuse_only_the_wall_clock_ones():
    sc = scen.load("circle", ["faults.sim_link.loss=0.05", "faults.sim_link.latency_ms=20",
                              "faults.gcs_link.jitter_ms=5", "faults.gps_loss_s=[10, 12]"])
    doc = json.loads(json.dumps(sc.process_config("stc")))
    assert doc["faults"]["sim_link"] == {"loss": 0.05, "latency_ms": 20.0, "jitter_ms": 0.0, "outage_s": []}
    assert doc["faults"]["gcs_link"]["jitter_ms"] == 5.0 and doc["faults"]["gps_loss_s"] == [10.0, 12.0]
    assert not scen.load("circle").faults.active
    with pytest.raises(ConfigError, match="does not model faults.gcs_link"):
        inprocess.run(sc, "stc")
    from ground.campaign import sweep
    with pytest.raises(ConfigError, match="l1quad sweep does not model faults.gcs_link"):
        sweep.sweep(sc, ["stc"], [1], workers=1)


def test_scoring_interpolates_the_reference_of_unanswered_steps():
    n = 200
    truth = np.zeros((n, len(TRUTH_FIELDS)))
    control = np.zeros((n, len(CONTROL_FIELDS)))
    t = np.arange(n) * TS
    truth[:, 0] = control[:, 0] = np.round(t * 1e6)
    truth[:, TI["quat_w"]] = 1.0
    truth[:, TI["pos_m_x"]] = 1.0
    control[:, CI["ref_pos_m_x"]] = 1.0 + t  # a linear reference: interpolation is exact
    full = scoring.score(truth, control, TS)
    keep = np.ones(n, bool)
    keep[[20, 21, 22, 100]] = False  # bundles lost: no control sample
    keep[-3:] = False  # in flight at the end
    gaps = scoring.score(truth, control[keep], TS)
    assert gaps["samples"] == n - 3 and gaps["interpolated_samples"] == 4 and full["interpolated_samples"] == 0
    assert gaps["ise"] == pytest.approx(full["ise"] - sum(t[-3:] ** 2) * TS)


# ------------------------------------------------------------------------------------------- across the processes

def _best_lag_steps(truth, control, max_lag=10):
    """(lag, share): the control sample whose rotor command the truth shows `lag` steps later, most often."""
    cmd = {int(r[0]): r[CI["rotor_cmd_radps_1"]:CI["rotor_cmd_radps_1"] + 4] for r in control}
    tu = int(round(TS * 1e6))
    rows = truth[100:]
    best = (None, -1.0)
    for lag in range(max_lag + 1):
        hits = n = 0
        for r in rows:
            c = cmd.get(int(r[0]) - lag * tu)
            if c is not None:
                n += 1
                hits += bool(np.all(np.abs(r[TI["rotor_cmd_radps_1"]:TI["rotor_cmd_radps_1"] + 4] - c) < 0.01))
        if n and hits / n > best[1]:
            best = (lag, hits / n)
    return best


@pytest.mark.integration
def test_lockstep_with_loss_and_latency_is_deterministic_and_lags(tmp_path):
    """5 % loss and 20 ms each way on the sim link, STC on the circle: the flight completes without diverging,
    two runs (one through `l1quad run --set`) are identical, commands act 2 x 20 ms later, counters add up."""
    sets = ["faults.sim_link.loss=0.05", "faults.sim_link.latency_ms=20"]
    duration = 10.0
    sc = scen.load("circle", sets, duration_s=duration)
    row, truth, control = grun.run_processes(sc, "stc", tmp_path / "a")
    steps = sc.sim.steps
    link = row["sim_link"]
    up, down = link["up"], link["down"]
    assert not row["diverged"]
    assert up["offered"] == steps and up["sent"] == steps - up["dropped"] - up["in_flight_at_end"]
    assert up["in_flight_at_end"] <= 2 and down["offered"] == up["sent"]
    for d in (up, down):  # each direction loses 5 %, within 4 sigma of the binomial
        assert abs(d["dropped"] / d["offered"] - 0.05) < 4 * math.sqrt(0.05 * 0.95 / d["offered"])
        assert d["delayed"] == d["offered"] - d["dropped"]  # 20 ms: every delivered packet is late
    assert len(control) == up["sent"]  # one control step per delivered bundle
    assert row["samples"] >= steps - 3 and row["interpolated_samples"] > 0
    # the truth sample of step k shows the command held over the previous period: 1 step without faults, and
    # 2 x latency / Ts more with them (up and down)
    lag, share = _best_lag_steps(truth, control)
    assert lag == 1 + 2 * 2 and share > 0.8
    # the same run again, through the command line: identical
    out = tmp_path / "cli"
    p = subprocess.run([sys.executable, "-m", "ground.cli", "run", "circle", "--controller", "stc", "--duration",
                        str(duration), "--out", str(out), "--no-plots", "--quiet"] + sum((["--set", s] for s in sets),
                                                                                        []),
                       capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stderr[-2000:]
    again = json.loads((out / "results.json").read_text())["runs"][0]
    assert again["ise"] == row["ise"] and again["iae"] == row["iae"] and again["sim_link"] == link
    assert again["parameters"]["faults"]["sim_link"]["loss"] == 0.05


@pytest.mark.integration
def test_sitl_set_delays_the_ground_station_link(tmp_path):
    """`l1quad sitl --set faults.gcs_link.latency_ms=150`: a PING's round trip takes at least 2 x 150 ms."""
    import os
    os.environ.setdefault("MAVLINK20", "1")
    from pymavlink import mavutil
    from testing.sitlproc import SitlProcess, free_udp_port

    port = free_udp_port()
    gcs = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=255, source_component=190,
                                     dialect="common")
    with SitlProcess([port], speed=2.0, log=tmp_path / "sitl.log",
                     extra=["--set", "faults.gcs_link.latency_ms=150"]):
        assert gcs.wait_heartbeat(timeout=120) is not None
        rtts = []
        for seq in range(3):
            t0 = time.monotonic()
            gcs.mav.ping_send(int(t0 * 1e6), seq, 0, 0)
            m = gcs.recv_match(type="PING", blocking=True, timeout=10,
                               condition=f"PING.seq == {seq} and PING.target_system == 255")
            assert m is not None, (tmp_path / "sitl.log").read_text()[-2000:]
            rtts.append(time.monotonic() - t0)
    gcs.close()
    assert min(rtts) >= 0.3  # a delay cannot be made shorter by a slow machine
    assert "faults: gcs_link loss 0, latency 150 ms" in (tmp_path / "sitl.log").read_text()


def test_report_robustness_section_is_replaced_in_place(tmp_path):
    from ground.research import report, robustness as rb
    md = tmp_path / "reproduction.md"
    md.write_text("# Reproduction report\n\n## Scenario 3\n\nrows\n\n## Where and why we differ\n\n* text\n")
    report.update_section(md, [rb.BEGIN, "first", rb.END])
    report.update_section(md, [rb.BEGIN, "second", rb.END])
    text = md.read_text()
    assert text.count(rb.BEGIN) == 1 and "second" in text and "first" not in text
    assert text.index("## Scenario 3") < text.index("second") < text.index("## Where and why we differ")
