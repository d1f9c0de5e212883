"""The compiled frame reader (l1quad.mavlink.reader) against its oracles: `Endpoint.parse` of the same bytes (the
messages, their order, the counters) and pymavlink's own decoding of messages with every numeric field type; and
every buffer it must not read left untouched for `Endpoint.parse`."""
from __future__ import annotations

import struct

import numpy as np
import pytest

from autopilot.link import BUNDLE_FIELDS, K_ODOMETRY, K_SENSOR, K_TIMESYNC, SimClient, bundle_reader
from l1quad.mavlink import mav
from l1quad.mavlink.mav import MAV, Endpoint
from l1quad.mavlink.reader import NOT_WANTED, FrameReader
from l1quad.mavlink.signing import Signing
from sitl.messages import MessageBuilder
from sitl.plant import dynamics as dyn
from sitl.plant.vehicle import load_vehicle
from sitl.config import SimConfig
from sitl.sim import Simulation
from simside import SentToSim

SIM_IDS = (mav.SYSTEM_ID, mav.SIM_COMPONENT)
# Messages whose fields cover every numeric type MAVLink has: uint8..uint64, int8..int64, float, double, arrays
TYPED = {
    MAV.MAVLINK_MSG_ID_SYS_STATUS: ("onboard_control_sensors_present", "voltage_battery", "current_battery",
                                    "battery_remaining", "errors_count1"),
    MAV.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: ("time_boot_ms", "lat", "lon", "alt", "vx", "hdg"),
    MAV.MAVLINK_MSG_ID_WHEEL_DISTANCE: ("time_usec", "count"),
    MAV.MAVLINK_MSG_ID_TIMESYNC: ("tc1", "ts1"),
    MAV.MAVLINK_MSG_ID_ATTITUDE: ("time_boot_ms",),
}
TYPED_FLOATS = {MAV.MAVLINK_MSG_ID_WHEEL_DISTANCE: ("distance",),
                MAV.MAVLINK_MSG_ID_ATTITUDE: ("roll", "pitch", "yaw", "rollspeed"),
                MAV.MAVLINK_MSG_ID_SYS_STATUS: (), MAV.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: (),
                MAV.MAVLINK_MSG_ID_TIMESYNC: ()}
_RANGES = {"B": (0, 2**8), "b": (-2**7, 2**7), "H": (0, 2**16), "h": (-2**15, 2**15), "I": (0, 2**32),
           "i": (-2**31, 2**31), "Q": (0, 2**63), "q": (-2**63, 2**63)}


def pym():
    m = MAV.MAVLink(None, srcSystem=SIM_IDS[0], srcComponent=SIM_IDS[1])
    m.robust_parsing = True
    return m


def _random_value(code: str, rng):
    """A value of struct type `code`, zero one time in five (so that payloads end in zeros and are truncated)."""
    if rng.random() < 0.2:
        return 0
    if code in _RANGES:
        return int(rng.integers(*_RANGES[code]))
    return float(np.float32(rng.normal(0, 100))) if code == "f" else float(rng.normal(0, 1e6))


def random_message(msgid: int, rng):
    """A pymavlink message of `msgid` with every field random in its type's range (some zero: truncation)."""
    c = mav.codec(msgid)
    values = {}
    for (name, n, array, char), (_count, code) in zip(c.wire, c._codes):
        if char:
            values[name] = b"x" * n
        else:
            values[name] = [_random_value(code, rng) for _ in range(n)] if array else _random_value(code, rng)
    return c.cls(**{n: values[n] for n in c.cls.fieldnames})


def sim_bundles(rng, n_steps=40):
    """The simulator's bundles (MessageBuilder) at random states: a HEARTBEAT and HIL_GPS every few."""
    sim = Simulation(SimConfig(), load_vehicle())
    b = MessageBuilder(sim, Endpoint(*SIM_IDS, wanted=()), None)
    out = []
    for k in range(n_steps):
        s = sim.S[0]
        s[0:3], s[3:6] = rng.uniform(-300, 300, 3), rng.uniform(-0.6, 0.6, 3)
        s[6:9], s[9:12] = rng.normal(0, 8, 3), rng.normal(0, 0.8, 3)
        sim.k = int(rng.integers(1, 10**6))
        dyn.observe(sim.model, sim.S, sim.P, sim.U, sim.T)
        out.append((b.heartbeat() if k % 7 == 0 else b"") + b.sensor_frames(k % 3 == 0, ()))
    return out


def reader_messages(reader: FrameReader, k: int, fields: dict):
    """(msgid, {field: value}) of each wanted frame the reader read, as attributes would give them."""
    kinds = list(fields)
    out = []
    for j in range(k):
        kind = int(reader.kinds[j])
        if kind == NOT_WANTED:
            continue
        mid = kinds[kind]
        ints, floats = fields[mid]
        vals = dict(zip(ints, reader.ints[j].tolist()))
        c = mav.codec(mid)
        lengths = {name: (n if array else 1) for name, n, array, _ in c.wire}
        col = 0
        for name in floats:
            n = lengths[name]
            v = reader.floats[j, col:col + n].tolist()
            vals[name] = v if n > 1 or name in ("q", "distance") else v[0]
            col += n
        out.append((mid, vals))
    return out


def _as_value(v):
    return list(v) if isinstance(v, (list, tuple)) else v


def parsed_messages(msgs, fields: dict):
    """(msgid, {field: value}) of decoded messages, the fields `fields` names for their ids."""
    return [(m.get_msgId(), {name: _as_value(getattr(m, name)) for name in sum(fields[m.get_msgId()], ())})
            for m in msgs]


COUNTERS = ("good_packets", "ignored_packets", "bad_packets", "unknown_packets", "internal_errors")


def counters(ep: Endpoint):
    return {c: getattr(ep, c) for c in COUNTERS}


def test_the_simulators_bundles_read_as_endpoint_parse_reads_them(rng):
    """Each bundle of a flight (ODOMETRY, HIL_STATE_QUATERNION, HIL_SENSOR, HIL_GPS and HEARTBEAT at times, TIMESYNC
    answers mixed in) reads to the messages `Endpoint.parse` decodes, in order, with the same values (exact: both
    widen float32 to float64) and the same counters."""
    bundles = sim_bundles(rng)
    sync = pym()
    a = Endpoint(mav.SYSTEM_ID, mav.AUTOPILOT_COMPONENT, wanted=SimClient.WANTED)
    b = Endpoint(mav.SYSTEM_ID, mav.AUTOPILOT_COMPONENT, wanted=SimClient.WANTED)
    reader = bundle_reader(a)
    read_any = 0
    for i, data in enumerate(bundles):
        if i % 4 == 1:  # a TIMESYNC answer first, and a request (tc1 = 0) after
            data = sync.timesync_encode(int(rng.integers(1, 2**62)), int(rng.integers(-2**62, 2**62))).pack(sync) \
                + data + sync.timesync_encode(0, int(rng.integers(1, 2**62))).pack(sync)
        k = reader.read(data)
        assert k is not None, f"bundle {i} not read"
        read_any += k
        expected = b.parse(data)
        assert reader_messages(reader, k, BUNDLE_FIELDS) == parsed_messages(expected, BUNDLE_FIELDS)
        assert counters(a) == counters(b)
    assert read_any > 3 * len(bundles)
    assert a.good_packets > 0 and a.ignored_packets > 0


def test_every_numeric_type_reads_as_pymavlink_decodes_it(rng):
    """Random messages with uint8..uint64, int8..int64, float and double fields and arrays (zero fields truncated
    by MAVLink 2), read against pymavlink's decoding of the same frames; a message not asked for is skipped."""
    ep = Endpoint(mav.SYSTEM_ID, mav.AUTOPILOT_COMPONENT, wanted=None)
    fields = {mid: (ints, TYPED_FLOATS[mid]) for mid, ints in TYPED.items()}
    wanted = Endpoint(mav.SYSTEM_ID, mav.AUTOPILOT_COMPONENT, wanted=tuple(TYPED) + (MAV.MAVLINK_MSG_ID_HEARTBEAT,))
    skip = Endpoint(mav.SYSTEM_ID, mav.AUTOPILOT_COMPONENT, wanted=tuple(TYPED))
    reader = FrameReader(skip, fields)
    assert FrameReader(ep, fields).read(b"\x00") is None
    m = pym()
    for _ in range(60):
        ids = list(rng.choice(list(TYPED), size=4))
        msgs = [random_message(int(mid), rng) for mid in ids]
        for msg in msgs:  # a uint64 beyond int64 is not read here (a Python int is exact): keep them in range
            if hasattr(msg, "time_usec"):
                msg.time_usec %= 2**63
        data = b"".join(msg.pack(m) for msg in msgs) + MAV.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3).pack(m)
        k = reader.read(data)
        assert k == 5 and int(reader.kinds[4]) == NOT_WANTED
        expected = [x for x in wanted.parse(data) if x.get_msgId() != MAV.MAVLINK_MSG_ID_HEARTBEAT]
        assert [mid for mid, _ in reader_messages(reader, k, fields)] == [int(x) for x in ids]
        got = reader_messages(reader, k, fields)
        assert got == parsed_messages(expected, fields)
        for (_mid, vals), msg in zip(got, msgs):  # and pymavlink's own object, the oracle of the decoders
            for name, v in vals.items():
                assert v == _as_value(getattr(msg, name)), (msg.get_type(), name)
    assert skip.ignored_packets == 60 and skip.good_packets == 240


def _frames(rng):
    bundle = sim_bundles(rng, 2)[1]
    return bundle, len(bundle)


def _signed_frame() -> bytes:
    ep = Endpoint(*SIM_IDS)
    ep.attach_signing(Signing(b"k" * 32))
    return ep.frame(mav.codec(MAV.MAVLINK_MSG_ID_HIL_SENSOR), bytes(64))


def _cases(bundle: bytes):
    """Buffers the reader must leave to Endpoint.parse, by what is wrong with them."""
    m = pym()
    corrupt = bytearray(bundle)
    corrupt[20] ^= 0x40
    big_time = mav.codec(MAV.MAVLINK_MSG_ID_HIL_SENSOR)
    big = Endpoint(*SIM_IDS).frame(big_time, big_time.struct.pack(2**63 + 5, *([0.0] * 13), 0, 0))
    long_payload = bytes(range(1, 30))  # TIMESYNC is 18 bytes: a longer payload is a newer dialect's
    long = bytearray(b"\xfd" + bytes((len(long_payload), 0, 0, 1)) + bytes(SIM_IDS) + bytes((111, 0, 0)) + long_payload)
    crc = mav._crc16(mav._CRC_EXTRA[111], mav._crc16(bytes(long[1:])))
    long += struct.pack("<H", crc)
    unknown = bytearray(b"\xfd\x01\x00\x00\x01" + bytes(SIM_IDS) + bytes((0xFF, 0xFF, 0x0F)) + b"\x07")
    unknown += struct.pack("<H", mav._crc16(b"\x00", mav._crc16(bytes(unknown[1:]))))
    v1 = MAV.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3).pack(m, force_mavlink1=True)
    return {
        "cut at the end": bundle[:-5],
        "junk before": b"\x01\x02" + bundle,
        "a corrupt byte": bytes(corrupt),
        "signed": _signed_frame() + bundle,
        "MAVLink 1": v1 + bundle,
        "an id the dialect does not know": bytes(unknown) + bundle,
        "a uint64 beyond int64": big + bundle,
        "longer than the dialect says": bundle + bytes(long),
        "more frames than its capacity": bundle * 12,
    }


@pytest.mark.parametrize("case", ["cut at the end", "junk before", "a corrupt byte", "signed", "MAVLink 1",
                                  "an id the dialect does not know", "a uint64 beyond int64",
                                  "longer than the dialect says", "more frames than its capacity"])
def test_a_buffer_it_must_not_judge_is_left_whole_for_endpoint_parse(rng, case):
    """Nothing read and nothing counted: `Endpoint.parse` then gives what it gives a fresh endpoint, so every
    judgement (junk, checksums, signing, unknown ids, partial frames) stays the parser's."""
    bundle, _ = _frames(rng)
    data = _cases(bundle)[case]
    if case == "longer than the dialect says":  # (a message it reads: TIMESYNC, 18 bytes in this dialect)
        assert mav.codec(MAV.MAVLINK_MSG_ID_TIMESYNC).size < 29
    ep = Endpoint(mav.SYSTEM_ID, mav.AUTOPILOT_COMPONENT, wanted=SimClient.WANTED)
    fresh = Endpoint(mav.SYSTEM_ID, mav.AUTOPILOT_COMPONENT, wanted=SimClient.WANTED)
    reader = bundle_reader(ep)
    before = counters(ep)
    assert reader.read(data) is None
    assert counters(ep) == before
    assert parsed_messages(ep.parse(data), BUNDLE_FIELDS) == parsed_messages(fresh.parse(data), BUNDLE_FIELDS)
    assert counters(ep) == counters(fresh)


def test_a_frame_left_over_from_the_last_read_goes_to_the_parser(rng):
    """A frame cut by the stream: the parser keeps its start; the next bytes are not the reader's but the parser's,
    which completes the frame."""
    bundle, n = _frames(rng)
    ep = Endpoint(mav.SYSTEM_ID, mav.AUTOPILOT_COMPONENT, wanted=SimClient.WANTED)
    reader = bundle_reader(ep)
    assert reader.read(bundle[:n // 2]) is None
    first = ep.parse(bundle[:n // 2])
    assert reader.read(bundle[n // 2:]) is None  # the rest of a frame the parser holds the start of
    whole = first + ep.parse(bundle[n // 2:])
    assert parsed_messages(whole, BUNDLE_FIELDS) == parsed_messages(
        Endpoint(mav.SYSTEM_ID, mav.AUTOPILOT_COMPONENT, wanted=SimClient.WANTED).parse(bundle), BUNDLE_FIELDS)
    assert reader.read(bundle) is not None  # and once it has nothing left, the reader reads again


def test_a_signing_endpoint_is_never_read():
    """Signing on: the parser verifies every frame, so the reader reads none."""
    ep = Endpoint(mav.SYSTEM_ID, mav.AUTOPILOT_COMPONENT, wanted=SimClient.WANTED)
    ep.attach_signing(Signing(b"k" * 32))
    data = Endpoint(*SIM_IDS).frame(mav.codec(MAV.MAVLINK_MSG_ID_TIMESYNC), bytes(16))
    assert bundle_reader(ep).read(data) is None


def test_the_bundle_kinds_are_the_handled_messages():
    """The kinds `ControlLoop.feed` dispatches on are BUNDLE_FIELDS' order, and its ODOMETRY row is
    `l1quad.frames.ODOMETRY_FIELDS` (13 values: odometry_row's)."""
    assert list(BUNDLE_FIELDS) == [MAV.MAVLINK_MSG_ID_ODOMETRY, MAV.MAVLINK_MSG_ID_HIL_SENSOR,
                                   MAV.MAVLINK_MSG_ID_TIMESYNC]
    assert (K_ODOMETRY, K_SENSOR, K_TIMESYNC) == (0, 1, 2)
    ep = Endpoint(mav.SYSTEM_ID, mav.AUTOPILOT_COMPONENT, wanted=SimClient.WANTED)
    assert bundle_reader(ep).floats.shape[1] == 13


def test_a_field_it_cannot_read_is_refused_at_construction():
    ep = Endpoint()
    with pytest.raises(ValueError, match="no field"):
        FrameReader(ep, {MAV.MAVLINK_MSG_ID_TIMESYNC: (("tc2",), ())})
    with pytest.raises(ValueError, match="only numeric"):
        FrameReader(ep, {MAV.MAVLINK_MSG_ID_STATUSTEXT: ((), ("text",))})
    with pytest.raises(ValueError, match="read as floats"):
        FrameReader(ep, {MAV.MAVLINK_MSG_ID_ATTITUDE: (("roll",), ())})


ROBUST = ["autopilot.profile=robust"]  # (its law measures the loop's delay: the TIMESYNC answers act)


def _armed_loop():
    from autopilot.__main__ import _autopilot, _setup, parse_args
    from autopilot.link import ControlLoop
    from ground import scenario

    data = scenario.load("wind", sets=ROBUST, duration_s=3.0).process_config("l1-nftstc")
    args = parse_args(["--arm"])
    loop = ControlLoop(_autopilot(args, _setup(args, data, None)), SentToSim(), log=lambda s: None)
    assert loop.autopilot.measures_delay
    return loop


def test_a_flight_fed_as_bytes_answers_as_one_fed_parsed_messages(rng):
    """Two autopilots fly the same simulator's bundles, one through `ControlLoop.feed` (the compiled reader, and
    the parser for the bundles it leaves: a corrupt one now and then), the other through `Endpoint.parse` and
    `handle`: every answer (HIL_ACTUATOR_CONTROLS with its TIMESYNC request) is the same bytes."""
    from ground import scenario
    from sitl.__main__ import _configs, parse_args

    data = scenario.load("wind", sets=ROBUST, duration_s=3.0).process_config("l1-nftstc")
    cfg, vehicle, _ = _configs(parse_args([]), data, "x")
    sim = Simulation(cfg, vehicle)
    b = MessageBuilder(sim, Endpoint(*SIM_IDS, wanted=()), None)
    fed, parsed = _armed_loop(), _armed_loop()
    act = Endpoint(*SIM_IDS, wanted=(MAV.MAVLINK_MSG_ID_HIL_ACTUATOR_CONTROLS,))
    sync = pym()
    probe = bundle_reader(Endpoint(mav.SYSTEM_ID, mav.AUTOPILOT_COMPONENT, wanted=SimClient.WANTED))
    fallbacks = 0
    for k in range(300):
        out = (b.heartbeat() if k % 100 == 0 else b"") + b.sensor_frames(k % 10 == 0, ())
        if k % 25 == 3:  # the answer to the request that rode with the last command
            out = sync.timesync_encode(sim.time_usec * 1000, (sim.time_usec - 20_000) * 1000).pack(sync) + out
        if k % 50 == 7:  # a corrupt HIL_STATE_QUATERNION: the reader leaves the bundle, the parser skips it
            cut = bytearray(out)
            cut[-40] ^= 0xFF
            out = bytes(cut)
        fallbacks += probe.read(out) is None
        fed.feed(out)
        for m in parsed.sim.endpoint.parse(out):
            parsed.handle(m)
        assert fed.sim.sent == parsed.sim.sent, f"step {k}"
        for m in act.parse(fed.sim.sent[-1]) if fed.sim.sent else ():
            sim.command([x * sim.vehicle.omega_max_radps for x in m.controls[:4]])
        sim.advance()
    assert len(fed.sim.sent) > 250 and fallbacks >= 6
    assert counters(fed.sim.endpoint) == counters(parsed.sim.endpoint)
