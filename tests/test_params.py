"""Parameter protocol: ParamServer over ControllerParams, bytewise INT32 encoding, refusals with a reason."""
from __future__ import annotations

import dataclasses
import math
import struct

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from autopilot.laws import control as ctl
from autopilot.laws.params import CONTROLLERS, ControllerParams, gain_vector
from autopilot.gcs.paramserver import INT32, REAL32, ParamServer, decode_int32, encode_int32
from ground.station import mavclient
from l1quad.mavlink.mav import MAV, Endpoint

GCS, VEH = Endpoint(255, 190), Endpoint(1, 1)
LOOP_GAINS = ("SL", "ALPHA", "BETA", "LAMBDA", "MU", "K1", "K2", "L1_AS", "L1_WC")


def wire(msg, src=GCS, dst=VEH):
    out = dst.parse(src.pack(msg))
    assert len(out) == 1
    return out[0]


def f32(v):
    return struct.unpack("<f", struct.pack("<f", v))[0]


def set_msg(name, value, typ=REAL32):
    raw = encode_int32(value) if typ == INT32 and isinstance(value, int) else value
    return wire(MAV.MAVLink_param_set_message(1, 1, name.encode(), raw, typ))


def values_of(replies):
    return [wire(r, VEH, GCS) for r in replies if r.get_type() == "PARAM_VALUE"]


def texts_of(replies):
    return "".join(r.text for r in replies if r.get_type() == "STATUSTEXT")


def test_list_is_consistent():
    ps = ParamServer()
    replies = ps.handle(wire(MAV.MAVLink_param_request_list_message(1, 1)), "gcs")
    pv = values_of(replies)
    assert len(pv) == len(replies) == ps.count
    assert {m.param_count for m in pv} == {ps.count}
    assert sorted(m.param_index for m in pv) == list(range(ps.count))
    names = [m.param_id for m in pv]
    assert len(set(names)) == len(names) and all(1 <= len(n) <= 16 for n in names)
    assert all(m.param_type in (REAL32, INT32) for m in pv)
    for prefix in ("TR_", "RT_"):
        assert {prefix + g for g in LOOP_GAINS} <= set(names)
    assert {"CTRL_LAW", "VEH_MASS", "VEH_IXX", "CTRL_FF_MODE"} <= set(names)
    for name in names:
        meta = ps.meta(name)
        assert meta.lo <= meta.default <= meta.hi and meta.doc
        assert ps.get(name) == meta.default  # a fresh server holds the defaults
    law = ps.meta("CTRL_LAW")
    assert (law.type, law.lo, law.hi, law.choices) == (INT32, 0, 3, CONTROLLERS)
    assert ps.meta("TR_SL").unit == "1/s" and ps.meta("VEH_MASS").unit == "kg"


def test_read_by_name_and_by_index():
    ps = ParamServer()
    by_name = values_of(ps.handle(wire(MAV.MAVLink_param_request_read_message(1, 1, b"RT_MU", -1))))
    assert by_name[0].param_id == "RT_MU" and by_name[0].param_value == pytest.approx(1.1)
    idx = ps.meta("TR_K2").index
    by_index = values_of(ps.handle(wire(MAV.MAVLink_param_request_read_message(1, 1, b"ignored", idx))))
    assert by_index[0].param_id == "TR_K2" and by_index[0].param_index == idx
    r = ps.handle(wire(MAV.MAVLink_param_request_read_message(1, 1, b"NOPE", -1)))
    assert values_of(r) == [] and "NOPE" in texts_of(r)
    r = ps.handle(wire(MAV.MAVLink_param_request_read_message(1, 1, b"", 999)))
    assert values_of(r) == [] and "999" in texts_of(r)


def test_set_in_range_takes_effect_in_params_and_gain_vector():
    changes = []
    ps = ParamServer(on_change=lambda n, v: changes.append((n, v)))
    v0 = ps.version
    replies = ps.handle(set_msg("TR_K1", 1.7), "gcs")
    (pv,) = values_of(replies)
    assert pv.param_id == "TR_K1" and pv.param_value == pytest.approx(1.7) and texts_of(replies) == ""
    assert ps.params.translation.k1 == f32(1.7) and ps.version == v0 + 1 and changes == [("TR_K1", f32(1.7))]
    G = gain_vector(ps.params)
    assert G[ctl.G_K1] == pytest.approx(1.7) and G[ctl.G_ROT + ctl.G_K1] == pytest.approx(2.0)
    ps.handle(set_msg("VEH_MASS", 4.2))
    assert gain_vector(ps.params)[ctl.G_M] == pytest.approx(4.2)
    ps.handle(set_msg("CTRL_LAW", 0, INT32))
    G = gain_vector(ps.params)
    assert ps.params.controller == "stc" and G[ctl.G_L1] == 0.0 and G[ctl.G_SURFACE] == ctl.SURFACE_LINEAR
    (pv,) = values_of(ps.handle(set_msg("CTRL_LAW", 3, INT32)))
    assert decode_int32(pv.param_value) == 3 and ps.params.controller == "l1-nftstc"
    before = ps.version
    ps.handle(set_msg("CTRL_LAW", 3, INT32))  # same value: answered, not a change
    assert ps.version == before


@pytest.mark.parametrize("name,value,typ,why", [
    ("TR_K1", 1000.0, REAL32, "outside"),
    ("TR_K1", -0.5, REAL32, "outside"),
    ("TR_K1", math.nan, REAL32, "finite"),
    ("RT_SL", math.inf, REAL32, "finite"),
    ("TR_MU", 1.7, REAL32, "must exceed mu"),         # in range, but lambda (1.6) must exceed mu
    ("CTRL_TS", 0.02, REAL32, "read-only"),
    ("CTRL_LAW", 4, INT32, "outside"),
    ("CTRL_LAW", 2.0, REAL32, "INT32"),               # a C-cast float for an INT32 param: wrong type
    ("TR_K1", 3, INT32, "REAL32"),
])
def test_refused_sets_answer_old_value_and_statustext(name, value, typ, why):
    ps = ParamServer()
    old, old_params, v0 = ps.get(name), ps.params, ps.version
    replies = ps.handle(set_msg(name, value, typ))
    assert replies[0].get_type() == "STATUSTEXT" and replies[0].severity == MAV.MAV_SEVERITY_WARNING
    assert why in texts_of(replies) and name in texts_of(replies)
    (pv,) = values_of(replies)
    got = decode_int32(pv.param_value) if pv.param_type == INT32 else pv.param_value
    assert got == pytest.approx(old) and pv.param_id == name
    assert ps.params is old_params and ps.version == v0


def test_unknown_name_gets_statustext_only():
    ps = ParamServer()
    r = ps.handle(set_msg("NO_SUCH", 1.0))
    assert values_of(r) == [] and "unknown parameter NO_SUCH" in texts_of(r)


def test_bounds_are_inclusive_at_float32():
    ps = ParamServer()
    hi = ps.meta("TR_MU").hi
    ps.handle(set_msg("TR_LAMBDA", 5.0))
    (pv,) = values_of(ps.handle(set_msg("TR_MU", hi)))
    assert pv.param_value == f32(hi) and ps.params.translation.mu <= hi


def test_other_targets_and_messages_ignored():
    ps = ParamServer()
    assert ps.handle(wire(MAV.MAVLink_param_request_list_message(2, 1))) == []
    assert ps.handle(wire(MAV.MAVLink_param_request_list_message(1, 7))) == []
    assert len(ps.handle(wire(MAV.MAVLink_param_request_list_message(1, 0)))) == ps.count  # MAV_COMP_ID_ALL
    assert ps.handle(wire(MAV.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3))) == []


def test_register_extra_params():
    ps = ParamServer()
    n = ps.count
    meta = ps.register("FS_GCS_TIMEOUT", 5.0, 1.0, 60.0, "s", "GCS link loss timeout")
    ps.register("FS_ACTION", 2, 0, 3, "", "failsafe action", type=INT32)
    assert meta.index == n and ps.count == n + 2 and ps.names()[-2:] == ["FS_GCS_TIMEOUT", "FS_ACTION"]
    pv = values_of(ps.handle(wire(MAV.MAVLink_param_request_list_message(1, 1))))
    assert pv[-1].param_id == "FS_ACTION" and pv[-1].param_count == n + 2 and decode_int32(pv[-1].param_value) == 2
    v0 = ps.version
    ps.handle(set_msg("FS_GCS_TIMEOUT", 10.0))
    assert ps.get("FS_GCS_TIMEOUT") == 10.0 and ps.version == v0 + 1
    assert "outside" in texts_of(ps.handle(set_msg("FS_GCS_TIMEOUT", 0.5)))
    assert ps.set("FS_ACTION", 1) == (True, "") and ps.get("FS_ACTION") == 1
    for bad in ("fs_lower", "A_NAME_LONGER_THAN_16", "TR_K1", ""):
        with pytest.raises(ValueError):
            ps.register(bad, 1.0, 0.0, 2.0)
    with pytest.raises(ValueError, match="bytewise"):
        ps.register("FS_HUGE", 0, -2**31, 2**31 - 1, type=INT32)
    with pytest.raises(ValueError, match="default"):
        ps.register("FS_BADDEF", 5.0, 0.0, 1.0)


def test_local_set_matches_protocol_rules():
    ps = ParamServer(ControllerParams(controller="stc"))
    assert ps.get("CTRL_LAW") == 0
    assert ps.set("CTRL_LAW", 2) == (True, "") and ps.params.controller == "l1-stc"
    ok, why = ps.set("CTRL_LAW", 1.5)
    assert not ok and "integer" in why
    assert ps.set("NOPE", 1)[0] is False


UNSENDABLE = ((0x7F800001, 0x7FBFFFFF), (0xFF800001 - 2**32, 0xFFBFFFFF - 2**32))


@settings(max_examples=300, deadline=None)
@given(st.integers(-2**31, 2**31 - 1).filter(lambda v: not any(a <= v <= b for a, b in UNSENDABLE)))
def test_int32_bytewise_round_trip_over_the_wire(v):
    f = encode_int32(v)
    assert decode_int32(f) == v
    pv = wire(MAV.MAVLink_param_value_message(b"X", f, INT32, 1, 0), VEH, GCS)
    assert decode_int32(pv.param_value) == v
    assert mavclient.decode_int32(mavclient.encode_int32(v)) == v  # the ground side agrees


def test_int32_encoding_is_bytewise_not_a_cast():
    assert struct.pack("<f", encode_int32(3)) == struct.pack("<i", 3)
    assert encode_int32(0) == 0.0 and encode_int32(1) != 1.0
    ps = ParamServer()
    ps.register("FS_COUNT", 100000, 0, 1000000, type=INT32)
    ps.handle(set_msg("FS_COUNT", 123457, INT32))
    assert ps.get("FS_COUNT") == 123457  # 123457 is exact only because nothing went through a float cast


def test_gain_vector_of_defaults_unchanged_by_a_noop_server():
    ps = ParamServer()
    np.testing.assert_array_equal(gain_vector(ps.params), gain_vector(ControllerParams()))
    assert dataclasses.asdict(ps.params) == dataclasses.asdict(ControllerParams())
