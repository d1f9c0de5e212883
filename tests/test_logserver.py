"""MAVLink's log protocol, both ends, without processes: the vehicle's `autopilot.gcs.logserver` against common.xml
(its frames decoded by pymavlink: entries, chunk offsets and sizes, the end of a log, erase, pacing) and the ground's
`ground.station.mavlogs` bringing a log home through a link that loses datagrams."""
from __future__ import annotations

import os
import re
import xml.etree.ElementTree as ET
from pathlib import Path

os.environ.setdefault("MAVLINK20", "1")

import numpy as np  # noqa: E402
import pytest  # noqa: E402
from pymavlink import mavutil  # noqa: E402

from autopilot.gcs.logserver import LogServer  # noqa: E402
from ground.station import mavlogs  # noqa: E402
from l1quad.mavlink.mav import MAV, Endpoint  # noqa: E402

COMMON_XML = Path(mavutil.__file__).parent / "dialects" / "v20" / "common.xml"
SPEC = {m.get("name"): m for m in ET.parse(COMMON_XML).getroot().iter("message")}
START = 1_700_000_000  # 2023-11-14 22:13:20 UTC


def spec_chunk() -> int:
    """LOG_DATA.data's length in common.xml (uint8_t[N])."""
    f = [f for f in SPEC["LOG_DATA"].iter("field") if f.get("name") == "data"][0]
    return int(re.match(r"uint8_t\[(\d+)\]", f.get("type")).group(1))


CHUNK = spec_chunk()


class Wire:
    """The server's answers framed as the vehicle's GCS link frames them and decoded by pymavlink's own parser."""

    def __init__(self, server: LogServer):
        self.server = server
        self.ep = Endpoint(1, 1)
        self.mav = MAV.MAVLink(None, srcSystem=255, srcComponent=190)
        self.mav.robust_parsing = False
        self.t = 0.0

    def request(self, msg):
        self.server.handle(msg, "gcs")

    def drain(self, now_step=1.0, ticks=10_000):
        """Every message the server sends from now (ticks of `now_step` s of its clock: no pacing limit)."""
        out = []
        for _ in range(ticks):
            self.t += now_step
            batch = self.server.tick(self.t)
            if not batch:
                break
            for dest, msg in batch:
                assert dest == "gcs"
                out += self.mav.parse_buffer(self.ep.pack(msg)) or []
        return out


def logs(folder, sizes, rng):
    """Logs of `sizes` bytes named as the logger names them, a second apart; their bytes."""
    folder.mkdir(exist_ok=True)
    data = []
    for i, n in enumerate(sizes):
        blob = rng.integers(0, 256, n, dtype=np.uint8).tobytes()
        name = f"2023-11-14_22_13_{20 + i:02d}.ulg"
        (folder / name).write_bytes(blob)
        data.append(blob)
    return data


def req_list(start=0, end=0xFFFF, target=1):
    return MAV.MAVLink_log_request_list_message(target, 1, start, end)


def req_data(log_id, ofs=0, count=0xFFFFFFFF):
    return MAV.MAVLink_log_request_data_message(1, 1, log_id, ofs, count)


def test_the_chunk_is_common_xmls_and_an_empty_folder_answers_one_entry_with_num_logs_0(tmp_path):
    assert CHUNK == 90 == mavlogs.CHUNK
    assert "answered with one LOG_ENTRY message with id = 0 and num_logs = 0" in \
        " ".join(SPEC["LOG_REQUEST_LIST"].find("description").text.split())
    w = Wire(LogServer(tmp_path / "none"))
    w.request(req_list())
    got = w.drain()
    assert [(m.get_type(), m.id, m.num_logs) for m in got] == [("LOG_ENTRY", 0, 0)]


def test_entries_number_the_logs_from_0_with_their_start_and_size(tmp_path, rng):
    data = logs(tmp_path, [181, 90, 0], rng)
    (tmp_path / "2023-11-14_22_13_40.ulg.part").write_bytes(b"x")  # being written: not listed
    w = Wire(LogServer(tmp_path))
    w.request(req_list())
    got = w.drain()
    assert [(m.id, m.num_logs, m.last_log_num, m.time_utc, m.size) for m in got] == \
        [(i, 3, 2, START + i, len(d)) for i, d in enumerate(data)]
    w.request(req_list(1, 1))  # one entry again (a GCS re-requesting a lost one)
    assert [(m.id, m.size) for m in w.drain()] == [(1, 90)]
    w.request(req_list(target=7))  # another system's request
    assert w.drain() == []


@pytest.mark.parametrize("size", [0, 1, 89, 90, 91, 180, 1000])
def test_data_comes_in_90_byte_chunks_and_the_end_is_said(tmp_path, rng, size):
    blob = logs(tmp_path, [size], rng)[0]
    w = Wire(LogServer(tmp_path))
    w.request(req_list())
    w.drain()
    w.request(req_data(0))
    got = w.drain()
    assert all(m.get_type() == "LOG_DATA" and m.id == 0 for m in got)
    assert [m.ofs for m in got if m.count] == list(range(0, size, CHUNK))
    assert b"".join(bytes(m.data[:m.count]) for m in got) == blob
    assert all(m.count == CHUNK for m in got[:-1])
    last = got[-1]
    assert last.count < CHUNK and last.ofs + last.count == size  # a short chunk or count 0 (common.xml) at the end
    if size % CHUNK == 0:
        assert last.count == 0 and last.ofs == size


def test_a_range_is_served_as_asked_and_re_requests_queue(tmp_path, rng):
    blob = logs(tmp_path, [1000], rng)[0]
    w = Wire(LogServer(tmp_path))
    w.request(req_data(0, 180, 180))  # before any listing: listed now
    w.request(req_data(0, 540, 100))
    w.request(req_data(0, 540, 100))  # the same again: once
    got = w.drain()
    assert [(m.ofs, m.count) for m in got] == [(180, 90), (270, 90), (540, 90), (630, 10)]
    for m in got:
        assert bytes(m.data[:m.count]) == blob[m.ofs:m.ofs + m.count]
    w.request(req_data(0, 990, 100))  # up to the end: its short chunk says the end
    assert [(m.ofs, m.count) for m in w.drain()] == [(990, 10)]
    w.request(req_data(0, 2000, 10))  # past the end: the end is at 1000
    assert [(m.ofs, m.count) for m in w.drain()] == [(1000, 0)]
    w.request(req_data(5))  # no such log
    assert w.drain() == []


def test_request_end_stops_and_another_log_replaces_the_transfer(tmp_path, rng):
    logs(tmp_path, [9000, 900], rng)
    w = Wire(LogServer(tmp_path))
    w.request(req_list())
    w.drain()
    w.request(req_data(0))
    w.t += 1.0
    first = w.server.tick(w.t)
    assert first and w.server.jobs
    w.request(MAV.MAVLink_log_request_end_message(1, 1))
    assert w.drain() == []
    w.request(req_data(0))
    w.t += 1.0
    w.server.tick(w.t)
    w.request(req_data(1))  # a new download of another log
    got = w.drain()
    assert {m.id for m in got} == {1} and sum(m.count for m in got) == 900


def test_erase_deletes_the_logs(tmp_path, rng):
    logs(tmp_path, [100, 200], rng)
    (tmp_path / "notes.txt").write_text("kept")
    w = Wire(LogServer(tmp_path))
    w.request(MAV.MAVLink_log_erase_message(1, 1))
    assert sorted(p.name for p in tmp_path.iterdir()) == ["notes.txt"] and w.server.erased == 2
    w.request(req_list())
    assert [(m.id, m.num_logs) for m in w.drain()] == [(0, 0)]


def test_pacing_is_a_token_bucket_on_the_clock(tmp_path, rng):
    logs(tmp_path, [90 * 1000], rng)
    s = LogServer(tmp_path, rate_hz=4000.0, burst=64)
    s.handle(req_data(0), "gcs")
    assert len(s.tick(0.0)) == 64  # a full bucket: one burst
    assert len(s.tick(0.005)) == 20  # 4000/s for 5 ms
    assert len(s.tick(0.005)) == 0  # no time passed
    assert len(s.tick(1.0)) == 64  # capped at the burst however long the pause


# ---- the ground's client through a lossy link ---------------------------------------------------------------

class LossyClient:
    """What `ground.station.mavlogs` needs of a MavClient, wired to a LogServer: every `drop`-th message lost."""

    def __init__(self, server: LogServer, drop: int):
        self.server, self.drop = server, drop
        self.target_system, self.target_component = 1, 1
        self.inbox, self.sent, self.n, self.t = [], [], 0, 0.0
        self.mav = MAV.MAVLink(None)
        self.ep = Endpoint(1, 1)

    def _need_vehicle(self):
        pass

    def send(self, msg):
        self.sent.append(msg.get_type())
        self.server.handle(self.mav.decode(bytearray(Endpoint(255, 190).pack(msg))), "gcs")

    def recv_match(self, type, timeout, condition=None):
        if not self.inbox:
            self.t += 0.01
            for _, msg in self.server.tick(self.t):
                self.n += 1
                if self.n % self.drop:
                    self.inbox.append(self.mav.decode(bytearray(self.ep.pack(msg))))
        while self.inbox:
            m = self.inbox.pop(0)
            if m.get_type() == type and (condition is None or condition(m)):
                return m
        return None


def test_the_client_lists_and_downloads_through_loss(tmp_path, rng, monkeypatch):
    monkeypatch.setattr(mavlogs, "LIST_RETRY_S", 0.0)  # the fake link's time is not the wall clock: ask at once
    monkeypatch.setattr(mavlogs, "DATA_RETRY_S", 0.0)
    data = logs(tmp_path / "logs", [5000, 12_345, 900], rng)
    c = LossyClient(LogServer(tmp_path / "logs"), drop=3)
    entries = mavlogs.list_logs(c, timeout=10)
    assert [(e.id, e.size, e.time_utc) for e in entries] == [(i, len(d), START + i) for i, d in enumerate(data)]
    assert entries[1].default_name() == "log_1_2023-11-14_22_13_21.ulg"
    for e, blob in zip(entries, data):
        out = tmp_path / f"got{e.id}.ulg"
        r = mavlogs.download(c, e, out)
        assert out.read_bytes() == blob and r["bytes"] == len(blob)
        assert r["requests"] > 1  # a third of the chunks was lost: asked again
    assert c.sent[-1] == "LOG_REQUEST_END"


def test_chunks_find_the_gaps_and_the_end():
    ch = mavlogs.Chunks(size_hint=400)
    for ofs in (0, 90, 270):
        ch.add(ofs, 90, bytes([ofs % 256]) * 90)
    assert ch.missing() == [(180, 90), (360, mavlogs.ALL_BYTES)] and not ch.complete
    ch.add(360, 40, bytes(90))
    ch.add(180, 90, bytes(90))
    assert ch.complete and ch.size == 400 and len(ch.data()) == 400 and ch.missing() == []


def test_a_bad_logs_command_line_is_one_line_before_any_vehicle_is_contacted(capsys):
    from ground.__main__ import main
    assert main(["--timeout", "0.1", "logs", "download", "abc"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == ["l1quad-ground: error: logs download 'abc': an id from `logs list`, or latest"]
