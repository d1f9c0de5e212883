"""MAVLink 2 message signing on the GCS links: our signatures against pymavlink's, replay and timestamp rules, key
files, and across the real processes a pymavlink client that signs (it flies), one that does not and one with the
wrong key (no effect, counted), a replayed command (refused), and the key in no log, tlog, status event or argv."""
from __future__ import annotations

import argparse
import hashlib
import json
import os
import signal
import subprocess
import time

os.environ.setdefault("MAVLINK20", "1")

import pytest  # noqa: E402
from pymavlink.dialects.v20 import common as M  # noqa: E402

from l1quad.mavlink import mav  # noqa: E402
from l1quad import telemetry  # noqa: E402
from l1quad.mavlink.mav import Endpoint  # noqa: E402
from l1quad.mavlink.signing import (BAD_SIGNATURE, OK, REPLAYED, STALE, TICKS_PER_S, UNSIGNED, Signing,  # noqa: E402
                            SigningKeyError, load_key, wall_ticks)
from l1quad.mavlink.tlog import TlogWriter  # noqa: E402

PASSPHRASE = "l1quad test passphrase, not a secret"
KEY = hashlib.sha256(PASSPHRASE.encode()).digest()  # what MAVProxy's `signing setup PASSPHRASE` derives
WRONG_KEY = hashlib.sha256(b"another key").digest()
NOW_S = 1.75e9  # a fixed Unix time for the unit tests (2025)


def pymav(key=KEY, link_id=0, ts=None, src=(255, 190)):
    """A pymavlink codec that signs with `key` on `link_id` from timestamp `ts` (default: our clock at NOW_S)."""
    m = M.MAVLink(None, srcSystem=src[0], srcComponent=src[1])
    m.signing.secret_key = key
    m.signing.sign_outgoing = True
    m.signing.link_id = link_id
    m.signing.timestamp = wall_ticks(NOW_S) if ts is None else ts
    return m


def vehicle(key=KEY, link_id=0, now=lambda: NOW_S, allow=mav.SIGNING_UNSIGNED_OK):
    """Our endpoint (system 1, component 1) with signing attached, on a fixed clock."""
    ep = Endpoint(1, 1)
    ep.attach_signing(Signing(key, allow_unsigned=allow, clock=now), link_id)
    return ep


def arm_msg():
    return M.MAVLink_command_long_message(1, 1, M.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0)


def sample_messages():
    return [arm_msg(), M.MAVLink_param_set_message(1, 1, b"TR_K1", 1.25, M.MAV_PARAM_TYPE_REAL32),
            M.MAVLink_mission_count_message(1, 1, 5, 0), M.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3),
            M.MAVLink_mission_item_int_message(1, 1, 0, 6, 16, 1, 1, 0, 0, 0, 0, 473977420, 85455940, 5.0, 0)]


def counters(ep):
    return ep.unsigned_refused, ep.bad_signature, ep.replayed


# ---- signatures: ours and pymavlink's ------------------------------------------------------------------------

def test_frames_signed_by_pymavlink_verify_with_ours_and_ours_with_pymavlink():
    ep = vehicle()
    p = pymav()
    for msg in sample_messages():
        data = msg.pack(p)
        assert data[2] & 1 and len(data) > 13
        got = ep.parse(data)
        assert len(got) == 1 and got[0].get_type() == msg.get_type(), msg.get_type()
        assert got[0].to_dict() == M.MAVLink(None).decode(bytearray(data)).to_dict()
    assert counters(ep) == (0, 0, 0) and ep.bad_packets == 0
    # and back: frames our endpoint signs (pack() and the fast frame()) verify with pymavlink's check
    rx = M.MAVLink(None)
    rx.signing.secret_key = KEY
    c = mav.codec(M.MAVLINK_MSG_ID_HIL_ACTUATOR_CONTROLS)
    frames = [ep.pack(m) for m in sample_messages()]
    frames.append(ep.frame(c, c.packer(controls=[0.5] * 16, mode=128)(123456, 1)))
    for f in frames:
        assert f[2] == mav.IFLAG_SIGNED
        assert len(rx.parse_buffer(f)) == 1
    assert rx.signing.goodsig_count == len(frames) and rx.signing.badsig_count == 0


def test_our_signature_is_byte_for_byte_pymavlinks():
    ts = wall_ticks(NOW_S)
    for link_id in (0, 7, 255):
        ep = vehicle(link_id=link_id, now=lambda: NOW_S)
        p = pymav(link_id=link_id, ts=ts, src=(1, 1))
        for k, msg in enumerate(sample_messages()):
            p.seq = ep.mav.seq
            theirs = msg.pack(p)
            assert ep.pack(msg) == theirs, (link_id, msg.get_type())
            assert int.from_bytes(theirs[-12:-6], "little") == ts + k  # one tick per frame
        # the spec's formula, independently: sha256(key + frame up to the timestamp)[:6]
        assert theirs[-6:] == hashlib.sha256(KEY + theirs[:-6]).digest()[:6]


def test_without_signing_signed_frames_are_accepted_and_the_endpoint_is_unchanged():
    ep = Endpoint(1, 1)
    assert "frame" not in vars(ep) and "pack" not in vars(ep) and ep.signing is None  # the unsigned fast path
    got = ep.parse(b"".join(m.pack(pymav()) for m in sample_messages()))
    assert [m.get_type() for m in got] == [m.get_type() for m in sample_messages()]
    assert not ep.pack(arm_msg())[2] & 1  # and it sends unsigned


# ---- refusals ------------------------------------------------------------------------------------------------

def test_unsigned_and_mavlink1_frames_are_refused_radio_status_allowed():
    ep = vehicle()
    plain = M.MAVLink(None, 255, 190)
    assert ep.parse(arm_msg().pack(plain)) == []
    assert ep.parse(arm_msg().pack(plain, force_mavlink1=True)) == []  # MAVLink 1 cannot be signed
    assert counters(ep) == (2, 0, 0)
    radio = M.MAVLink_radio_status_message(200, 190, 80, 10, 10, 0, 0).pack(M.MAVLink(None, 51, 68))
    assert [m.get_type() for m in ep.parse(radio)] == ["RADIO_STATUS"]  # what a radio injects, unsigned
    strict = vehicle(allow=())
    assert strict.parse(radio) == [] and strict.unsigned_refused == 1


def _recrc(frame: bytearray) -> bytes:
    """`frame` (signed) with its CRC made valid again after a change, so only the signature can catch it."""
    msgid = frame[7] | frame[8] << 8 | frame[9] << 16
    end = len(frame) - 13
    frame[end - 2:end] = mav.crc_x25(bytes(frame[1:end - 2]), M.mavlink_map[msgid].crc_extra).to_bytes(2, "little")
    return bytes(frame)


def test_wrong_key_and_tampered_frames_are_refused():
    ep = vehicle()
    assert ep.parse(arm_msg().pack(pymav(WRONG_KEY))) == []
    f = bytearray(M.MAVLink_param_set_message(1, 1, b"TR_K1", 1.25, 9).pack(pymav()))
    f[10] ^= 0x40  # the value's first byte
    assert ep.parse(_recrc(f)) == [] and ep.bad_packets == 0
    g = bytearray(arm_msg().pack(pymav(link_id=3)))
    g[-13] = 4  # moved to another link: the link id is signed too
    assert ep.parse(bytes(g)) == []
    assert counters(ep) == (0, 3, 0)
    assert ep.signing.verify(bytes(g), 0, len(g), g[7]) == BAD_SIGNATURE


def test_replays_are_refused_per_stream_and_across_links():
    s = Signing(KEY, clock=lambda: NOW_S)
    a, b = Endpoint(1, 1), Endpoint(1, 1)
    a.attach_signing(s, 0)
    b.attach_signing(s, 1)  # two GCS links of one vehicle share the signing state
    p = pymav()
    first, second = arm_msg().pack(p), arm_msg().pack(p)
    assert len(a.parse(first)) == 1
    assert a.parse(first) == [] and a.replayed == 1  # the same frame again
    assert len(a.parse(second)) == 1
    assert a.parse(first) == [] and a.replayed == 2  # older than the stream's last
    assert b.parse(second) == [] and b.replayed == 1  # replayed onto another link
    # the stream is (sysid, compid, link id): another link id or component starts its own
    assert len(a.parse(arm_msg().pack(pymav(link_id=1)))) == 1
    assert len(a.parse(arm_msg().pack(pymav(src=(255, 191))))) == 1
    assert s.verify(first, 0, len(first), first[7]) == REPLAYED


def test_a_new_stream_older_than_60_s_is_refused():
    ep = vehicle()
    old = arm_msg().pack(pymav(ts=wall_ticks(NOW_S - 61)))
    assert ep.parse(old) == [] and ep.replayed == 1
    assert ep.signing.verify(old, 0, len(old), old[7]) == STALE
    recent = arm_msg().pack(pymav(ts=wall_ticks(NOW_S - 59), link_id=2))
    assert len(ep.parse(recent)) == 1
    # an accepted stream may go on from where it is (only new streams are held to our clock)
    assert len(ep.parse(arm_msg().pack(pymav(ts=wall_ticks(NOW_S - 58), link_id=2)))) == 1


def test_a_forged_frame_does_not_lock_the_real_sender_out():
    ep = vehicle()
    forged = arm_msg().pack(pymav(WRONG_KEY, ts=wall_ticks(NOW_S + 3600)))  # far ahead, wrong key
    assert ep.parse(forged) == [] and ep.bad_signature == 1
    assert len(ep.parse(arm_msg().pack(pymav()))) == 1  # the stream did not move to the forger's timestamp


def test_outgoing_timestamps_strictly_increase_and_follow_accepted_ones():
    clock = [NOW_S]
    ep = vehicle(now=lambda: clock[0])

    def ts(frame):
        return int.from_bytes(frame[-12:-6], "little")

    t = [ts(ep.pack(arm_msg())) for _ in range(3)]  # many frames per 10 µs tick: +1 each
    assert t == [wall_ticks(NOW_S), wall_ticks(NOW_S) + 1, wall_ticks(NOW_S) + 2]
    clock[0] = NOW_S - 100  # the wall clock stepped back
    assert ts(ep.pack(arm_msg())) == t[-1] + 1
    ahead = wall_ticks(NOW_S) + 50 * TICKS_PER_S
    assert len(ep.parse(arm_msg().pack(pymav(ts=ahead)))) == 1
    assert ts(ep.pack(arm_msg())) == ahead + 1  # the spec: our clock follows the newest accepted timestamp
    radio = M.MAVLINK_MSG_ID_RADIO_STATUS
    assert Signing(KEY, allow_unsigned={radio}).verify(b"\xfd", 0, 1, radio) == OK  # allowed: not even parsed
    assert Signing(KEY).verify(arm_msg().pack(M.MAVLink(None)), 0, 0, 76) == UNSIGNED


# ---- key files and the command lines ---------------------------------------------------------------------

def test_key_files_hex_or_passphrase_and_errors_name_the_file(tmp_path):
    hexfile = tmp_path / "hex.key"
    hexfile.write_text("  " + KEY.hex().upper() + "\n")
    assert load_key(str(hexfile)) == KEY
    phrase = tmp_path / "phrase.key"
    phrase.write_text(PASSPHRASE + "\n")
    assert load_key(str(phrase)) == KEY  # sha256 of the stripped text, as MAVProxy's passphrase_to_key
    not_hex = tmp_path / "z.key"
    not_hex.write_text("z" * 64)
    assert load_key(str(not_hex)) == hashlib.sha256(b"z" * 64).digest()
    empty = tmp_path / "empty.key"
    empty.write_text(" \n")
    for path, why in ((tmp_path / "missing.key", "no such file"), (empty, "empty"), (tmp_path, "directory")):
        with pytest.raises(SigningKeyError) as exc:
            load_key(str(path))
        assert str(path) in str(exc.value) and why in str(exc.value)
    with pytest.raises(ValueError):
        Signing(KEY[:16])
    assert KEY.hex() not in repr(Signing(KEY)) and PASSPHRASE not in repr(Signing(KEY))


def test_command_lines_carry_the_path_and_bad_key_files_fail_before_starting(tmp_path, monkeypatch, capsys):
    from autopilot import __main__ as ap_main
    from ground import sitl_cmd
    keyfile = tmp_path / "gcs.key"
    keyfile.write_text(PASSPHRASE)
    args = argparse.Namespace(speed=1.0, controller="l1-nftstc", vehicle=None, gcs=["udp:127.0.0.1:14550"],
                              free_running=False, signing_key=str(keyfile))
    _, ap = sitl_cmd.build_commands(args, "cfg.json", 4560, 7447)
    assert ap[ap.index("--signing-key") + 1] == str(keyfile)
    assert not any(KEY.hex() in a or PASSPHRASE in a for a in ap)
    monkeypatch.setattr(ap_main.procs, "install_signal_handlers", lambda: None)
    missing = str(tmp_path / "nope.key")
    assert ap_main.main(["--signing-key", missing, "--gcs", "udp:127.0.0.1:9", "--no-zenoh"]) == 2
    assert f"signing key file {missing}: no such file" in capsys.readouterr().err
    assert ap_main.main(["--signing-key", str(keyfile), "--no-zenoh"]) == 2  # nothing to sign on
    assert "needs a ground-station link" in capsys.readouterr().err
    monkeypatch.setattr(sitl_cmd.l1procs, "install_signal_handlers", lambda: None)
    monkeypatch.setattr(subprocess, "Popen", None)  # must fail before starting anything
    args.signing_key, args.home, args.model, args.sim_port, args.zenoh_port = missing, None, "rigid-body", 0, 0
    assert sitl_cmd.main_sitl(args) == 2
    assert "no such file" in capsys.readouterr().err


# ---- across the processes ------------------------------------------------------------------------------------

SPEED = 4.0


class Vehicle:
    """`l1quad sitl`'s two processes (its own command lines) with --signing-key, three GCS links, a Zenoh
    session that both connect to (so the autopilot's `done` event reaches us after the simulator stopped)."""

    def __init__(self, tmp, keyfile):
        import zenoh
        from ground import sitl_cmd
        from l1quad.transport import free_port
        from testing.sitlproc import free_udp_port
        self.ports = [free_udp_port() for _ in range(4)]  # signed, unsigned, wrong key; MavClient
        self.tmp = tmp
        ep = telemetry.endpoint(free_port())
        self.events, self.status_payloads = [], []
        self.session = zenoh.open(telemetry.session_config(listen=[ep]))
        self._sub = self.session.declare_subscriber(telemetry.key("v1", "*/status"), self._on_status)
        cfg = tmp / "sitl.json"
        cfg.write_text(json.dumps(sitl_cmd.sitl_config("rigid-body", (47.397742, 8.545594, 488.0))))
        args = argparse.Namespace(speed=SPEED, controller="l1-nftstc", vehicle=None, free_running=False,
                                  gcs=[f"udp:127.0.0.1:{p}" for p in self.ports], signing_key=str(keyfile))
        sim_cmd, ap_cmd = sitl_cmd.build_commands(args, str(cfg), free_port(), 0)
        sim_cmd = _zenoh_connect(sim_cmd, ep) + ["--tlog", str(tmp / "sim.tlog")]
        ap_cmd = _zenoh_connect(ap_cmd, ep)
        self.ap_cmd = ap_cmd
        env = dict(os.environ, PYTHONUNBUFFERED="1")
        self.logs = {n: open(tmp / f"{n}.log", "w") for n in ("sim", "autopilot")}
        self.sim = subprocess.Popen(sim_cmd, stdout=self.logs["sim"], stderr=subprocess.STDOUT, env=env)
        time.sleep(0.2)
        self.ap = subprocess.Popen(ap_cmd, stdout=self.logs["autopilot"], stderr=subprocess.STDOUT, env=env)

    def _on_status(self, sample):
        raw = sample.payload.to_bytes()
        self.status_payloads.append(raw)
        self.events.append(json.loads(raw))

    def done_event(self, timeout_s=15.0):
        """Stop the simulator; the autopilot sees the link close, publishes `done` and exits."""
        self.sim.send_signal(signal.SIGTERM)
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            done = [e for e in self.events if e.get("event") == "done"]
            if done:
                return done[-1]
            time.sleep(0.05)
        return None

    def log_text(self) -> str:
        for fh in self.logs.values():
            fh.flush()
        return "".join((self.tmp / f"{n}.log").read_text() for n in self.logs)

    def stop(self):
        for p in (self.sim, self.ap):  # ours, by their Popen handles
            if p.poll() is None:
                p.send_signal(signal.SIGTERM)
        for p in (self.sim, self.ap):
            try:
                p.wait(10)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait(5)
        for fh in self.logs.values():
            fh.close()
        self._sub.undeclare()
        self.session.close()


def _zenoh_connect(cmd, ep):
    """`cmd` with its Zenoh endpoint options replaced by one connection to `ep`."""
    out, skip = [], False
    for a in cmd:
        if skip:
            skip = False
            continue
        if a in ("--zenoh-listen", "--zenoh-connect"):
            skip = True
            continue
        out.append(a)
    return out + ["--zenoh-connect", ep]


@pytest.fixture(scope="module")
def sitl(tmp_path_factory):
    from test_gcs import Gcs
    tmp = tmp_path_factory.mktemp("signing")
    keyfile = tmp / "gcs.key"
    keyfile.write_text(PASSPHRASE + "\n")
    v = Vehicle(tmp, keyfile)
    v.keyfile = keyfile
    clients = [Gcs(p) for p in v.ports[:3]]
    signed, plain, wrong = clients
    v.tlog = TlogWriter(str(tmp / "gcs.tlog"))  # what the signing GCS sent and received, as QGC would log it
    signed.m.setup_signing(KEY, sign_outgoing=True, link_id=0)
    wrong.m.setup_signing(WRONG_KEY, sign_outgoing=True, link_id=0)
    signed.m.mav.set_send_callback(lambda msg: v.tlog.write(msg.get_msgbuf()))
    signed.m.message_hooks.append(lambda conn, msg: v.tlog.write(msg.get_msgbuf()) if msg.get_type() != "BAD_DATA"
                                  else None)
    v.signed, v.plain, v.wrong = signed, plain, wrong
    try:
        hb = signed.recv("HEARTBEAT", 60.0)
        assert hb is not None, f"no HEARTBEAT from the vehicle: {v.log_text()[-2000:]}"
        assert signed.recv("LOCAL_POSITION_NED", 30.0) is not None  # the simulator's state has arrived
        for c in (plain, wrong):  # a udpin connection answers the addresses it heard from: hear the vehicle
            c.drain(0.3)
            assert c.m.clients
        yield v
    finally:
        for c in clients:
            c.close()
        v.tlog.close()
        v.stop()


def _param(gcs, name):
    gcs.send(M.MAVLink_param_request_read_message(1, 1, name.encode(), -1))
    m = gcs.recv("PARAM_VALUE", 2.0, lambda m: m.param_id == name)
    assert m is not None, f"no PARAM_VALUE {name}"
    return m.param_value


def _mission_count(gcs):
    gcs.send(M.MAVLink_mission_request_list_message(1, 1, 0))
    m = gcs.recv("MISSION_COUNT", 2.0, lambda m: m.mission_type == 0)
    assert m is not None
    gcs.send(M.MAVLink_mission_ack_message(1, 1, M.MAV_MISSION_ACCEPTED, 0))
    return m.count


def _errors_comm(gcs):
    assert gcs.command_long(M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_SYS_STATUS) == M.MAV_RESULT_ACCEPTED
    return gcs.recv("SYS_STATUS", 2.0).errors_comm


def _armed(gcs):
    return bool(gcs.heartbeat_now().base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED)


@pytest.mark.integration
def test_a_signing_client_sets_a_parameter_uploads_a_mission_and_arms(sitl):
    from test_gcs import mission_items
    g = sitl.signed
    g.send(M.MAVLink_param_set_message(1, 1, b"TR_K1", 1.25, M.MAV_PARAM_TYPE_REAL32))
    echo = g.recv("PARAM_VALUE", 2.0, lambda m: m.param_id == "TR_K1")
    assert echo is not None and echo.param_value == pytest.approx(1.25)
    assert g.upload(mission_items(), M.MAV_MISSION_TYPE_MISSION).type == M.MAV_MISSION_ACCEPTED
    g.arm()
    assert _armed(g)
    assert g.command_long(M.MAV_CMD_COMPONENT_ARM_DISARM, 0) == M.MAV_RESULT_ACCEPTED
    assert not _armed(g)
    # what the vehicle sent us was signed, and pymavlink's own check (with our key) accepted it
    assert g.m.mav.signing.goodsig_count > 10 and g.m.mav.signing.badsig_count == 0


@pytest.mark.integration
def test_unsigned_and_wrongly_signed_clients_have_no_effect_and_are_counted(sitl):
    g = sitl.signed
    before = (_param(g, "TR_K1"), _mission_count(g), _armed(g), _errors_comm(g))
    assert before[:3] == (pytest.approx(1.25), 5, False)
    n_texts = len(sitl.plain.texts)
    for c in (sitl.plain, sitl.wrong):
        c.send(M.MAVLink_param_set_message(1, 1, b"TR_K1", 2.0, M.MAV_PARAM_TYPE_REAL32))
        c.send(M.MAVLink_mission_count_message(1, 1, 1, 0))
        c.send(M.MAVLink_mission_clear_all_message(1, 1, 0))
        c.send(arm_msg())
    # no answer to anything: no PARAM_VALUE echo, no MISSION_REQUEST, no COMMAND_ACK
    assert sitl.plain.recv(("PARAM_VALUE", "MISSION_REQUEST_INT", "MISSION_ACK", "COMMAND_ACK"), 1.0) is None
    sitl.plain.wait_text("unsigned message refused: signing is enabled", n_texts, timeout=3.0)
    after = (_param(g, "TR_K1"), _mission_count(g), _armed(g), _errors_comm(g))
    assert after[:3] == before[:3]  # parameter, mission and arming state unchanged
    assert after[3] >= before[3] + 8  # SYS_STATUS errors_comm counts the refused frames
    # the unsigned client keeps hearing the vehicle (a configured stream target), signed frames and all
    hb = sitl.plain.heartbeat()
    assert hb.get_msgbuf()[2] & 1


@pytest.mark.integration
def test_a_captured_signed_command_resent_verbatim_is_refused(sitl):
    g = sitl.signed
    captured = arm_msg().pack(g.m.mav)  # signed with the right key and a fresh timestamp
    g.m.write(captured)
    ack = g.recv("COMMAND_ACK", 3.0, lambda m: m.command == M.MAV_CMD_COMPONENT_ARM_DISARM)
    assert ack is not None and ack.result == M.MAV_RESULT_ACCEPTED and _armed(g)
    assert g.command_long(M.MAV_CMD_COMPONENT_ARM_DISARM, 0) == M.MAV_RESULT_ACCEPTED
    errors = _errors_comm(g)
    g.m.write(captured)  # the replay
    assert g.recv("COMMAND_ACK", 1.0, lambda m: m.command == M.MAV_CMD_COMPONENT_ARM_DISARM) is None
    assert not _armed(g)
    assert _errors_comm(g) == errors + 1


@pytest.mark.integration
def test_mavclient_and_l1quad_ground_sign_with_the_key_file(sitl, capsys):
    from ground import __main__ as ground_main
    from ground.station.mavclient import MavClient, NoVehicle, ParamError
    where = ("127.0.0.1", sitl.ports[3])
    with MavClient(local=where, signing_key=load_key(str(sitl.keyfile))) as c:
        c.wait_heartbeat(10.0)
        assert c.param_get("TR_K1") == pytest.approx(1.25)
        assert c.param_set("MPC_XY_CRUISE", 3.5) == pytest.approx(3.5)
        assert c.ep.signing is not None and c.ep.unsigned_refused == c.ep.bad_signature == 0
    assert ground_main.main(["--listen", str(where[1]), "--signing-key", str(sitl.keyfile), "params", "get",
                             "MPC_XY_CRUISE"]) == 0
    assert "MPC_XY_CRUISE = 3.5" in capsys.readouterr().out
    with MavClient(local=where) as c:  # no key: hears the signed vehicle, but nothing it sends is taken
        c.wait_heartbeat(5.0)
        with pytest.raises(ParamError):
            c.param_set("MPC_XY_CRUISE", 4.0, timeout=1.0)
    with MavClient(local=where, signing_key=WRONG_KEY) as c:  # another key: hears nothing, and says why
        with pytest.raises(NoVehicle, match="signed with another key"):
            c.wait_heartbeat(1.5)
    with MavClient(local=where, signing_key=KEY) as c:
        assert c.param_get("MPC_XY_CRUISE") == pytest.approx(3.5)


@pytest.mark.integration
def test_refusals_reach_the_done_event_and_the_key_appears_nowhere(sitl):
    with open(f"/proc/{sitl.ap.pid}/cmdline", "rb") as fh:
        argv = fh.read()
    assert b"--signing-key" in argv and PASSPHRASE.encode() not in argv and KEY.hex().encode() not in argv
    done = sitl.done_event()
    assert done is not None, sitl.log_text()[-2000:]
    refused = done["gcs_refused"]
    assert refused["unsigned_refused"] >= 5 and refused["bad_signature"] >= 4 and refused["replayed"] >= 1
    assert set(refused) == {"unsigned_refused", "bad_signature", "replayed"}
    assert sitl.ap.wait(10) == 0 and sitl.sim.wait(10) is not None  # the simulator closed its tlog
    sitl.tlog.close()
    logs = sitl.log_text()
    assert "MAVLink signing on the ground-station links" in logs and "unsigned message refused" in logs
    tlog = (sitl.tmp / "gcs.tlog").read_bytes()
    sim_tlog = (sitl.tmp / "sim.tlog").read_bytes()
    assert len(tlog) > 1000 and len(sim_tlog) > 1000
    secrets = (KEY, KEY.hex().encode(), KEY.hex().upper().encode(), PASSPHRASE.encode())
    for where, blob in (("logs", logs.encode()), ("gcs.tlog", tlog), ("sim.tlog", sim_tlog),
                        ("status events", b"".join(sitl.status_payloads))):
        for s in secrets:
            assert s not in blob, f"the key shows in the {where}"
    # the GCS tlog holds the signed frames themselves, both ways, readable by pymavlink
    from pymavlink import mavutil
    log = mavutil.mavlink_connection(str(sitl.tmp / "gcs.tlog"), dialect="common")
    types = set()
    while (m := log.recv_match()) is not None:
        assert m.get_msgbuf()[2] & 1, m.get_type()
        types.add(m.get_type())
    assert {"HEARTBEAT", "COMMAND_LONG", "COMMAND_ACK", "PARAM_SET", "PARAM_VALUE"} <= types
