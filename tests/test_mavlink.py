"""The MAVLink fast path (`l1quad.mavlink.mav`): encoder and decoder against pymavlink, the frame splitter on awkward
input, and the simulator -> autopilot conversions (NED/FRD on the wire, Z-up on both ends)."""
from __future__ import annotations

import math

import numpy as np
import pytest

from autopilot import link as al
from l1quad import frames, geo
from l1quad.mavlink import mav
from l1quad.mavlink.mav import MAV, Endpoint
from sitl.plant import dynamics as dyn
from sitl import link as sl
from sitl import messages
from sitl import sensors
from sitl.config import SimConfig
from sitl.sim import Simulation
from sitl.plant.vehicle import load_vehicle

NAN_COV = [float("nan")] + [0.0] * 20


def _same(a, b) -> bool:
    """Equal values, NaN equal to NaN, lists element-wise."""
    if isinstance(a, (list, tuple)):
        return len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b))
    if isinstance(a, float) and isinstance(b, float) and math.isnan(a) and math.isnan(b):
        return True
    return a == b


def assert_same_message(fast, ref) -> None:
    """A fast-decoded message carries exactly pymavlink's fields, ids and header values."""
    assert fast.get_msgId() == ref.get_msgId()
    assert fast.get_type() == ref.get_type()
    assert fast.get_srcSystem() == ref.get_srcSystem()
    assert fast.get_srcComponent() == ref.get_srcComponent()
    assert fast.get_seq() == ref.get_seq()
    for name in ref.get_fieldnames():
        assert _same(getattr(fast, name), getattr(ref, name)), name
    assert list(fast.to_dict()) == list(ref.to_dict())


def pym(system_id=1, component_id=1):
    m = MAV.MAVLink(None, srcSystem=system_id, srcComponent=component_id)
    m.robust_parsing = True
    return m


def pym_decode(frame: bytes):
    return pym().decode(bytearray(frame))


def odometry_msg(t=123456789):
    return MAV.MAVLink_odometry_message(
        t, MAV.MAV_FRAME_LOCAL_NED, MAV.MAV_FRAME_BODY_FRD, 1.5, -2.25, -3.0, [0.9, 0.1, -0.2, 0.37], 1.0, -2.0,
        3.5, 0.1, -0.2, 0.3, NAN_COV, NAN_COV, 0, MAV.MAV_ESTIMATOR_TYPE_NAIVE, 100)


def sensor_msg(t=5000):
    return MAV.MAVLink_hil_sensor_message(t, 0.1, -0.2, -9.8, 0.01, 0.02, -0.03, 0.21, 0.015, 0.42, 955.5, 0.0,
                                          488.25, 11.5, mav.HIL_SENSOR_ALL, 0)


def actuator_msg(t=10000, mode=MAV.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | mav.MODE_ARMED):
    return MAV.MAVLink_hil_actuator_controls_message(t, [0.5, 0.25, 0.75, 1.0] + [0.0] * 12, mode,
                                                     mav.HIL_ACTUATOR_LOCKSTEP)


def heartbeat_msg():
    return MAV.MAVLink_heartbeat_message(MAV.MAV_TYPE_QUADROTOR, MAV.MAV_AUTOPILOT_GENERIC, 0, 0,
                                         MAV.MAV_STATE_STANDBY, 3)


# ---------------------------------------------------------------------------------------------------------------
# encoder / decoder against pymavlink


def test_fast_messages_are_the_hot_three():
    assert set(mav.FAST_MESSAGES) == {MAV.MAVLINK_MSG_ID_ODOMETRY, MAV.MAVLINK_MSG_ID_HIL_SENSOR,
                                      MAV.MAVLINK_MSG_ID_HIL_ACTUATOR_CONTROLS}


def test_odometry_packer_and_frame_equal_pymavlink():
    ep = Endpoint(1, 51)
    c = mav.codec(MAV.MAVLINK_MSG_ID_ODOMETRY)
    pack = c.packer(pose_covariance=NAN_COV, velocity_covariance=NAN_COV, frame_id=MAV.MAV_FRAME_LOCAL_NED,
                    child_frame_id=MAV.MAV_FRAME_BODY_FRD, reset_counter=0,
                    estimator_type=MAV.MAV_ESTIMATOR_TYPE_NAIVE, quality=100)
    ours = ep.frame(c, pack(123456789, 1.5, -2.25, -3.0, 0.9, 0.1, -0.2, 0.37, 1.0, -2.0, 3.5, 0.1, -0.2, 0.3))
    ref = odometry_msg().pack(pym(1, 51))  # pymavlink frames with the sequence number 0, as ours was
    assert ours == ref
    assert ep.mav.seq == 1


def test_odometry_decode_equals_pymavlink():
    frame = odometry_msg().pack(pym(7, 42))
    ep = Endpoint()
    (fast,) = ep.parse(frame)
    assert isinstance(fast, mav.FastMessage)
    assert_same_message(fast, pym_decode(frame))
    assert fast.frame_id == MAV.MAV_FRAME_LOCAL_NED and fast.quality == 100
    assert fast.pose_covariance is fast.pose_covariance  # lazily decoded once, then the same list
    assert ep.good_packets == 1 and ep.bad_packets == 0


def test_hil_sensor_round_trip_and_fields_updated():
    frame = sensor_msg().pack(pym(1, 51))
    (fast,) = Endpoint().parse(frame)
    ref = pym_decode(frame)
    assert_same_message(fast, ref)
    required = 0x7 | 0x7 << 3 | 0x7 << 6 | 1 << 9 | 1 << 11 | 1 << 12  # acc, gyro, mag, baro 9, 11, 12
    assert fast.fields_updated & required == required
    assert mav.HIL_SENSOR_ALL & required == required
    assert fast.id == 0 and fast.get_msgId() == MAV.MAVLINK_MSG_ID_HIL_SENSOR  # a field named id


def test_hil_actuator_controls_encoder_equals_pymavlink():
    ep = Endpoint(1, 1)
    c = mav.codec(MAV.MAVLINK_MSG_ID_HIL_ACTUATOR_CONTROLS)
    for mode in (MAV.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, MAV.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | mav.MODE_ARMED, 0):
        ep.mav.seq = 9
        ours = ep.frame(c, al.actuator_payload(10000, (0.5, 0.25, 0.75, 1.0), mode))
        ref_mav = pym(1, 1)
        ref_mav.seq = 9
        assert ours == actuator_msg(mode=mode).pack(ref_mav)
        (fast,) = Endpoint(wanted=sl.SimLink.WANTED).parse(ours)
        assert_same_message(fast, pym_decode(ours))
        assert fast.controls[:4] == [0.5, 0.25, 0.75, 1.0] and fast.mode == mode


def test_truncated_payload_is_zero_padded():
    """MAVLink 2 strips trailing zero bytes: mode 0 and a zero last control truncate HIL_ACTUATOR_CONTROLS."""
    msg = MAV.MAVLink_hil_actuator_controls_message(77, [0.5] + [0.0] * 15, 0, 1)
    frame = msg.pack(pym())
    assert frame[1] < mav.codec(MAV.MAVLINK_MSG_ID_HIL_ACTUATOR_CONTROLS).size
    (fast,) = Endpoint().parse(frame)
    assert_same_message(fast, pym_decode(frame))
    assert fast.controls == [0.5] + [0.0] * 15 and fast.mode == 0


def test_sequence_numbers_increment_and_wrap():
    ep = Endpoint()
    ep.mav.seq = 254
    seqs = [ep.pack(heartbeat_msg())[4] for _ in range(3)]
    c = mav.codec(MAV.MAVLINK_MSG_ID_HEARTBEAT)
    seqs.append(ep.frame(c, c.struct.pack(0, 2, 3, 0, 3, 3))[4])
    assert seqs == [254, 255, 0, 1]


def _value(ftype: str, alen: int, rng):
    """A random value of a MAVLink field type (float32-exact floats)."""
    if ftype == "char":
        return bytes(rng.integers(65, 91, size=max(alen, 1)).tolist()) if alen else b"A"
    lims = {"int8_t": (-128, 127), "uint8_t": (0, 255), "int16_t": (-2**15, 2**15 - 1), "uint16_t": (0, 2**16 - 1),
            "int32_t": (-2**31, 2**31 - 1), "uint32_t": (0, 2**32 - 1), "int64_t": (-2**63, 2**63 - 1),
            "uint64_t": (0, 2**64 - 1), "uint8_t_mavlink_version": (0, 255)}

    def one():
        if ftype in ("float", "double"):
            return float(np.float32(rng.normal() * 100))
        lo, hi = lims[ftype]
        return int(rng.integers(lo // 2, hi // 2 + 1, dtype=np.int64)) if hi > 2**62 else int(rng.integers(lo, hi + 1))
    return [one() for _ in range(alen)] if alen else one()


def test_generic_codec_matches_pymavlink_on_the_whole_dialect(rng):
    """FastCodec is built from pymavlink's metadata alone: decode every message type of the dialect."""
    checked = 0
    for mid, cls in sorted(MAV.mavlink_map.items()):
        types = dict(zip(cls.fieldnames, cls.fieldtypes))
        alens = dict(zip(cls.ordered_fieldnames, cls.array_lengths))
        args = [_value(types[n], alens[n], rng) for n in cls.fieldnames]
        frame = cls(*args).pack(pym(3, 4))
        ref = pym_decode(frame)
        fast = mav.codec(mid).decode_frame(frame)
        assert_same_message(fast, ref)
        # and the wire-order struct packs what pymavlink packs
        c = mav.codec(mid)
        flat = []
        for name, _n, array, char in c.wire:
            v = getattr(ref, f"_{name}_raw") if char and hasattr(ref, f"_{name}_raw") else getattr(ref, name)
            flat.extend(v if array else [v])
        payload = c.struct.pack(*flat)
        assert Endpoint(3, 4).frame(c, payload) == frame
        checked += 1
    assert checked > 200


def test_packer_with_fixed_fields_in_the_middle():
    c = mav.codec(MAV.MAVLINK_MSG_ID_HIL_SENSOR)
    pack = c.packer(diff_pressure=0.0, fields_updated=mav.HIL_SENSOR_ALL, id=0)
    vals = (5000, 0.1, -0.2, -9.8, 0.01, 0.02, -0.03, 0.21, 0.015, 0.42, 955.5, 488.25, 11.5)
    assert pack(*vals) == c.struct.pack(*vals[:11], 0.0, *vals[11:], mav.HIL_SENSOR_ALL, 0)
    with pytest.raises(ValueError):
        c.packer(no_such_field=1)


def test_fast_message_converts_back_to_pymavlink():
    (fast,) = Endpoint().parse(sensor_msg().pack(pym()))
    assert fast.pack(pym()) == sensor_msg().pack(pym())
    assert "HIL_SENSOR" in repr(fast)


# ---------------------------------------------------------------------------------------------------------------
# the frame splitter


def _stream():
    """Frames of every kind the splitter meets: fast-decoded, pymavlink-decoded, MAVLink 1, signed."""
    a = pym(1, 51)
    signed = pym(1, 51)
    signed.signing.secret_key = bytes(range(32))
    signed.signing.sign_outgoing = True
    signed.signing.link_id = 0
    signed.signing.timestamp = 1
    parts = [
        heartbeat_msg().pack(a),
        odometry_msg(1).pack(a),
        MAV.MAVLink_hil_state_quaternion_message(1, [1, 0, 0, 0], 0, 0, 0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10,
                                                 11).pack(a),
        sensor_msg(1).pack(a),
        heartbeat_msg().pack(a, force_mavlink1=True),  # MAVLink 1
        sensor_msg(2).pack(a, force_mavlink1=True),  # MAVLink 1 of a fast message (no extension field `id`)
        actuator_msg(3).pack(signed),  # signed: 13 more bytes
        odometry_msg(4).pack(a),
    ]
    return parts


def _types(msgs):
    return [m.get_type() for m in msgs]


EXPECTED = ["HEARTBEAT", "ODOMETRY", "HIL_STATE_QUATERNION", "HIL_SENSOR", "HEARTBEAT", "HIL_SENSOR",
            "HIL_ACTUATOR_CONTROLS", "ODOMETRY"]


def test_stream_decodes_with_pymavlink_equal_fields():
    parts = _stream()
    assert parts[-2][2] & 1 and len(parts[-2]) == 12 + parts[-2][1] + 13
    assert parts[4][0] == 0xFE
    ep = Endpoint()
    msgs = ep.parse(b"".join(parts))
    assert _types(msgs) == EXPECTED
    assert ep.bad_packets == 0 and ep.good_packets == len(EXPECTED)
    for m, frame in zip(msgs, parts):
        assert_same_message(m, pym_decode(frame))
    assert msgs[5].id == 0  # v1 HIL_SENSOR: the missing extension field is zero


def test_frames_split_at_every_byte_boundary():
    data = b"".join(_stream())
    for cut in range(len(data) + 1):
        ep = Endpoint()
        msgs = ep.parse(data[:cut]) + ep.parse(data[cut:])
        assert _types(msgs) == EXPECTED, cut
        assert ep.bad_packets == 0 and len(ep.mav.buf) == 0


def test_byte_at_a_time():
    data = b"".join(_stream())
    ep = Endpoint()
    msgs = []
    for i in range(len(data)):
        msgs += ep.parse(data[i:i + 1])
    assert _types(msgs) == EXPECTED and ep.bad_packets == 0


def test_garbage_between_frames_is_counted_and_skipped():
    parts = _stream()
    junk = [b"\x00\x01\x02hello", b"\xfd\x03", b"\xfe", bytes(range(0, 250, 7)), b"\xfd\xff\x00\x00\x00\x01\x01"]
    data = b""
    for i, p in enumerate(parts):
        data += junk[i % len(junk)] + p
    ep = Endpoint()
    msgs = ep.parse(data)
    assert _types(msgs) == EXPECTED
    assert ep.bad_packets >= 1
    assert ep.good_packets == len(EXPECTED)


def test_wrong_crc_is_bad_and_the_next_frame_still_decodes():
    parts = _stream()
    broken = bytearray(parts[1])
    broken[20] ^= 0x55  # inside the ODOMETRY payload
    ep = Endpoint()
    msgs = ep.parse(parts[0] + bytes(broken) + b"".join(parts[2:]))
    assert _types(msgs) == [t for i, t in enumerate(EXPECTED) if i != 1]
    assert ep.bad_packets == 1
    broken_crc = bytearray(parts[3])
    broken_crc[-1] ^= 0x01  # the CRC itself
    ep = Endpoint()
    assert _types(ep.parse(bytes(broken_crc) + parts[7])) == ["ODOMETRY"]
    assert ep.bad_packets == 1


def test_incomplete_bogus_header_does_not_stall_the_stream():
    """A stray 0xFD claiming a long payload must not hold back the complete frames behind it (lockstep!)."""
    good = sensor_msg(9).pack(pym())
    ep = Endpoint()
    msgs = ep.parse(b"\xfd\xf0\x00\x00\x00\x01\x01\x6b\x00\x00" + good)
    assert _types(msgs) == ["HIL_SENSOR"] and msgs[0].time_usec == 9
    assert ep.bad_packets == 1


def test_unknown_message_ids_are_skipped_not_bad():
    body = bytes((5, 0, 0, 0, 1, 1, 0xDE, 0xBC, 0x0A)) + b"abcde"  # msgid 0x0ABCDE: not in the dialect
    unknown = b"\xfd" + body + b"\x12\x34"
    ep = Endpoint()
    msgs = ep.parse(unknown + sensor_msg().pack(pym()) + unknown)
    assert _types(msgs) == ["HIL_SENSOR"]
    assert ep.unknown_packets == 2 and ep.bad_packets == 0


def test_unwanted_messages_are_ignored_without_decoding():
    ep = Endpoint(wanted=al.SimClient.WANTED)
    msgs = ep.parse(b"".join(_stream()))
    assert _types(msgs) == ["ODOMETRY", "HIL_SENSOR", "HIL_SENSOR", "ODOMETRY"]
    assert ep.ignored_packets == 4 and ep.bad_packets == 0


def test_parse_never_raises_on_random_bytes(rng):
    ep = Endpoint()
    good = b"".join(_stream())
    for _ in range(200):
        junk = rng.integers(0, 256, size=int(rng.integers(1, 400)), dtype=np.uint8).tobytes()
        ep.parse(junk)
    ep.parse(bytes(300))  # flush whatever partial frame the junk left
    before = ep.good_packets
    msgs = ep.parse(good + good)
    assert ep.bad_packets > 0
    assert _types(msgs)[-len(EXPECTED):] == EXPECTED and ep.good_packets - before >= len(EXPECTED)


def test_partial_frame_is_kept_where_pymavlink_keeps_it():
    """ground.station.mavclient drops a datagram's partial frame through mav.buf / mav.buf_index."""
    frame = sensor_msg().pack(pym())
    ep = Endpoint()
    assert ep.parse(frame[:20]) == []
    assert len(ep.mav.buf) - ep.mav.buf_index == 20
    ep.mav.buf, ep.mav.buf_index = bytearray(), 0
    assert _types(ep.parse(frame)) == ["HIL_SENSOR"]


# ---------------------------------------------------------------------------------------------------------------
# simulator -> autopilot: NED/FRD on the wire, Z-up at both ends


def _tilted_sim(model: str) -> Simulation:
    """A vehicle rolled, pitched and yawed, moving and turning, away from the origin."""
    sim = Simulation(SimConfig(model=model), load_vehicle())
    s = sim.S[0]
    pos, eta, vel, eta_dot = (12.5, -7.25, 31.0), (0.35, -0.22, 2.4), (3.1, -1.7, 0.8), (0.4, -0.3, 0.25)
    if sim.model == dyn.MODEL_PAPER:
        s[0:3], s[3:6], s[6:9], s[9:12] = pos, eta, vel, eta_dot
    else:
        s[0:3], s[3:6] = pos, vel
        s[6:10] = frames.quat_from_euler(*eta)
        s[10:13] = frames.body_rates_from_euler_rates(eta, eta_dot)
    s[-4:] = (610.0, 580.0, 640.0, 600.0)
    sim.U[0, dyn.U_CMD:dyn.U_CMD + 4] = (650.0, 560.0, 600.0, 620.0)
    dyn.observe(sim.model, sim.S, sim.P, sim.U, sim.T)
    return sim


@pytest.mark.parametrize("model", ["paper", "rigid-body"])
def test_conversions_round_trip_to_z_up_truth(model):
    sim = _tilted_sim(model)
    t = sim.truth().copy()
    builder = messages.MessageBuilder(sim, Endpoint(mav.SYSTEM_ID, mav.SIM_COMPONENT))
    wire = builder.heartbeat() + builder.sensor_frames(with_gps=True)
    ap = Endpoint(mav.SYSTEM_ID, mav.AUTOPILOT_COMPONENT, wanted=al.SimClient.WANTED)
    msgs = ap.parse(wire)
    assert _types(msgs) == ["ODOMETRY", "HIL_SENSOR"] and ap.bad_packets == 0
    pos, vel, eta, eta_dot = al.measurement_from_odometry(msgs[0])
    f32 = dict(rel=2e-6, abs=2e-6)
    assert pos == pytest.approx(t[dyn.T_POS:dyn.T_POS + 3], **f32)
    assert vel == pytest.approx(t[dyn.T_VEL:dyn.T_VEL + 3], **f32)
    assert eta == pytest.approx(t[dyn.T_ETA:dyn.T_ETA + 3], **f32)
    assert eta_dot == pytest.approx(t[dyn.T_ETAD:dyn.T_ETAD + 3], rel=1e-5, abs=1e-5)
    assert msgs[0].time_usec == msgs[1].time_usec == sim.time_usec


def test_a_bundle_is_framed_in_the_order_it_is_sent():
    """Heartbeat, TIMESYNC answers, then the sensor messages: pymavlink reads consecutive sequence numbers."""
    sim = _tilted_sim("paper")
    builder = messages.MessageBuilder(sim, Endpoint(mav.SYSTEM_ID, mav.SIM_COMPONENT))
    wire = builder.heartbeat() + builder.sensor_frames(with_gps=True, timesync=[5_000, 6_000])
    got = pym().parse_buffer(wire)
    assert [m.get_type() for m in got][:3] == ["HEARTBEAT", "TIMESYNC", "TIMESYNC"]
    assert [m.get_seq() for m in got] == list(range(len(got)))


@pytest.mark.parametrize("model", ["paper", "rigid-body"])
def test_every_message_of_a_step_carries_ned_frd_values(model):
    sim = _tilted_sim(model)
    t = sim.truth()
    g = sim.vehicle.gravity_mps2
    builder = messages.MessageBuilder(sim, Endpoint(mav.SYSTEM_ID, mav.SIM_COMPONENT))
    wire = builder.sensor_frames(with_gps=True)
    ref = {m.get_type(): m for m in pym().parse_buffer(wire)}  # pymavlink reads what we wrote
    assert set(ref) == {"ODOMETRY", "HIL_STATE_QUATERNION", "HIL_GPS", "HIL_SENSOR"}
    f32 = dict(rel=2e-6, abs=2e-6)
    q_ned = frames.quat_zup_to_ned(t[dyn.T_QUAT:dyn.T_QUAT + 4])
    odo = ref["ODOMETRY"]
    assert (odo.frame_id, odo.child_frame_id) == (MAV.MAV_FRAME_LOCAL_NED, MAV.MAV_FRAME_BODY_FRD)
    assert odo.q == pytest.approx(q_ned, **f32)
    assert (odo.x, odo.y, odo.z) == pytest.approx(frames.zup_to_ned(t[dyn.T_POS:dyn.T_POS + 3]), **f32)
    vel_frd = frames.zup_to_ned(frames.quat_rotate_inverse(t[dyn.T_QUAT:dyn.T_QUAT + 4], t[dyn.T_VEL:dyn.T_VEL + 3]))
    assert (odo.vx, odo.vy, odo.vz) == pytest.approx(vel_frd, **f32)
    rates_frd = frames.zup_to_ned(t[dyn.T_RATES:dyn.T_RATES + 3])
    assert (odo.rollspeed, odo.pitchspeed, odo.yawspeed) == pytest.approx(rates_frd, **f32)
    assert math.isnan(odo.pose_covariance[0]) and math.isnan(odo.velocity_covariance[0])
    acc, gyro, mag = sensors.imu(t, g)  # the Z-up sensor model
    hs = ref["HIL_SENSOR"]
    assert (hs.xacc, hs.yacc, hs.zacc) == pytest.approx(acc, **f32)
    assert (hs.xgyro, hs.ygyro, hs.zgyro) == pytest.approx(gyro, **f32)
    assert (hs.xmag, hs.ymag, hs.zmag) == pytest.approx(mag, **f32)
    p_hpa, p_alt, temp = sensors.baro(t, sim.cfg.home[2])
    assert (hs.abs_pressure, hs.pressure_alt, hs.temperature) == pytest.approx((p_hpa, p_alt, temp), **f32)
    assert hs.fields_updated == mav.HIL_SENSOR_ALL
    hsq = ref["HIL_STATE_QUATERNION"]
    assert hsq.attitude_quaternion == pytest.approx(q_ned, **f32)
    lat, lon, alt, vel_ned = sensors.gps(t, sim.cfg.home)
    assert (hsq.lat, hsq.lon, hsq.alt) == (int(lat * 1e7), int(lon * 1e7), int(alt * 1000))
    assert (hsq.vx, hsq.vy, hsq.vz) == tuple(round(v * 100) for v in vel_ned)
    a_ned = frames.zup_to_ned(t[dyn.T_ACC:dyn.T_ACC + 3])
    assert hsq.zacc == round((a_ned[2] - g) / 9.80665 * 1000)
    gps = ref["HIL_GPS"]
    assert (gps.lat, gps.lon, gps.alt, gps.fix_type) == (hsq.lat, hsq.lon, hsq.alt, 3)
    speed, cog = sensors.ground_speed_course(vel_ned)
    assert (gps.vel, gps.cog) == (round(speed * 100), round(cog * 100))
    assert geo.ned_to_geodetic(*frames.zup_to_ned(t[dyn.T_POS:dyn.T_POS + 3]), sim.cfg.home) == (lat, lon, alt)


def test_ned_sign_vector_is_the_frames_conversions(rng):
    row = rng.normal(size=dyn.NT)
    n = row * sensors.ned_signs()
    for i in (dyn.T_POS, dyn.T_VEL, dyn.T_RATES, dyn.T_ACC, dyn.T_FDIST, dyn.T_TDIST):
        assert tuple(n[i:i + 3]) == frames.zup_to_ned(row[i:i + 3])
    for i in (dyn.T_ETA, dyn.T_ETAD):
        assert tuple(n[i:i + 3]) == frames.euler_zup_to_ned(*row[i:i + 3])
    assert tuple(n[dyn.T_QUAT:dyn.T_QUAT + 4]) == frames.quat_zup_to_ned(row[dyn.T_QUAT:dyn.T_QUAT + 4])
    assert tuple(n[dyn.T_OMEGA:dyn.T_OMEGA + 4]) == tuple(row[dyn.T_OMEGA:dyn.T_OMEGA + 4])


def test_lockstep_answer_drives_the_simulator():
    """The autopilot's answer, as the simulator decodes and applies it: rotor commands in rad/s."""
    sim = _tilted_sim("paper")
    c = mav.codec(MAV.MAVLINK_MSG_ID_HIL_ACTUATOR_CONTROLS)
    armed = MAV.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | mav.MODE_ARMED
    frame = Endpoint().frame(c, al.actuator_payload(sim.time_usec, (0.5, 1.2, -0.1, 0.25), armed))
    (msg,) = Endpoint(wanted=sl.SimLink.WANTED).parse(heartbeat_msg().pack(pym()) + frame)
    act = sl.ActuatorInput(sim.vehicle.omega_max_radps)
    assert act.apply(msg, sim)
    w = sim.vehicle.omega_max_radps
    assert list(sim.inputs[dyn.U_CMD:dyn.U_CMD + 4]) == pytest.approx([0.5 * w, w, 0.0, 0.25 * w], rel=1e-6)
    assert act.clipped == 2 and act.armed and act.last_time_usec == sim.time_usec
    nan = Endpoint().frame(c, al.actuator_payload(sim.time_usec, (float("nan"), 0, 0, 0), armed))
    (msg,) = Endpoint().parse(nan)
    assert not act.apply(msg, sim) and act.bad_values == 1
    (msg,) = Endpoint().parse(Endpoint().frame(c, al.actuator_payload(1, (0.5, 0.5, 0.5, 0.5),
                                                                     MAV.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED)))
    assert act.apply(msg, sim) and not act.armed
    assert list(sim.inputs[dyn.U_CMD:dyn.U_CMD + 4]) == [0.0] * 4


def test_int16_and_uint16_helpers_clamp_and_survive_non_finite():
    i16, u16 = mav.clamp_i16, mav.clamp_u16
    assert i16(12.4) == 12 and i16(-12.6) == -13 and i16(1e9) == 32767 and i16(-1e9) == -32768
    assert i16(float("nan")) == 0 and i16(float("inf")) == 32767 and i16(float("-inf")) == -32768
    assert u16(-3.0) == 0 and u16(70000.0) == 65535 and u16(float("nan")) == 0 and u16(7.5) == 8
