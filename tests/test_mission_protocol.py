"""Mission protocol: MissionServer driven message by message, then MavClient against a tiny UDP vehicle.

Every message goes through real MAVLink 2 framing (pack with one Endpoint, parse with another) so header fields
(source system/component) and float32 rounding are those of the wire.
"""
from __future__ import annotations

import collections
import math
import random
import socket
import threading
import time

import pytest
from hypothesis import given, settings, strategies as st

from autopilot.gcs.mission import MissionServer
from autopilot.gcs.paramserver import ParamServer
from ground.station.mavclient import MavClient, MissionError, NoVehicle, ParamRefused
from l1quad.mavlink.mav import MAV, Endpoint
from l1quad.mavlink.mission import (FENCE, INT32_MAX, MISSION, RALLY, MissionItem, status_text, StatusTextAssembler,
                            validate_item, validate_sequence)

GCS = Endpoint(255, 190)
GCS2 = Endpoint(254, 190)
VEH = Endpoint(1, 1)
A, B = ("127.0.0.1", 14550), ("127.0.0.1", 14551)


def wire(msg, src=GCS, dst=VEH):
    """`msg` as received after MAVLink 2 framing."""
    out = dst.parse(src.pack(msg))
    assert len(out) == 1, out
    return out[0]


def wp(seq, lat=47.3977, lon=8.5456, alt=10.0, mission_type=MISSION, **kw):
    return MissionItem.from_params(seq, MAV.MAV_CMD_NAV_WAYPOINT, MAV.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
                                   [kw.get("hold", 0), kw.get("acc", 0.5), 0, kw.get("yaw"), lat, lon, alt],
                                   mission_type=mission_type)


def plan(n=3):
    items = [MissionItem.from_params(0, MAV.MAV_CMD_NAV_TAKEOFF, MAV.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
                                     [0, 0, 0, None, 47.3977, 8.5456, 10])]
    items += [wp(i, lat=47.3977 + 1e-4 * i) for i in range(1, n - 1)]
    items.append(MissionItem.from_params(n - 1, MAV.MAV_CMD_NAV_RETURN_TO_LAUNCH, MAV.MAV_FRAME_MISSION, [0] * 7))
    return items


def circle(seq, inclusion=False, radius=5.0, lat=47.3977, lon=8.5456):
    cmd = MAV.MAV_CMD_NAV_FENCE_CIRCLE_INCLUSION if inclusion else MAV.MAV_CMD_NAV_FENCE_CIRCLE_EXCLUSION
    return MissionItem.from_params(seq, cmd, MAV.MAV_FRAME_GLOBAL_INT, [radius, 0, 0, 0, lat, lon, 0],
                                   mission_type=FENCE)


def count_msg(n, mt=MISSION, src=GCS):
    return wire(MAV.MAVLink_mission_count_message(1, 1, n, mt), src)


def item_msg(item, src=GCS):
    return wire(item.to_msg(1, 1), src)


def only(replies, type_):
    assert [r.get_type() for r in replies] == [type_], [r.get_type() for r in replies]
    return replies[0]


def ack_of(replies):
    acks = [r for r in replies if r.get_type() == "MISSION_ACK"]
    assert len(acks) == 1, [r.get_type() for r in replies]
    return acks[0]


def text_of(replies):
    """The STATUSTEXT in `replies`, chunks joined."""
    return "".join(r.text for r in replies if r.get_type() == "STATUSTEXT")


def upload(srv, items, mt=MISSION, sender=A, t=0.0):
    """Drive a whole upload; returns the final replies."""
    r = srv.handle(count_msg(len(items), mt), t, sender)
    for it in items:
        req = only(r, "MISSION_REQUEST_INT")
        assert (req.seq, req.mission_type) == (it.seq, mt)
        r = srv.handle(item_msg(it), t, sender)
    return r


# --- MissionServer, step by step -----------------------------------------------------------------------------

def test_upload_happy_path_requests_each_seq_and_acks_with_mission_type():
    changes = []
    srv = MissionServer(on_change=lambda mt, items: changes.append((mt, items)))
    items = plan(4)
    r = srv.handle(count_msg(4), 0.0, A)
    for seq in range(4):
        req = only(r, "MISSION_REQUEST_INT")
        assert req.seq == seq and req.mission_type == MISSION
        assert (req.target_system, req.target_component) == (255, 190)
        assert srv.missions[MISSION] == ()  # nothing visible before the end
        r = srv.handle(item_msg(items[seq]), 0.01 * seq, A)
    ack = only(r, "MISSION_ACK")
    assert (ack.type, ack.mission_type) == (MAV.MAV_MISSION_ACCEPTED, MISSION)
    assert srv.missions[MISSION] == tuple(it.replace(current=0) for it in items)
    assert changes == [(MISSION, srv.missions[MISSION])]
    assert not srv.busy and srv.errors == 0


def test_fence_circles_stored_and_mission_type_echoed():
    srv = MissionServer()
    srv.load(MISSION, plan(3))
    fence = [circle(0, inclusion=True, radius=100), circle(1, radius=3.5, lat=47.398)]
    r = srv.handle(count_msg(2, FENCE), 0.0, A)
    for it in fence:
        assert only(r, "MISSION_REQUEST_INT").mission_type == FENCE
        r = srv.handle(item_msg(it), 0.0, A)
    ack = only(r, "MISSION_ACK")
    assert (ack.type, ack.mission_type) == (MAV.MAV_MISSION_ACCEPTED, FENCE)
    stored = srv.missions[FENCE]
    assert [i.command for i in stored] == [MAV.MAV_CMD_NAV_FENCE_CIRCLE_INCLUSION,
                                          MAV.MAV_CMD_NAV_FENCE_CIRCLE_EXCLUSION]
    assert stored[1].param1 == pytest.approx(3.5) and stored[1].lat_deg == pytest.approx(47.398)
    assert len(srv.missions[MISSION]) == 3  # plans are independent


def test_rally_points_and_polygon_fence():
    srv = MissionServer()
    rally = [MissionItem.from_params(0, MAV.MAV_CMD_NAV_RALLY_POINT, MAV.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
                                     [0, 0, 0, 0, 47.39, 8.54, 20], mission_type=RALLY)]
    assert ack_of(upload(srv, rally, RALLY)).type == MAV.MAV_MISSION_ACCEPTED
    poly = [MissionItem.from_params(i, MAV.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_EXCLUSION, MAV.MAV_FRAME_GLOBAL_INT,
                                    [4, 0, 0, 0, 47.39 + 1e-4 * (i in (1, 2)), 8.54 + 1e-4 * (i >= 2), 0],
                                    mission_type=FENCE) for i in range(4)]
    assert ack_of(upload(srv, poly, FENCE)).type == MAV.MAV_MISSION_ACCEPTED
    assert len(srv.missions[FENCE]) == 4 and len(srv.missions[RALLY]) == 1


def test_polygon_with_wrong_vertex_count_refused_at_the_end():
    srv = MissionServer()
    poly = [MissionItem.from_params(i, MAV.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION, MAV.MAV_FRAME_GLOBAL_INT,
                                    [4, 0, 0, 0, 47.39 + 1e-4 * i, 8.54, 0], mission_type=FENCE) for i in range(3)]
    r = upload(srv, poly, FENCE)
    assert ack_of(r).type == MAV.MAV_MISSION_INVALID_PARAM1
    assert r[0].get_type() == "STATUSTEXT" and "4 vertices" in text_of(r)
    assert srv.missions[FENCE] == ()


def test_download_answers_request_int_and_legacy_request():
    srv = MissionServer()
    items = plan(3)
    srv.load(MISSION, items)
    c = only(srv.handle(wire(MAV.MAVLink_mission_request_list_message(1, 1, MISSION)), 0.0, A), "MISSION_COUNT")
    assert (c.count, c.mission_type, c.target_system) == (3, MISSION, 255)
    got = []
    for seq in range(3):
        m = only(srv.handle(wire(MAV.MAVLink_mission_request_int_message(1, 1, seq, MISSION)), 0.0, A),
                 "MISSION_ITEM_INT")
        assert m.mission_type == MISSION and m.current == (seq == 0)
        got.append(MissionItem.from_msg(wire(m, VEH, GCS)).replace(current=0))
    assert got == [it.replace(current=0) for it in items]
    legacy = only(srv.handle(wire(MAV.MAVLink_mission_request_message(1, 1, 1, MISSION)), 0.0, A),
                  "MISSION_ITEM_INT")
    assert legacy.seq == 1
    r = srv.handle(wire(MAV.MAVLink_mission_request_int_message(1, 1, 3, MISSION)), 0.0, A)
    assert ack_of(r).type == MAV.MAV_MISSION_INVALID_SEQUENCE
    assert srv.handle(wire(MAV.MAVLink_mission_ack_message(1, 1, 0, MISSION)), 0.0, A) == []


def test_download_of_empty_fence_and_unknown_type():
    srv = MissionServer()
    c = only(srv.handle(wire(MAV.MAVLink_mission_request_list_message(1, 1, FENCE)), 0.0, A), "MISSION_COUNT")
    assert (c.count, c.mission_type) == (0, FENCE)
    r = srv.handle(wire(MAV.MAVLink_mission_request_list_message(1, 1, 7)), 0.0, A)
    assert ack_of(r).type == MAV.MAV_MISSION_UNSUPPORTED and ack_of(r).mission_type == 7


def test_clear_one_type_and_all():
    changes = []
    srv = MissionServer(on_change=lambda mt, items: changes.append(mt))
    srv.load(MISSION, plan(3))
    srv.load(FENCE, [circle(0)])
    ack = only(srv.handle(wire(MAV.MAVLink_mission_clear_all_message(1, 1, MISSION)), 0.0, A), "MISSION_ACK")
    assert (ack.type, ack.mission_type) == (MAV.MAV_MISSION_ACCEPTED, MISSION)
    assert srv.missions[MISSION] == () and len(srv.missions[FENCE]) == 1
    ack = only(srv.handle(wire(MAV.MAVLink_mission_clear_all_message(1, 1, MAV.MAV_MISSION_TYPE_ALL)), 0.0, A),
               "MISSION_ACK")
    assert (ack.type, ack.mission_type) == (MAV.MAV_MISSION_ACCEPTED, MAV.MAV_MISSION_TYPE_ALL)
    assert all(v == () for v in srv.missions.values())
    assert changes[-3:] == [MISSION, FENCE, RALLY]
    # MISSION_COUNT 0 clears as well
    srv.load(MISSION, plan(3))
    ack = only(srv.handle(count_msg(0), 0.0, A), "MISSION_ACK")
    assert ack.type == MAV.MAV_MISSION_ACCEPTED and srv.missions[MISSION] == ()


def test_bad_frame_refused_and_stored_mission_unchanged():
    srv = MissionServer()
    old = plan(3)
    srv.load(MISSION, old)
    changes = []
    srv.on_change = lambda mt, items: changes.append(mt)
    new = plan(3)
    new[1] = new[1].replace(frame=MAV.MAV_FRAME_LOCAL_ENU)
    r = srv.handle(count_msg(3), 0.0, A)
    r = srv.handle(item_msg(new[0]), 0.0, A)
    assert only(r, "MISSION_REQUEST_INT").seq == 1
    r = srv.handle(item_msg(new[1]), 0.0, A)
    assert {m.get_type() for m in r[:-1]} == {"STATUSTEXT"} and r[-1].get_type() == "MISSION_ACK"
    assert r[0].severity == MAV.MAV_SEVERITY_WARNING and "frame" in text_of(r)
    assert (r[-1].type, r[-1].mission_type) == (MAV.MAV_MISSION_UNSUPPORTED_FRAME, MISSION)
    assert srv.missions[MISSION] == tuple(old) and changes == [] and not srv.busy


@pytest.mark.parametrize("field,value,result", [
    ("x", 2_000_000_000, MAV.MAV_MISSION_INVALID_PARAM5_X),     # 200 deg: latitude out of range
    ("y", -1_900_000_000, MAV.MAV_MISSION_INVALID_PARAM6_Y),    # -190 deg longitude
    ("param1", math.nan, MAV.MAV_MISSION_INVALID_PARAM1),       # hold time NaN: no default allowed
    ("param2", -1.0, MAV.MAV_MISSION_INVALID_PARAM2),           # negative acceptance radius
    ("z", math.inf, MAV.MAV_MISSION_INVALID_PARAM7),
    ("command", MAV.MAV_CMD_NAV_FENCE_CIRCLE_EXCLUSION, MAV.MAV_MISSION_UNSUPPORTED),  # fence item in a mission
    ("frame", MAV.MAV_FRAME_MISSION, MAV.MAV_MISSION_UNSUPPORTED_FRAME),  # a waypoint needs a position frame
])
def test_invalid_items_refused_with_their_result(field, value, result):
    srv = MissionServer()
    bad = wp(0).replace(**{field: value})
    r = upload(srv, [bad])
    assert ack_of(r).type == result and srv.missions[MISSION] == ()


def test_latitude_900_deg_refused_on_legacy_mission_item():
    srv = MissionServer()
    srv.handle(count_msg(1), 0.0, A)
    legacy = MAV.MAVLink_mission_item_message(1, 1, 0, MAV.MAV_FRAME_GLOBAL_RELATIVE_ALT, MAV.MAV_CMD_NAV_WAYPOINT,
                                              0, 1, 0, 0, 0, math.nan, 900.0, 8.5, 10.0, MISSION)
    r = srv.handle(wire(legacy), 0.0, A)
    assert ack_of(r).type == MAV.MAV_MISSION_INVALID_PARAM5_X
    assert "900" in text_of(r)
    # a sane legacy item is encoded to the INT form
    srv.handle(count_msg(1), 0.0, A)
    ok = MAV.MAVLink_mission_item_message(1, 1, 0, MAV.MAV_FRAME_GLOBAL_RELATIVE_ALT, MAV.MAV_CMD_NAV_WAYPOINT,
                                          0, 1, 0, 0, 0, math.nan, 47.5, 8.5, 10.0, MISSION)
    assert ack_of(srv.handle(wire(ok), 0.0, A)).type == MAV.MAV_MISSION_ACCEPTED
    assert srv.missions[MISSION][0].x == 475000000


def test_nan_yaw_is_the_spec_default_and_accepted():
    item = wp(0, yaw=None)
    assert math.isnan(item.param4) and validate_item(item).ok
    srv = MissionServer()
    assert ack_of(upload(srv, [item])).type == MAV.MAV_MISSION_ACCEPTED
    assert srv.missions[MISSION][0] == item.replace(current=0)  # NaN compares equal to NaN


@pytest.mark.parametrize("n", [65535, 501])
def test_count_beyond_capacity_is_no_space(n):
    srv = MissionServer()
    ack = only(srv.handle(count_msg(n), 0.0, A)[-1:], "MISSION_ACK")
    assert (ack.type, ack.mission_type) == (MAV.MAV_MISSION_NO_SPACE, MISSION)
    assert not srv.busy
    assert only(srv.handle(count_msg(500), 0.0, A), "MISSION_REQUEST_INT").seq == 0


def test_missing_item_rerequested_then_cancelled():
    srv = MissionServer()
    srv.load(MISSION, plan(3))
    srv.handle(count_msg(2), 0.0, A)
    assert srv.tick(0.1) == []
    t, rerequests = 0.0, 0
    for _ in range(5):
        t += 0.26
        out = srv.tick(t)
        assert [(s, m.get_type(), m.seq, m.mission_type) for s, m in out] == [(A, "MISSION_REQUEST_INT", 0, 0)]
        rerequests += 1
    out = srv.tick(t + 0.26)
    assert {m.get_type() for _, m in out[:-1]} == {"STATUSTEXT"} and all(s == A for s, _ in out)
    assert out[-1][1].type == MAV.MAV_MISSION_OPERATION_CANCELLED
    assert rerequests == 5 and not srv.busy and len(srv.missions[MISSION]) == 3
    assert srv.tick(t + 1.0) == []


def test_timer_restarts_when_an_item_arrives():
    srv = MissionServer()
    items = plan(3)
    srv.handle(count_msg(3), 0.0, A)
    srv.handle(item_msg(items[0]), 0.2, A)
    assert srv.tick(0.3) == []                  # 0.1 s since the request for item 1
    assert srv.tick(0.46)[0][1].seq == 1        # 0.26 s: re-request item 1


def test_second_sender_denied_while_first_uploads():
    srv = MissionServer()
    items = plan(3)
    srv.handle(count_msg(3), 0.0, A)
    r = srv.handle(count_msg(2, src=GCS2), 0.0, B)
    ack = ack_of(r)
    assert (ack.type, ack.target_system) == (MAV.MAV_MISSION_DENIED, 254)
    assert ack_of(srv.handle(item_msg(items[0], GCS2), 0.0, B)).type == MAV.MAV_MISSION_DENIED
    r = srv.handle(item_msg(items[0]), 0.0, A)  # the owner is unaffected
    for it in items[1:]:
        r = srv.handle(item_msg(it), 0.0, A)
    assert ack_of(r).type == MAV.MAV_MISSION_ACCEPTED
    assert only(srv.handle(count_msg(1, src=GCS2), 0.1, B), "MISSION_REQUEST_INT").seq == 0  # free again


def test_out_of_sequence_items():
    srv = MissionServer()
    items = plan(3)
    srv.handle(count_msg(3), 0.0, A)
    assert only(srv.handle(item_msg(items[1]), 0.0, A), "MISSION_REQUEST_INT").seq == 0  # ahead: re-request
    srv.handle(item_msg(items[0]), 0.0, A)
    assert srv.handle(item_msg(items[0]), 0.0, A) == []                                   # old duplicate: dropped
    srv.handle(item_msg(items[1]), 0.0, A)
    assert ack_of(srv.handle(item_msg(items[2]), 0.0, A)).type == MAV.MAV_MISSION_ACCEPTED
    # the GCS missed the final ACK and repeats the last item: ACK again, nothing changes
    assert ack_of(srv.handle(item_msg(items[2]), 0.1, A)).type == MAV.MAV_MISSION_ACCEPTED
    assert len(srv.missions[MISSION]) == 3


def test_same_sender_restarts_and_gcs_cancel():
    srv = MissionServer()
    items = plan(3)
    srv.handle(count_msg(3), 0.0, A)
    srv.handle(item_msg(items[0]), 0.0, A)
    assert only(srv.handle(count_msg(3), 0.1, A), "MISSION_REQUEST_INT").seq == 0  # restart
    srv.handle(wire(MAV.MAVLink_mission_ack_message(1, 1, MAV.MAV_MISSION_OPERATION_CANCELLED, MISSION)), 0.2, A)
    assert not srv.busy and srv.tick(5.0) == []


def test_callback_errors_do_not_break_the_protocol():
    def boom(*_):
        raise RuntimeError("executor bug")

    srv = MissionServer(on_change=boom)
    assert ack_of(upload(srv, plan(3))).type == MAV.MAV_MISSION_ACCEPTED
    assert len(srv.missions[MISSION]) == 3 and srv.errors == 1 and "executor bug" in srv.last_error


def test_partial_lists_unsupported_and_other_targets_ignored():
    srv = MissionServer()
    r = srv.handle(wire(MAV.MAVLink_mission_write_partial_list_message(1, 1, 0, 2, FENCE)), 0.0, A)
    assert (ack_of(r).type, ack_of(r).mission_type) == (MAV.MAV_MISSION_UNSUPPORTED, FENCE)
    assert srv.handle(wire(MAV.MAVLink_mission_count_message(2, 1, 3, MISSION)), 0.0, A) == []
    assert srv.handle(wire(MAV.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3)), 0.0, A) == []


def test_set_current():
    seen = []
    srv = MissionServer(on_set_current=seen.append)
    srv.load(MISSION, plan(3))
    cur = only(srv.handle(wire(MAV.MAVLink_mission_set_current_message(1, 1, 2)), 0.0, A), "MISSION_CURRENT")
    assert (cur.seq, cur.total, srv.current_seq, seen) == (2, 3, 2, [2])
    r = srv.handle(wire(MAV.MAVLink_mission_set_current_message(1, 1, 7)), 0.0, A)
    assert r[0].get_type() == "STATUSTEXT" and srv.current_seq == 2
    m = only(srv.handle(wire(MAV.MAVLink_mission_request_int_message(1, 1, 2, MISSION)), 0.0, A),
             "MISSION_ITEM_INT")
    assert m.current == 1


def test_validate_sequence_one_return_point_and_statustext_chunks():
    rp = [MissionItem.from_params(i, MAV.MAV_CMD_NAV_FENCE_RETURN_POINT, MAV.MAV_FRAME_GLOBAL_INT,
                                  [0, 0, 0, 0, 47.0, 8.0, 30], mission_type=FENCE) for i in range(2)]
    v, seq = validate_sequence(rp)
    assert not v.ok and seq == 1
    text = "x" * 49 + "y" * 60
    msgs = [wire(m, VEH, GCS) for m in status_text(MAV.MAV_SEVERITY_WARNING, text)]
    asm = StatusTextAssembler()
    assert [asm.add(m) for m in msgs][-1] == text and len(msgs) == 3


@settings(max_examples=150, deadline=None)
@given(frame=st.sampled_from([0, 1, 2, 3, 5, 6]), command=st.integers(0, 65535),
       p=st.lists(st.floats(allow_nan=True, allow_infinity=True, width=32), min_size=5, max_size=5),
       x=st.integers(-2**31, 2**31 - 1), y=st.integers(-2**31, 2**31 - 1),
       mt=st.sampled_from([0, 1, 2]), seq=st.integers(0, 65535))
def test_item_wire_round_trip_and_validate_never_raises(frame, command, p, x, y, mt, seq):
    it = MissionItem(seq, frame, command, p[0], p[1], p[2], p[3], x, y, p[4], 1, mt, 0)
    assert MissionItem.from_msg(wire(it.to_msg(1, 1))) == it
    v = validate_item(it)
    assert isinstance(v.ok, bool) and (v.ok == (v.result == MAV.MAV_MISSION_ACCEPTED))


# --- MavClient against a tiny UDP vehicle ---------------------------------------------------------------------

class TinyVehicle(threading.Thread):
    """A vehicle loop around MissionServer/ParamServer on 127.0.0.1, heartbeating to `gcs` (or to who talks)."""

    def __init__(self, gcs=None, drop=None, garbage=False):
        super().__init__(daemon=True)
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(0.005)
        self.addr = self.sock.getsockname()
        self.ep = Endpoint(1, 1)
        self.missions, self.params = MissionServer(), ParamServer()
        self.gcs, self.drop, self.garbage = gcs, drop or (lambda direction, msg: False), garbage
        self.out = collections.deque()
        self.stopped = threading.Event()
        self.rng = random.Random(1)

    def command(self, m):
        if m.get_type() != "COMMAND_LONG":
            return []
        if m.command == MAV.MAV_CMD_REQUEST_MESSAGE and int(m.param1) == 148:
            caps = (MAV.MAV_PROTOCOL_CAPABILITY_MISSION_INT | MAV.MAV_PROTOCOL_CAPABILITY_MAVLINK2
                    | MAV.MAV_PROTOCOL_CAPABILITY_MISSION_FENCE | MAV.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE)
            return [MAV.MAVLink_command_ack_message(m.command, MAV.MAV_RESULT_ACCEPTED, 0, 0, 255, 190),
                    MAV.MAVLink_autopilot_version_message(caps, 1, 0, 0, 0, [0] * 8, [0] * 8, [0] * 8, 0, 0, 1)]
        result = MAV.MAV_RESULT_ACCEPTED if m.command == 400 else MAV.MAV_RESULT_UNSUPPORTED
        return [MAV.MAVLink_command_ack_message(m.command, result, 0, 0, m.get_srcSystem(), m.get_srcComponent())]

    def run(self):
        last_hb = -1.0
        while not self.stopped.is_set():
            now = time.monotonic()
            if self.gcs is not None and now - last_hb > 0.2:
                last_hb = now
                self.out.append((self.gcs, MAV.MAVLink_heartbeat_message(MAV.MAV_TYPE_QUADROTOR,
                                                                         MAV.MAV_AUTOPILOT_PX4, 0, 0, 4, 3)))
                if self.garbage:
                    self.sock.sendto(b"\xfd\x20" + bytes(self.rng.randrange(256) for _ in range(20)), self.gcs)
            try:
                data, addr = self.sock.recvfrom(65535)
            except (socket.timeout, BlockingIOError):
                data = None
            except OSError:
                return
            if data:
                self.gcs = addr
                for m in self.ep.parse(data):
                    if self.drop("in", m):
                        continue
                    replies = self.missions.handle(m, now, addr) + self.params.handle(m, addr) + self.command(m)
                    self.out.extend((addr, r) for r in replies)
            self.out.extend(self.missions.tick(now))
            for _ in range(min(len(self.out), 40)):  # paced: a parameter list must not flood the socket
                addr, m = self.out.popleft()
                if not self.drop("out", m):
                    try:
                        self.sock.sendto(self.ep.pack(m), addr)
                    except OSError:
                        pass

    def stop(self):
        self.stopped.set()
        self.join(2)
        self.sock.close()


@pytest.fixture
def link():
    client = MavClient(local=("127.0.0.1", 0))
    veh = TinyVehicle(gcs=client.local_address, garbage=True)
    veh.start()
    try:
        yield client, veh
    finally:
        veh.stop()
        client.close()


def test_loopback_mission_params_commands(link):
    client, veh = link
    hb = client.wait_heartbeat(3.0)
    assert hb.autopilot == MAV.MAV_AUTOPILOT_PX4 and client.vehicle_address == veh.addr
    items = plan(5)
    client.upload(items, MISSION, timeout=5)
    assert veh.missions.missions[MISSION] == tuple(it.replace(current=0) for it in items)
    assert [i.replace(current=0) for i in client.download(MISSION, timeout=5)] == \
        [i.replace(current=0) for i in items]
    fence = [circle(0, inclusion=True, radius=50), circle(1, radius=2)]
    client.upload(fence, FENCE, timeout=5)
    assert client.download(FENCE, timeout=5) == [f.replace(current=0) for f in fence]
    bad = plan(3)
    bad[2] = bad[2].replace(frame=MAV.MAV_FRAME_LOCAL_ENU)
    with pytest.raises(MissionError) as exc:
        client.upload(bad, MISSION, timeout=5, validate=False)
    assert exc.value.result_name == "MAV_MISSION_UNSUPPORTED_FRAME" and "frame" in str(exc.value)
    assert len(veh.missions.missions[MISSION]) == 5  # unchanged
    client.clear(MISSION, timeout=5)
    assert veh.missions.missions[MISSION] == ()

    values = client.params_list(timeout=5)
    assert len(values) == veh.params.count and values["CTRL_LAW"] == 3 and values["TR_SL"] == pytest.approx(0.7)
    assert client.param_set("TR_K1", 1.25) == 1.25 and veh.params.params.translation.k1 == 1.25
    assert client.param_set("CTRL_LAW", 0) == 0 and veh.params.params.controller == "stc"
    with pytest.raises(ParamRefused) as pexc:
        client.param_set("TR_K1", 1e6)
    assert pexc.value.value == 1.25 and "TR_K1" in pexc.value.reason
    with pytest.raises(ParamRefused):
        client.param_get("NO_SUCH_PARAM", timeout=1.0)
    assert client.command_long(MAV.MAV_CMD_COMPONENT_ARM_DISARM, 1, timeout=2) == MAV.MAV_RESULT_ACCEPTED
    assert client.command_long(12345, timeout=2) == MAV.MAV_RESULT_UNSUPPORTED
    av = client.request_message(148, timeout=2)
    assert av.get_type() == "AUTOPILOT_VERSION" and av.capabilities & MAV.MAV_PROTOCOL_CAPABILITY_MISSION_FENCE
    assert client.bad_packets > 0  # the vehicle's garbage was counted, not raised
    assert veh.missions.errors == 0 and veh.params.errors == 0


def test_loopback_upload_survives_lost_messages():
    dropped = collections.Counter()

    def drop(direction, m):
        t = m.get_type()
        key = (direction, t, getattr(m, "seq", getattr(m, "type", None)))
        rule = key in {("out", "MISSION_REQUEST_INT", 0), ("in", "MISSION_ITEM_INT", 2), ("out", "MISSION_ACK", 0)}
        if rule and dropped[key] == 0:
            dropped[key] += 1
            return True
        return False

    client = MavClient(local=("127.0.0.1", 0))
    veh = TinyVehicle(gcs=client.local_address, drop=drop)
    veh.start()
    try:
        client.wait_heartbeat(3.0)
        items = plan(6)
        client.upload(items, MISSION, timeout=10)       # a hang guard only (benchmarks/mission_transfer.py)
        assert veh.missions.missions[MISSION] == tuple(it.replace(current=0) for it in items)
        assert sum(dropped.values()) == 3
    finally:
        veh.stop()
        client.close()


def test_remote_mode_and_no_vehicle_error():
    veh = TinyVehicle()  # silent until someone talks to it
    veh.start()
    try:
        with MavClient(local=None, remote=veh.addr) as client:
            client.wait_heartbeat(3.0)
            assert client.param_get("RT_K1") == pytest.approx(2.0)
    finally:
        veh.stop()
    with MavClient(local=("127.0.0.1", 0)) as lonely:
        port = lonely.local_address[1]
        with pytest.raises(NoVehicle, match=rf"no vehicle heard on udp 127.0.0.1:{port} within 0.3 s: "
                                            r"is `l1quad sitl` running\?"):
            lonely.wait_heartbeat(0.3)
    assert INT32_MAX == 2**31 - 1


def test_loopback_vehicle_cancels_when_an_item_never_arrives():
    client = MavClient(local=("127.0.0.1", 0))
    veh = TinyVehicle(gcs=client.local_address,
                      drop=lambda d, m: d == "in" and m.get_type() == "MISSION_ITEM_INT" and m.seq == 1)
    veh.start()
    try:
        client.wait_heartbeat(3.0)
        with pytest.raises(MissionError) as exc:        # the vehicle cancels, before the client's 10 s would (a hang
            client.upload(plan(3), MISSION, timeout=10)  # guard only; how soon: benchmarks/mission_transfer.py)
        assert exc.value.result_name == "MAV_MISSION_OPERATION_CANCELLED"
        assert any("item 1 not received" in t for t in exc.value.statustexts)
        assert veh.missions.missions[MISSION] == () and not veh.missions.busy
    finally:
        veh.stop()
        client.close()
