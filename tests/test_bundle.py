"""The simulator's compiled bundle (sitl.messages, l1quad.mavlink.records) against oracles: fastcrc's X.25 checksum,
`Endpoint.frame` and pymavlink's own encoding of the same values, computed by the library's scalar functions."""
from __future__ import annotations

import math

import numpy as np
import pytest
from fastcrc.crc16 import mcrf4xx

from l1quad import frames, geo
from l1quad.mavlink import mav, records
from l1quad.mavlink.mav import MAV, Endpoint
from sitl import messages, sensors
from sitl.plant import dynamics as dyn
from sitl.config import SimConfig
from sitl.sim import Simulation
from sitl.plant.vehicle import load_vehicle

BUNDLE_IDS = [mid for _, mid in messages.BUNDLE]


def pym(system_id=mav.SYSTEM_ID, component_id=mav.SIM_COMPONENT):
    m = MAV.MAVLink(None, srcSystem=system_id, srcComponent=component_id)
    m.robust_parsing = True
    return m


def test_the_checksum_is_mcrf4xx(rng):
    """crc_accumulate from 0xFFFF is CRC-16/MCRF4XX (MAVLink's X.25), for every length from empty to a frame's."""
    data = rng.integers(0, 256, 300).astype(np.uint8)
    for n in (0, 1, 2, 7, 64, 233, 300):
        assert records.crc_accumulate(data, 0, n, 0xFFFF) == mcrf4xx(bytes(data[:n]))
    assert records.crc_byte(0x5A, 0x1234) == mcrf4xx(b"\x5a", 0x1234)


@pytest.mark.parametrize("msgid", BUNDLE_IDS)
def test_a_record_is_the_wire_payload(msgid):
    """The record's fields are the message's, in wire order, and its size the full payload's."""
    c = mav.codec(msgid)
    dt = records.record_dtype(c)
    assert list(dt.names) == list(c.cls.ordered_fieldnames)
    assert dt.itemsize == c.size


def test_char_fields_have_no_record():
    with pytest.raises(ValueError, match="char"):
        records.record_dtype(mav.codec(MAV.MAVLINK_MSG_ID_STATUSTEXT))


def _random_record(dt, rng):
    r = np.zeros(1, dt)
    for name in dt.names:
        kind = dt[name].base.kind
        shape = dt[name].shape or ()
        if kind == "f":
            r[name] = rng.normal(0.0, 100.0, shape)
        else:
            info = np.iinfo(dt[name].base)
            r[name] = rng.integers(info.min, info.max, shape, endpoint=True, dtype=dt[name].base)
    return r


@pytest.mark.parametrize("msgid", BUNDLE_IDS)
def test_a_framed_record_is_endpoint_frame_and_pymavlink_reads_it(msgid, rng):
    """frame_payload's bytes equal Endpoint.frame's (MAVLink 2, trailing zeros truncated) and pymavlink decodes the
    record's values, for random records, one ending in zeros and an all-zero one (one payload byte stays)."""
    c = mav.codec(msgid)
    dt = records.record_dtype(c)
    last = dt.names[-1]
    cases = [_random_record(dt, rng) for _ in range(20)]
    tail_zero = _random_record(dt, rng)
    tail_zero[last] = 0
    cases += [tail_zero, np.zeros(1, dt)]
    buf = np.zeros(512, dtype=np.uint8)
    for seq, r in enumerate(cases):
        ep = Endpoint(mav.SYSTEM_ID, mav.SIM_COMPONENT)
        ep.mav.seq = seq
        expected = ep.frame(c, r.tobytes())
        end = records.frame_payload(buf, 3, r.view(np.uint8), 0, dt.itemsize, seq, mav.SYSTEM_ID, mav.SIM_COMPONENT,
                                    c.msgid, c.crc_extra)
        assert bytes(buf[3:end]) == expected
        got = pym().decode(bytearray(expected))
        assert got.get_seq() == seq
        for name in dt.names:
            want = r[name][0]
            value = np.asarray(getattr(got, name), dtype=dt[name].base)
            np.testing.assert_array_equal(value, want)  # the same wire type both ways: exact


def _sim(model: str, rng) -> Simulation:
    """A vehicle at a random pose and motion away from the origin (the truth row of its current instant)."""
    sim = Simulation(SimConfig(model=model), load_vehicle())
    s = sim.S[0]
    pos = rng.uniform(-300, 300, 3)
    eta = rng.uniform(-0.6, 0.6, 3) + (0.0, 0.0, rng.uniform(-3, 3))
    vel = rng.normal(0, 8, 3)
    eta_dot = rng.normal(0, 0.8, 3)
    if sim.model == dyn.MODEL_PAPER:
        s[0:3], s[3:6], s[6:9], s[9:12] = pos, eta, vel, eta_dot
    else:
        s[0:3], s[3:6] = pos, vel
        s[6:10] = frames.quat_from_euler(*eta)
        s[10:13] = rng.normal(0, 0.8, 3)
    s[-4:] = rng.uniform(300, 700, 4)
    sim.U[0, dyn.U_CMD:dyn.U_CMD + 4] = rng.uniform(300, 700, 4)
    sim.k = int(rng.integers(1, 10**6))
    dyn.observe(sim.model, sim.S, sim.P, sim.U, sim.T)  # the truth row of this state (accelerations included)
    return sim


def _pymavlink_bundle(sim, with_gps: bool, seq: int) -> bytes:
    """The bundle as pymavlink encodes it, from the truth through the library's scalar functions (Python's own
    arithmetic: geo, the clamps, the ISA, the ground speed) and pymavlink's message constructors."""
    m = pym()
    m.seq = seq
    g, home, tu = sim.vehicle.gravity_mps2, sim.cfg.home, sim.time_usec
    n = (sim.truth() * sensors.ned_signs()).tolist()
    pn, pe, pd, vn, ve, vd = n[dyn.T_POS:dyn.T_POS + 3] + n[dyn.T_VEL:dyn.T_VEL + 3]
    qw, qx, qy, qz = n[dyn.T_QUAT:dyn.T_QUAT + 4]
    gx, gy, gz = n[dyn.T_RATES:dyn.T_RATES + 3]
    an, ae, ad = n[dyn.T_ACC:dyn.T_ACC + 3]
    odo = np.empty((1, 13))
    sim.odometry(odo)
    o = odo[0].tolist()
    cov = [math.nan] + [0.0] * 20
    out = [MAV.MAVLink_odometry_message(tu, MAV.MAV_FRAME_LOCAL_NED, MAV.MAV_FRAME_BODY_FRD, *o[0:3], o[3:7], *o[7:13],
                                        cov, cov, 0, MAV.MAV_ESTIMATOR_TYPE_NAIVE, 100)]
    lat, lon, alt = geo.ned_to_geodetic(pn, pe, pd, home)
    ilat, ilon, ialt = int(lat * 1e7), int(lon * 1e7), int(alt * 1000)
    vcm = [mav.clamp_i16(v * 100) for v in (vn, ve, vd)]
    mg = 1000 / 9.80665
    out.append(MAV.MAVLink_hil_state_quaternion_message(
        tu, [qw, qx, qy, qz], gx, gy, gz, ilat, ilon, ialt, *vcm, mav.clamp_u16(math.sqrt(vn**2 + ve**2 + vd**2) * 100),
        0, mav.clamp_i16(an * mg), mav.clamp_i16(ae * mg), mav.clamp_i16((ad - g) * mg)))
    if with_gps:
        speed, course = sensors.ground_speed_course((vn, ve, vd))
        out.append(MAV.MAVLink_hil_gps_message(tu, 3, ilat, ilon, ialt, 30, 50, mav.clamp_u16(speed * 100), *vcm,
                                               mav.clamp_u16(course * 100), 12, 0, 0))
    ax, ay, az, mx, my, mz = sensors.body_frd(qw, qx, qy, qz, an, ae, ad, g)
    p_hpa, p_alt, temp = sensors.baro_at(alt)
    out.append(MAV.MAVLink_hil_sensor_message(tu, ax, ay, az, gx, gy, gz, mx, my, mz, p_hpa, 0.0, p_alt, temp,
                                              mav.HIL_SENSOR_ALL, 0))
    frames_ = []
    for msg in out:
        frames_.append(msg.pack(m))
        m.seq = (m.seq + 1) & 0xFF  # as MAVLink.send does after packing
    return b"".join(frames_)


@pytest.mark.parametrize("model", ["paper", "rigid-body"])
def test_the_compiled_bundle_is_pymavlinks_encoding_of_the_scalar_model(model, rng):
    """Byte for byte, over random states, with and without HIL_GPS, the sequence numbers running on."""
    for i in range(40):
        sim = _sim(model, rng)
        ep = Endpoint(mav.SYSTEM_ID, mav.SIM_COMPONENT)
        seq = int(rng.integers(0, 256))
        ep.mav.seq = seq
        b = messages.MessageBuilder(sim, ep)
        with_gps = i % 2 == 0
        assert b.sensor_frames(with_gps) == _pymavlink_bundle(sim, with_gps, seq)
        assert ep.mav.seq == (seq + 3 + with_gps) & 0xFF


def test_timesync_answers_go_first_and_the_faults_path_frames_the_same(rng):
    """TIMESYNC answers, then the bundle; the path the faults take (`Endpoint.frame` per message) gives the same
    bytes as the compiled framing when no fault acts."""
    sim = _sim("paper", rng)
    ep = Endpoint(mav.SYSTEM_ID, mav.SIM_COMPONENT)
    b = messages.MessageBuilder(sim, ep)
    wire = b.sensor_frames(True, timesync=[5_000, 6_000])
    got = pym().parse_buffer(wire)
    assert [x.get_type() for x in got] == ["TIMESYNC", "TIMESYNC", "ODOMETRY", "HIL_STATE_QUATERNION", "HIL_GPS",
                                          "HIL_SENSOR"]
    assert [x.get_seq() for x in got] == list(range(6))
    assert (got[0].tc1, got[0].ts1) == (sim.time_usec * 1000, 5_000)
    ep.mav.seq = 2
    speed, course = sensors.ground_speed_course(
        (sim.truth()[dyn.T_VEL:dyn.T_VEL + 3] * sensors.ned_signs()[dyn.T_VEL:dyn.T_VEL + 3]).tolist())
    assert b._faulted_frames(sim.time_usec, True, speed, course) == wire[sum(len(x.get_msgbuf()) for x in got[:2]):]


@pytest.mark.parametrize("name, sets", [("wind", []), ("circle", ["sim.model=rigid-body"]), ("damage", [])])
def test_a_period_advanced_with_its_next_bundle_is_the_period_then_the_bundle(name, sets, rng, monkeypatch):
    """`MessageBuilder.advance` (the plant and the next instant's bundle in one call) against `Simulation.advance`
    then `sensor_frames`: the same states and bytes at every period, with HEARTBEATs and HIL_GPS between (a frame
    framed after such an advance, or HIL_GPS asked for, and the bundle is encoded anew: the sequence numbers run
    on as ever). The damage scenario's inputs change every period: its advance is `Simulation.advance`."""
    from ground import scenario
    from sitl.__main__ import _configs, parse_args

    data = scenario.load(name, sets=sets, duration_s=2.0).process_config("l1-nftstc")
    cfg, vehicle, _ = _configs(parse_args([]), data, "x")
    fused, oracle = Simulation(cfg, vehicle), Simulation(cfg, vehicle)
    bf = messages.MessageBuilder(fused, Endpoint(mav.SYSTEM_ID, mav.SIM_COMPONENT))
    bo = messages.MessageBuilder(oracle, Endpoint(mav.SYSTEM_ID, mav.SIM_COMPONENT))
    hover = vehicle.omega_max_radps * 0.6
    encoded, real = [0], messages._encode

    def encode(*args):
        encoded[0] += 1
        return real(*args)

    monkeypatch.setattr(messages, "_encode", encode)
    reused = 0
    for k in range(150):
        cmd = hover * (1.0 + 0.05 * rng.standard_normal(4))
        fused.command(cmd)
        oracle.command(cmd)
        bf.advance()
        oracle.advance()
        np.testing.assert_array_equal(fused.T, oracle.T)
        assert fused.diverged() == oracle.diverged()
        wires = []
        for b in (bf, bo):
            before = encoded[0]
            wires.append((b.heartbeat() if k % 7 == 0 else b"") + b.sensor_frames(k % 5 == 0))
            reused += b is bf and encoded[0] == before
        assert wires[0] == wires[1], f"period {k}"
    # the bundle `advance` encoded is sent at every period without a HEARTBEAT or HIL_GPS before it (but damage's)
    assert reused == (0 if name == "damage" else sum(1 for k in range(150) if k % 7 and k % 5))
