"""A pymavlink ground station against the real vehicle (`l1quad sitl`: simulator and autopilot processes), on a
free UDP port as QGroundControl listens on 14550: parameters, missions and fences, commands, modes, streams, each
protocol path with its error answer."""
from __future__ import annotations

import math
import os
import select
import struct
import time

os.environ.setdefault("MAVLINK20", "1")

import pytest  # noqa: E402
from pymavlink import mavutil  # noqa: E402

from testing.sitlproc import SitlProcess, free_udp_port  # noqa: E402
from sitl.plant.vehicle import load_vehicle  # noqa: E402

pytestmark = pytest.mark.integration

M = mavutil.mavlink  # the dialect module pymavlink uses for this connection (common, MAVLink 2)
SPEED = 6.0  # vehicle clock x6: a takeoff and a landing take a couple of seconds of wall time
HOME = (47.397742, 8.545594, 488.0)


def px4_mode(main, sub=0):
    return (main << 16) | (sub << 24)


AUTO_LOITER, AUTO_MISSION, AUTO_TAKEOFF, AUTO_LAND = px4_mode(4, 3), px4_mode(4, 4), px4_mode(4, 2), px4_mode(4, 6)


class Gcs:
    """A minimal ground station on pymavlink: listens like QGC, keeps every STATUSTEXT, waits for replies."""

    def __init__(self, port):
        self.m = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=255, source_component=190,
                                            dialect="common")
        self.texts: list[str] = []
        self._chunks: dict[int, dict[int, str]] = {}
        self.seen: dict[str, int] = {}
        self.vehicle_ms = 0  # the latest time_boot_ms heard (ATTITUDE, LOCAL_POSITION_NED, ...): the vehicle's clock

    def close(self):
        self.m.close()

    def send(self, msg):
        self.m.mav.send(msg)

    def recv(self, types, timeout=5.0, cond=None):
        """The next message of `types` (a name or a tuple) satisfying `cond`, or None after `timeout` s."""
        types = (types,) if isinstance(types, str) else tuple(types)
        end = time.monotonic() + timeout
        while True:
            msg = self.m.recv_msg()
            if msg is None:
                left = end - time.monotonic()
                if left <= 0:
                    return None
                select.select([self.m.fd], [], [], min(left, 0.05))
                continue
            t = msg.get_type()
            if t == "BAD_DATA" or msg.get_srcSystem() != 1:
                continue
            self.seen[t] = self.seen.get(t, 0) + 1
            self.vehicle_ms = max(self.vehicle_ms, getattr(msg, "time_boot_ms", 0))
            if t == "STATUSTEXT":  # MAVLink 2 chunks (id != 0) reassembled; the last chunk is short
                if not msg.id:
                    self.texts.append(msg.text)
                else:
                    parts = self._chunks.setdefault(msg.id, {})
                    parts[msg.chunk_seq] = msg.text
                    if len(msg.text) < 50:
                        self.texts.append("".join(parts[k] for k in sorted(parts)))
                        del self._chunks[msg.id]
            if t in types and (cond is None or cond(msg)):
                return msg

    def drain(self, seconds=0.0):
        self.recv((), seconds)

    def texts_since(self, n):
        return " | ".join(self.texts[n:])

    # -- commands
    def command_long(self, cmd, *params, timeout=3.0):
        p = [float(x) for x in params] + [0.0] * (7 - len(params))
        self.send(M.MAVLink_command_long_message(1, 1, cmd, 0, *p))
        ack = self.recv("COMMAND_ACK", timeout, lambda m: m.command == cmd)
        assert ack is not None, f"no COMMAND_ACK for command {cmd}"
        assert ack.target_system == 255 and ack.target_component == 190  # addressed back to us
        return ack.result

    def command_int(self, cmd, frame, params=(), x=0, y=0, z=0.0, timeout=3.0):
        p = [float(v) for v in params] + [0.0] * (4 - len(params))
        self.send(M.MAVLink_command_int_message(1, 1, frame, cmd, 0, 0, *p, x, y, z))
        ack = self.recv("COMMAND_ACK", timeout, lambda m: m.command == cmd)
        assert ack is not None, f"no COMMAND_ACK for COMMAND_INT {cmd}"
        return ack.result

    def refused(self, cmd, *params, expect, text=None):
        """Send `cmd`, expect the result `expect` and (if `text`) a STATUSTEXT containing it."""
        n = len(self.texts)
        assert self.command_long(cmd, *params) == expect
        if text is not None:
            self.wait_text(text, n)

    def wait_text(self, text, since, timeout=2.0):
        """Wait until a (reassembled) STATUSTEXT received after the `since`-th one contains `text`."""
        end = time.monotonic() + timeout
        while text not in self.texts_since(since) and time.monotonic() < end:
            self.recv("STATUSTEXT", end - time.monotonic())
        assert text in self.texts_since(since), self.texts_since(since)

    def heartbeat(self, cond=None, timeout=5.0):
        """The autopilot's next HEARTBEAT satisfying `cond` (the camera component heartbeats too)."""
        hb = self.recv("HEARTBEAT", timeout, lambda m: m.get_srcComponent() == 1 and (cond is None or cond(m)))
        assert hb is not None, "no matching HEARTBEAT"
        return hb

    def heartbeat_now(self):
        """A HEARTBEAT asked for with MAV_CMD_REQUEST_MESSAGE: the state right now (the stream is 1 Hz)."""
        assert self.command_long(M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_HEARTBEAT) == M.MAV_RESULT_ACCEPTED
        return self.heartbeat()

    def wait_disarmed(self, timeout=30.0):
        return self.heartbeat(lambda m: not m.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED, timeout)

    def arm(self, timeout=20.0):
        end = time.monotonic() + timeout
        while True:  # the vehicle refuses until it has its first state from the simulator
            r = self.command_long(M.MAV_CMD_COMPONENT_ARM_DISARM, 1)
            if r == M.MAV_RESULT_ACCEPTED:
                return
            assert time.monotonic() < end, f"arming refused: {r} {self.texts[-3:]}"
            time.sleep(0.1)

    # -- mission protocol
    def upload(self, items, mission_type, timeout=10.0):
        """Upload raw MISSION_ITEM_INT messages; the final MISSION_ACK (checked to echo the mission type)."""
        self.send(M.MAVLink_mission_count_message(1, 1, len(items), mission_type))
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            m = self.recv(("MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_ACK"), end - time.monotonic(),
                          lambda m: m.mission_type == mission_type)
            if m is None:
                break
            if m.get_type() == "MISSION_ACK":
                return m
            assert m.get_type() == "MISSION_REQUEST_INT", "the vehicle must request MISSION_ITEM_INT"
            it = items[m.seq]
            self.send(M.MAVLink_mission_item_int_message(1, 1, m.seq, it.frame, it.command, it.current,
                                                         it.autocontinue, it.param1, it.param2, it.param3,
                                                         it.param4, it.x, it.y, it.z, mission_type))
        raise AssertionError("upload: no final MISSION_ACK")

    def download(self, mission_type):
        self.send(M.MAVLink_mission_request_list_message(1, 1, mission_type))
        count = self.recv(("MISSION_COUNT",), 3.0, lambda m: m.mission_type == mission_type)
        assert count is not None, "no MISSION_COUNT"
        out = []
        for seq in range(count.count):
            for _ in range(5):
                self.send(M.MAVLink_mission_request_int_message(1, 1, seq, mission_type))
                it = self.recv("MISSION_ITEM_INT", 1.0,
                               lambda m, seq=seq: m.seq == seq and m.mission_type == mission_type)
                if it is not None:
                    break
            assert it is not None, f"item {seq} never came"
            out.append(it)
        self.send(M.MAVLink_mission_ack_message(1, 1, M.MAV_MISSION_ACCEPTED, mission_type))
        return out


def item(seq, command, frame, p1=0.0, p2=0.0, p3=0.0, p4=0.0, lat=None, lon=None, z=0.0, mission_type=0,
         x=None, y=None):
    x = int(round(lat * 1e7)) if lat is not None else (x or 0)
    y = int(round(lon * 1e7)) if lon is not None else (y or 0)
    return M.MAVLink_mission_item_int_message(1, 1, seq, frame, command, int(seq == 0), 1, p1, p2, p3, p4, x, y, z,
                                              mission_type)


def fields(m):
    """The fields of a MISSION_ITEM_INT that a round trip must keep (NaN made comparable)."""
    vals = (m.seq, m.frame, m.command, m.current, m.autocontinue, m.param1, m.param2, m.param3, m.param4, m.x, m.y,
            m.z, m.mission_type)
    return tuple("nan" if isinstance(v, float) and math.isnan(v) else v for v in vals)


REL = M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT


def mission_items():
    return [item(0, M.MAV_CMD_NAV_TAKEOFF, REL, p4=math.nan, lat=HOME[0], lon=HOME[1], z=5.0),
            item(1, M.MAV_CMD_DO_CHANGE_SPEED, M.MAV_FRAME_MISSION, 1, 3.0, -1, 0, z=math.nan),
            item(2, M.MAV_CMD_NAV_WAYPOINT, REL, 0.5, 1.0, 0, math.nan, lat=47.3978, lon=8.5456, z=5.0),
            item(3, M.MAV_CMD_NAV_LOITER_TURNS, REL, 1, 0, 4.0, 0, lat=47.39785, lon=8.5457, z=6.0),
            item(4, M.MAV_CMD_NAV_LAND, REL, 0, 0, 0, math.nan, lat=HOME[0], lon=HOME[1], z=0.0)]


def fence_items():
    F = M.MAV_MISSION_TYPE_FENCE
    G = M.MAV_FRAME_GLOBAL_INT
    poly = [(47.3981, 8.5450), (47.3981, 8.5452), (47.3983, 8.5452), (47.3983, 8.5450)]
    out = [item(0, M.MAV_CMD_NAV_FENCE_CIRCLE_EXCLUSION, G, 3.0, lat=47.3979, lon=8.5457, mission_type=F),
           item(1, M.MAV_CMD_NAV_FENCE_CIRCLE_INCLUSION, G, 120.0, lat=HOME[0], lon=HOME[1], mission_type=F)]
    out += [item(2 + k, M.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_EXCLUSION, G, 4, lat=a, lon=b, mission_type=F)
            for k, (a, b) in enumerate(poly)]
    out.append(item(6, M.MAV_CMD_NAV_FENCE_RETURN_POINT, G, lat=47.3976, lon=8.5455, z=500.0, mission_type=F))
    for it in out:
        it.current = 0
    return out


@pytest.fixture(scope="module")
def gcs(tmp_path_factory):
    port = free_udp_port()
    log = tmp_path_factory.mktemp("sitl") / "sitl.log"
    sitl = SitlProcess([port], speed=SPEED, log=log).start()
    g = Gcs(port)
    try:
        hb = g.recv("HEARTBEAT", 60.0, lambda m: m.get_srcComponent() == 1)
        assert hb is not None, f"no HEARTBEAT from the vehicle: {log.read_text()[-2000:]}"
        g.arm_ready = g.recv("LOCAL_POSITION_NED", 30.0) is not None  # the simulator's state has arrived
        yield g
    finally:
        g.close()
        sitl.stop()


# ---- identity and streams ------------------------------------------------------------------------------------

def test_heartbeat_is_a_px4_quadrotor_in_auto_loiter(gcs):
    hb = gcs.heartbeat()
    assert hb.type == M.MAV_TYPE_QUADROTOR
    assert hb.autopilot == M.MAV_AUTOPILOT_PX4
    assert hb.base_mode & M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    assert not hb.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED
    assert hb.custom_mode == AUTO_LOITER
    assert hb.system_status == M.MAV_STATE_STANDBY
    assert hb.get_srcComponent() == 1 and hb.mavlink_version == 3
    assert hb.get_msgbuf()[0] == 0xFD  # MAVLink 2


def test_autopilot_version_on_request_message(gcs):
    assert gcs.command_long(M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_AUTOPILOT_VERSION) == M.MAV_RESULT_ACCEPTED
    v = gcs.recv("AUTOPILOT_VERSION", 3.0)
    assert v is not None
    caps = v.capabilities
    for name in ("MISSION_INT", "COMMAND_INT", "MISSION_FENCE", "PARAM_FLOAT", "MAVLINK2", "MISSION_RALLY",
                 "PARAM_ENCODE_BYTEWISE"):
        assert caps & getattr(M, f"MAV_PROTOCOL_CAPABILITY_{name}"), name
    assert not caps & M.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST  # bytewise, not both
    assert v.flight_sw_version != 0 and v.uid != 0
    # the legacy request answers the same message
    assert gcs.command_long(M.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES, 1) == M.MAV_RESULT_ACCEPTED
    assert gcs.recv("AUTOPILOT_VERSION", 3.0).capabilities == caps


def test_streams_arrive_with_the_vehicle_on_the_ground_at_home(gcs):
    want = ("SYS_STATUS", "ATTITUDE", "LOCAL_POSITION_NED", "GLOBAL_POSITION_INT", "HOME_POSITION",
            "EXTENDED_SYS_STATE", "MISSION_CURRENT", "VFR_HUD")
    got = {}
    end = time.monotonic() + 5.0
    while len(got) < len(want) and time.monotonic() < end:
        m = gcs.recv(want, end - time.monotonic(), lambda m: m.get_type() not in got)
        if m is not None:
            got[m.get_type()] = m
    assert set(got) == set(want), f"missing {set(want) - set(got)}"
    s = got["SYS_STATUS"]
    gps = M.MAV_SYS_STATUS_SENSOR_GPS
    assert s.onboard_control_sensors_present & gps and s.onboard_control_sensors_health & gps
    assert s.onboard_control_sensors_health & M.MAV_SYS_STATUS_PREARM_CHECK  # ready to arm
    assert got["EXTENDED_SYS_STATE"].landed_state == M.MAV_LANDED_STATE_ON_GROUND
    h = got["HOME_POSITION"]
    assert (h.latitude, h.longitude, h.altitude) == (int(HOME[0] * 1e7), int(HOME[1] * 1e7), int(HOME[2] * 1000))
    g = got["GLOBAL_POSITION_INT"]
    # the CG stands on its gear, rest_z_m (0.149 m) above the ground at home (docs/ground.md): that, or 0 for an
    # autopilot that takes home at the standing vehicle as PX4 does, give or take 0.1 m
    rest_m = load_vehicle().rest_z_m()
    assert abs(g.lat - h.latitude) < 20 and abs(g.lon - h.longitude) < 20
    assert -100 < g.relative_alt < 1000 * rest_m + 100
    lp = got["LOCAL_POSITION_NED"]
    assert math.hypot(lp.x, lp.y) < 0.1 and -rest_m - 0.1 < lp.z < 0.1
    mc = got["MISSION_CURRENT"]
    assert mc.mission_state in (M.MISSION_STATE_NO_MISSION, M.MISSION_STATE_NOT_STARTED)


def _rate(gcs, name, seconds, tries=5):
    """Messages `name` per second of wall time over a window of `seconds` in which the vehicle kept its pace.

    The streams are scheduled on the wall clock by the autopilot's loop, and `l1quad sitl` runs lockstep paced at
    x SPEED: a machine that starves the loop (both cores taken by the other test worker's processes: 16.5 of 50 Hz
    once in CI) holds the vehicle clock back with every stream. The vehicle clock's advance over the window says
    whether the loop ran (at least 0.7 x SPEED: the pacing's own slack is far below that); a window in which it did
    not is measured again."""
    paces = []
    for _ in range(tries):
        gcs.drain(0.2)  # let the new interval take effect
        n0, v0, t0 = gcs.seen.get(name, 0), gcs.vehicle_ms, time.monotonic()
        gcs.drain(seconds)
        wall = time.monotonic() - t0
        paces.append((gcs.vehicle_ms - v0) / 1000.0 / wall)
        if paces[-1] >= 0.7 * SPEED:
            return (gcs.seen.get(name, 0) - n0) / wall
    pytest.fail(f"the vehicle clock ran at x{max(paces):.2f} at best in {tries} windows, paced at x{SPEED:g}: "
                f"the machine starved the vehicle ({paces})")


def test_set_message_interval_changes_the_measured_rate(gcs):
    mid = M.MAVLINK_MSG_ID_ATTITUDE
    # 2 s windows and the 50 Hz stream's floor at 30: a stream late by more than an interval goes on from now, much
    # as PX4's does (no burst to catch up), so a stall of the vehicle's loop on a loaded machine drops messages (39
    # in 1 s once in CI); 30 is still three times the default
    assert 6 <= _rate(gcs, "ATTITUDE", 2.0) <= 13  # the default 10 Hz
    try:
        assert gcs.command_long(M.MAV_CMD_SET_MESSAGE_INTERVAL, mid, 20000) == M.MAV_RESULT_ACCEPTED  # 50 Hz
        assert 30 <= _rate(gcs, "ATTITUDE", 2.0) <= 60
        assert gcs.command_long(M.MAV_CMD_SET_MESSAGE_INTERVAL, mid, -1) == M.MAV_RESULT_ACCEPTED  # off
        assert _rate(gcs, "ATTITUDE", 0.7) == 0
    finally:
        assert gcs.command_long(M.MAV_CMD_SET_MESSAGE_INTERVAL, mid, 0) == M.MAV_RESULT_ACCEPTED  # default
    assert 6 <= _rate(gcs, "ATTITUDE", 2.0) <= 13
    # errors: a message that is not streamed, a non-finite interval
    n = len(gcs.texts)
    assert gcs.command_long(M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_PARAM_VALUE, 1000) == \
        M.MAV_RESULT_UNSUPPORTED
    assert gcs.command_long(M.MAV_CMD_SET_MESSAGE_INTERVAL, mid, math.nan) == M.MAV_RESULT_DENIED
    gcs.wait_text("cannot be streamed", n)


def test_request_message_sends_one_and_refuses_unknown_ids(gcs):
    assert gcs.command_long(M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_HOME_POSITION) == M.MAV_RESULT_ACCEPTED
    assert gcs.recv("HOME_POSITION", 1.0) is not None
    gcs.refused(M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_CAMERA_INFORMATION, expect=M.MAV_RESULT_UNSUPPORTED,
                text="not available")


def test_ping_is_answered_to_its_sender(gcs):
    t_us = int(time.time() * 1e6)
    gcs.send(M.MAVLink_ping_message(t_us, 77, 0, 0))
    pong = gcs.recv("PING", 2.0, lambda m: m.seq == 77)
    assert pong is not None and pong.time_usec == t_us
    assert (pong.target_system, pong.target_component) == (255, 190)


# ---- parameters -------------------------------------------------------------------------------------------

def _param_list(gcs):
    gcs.send(M.MAVLink_param_request_list_message(1, 1))
    values, counts, indices = {}, set(), []
    while True:
        m = gcs.recv("PARAM_VALUE", 2.0)
        if m is None:
            break
        values[m.param_id] = m
        counts.add(m.param_count)
        indices.append(m.param_index)
        if len(values) == m.param_count:
            break
    return values, counts, indices


def test_parameter_list_is_complete_and_consistent(gcs):
    values, counts, indices = _param_list(gcs)
    assert len(counts) == 1, f"param_count differs between PARAM_VALUEs: {counts}"
    count = counts.pop()
    assert count == len(values) > 20
    assert sorted(indices) == list(range(count))  # each index once
    for name in values:
        assert 1 <= len(name) <= 16 and name.replace("_", "").isalnum() and name == name.upper(), name
    for name in ("TR_K1", "TR_K2", "RT_K1", "CTRL_LAW", "MPC_XY_CRUISE", "GUID_CR", "MIS_TIMED"):
        assert name in values
    assert values["TR_K1"].param_type == M.MAV_PARAM_TYPE_REAL32
    law = values["CTRL_LAW"]
    assert law.param_type == M.MAV_PARAM_TYPE_INT32
    assert struct.unpack("<i", struct.pack("<f", law.param_value))[0] == 3  # bytewise INT32: l1-nftstc
    # read back one by index and one by name
    gcs.send(M.MAVLink_param_request_read_message(1, 1, b"", 0))
    m = gcs.recv("PARAM_VALUE", 2.0, lambda m: m.param_index == 0)
    assert m is not None and m.param_count == count


def test_set_a_gain_and_read_it_back(gcs):
    def read(name):
        gcs.send(M.MAVLink_param_request_read_message(1, 1, name.encode(), -1))
        m = gcs.recv("PARAM_VALUE", 2.0, lambda m: m.param_id == name)
        assert m is not None
        return m

    old = read("TR_K1").param_value
    try:
        gcs.send(M.MAVLink_param_set_message(1, 1, b"TR_K1", 1.25, M.MAV_PARAM_TYPE_REAL32))
        echo = gcs.recv("PARAM_VALUE", 2.0, lambda m: m.param_id == "TR_K1")
        assert echo is not None and echo.param_value == pytest.approx(1.25)
        back = read("TR_K1")
        assert back.param_value == pytest.approx(1.25) and back.param_index == echo.param_index
    finally:
        gcs.send(M.MAVLink_param_set_message(1, 1, b"TR_K1", old, M.MAV_PARAM_TYPE_REAL32))
        assert gcs.recv("PARAM_VALUE", 2.0, lambda m: m.param_id == "TR_K1").param_value == pytest.approx(old)


def test_refused_parameter_sets_answer_the_old_value_and_a_statustext(gcs):
    for value, why in ((1000.0, "outside"), (math.nan, "not a finite number")):
        n = len(gcs.texts)
        gcs.send(M.MAVLink_param_set_message(1, 1, b"TR_K1", value, M.MAV_PARAM_TYPE_REAL32))
        m = gcs.recv("PARAM_VALUE", 2.0, lambda m: m.param_id == "TR_K1")
        assert m is not None and m.param_value == pytest.approx(1.0)  # Table 2's k1 stays
        gcs.wait_text(why, n)
        assert "TR_K1" in gcs.texts_since(n)
    # the wrong type for an INT32 parameter: old value and the reason
    n = len(gcs.texts)
    gcs.send(M.MAVLink_param_set_message(1, 1, b"MIS_TIMED", 1.0, M.MAV_PARAM_TYPE_REAL32))
    m = gcs.recv("PARAM_VALUE", 2.0, lambda m: m.param_id == "MIS_TIMED")
    assert m is not None and m.param_type == M.MAV_PARAM_TYPE_INT32 and m.param_value == 0.0
    gcs.wait_text("INT32", n)
    # an unknown name: no PARAM_VALUE, a STATUSTEXT
    n = len(gcs.texts)
    gcs.send(M.MAVLink_param_request_read_message(1, 1, b"NO_SUCH_PARAM", -1))
    assert gcs.recv("PARAM_VALUE", 0.5, lambda m: m.param_id == "NO_SUCH_PARAM") is None
    gcs.wait_text("unknown parameter NO_SUCH_PARAM", n)  # said on the next GCS tick, later on a loaded machine


# ---- missions and fences -----------------------------------------------------------------------------------

def test_mission_and_fence_round_trip_equal(gcs):
    for items, mt in ((mission_items(), M.MAV_MISSION_TYPE_MISSION), (fence_items(), M.MAV_MISSION_TYPE_FENCE)):
        ack = gcs.upload(items, mt)
        assert ack.type == M.MAV_MISSION_ACCEPTED and ack.mission_type == mt
        assert ack.target_system == 255 and ack.target_component == 190
        back = gcs.download(mt)
        assert [fields(m) for m in back] == [fields(m) for m in items]
    mc = gcs.recv("MISSION_CURRENT", 3.0)
    assert mc.total == len(mission_items()) and mc.mission_state == M.MISSION_STATE_NOT_STARTED
    # an empty rally list downloads as zero items
    assert gcs.download(M.MAV_MISSION_TYPE_RALLY) == []


def test_unsupported_mission_item_is_refused_and_the_old_mission_kept(gcs):
    old = mission_items()
    assert gcs.upload(old, M.MAV_MISSION_TYPE_MISSION).type == M.MAV_MISSION_ACCEPTED
    bad = mission_items()
    bad[2] = item(2, M.MAV_CMD_NAV_VTOL_TAKEOFF, REL, lat=HOME[0], lon=HOME[1], z=5.0)  # not for a quadrotor
    n = len(gcs.texts)
    ack = gcs.upload(bad, M.MAV_MISSION_TYPE_MISSION)
    assert ack.type == M.MAV_MISSION_UNSUPPORTED and ack.mission_type == M.MAV_MISSION_TYPE_MISSION
    gcs.wait_text("not supported", n)
    assert [fields(m) for m in gcs.download(M.MAV_MISSION_TYPE_MISSION)] == [fields(m) for m in old]
    # a mission item in the fence plan, and a bad frame: refused with their results, fence kept
    fence = gcs.download(M.MAV_MISSION_TYPE_FENCE)
    wrong = [item(0, M.MAV_CMD_NAV_WAYPOINT, REL, lat=HOME[0], lon=HOME[1], z=5.0,
                  mission_type=M.MAV_MISSION_TYPE_FENCE)]
    assert gcs.upload(wrong, M.MAV_MISSION_TYPE_FENCE).type == M.MAV_MISSION_UNSUPPORTED
    frame = [item(0, M.MAV_CMD_NAV_WAYPOINT, M.MAV_FRAME_BODY_FRD, z=5.0)]
    assert gcs.upload(frame, M.MAV_MISSION_TYPE_MISSION).type == M.MAV_MISSION_UNSUPPORTED_FRAME
    assert [fields(m) for m in gcs.download(M.MAV_MISSION_TYPE_FENCE)] == [fields(m) for m in fence]


def test_mission_protocol_errors(gcs):
    n = len(gcs.texts)
    # a mission type that does not exist
    gcs.send(M.MAVLink_mission_count_message(1, 1, 1, 7))
    ack = gcs.recv("MISSION_ACK", 2.0)
    assert ack.type == M.MAV_MISSION_UNSUPPORTED and ack.mission_type == 7
    # more items than the vehicle stores
    gcs.send(M.MAVLink_mission_count_message(1, 1, 60000, 0))
    assert gcs.recv("MISSION_ACK", 2.0).type == M.MAV_MISSION_NO_SPACE
    # a download request beyond the list
    gcs.send(M.MAVLink_mission_request_list_message(1, 1, 0))
    count = gcs.recv("MISSION_COUNT", 2.0).count
    gcs.send(M.MAVLink_mission_request_int_message(1, 1, count + 3, 0))
    assert gcs.recv("MISSION_ACK", 2.0).type == M.MAV_MISSION_INVALID_SEQUENCE
    # an item with nobody uploading
    gcs.send(item(0, M.MAV_CMD_NAV_WAYPOINT, REL, lat=HOME[0], lon=HOME[1], z=5.0))
    assert gcs.recv("MISSION_ACK", 2.0).type == M.MAV_MISSION_ERROR
    # partial lists
    gcs.send(M.MAVLink_mission_write_partial_list_message(1, 1, 0, 1, 0))
    assert gcs.recv("MISSION_ACK", 2.0).type == M.MAV_MISSION_UNSUPPORTED
    gcs.wait_text("partial", n)
    texts = gcs.texts_since(n)
    assert "mission type 7 is not supported" in texts and "exceeds capacity" in texts and "partial" in texts
    # clearing one plan type leaves the others
    gcs.send(M.MAVLink_mission_clear_all_message(1, 1, M.MAV_MISSION_TYPE_FENCE))
    ack = gcs.recv("MISSION_ACK", 2.0)
    assert ack.type == M.MAV_MISSION_ACCEPTED and ack.mission_type == M.MAV_MISSION_TYPE_FENCE
    assert gcs.download(M.MAV_MISSION_TYPE_FENCE) == [] and len(gcs.download(M.MAV_MISSION_TYPE_MISSION)) == 5


# ---- commands, arming, modes --------------------------------------------------------------------------------

def test_unsupported_commands_are_answered_unsupported(gcs):
    gcs.refused(M.MAV_CMD_DO_SET_SERVO, 1, 1500, expect=M.MAV_RESULT_UNSUPPORTED, text="not supported")
    gcs.refused(31010, expect=M.MAV_RESULT_UNSUPPORTED, text="command 31010")  # a user command id
    assert gcs.command_int(M.MAV_CMD_DO_REPOSITION, M.MAV_FRAME_GLOBAL_INT, (-1, 0, 0, math.nan),
                           int(HOME[0] * 1e7), int(HOME[1] * 1e7), 500.0) == M.MAV_RESULT_UNSUPPORTED
    # commands for another system or component are not ours to answer
    gcs.send(M.MAVLink_command_long_message(2, 1, M.MAV_CMD_DO_SET_SERVO, 0, 0, 0, 0, 0, 0, 0, 0))
    gcs.send(M.MAVLink_command_long_message(1, 42, M.MAV_CMD_DO_SET_SERVO, 0, 0, 0, 0, 0, 0, 0, 0))
    assert gcs.recv("COMMAND_ACK", 0.5) is None


def test_arming_refused_with_a_reason_while_not_ready_then_accepted(gcs):
    assert gcs.arm_ready
    gcs.send(M.MAVLink_mission_count_message(1, 1, 3, 0))  # start an upload and leave it hanging
    assert gcs.recv("MISSION_REQUEST_INT", 2.0) is not None
    n = len(gcs.texts)
    assert gcs.command_long(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_TEMPORARILY_REJECTED
    gcs.wait_text("mission upload is in progress", n)
    assert gcs.command_long(M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_SYS_STATUS) == M.MAV_RESULT_ACCEPTED
    s = gcs.recv("SYS_STATUS", 2.0)
    assert not s.onboard_control_sensors_health & M.MAV_SYS_STATUS_PREARM_CHECK  # not ready, and says so
    gcs.send(M.MAVLink_mission_ack_message(1, 1, M.MAV_MISSION_OPERATION_CANCELLED, 0))  # we give up
    gcs.drain(0.2)
    gcs.refused(M.MAV_CMD_COMPONENT_ARM_DISARM, 7, expect=M.MAV_RESULT_DENIED, text="param1 must be")
    try:
        assert gcs.command_long(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_ACCEPTED
        hb = gcs.heartbeat_now()
        assert hb.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED and hb.system_status == M.MAV_STATE_ACTIVE
        assert gcs.command_long(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_ACCEPTED  # already armed
        assert gcs.recv("EXTENDED_SYS_STATE", 2.0).landed_state == M.MAV_LANDED_STATE_ON_GROUND
    finally:
        assert gcs.command_long(M.MAV_CMD_COMPONENT_ARM_DISARM, 0) == M.MAV_RESULT_ACCEPTED  # on the ground
    hb = gcs.heartbeat_now()
    assert not hb.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED and hb.system_status == M.MAV_STATE_STANDBY


def test_do_set_mode_px4_custom_modes_takeoff_hold_land(gcs):
    S = M.MAV_CMD_DO_SET_MODE
    CUSTOM = M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    assert gcs.command_long(S, CUSTOM, 4, 3) == M.MAV_RESULT_ACCEPTED  # AUTO.LOITER disarmed
    gcs.refused(S, CUSTOM, 4, 2, expect=M.MAV_RESULT_DENIED, text="arm first")  # AUTO.TAKEOFF disarmed
    gcs.refused(S, CUSTOM, 1, 0, expect=M.MAV_RESULT_UNSUPPORTED, text="not supported")  # MANUAL
    gcs.refused(S, M.MAV_MODE_FLAG_AUTO_ENABLED, 0, 0, expect=M.MAV_RESULT_UNSUPPORTED, text="custom modes")
    gcs.arm()
    try:
        assert gcs.command_long(S, CUSTOM, 4, 2) == M.MAV_RESULT_ACCEPTED
        assert gcs.heartbeat_now().custom_mode == AUTO_TAKEOFF
        # MIS_TAKEOFF_ALT (2.5 m); then AUTO.TAKEOFF hands over to AUTO.LOITER, in the air
        hb = gcs.heartbeat(lambda m: m.custom_mode == AUTO_LOITER, 15.0)
        assert hb.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED
        lp = gcs.recv("LOCAL_POSITION_NED", 2.0)
        assert lp.z == pytest.approx(-2.5, abs=0.5)
        assert gcs.recv("EXTENDED_SYS_STATE", 2.0).landed_state == M.MAV_LANDED_STATE_IN_AIR
        gcs.refused(M.MAV_CMD_COMPONENT_ARM_DISARM, 0, expect=M.MAV_RESULT_DENIED, text="in flight")
        assert gcs.command_long(S, CUSTOM, 4, 6) == M.MAV_RESULT_ACCEPTED  # AUTO.LAND
        assert gcs.heartbeat_now().custom_mode == AUTO_LAND
        gcs.wait_disarmed(30.0)  # lands and disarms by itself
    finally:
        gcs.command_long(M.MAV_CMD_COMPONENT_ARM_DISARM, 0, 21196)  # force, should the flight have failed
    assert gcs.recv("EXTENDED_SYS_STATE", 2.0).landed_state == M.MAV_LANDED_STATE_ON_GROUND


def test_command_int_takeoff_in_the_relative_frame_and_land(gcs):
    gcs.arm()
    try:
        res = gcs.command_int(M.MAV_CMD_NAV_TAKEOFF, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, (0, 0, 0, math.nan),
                              int(HOME[0] * 1e7), int(HOME[1] * 1e7), 4.0)
        assert res == M.MAV_RESULT_ACCEPTED
        assert gcs.heartbeat_now().custom_mode == AUTO_TAKEOFF
        gcs.heartbeat(lambda m: m.custom_mode == AUTO_LOITER and m.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED, 15.0)
        lp = gcs.recv("LOCAL_POSITION_NED", 2.0)
        assert lp.z == pytest.approx(-4.0, abs=0.5)  # 4 m above home, not 4 m AMSL
        g = gcs.recv("GLOBAL_POSITION_INT", 2.0)
        assert g.relative_alt == pytest.approx(4000, abs=500) and g.alt == pytest.approx(492000, abs=500)
        # an unsupported frame is refused, the vehicle keeps holding
        n = len(gcs.texts)
        assert gcs.command_int(M.MAV_CMD_NAV_TAKEOFF, M.MAV_FRAME_BODY_FRD, z=1.0) == M.MAV_RESULT_DENIED
        gcs.wait_text("not supported (use a global or LOCAL_NED)", n)
        assert gcs.command_int(M.MAV_CMD_DO_SET_MODE, 0, (M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 4, 6)) == \
            M.MAV_RESULT_ACCEPTED  # AUTO.LAND through COMMAND_INT
        gcs.wait_disarmed(30.0)
    finally:
        gcs.command_long(M.MAV_CMD_COMPONENT_ARM_DISARM, 0, 21196)
    assert gcs.command_int(M.MAV_CMD_REQUEST_MESSAGE, 0, (M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE,)) == \
        M.MAV_RESULT_ACCEPTED
    assert gcs.recv("EXTENDED_SYS_STATE", 2.0).landed_state == M.MAV_LANDED_STATE_ON_GROUND


def test_do_change_speed_and_mission_start_errors(gcs):
    gcs.refused(M.MAV_CMD_DO_CHANGE_SPEED, 1, 50.0, expect=M.MAV_RESULT_DENIED, text="speed must be")
    gcs.refused(M.MAV_CMD_MISSION_START, 0, 0, expect=M.MAV_RESULT_DENIED, text="arm first")
    gcs.refused(M.MAV_CMD_DO_SET_MISSION_CURRENT, 99, expect=M.MAV_RESULT_DENIED, text="no such mission item")
    gcs.refused(M.MAV_CMD_NAV_LAND, expect=M.MAV_RESULT_DENIED, text="not armed")
