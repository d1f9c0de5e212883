"""The GCS side of the autopilot in pieces, without processes: the stream table, the command table, the event-loop
hooks (`sockets()` / `serve(ready)`), and the ground client's datagram parsing."""
from __future__ import annotations

import math
import select
import socket
import time

import pytest

from autopilot.laws import control as ctl
from autopilot.gcs import streams
from autopilot.flight import Autopilot
from autopilot.gcs.server import GcsServer
from autopilot.laws.params import ControllerParams, NominalVehicle
from ground.station.mavclient import MavClient
from l1quad.mavlink.mav import MAV, Endpoint


def _server(params=None):
    return GcsServer([("127.0.0.1", 9)], Autopilot(params or ControllerParams()), log=lambda s: None)


def _state(s, time_usec, meas):
    """The vehicle state as the autopilot's step gives it to the commander and the links."""
    s.meas = meas
    s.time_usec = time_usec
    s.commander.update(time_usec * 1e-6, meas[0], meas[1])


@pytest.mark.parametrize("vehicle", [NominalVehicle(), NominalVehicle(lift_coeff=8e-5, omega_max_radps=1000.0)])
def test_vfr_hud_throttle_is_the_thrust_over_the_configured_vehicles_maximum(vehicle):
    s = _server(ControllerParams(vehicle=vehicle))
    try:
        s.meas = ((0.0, 0.0, 2.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
        hover = vehicle.mass_kg * vehicle.gravity_mps2
        s.core.diagnostics[0, ctl.D_UWRENCH] = hover
        hud = s.build("VFR_HUD")
        full = 4 * vehicle.lift_coeff * vehicle.omega_max_radps ** 2
        assert hud.throttle == round(100 * hover / full)
        s.core.diagnostics[0, ctl.D_UWRENCH] = 10 * full  # saturated
        assert s.build("VFR_HUD").throttle == 100
    finally:
        s.close()


def test_every_streamed_message_has_a_builder_and_none_before_the_first_state():
    s = _server()
    try:
        assert set(streams.DEFAULT_RATES_HZ) <= set(streams.BUILDERS)
        for name in ("ATTITUDE", "LOCAL_POSITION_NED", "GLOBAL_POSITION_INT", "VFR_HUD"):
            assert s.build(name) is None  # no vehicle state yet
        assert s.build("HEARTBEAT").autopilot == MAV.MAV_AUTOPILOT_PX4
        assert s.build("NOPE") is None
    finally:
        s.close()


def _command(s, cmd, *p, frame=None):
    params = [float(x) for x in p] + [0.0] * (7 - len(p))
    if frame is None:
        msg = MAV.MAVLink_command_long_message(1, 1, cmd, 0, *params)
        return s.command(msg, False)
    msg = MAV.MAVLink_command_int_message(1, 1, frame, cmd, 0, 0, *params[:4], int(params[4]), int(params[5]),
                                          params[6])
    return s.command(msg, True)


def test_command_table_answers_unknown_and_bad_integer_params():
    s = _server()
    try:
        assert _command(s, 31337)[0] == MAV.MAV_RESULT_UNSUPPORTED
        assert _command(s, MAV.MAV_CMD_REQUEST_MESSAGE, math.nan)[0] == MAV.MAV_RESULT_DENIED
        assert _command(s, MAV.MAV_CMD_COMPONENT_ARM_DISARM, 1)[0] == MAV.MAV_RESULT_TEMPORARILY_REJECTED
        assert _command(s, MAV.MAV_CMD_SET_MESSAGE_INTERVAL, MAV.MAVLINK_MSG_ID_VFR_HUD, 50000)[0] == \
            MAV.MAV_RESULT_ACCEPTED
        assert s.rates["VFR_HUD"] == pytest.approx(20.0)
    finally:
        s.close()


def test_serve_handles_only_the_ready_sockets():
    s = _server()
    gcs = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    gcs.bind(("127.0.0.1", 0))
    try:
        (sock,) = s.sockets()
        ep = Endpoint(255, 190)
        gcs.sendto(ep.pack(MAV.MAVLink_heartbeat_message(MAV.MAV_TYPE_GCS, 8, 0, 0, 4, 3)), sock.getsockname())
        select.select([sock], [], [], 1.0)
        s.serve([])  # not ready for this call: nothing read
        assert s.last_gcs_heartbeat is None
        s.serve([sock])
        assert s.last_gcs_heartbeat is not None
        gcs.sendto(ep.pack(MAV.MAVLink_ping_message(7, 3, 0, 0)), sock.getsockname())
        ready, _, _ = select.select(s.sockets(), [], [], 1.0)
        assert sock in ready
        s.serve(ready)
        gcs.settimeout(2.0)
        got = []
        end = time.monotonic() + 2.0
        while time.monotonic() < end and "PING" not in got:
            got += [m.get_type() for m in Endpoint(255, 190).parse(gcs.recv(65536))]
        assert "PING" in got  # answered to its sender; the sender became a peer of the streams
    finally:
        gcs.close()
        s.close()


def test_ground_client_counts_a_frame_cut_at_a_datagrams_end_once_and_reads_the_next():
    vehicle = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    vehicle.bind(("127.0.0.1", 0))
    with MavClient(local=("127.0.0.1", 0)) as c:
        ep = Endpoint(1, 1)
        hb = ep.pack(MAV.MAVLink_heartbeat_message(MAV.MAV_TYPE_QUADROTOR, 12, 0, 0, 3, 3))
        vehicle.sendto(hb[:-5], c.local_address)  # truncated: corrupt, never the start of the next datagram
        vehicle.sendto(hb, c.local_address)
        assert c.wait_heartbeat(2.0) is not None
        assert c.bad_packets == 1
    vehicle.close()


def _statustexts(c, n, timeout=2.0):
    """The client's first n reassembled STATUSTEXTs (text only), read from its socket."""
    end = time.monotonic() + timeout
    while len(c.statustexts) < n and time.monotonic() < end:
        c.recv_match("HEARTBEAT", 0.1)
    return [text for _, _, text in c.statustexts]


def test_ground_client_reads_odd_statustexts_and_counts_a_bug_of_its_own_apart_from_bad_input():
    vehicle = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    vehicle.bind(("127.0.0.1", 0))
    ep = Endpoint(1, 1)
    hb = ep.pack(MAV.MAVLink_heartbeat_message(MAV.MAV_TYPE_QUADROTOR, 12, 0, 0, 3, 3))
    first = b"x" * 50  # a whole chunk (no terminator): the text goes on in the next chunk of the same id
    odd = [MAV.MAVLink_statustext_message(4, b"bad \xff\xfe utf-8", 0, 0),  # not UTF-8: replaced, never raised
           MAV.MAVLink_statustext_message(6, first, 7, 0), MAV.MAVLink_statustext_message(6, b"end", 7, 1)]
    try:
        with MavClient(local=("127.0.0.1", 0)) as c:
            vehicle.sendto(hb, c.local_address)
            assert c.wait_heartbeat(2.0) is not None
            for m in odd:
                vehicle.sendto(ep.pack(m), c.local_address)
            assert _statustexts(c, 2) == ["bad \ufffd\ufffd utf-8", "x" * 50 + "end"]
            assert (c.internal_errors, c.bad_packets) == (0, 0)

            def broken(msg, source=None):
                raise RuntimeError("assembler bug")
            c._assembler.add = broken  # a bug in our handling of a frame that decoded well
            vehicle.sendto(ep.pack(MAV.MAVLink_statustext_message(6, b"lost", 0, 0)), c.local_address)
            vehicle.sendto(hb, c.local_address)
            assert c.recv_match("HEARTBEAT", 2.0) is not None  # the client goes on
            assert (c.internal_errors, c.bad_packets) == (1, 0), c.ep.last_internal_error
            assert c.ep.last_internal_error == "STATUSTEXT: RuntimeError: assembler bug"
    finally:
        vehicle.close()


def test_a_runs_row_carries_its_ground_clients_counters_and_a_bug_is_said_beside_the_result():
    """`l1quad run`'s row (`ground.processes.timed_row`) counts the ground client's undecodable frames and its own
    bugs apart; a run with a bug gets one line naming it (`client_error_lines`), a clean run none."""
    from types import SimpleNamespace
    from ground.processes import client_error_lines, timed_row
    vehicle = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    vehicle.bind(("127.0.0.1", 0))
    ep = Endpoint(1, 1)
    hb = ep.pack(MAV.MAVLink_heartbeat_message(MAV.MAV_TYPE_QUADROTOR, 12, 0, 0, 3, 3))
    done = SimpleNamespace(wall_time_s=1.0, watchdog_events=0, bad_packets=0, sim_link=None)
    base = {"scenario": "circle", "controller": "stc", "seed": 3, "sim_time_s": 90.0}
    try:
        with MavClient(local=("127.0.0.1", 0)) as c:
            vehicle.sendto(hb, c.local_address)
            vehicle.sendto(b"\xfd\x09garbage", c.local_address)  # a frame that does not decode: bad input
            vehicle.sendto(hb, c.local_address)
            assert c.recv_match("HEARTBEAT", 2.0) is not None and c.recv_match("HEARTBEAT", 2.0) is not None
            clean = timed_row(dict(base), done, None, 2.0, c)
            assert clean["ground_client"] == {"bad_packets": c.bad_packets, "internal_errors": 0}
            assert clean["ground_client"]["bad_packets"] >= 1 and client_error_lines([clean]) == []

            def broken(msg, source=None):
                raise RuntimeError("assembler bug")
            c._assembler.add = broken
            vehicle.sendto(ep.pack(MAV.MAVLink_statustext_message(6, b"lost", 0, 0)), c.local_address)
            vehicle.sendto(hb, c.local_address)
            assert c.recv_match("HEARTBEAT", 2.0) is not None
            row = timed_row(dict(base), done, None, 2.0, c)
    finally:
        vehicle.close()
    assert row["ground_client"]["internal_errors"] == 1
    assert row["ground_client"]["last_internal_error"] == "STATUSTEXT: RuntimeError: assembler bug"
    (line,) = client_error_lines([clean, row])
    assert line.startswith("l1quad: circle stc seed 3: 1 internal error(s)") and "assembler bug" in line


def _camera_command(s, cmd, *p, target=100):
    """COMMAND_LONG to the camera component through the server's own handler; (ACK, messages after it)."""
    sent = []

    class Link:
        def pack(self, msg, component=1):
            return (component, msg)

        def send(self, data, addr=None):
            sent.append(data)

    s.broadcast = lambda msg, component=1: sent.append((component, msg))  # the pictures go to every link
    params = [float(x) for x in p] + [0.0] * (7 - len(p))
    msg = MAV.MAVLink_command_long_message(1, target, cmd, 0, *params)
    msg._header = MAV.MAVLink_header(msg.id, srcSystem=255, srcComponent=190)
    s.handle(Link(), msg, ("127.0.0.1", 9))
    acks = [m for comp, m in sent if m.get_type() == "COMMAND_ACK"]
    assert len(acks) == 1 and all(comp == target for comp, m in sent if m.get_type() == "COMMAND_ACK")
    return acks[0].result, [m for comp, m in sent if m.get_type() != "COMMAND_ACK"]


def test_camera_component_answers_the_camera_protocol_and_geotags_pictures():
    from l1quad import geo
    s = _server()
    try:
        _state(s, 10_000, ((3.0, -4.0, 12.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.5), (0.0, 0.0, 0.0)))
        for mid in (MAV.MAVLINK_MSG_ID_CAMERA_INFORMATION, MAV.MAVLINK_MSG_ID_CAMERA_SETTINGS,
                    MAV.MAVLINK_MSG_ID_CAMERA_CAPTURE_STATUS, MAV.MAVLINK_MSG_ID_STORAGE_INFORMATION):
            res, out = _camera_command(s, MAV.MAV_CMD_REQUEST_MESSAGE, mid)
            assert res == MAV.MAV_RESULT_ACCEPTED and out[0].get_msgId() == mid
        res, out = _camera_command(s, MAV.MAV_CMD_REQUEST_CAMERA_INFORMATION, 1)  # the older request (MAVSDK)
        assert res == MAV.MAV_RESULT_ACCEPTED and out[0].flags & MAV.CAMERA_CAP_FLAGS_CAPTURE_IMAGE
        res, _ = _camera_command(s, MAV.MAV_CMD_REQUEST_MESSAGE, MAV.MAVLINK_MSG_ID_CAMERA_IMAGE_CAPTURED, 0)
        assert res == MAV.MAV_RESULT_DENIED  # no picture yet
        res, out = _camera_command(s, MAV.MAV_CMD_IMAGE_START_CAPTURE, 0, 0, 1, 1)  # one picture (MAVSDK)
        assert res == MAV.MAV_RESULT_ACCEPTED
        shot = next(m for m in out if m.get_type() == "CAMERA_IMAGE_CAPTURED")  # from the camera component
        lat, lon, alt = geo.ned_to_geodetic(3.0, 4.0, -12.0, geo.DEFAULT_HOME)  # Z-up (3, -4, 12) is NED (3, 4, -12)
        assert (shot.lat, shot.lon) == (round(lat * 1e7), round(lon * 1e7))
        assert shot.relative_alt == 12000 and shot.image_index == 0 and shot.capture_result == 1
        assert any(m.get_type() == "CAMERA_TRIGGER" and m.seq == 0 for m in out)
        res, out = _camera_command(s, MAV.MAV_CMD_REQUEST_MESSAGE, MAV.MAVLINK_MSG_ID_CAMERA_IMAGE_CAPTURED, 0)
        assert res == MAV.MAV_RESULT_ACCEPTED and out[0].image_index == 0  # a missed picture asked for again
        assert _camera_command(s, MAV.MAV_CMD_VIDEO_START_CAPTURE)[0] == MAV.MAV_RESULT_UNSUPPORTED
        assert s.camera_summary()["images"] == 1
        assert s.build("HEARTBEAT").autopilot == MAV.MAV_AUTOPILOT_PX4
        assert s.camera.heartbeat().type == MAV.MAV_TYPE_CAMERA
    finally:
        s.close()


def test_gimbal_status_follows_mount_control():
    s = _server()
    try:
        meas = ((0.0, 0.0, 5.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
        _state(s, 0, meas)
        assert _command(s, MAV.MAV_CMD_DO_MOUNT_CONTROL, -30, 0, 45, 0, 0, 0, 2)[0] == MAV.MAV_RESULT_ACCEPTED
        for k in range(1, 200):
            _state(s, k * 10_000, meas)
        q = s.build("GIMBAL_DEVICE_ATTITUDE_STATUS").q
        w, x, y, z = q
        pitch = math.degrees(math.asin(2 * (w * y - z * x)))
        yaw = math.degrees(math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z)))
        assert pitch == pytest.approx(-30.0, abs=1e-6) and yaw == pytest.approx(45.0, abs=1e-6)
    finally:
        s.close()


def test_nav_acc_rad_set_over_mavlink_reaches_the_commander():
    s = _server()
    try:
        msg = MAV.MAVLink_param_set_message(1, 1, b"NAV_ACC_RAD", 2.5, MAV.MAV_PARAM_TYPE_REAL32)
        reply = s.params.handle(msg, ("127.0.0.1", 9))
        assert reply and reply[0].param_value == 2.5
        assert s.commander.nav.accept_radius_m == 2.5
        bad = MAV.MAVLink_param_set_message(1, 1, b"NAV_ACC_RAD", 0.01, MAV.MAV_PARAM_TYPE_REAL32)  # below 0.05
        values = [m.param_value for m in s.params.handle(bad, ("127.0.0.1", 9)) if m.get_type() == "PARAM_VALUE"]
        assert values == [2.5] and s.commander.nav.accept_radius_m == 2.5  # refused: the old value answered
    finally:
        s.close()


@pytest.mark.parametrize("via", ["command_long", "send_command"])
def test_a_refusals_reason_in_two_chunks_is_read_whole_when_its_second_chunk_comes_late(via):
    # the vehicle sends the reason right after its COMMAND_ACK; a text over 50 characters goes in chunks, one
    # datagram each, and on a loaded machine the second came late: the client waits for the whole text, not for
    # the first STATUSTEXT frame (which made `l1quad-ground disarm` say no reason in CI once)
    import threading
    from ground.station import flycmds
    reason = "disarm refused in flight (land first, or force with param2 = 21196)"
    vehicle = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    vehicle.bind(("127.0.0.1", 0))
    vehicle.settimeout(5.0)
    ep = Endpoint(1, 1)

    def answer():
        data, addr = vehicle.recvfrom(65536)
        cmd = next(m for m in ep.parse(data) if m.get_type() == "COMMAND_LONG")
        vehicle.sendto(ep.pack(MAV.MAVLink_command_ack_message(cmd.command, MAV.MAV_RESULT_DENIED, 0, 0, 255, 190)),
                       addr)
        chunks = [reason[:50].encode(), reason[50:].encode()]
        vehicle.sendto(ep.pack(MAV.MAVLink_statustext_message(4, chunks[0], 9, 0)), addr)
        time.sleep(0.3)
        vehicle.sendto(ep.pack(MAV.MAVLink_statustext_message(4, chunks[1], 9, 1)), addr)

    try:
        with MavClient(local=("127.0.0.1", 0)) as c:
            vehicle.sendto(ep.pack(MAV.MAVLink_heartbeat_message(MAV.MAV_TYPE_QUADROTOR, 12, 0, 0, 3, 3)),
                           c.local_address)
            assert c.wait_heartbeat(2.0) is not None
            t = threading.Thread(target=answer)
            t.start()
            if via == "command_long":
                result = c.command_long(MAV.MAV_CMD_COMPONENT_ARM_DISARM, 0, retries=1)
            else:
                result = flycmds.send_command(c, MAV.MAVLink_command_long_message(
                    1, 1, MAV.MAV_CMD_COMPONENT_ARM_DISARM, 0, 0, 0, 0, 0, 0, 0, 0), retries=1)
            t.join()
            assert result == MAV.MAV_RESULT_DENIED
            assert c.last_texts == [reason]
    finally:
        vehicle.close()
