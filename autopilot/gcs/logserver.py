"""MAVLink's log protocol over the vehicle's log directory, as PX4's `mavlink_log_handler` serves it:
LOG_REQUEST_LIST -> LOG_ENTRY, LOG_REQUEST_DATA -> LOG_DATA, LOG_REQUEST_END, LOG_ERASE.

* Listing: every `*.ulg` of the directory (`autopilot.flightlog` writes them there; a log being written is a
  `.part` file and not listed), ordered by start time, numbered 0..n-1 as PX4 numbers them (QGroundControl reads
  a PX4 vehicle's ids as 0-based, an ArduPilot's as 1-based; the spec allows either). LOG_ENTRY carries the id,
  `num_logs`, `last_log_num` (the highest id), `time_utc` (the start, UTC seconds; from the file's name, else its
  modification time, as PX4) and the size in bytes. The ids refer to the last listing (a request before any
  listing lists first); with no logs the answer is one LOG_ENTRY with id 0 and num_logs 0 (the spec).
* Data: LOG_REQUEST_DATA (id, ofs, count) is answered with LOG_DATA of 90 bytes each from `ofs`, `count` bytes or
  up to the end of the file; the chunk that reaches the end is shorter, and when it is not (the size a multiple of
  90, or `ofs` at or past the end) one LOG_DATA with count 0 at the end's offset says "end of log" (the spec's
  zero count; MAVProxy waits for it). Requests for the same log queue up (a client re-requesting several gaps at
  once gets them all; PX4 would serve only the last); one for another log replaces them.
* LOG_REQUEST_END stops the transfer; LOG_ERASE deletes every listed log (`*.ulg`) of the directory.
* Pacing: LOG_ENTRY and LOG_DATA go out at most `rate_hz` per second (a token bucket on the wall clock, bursts of
  at most `burst`), so that a ground station's UDP receive buffer (MAVProxy's, Python-paced) is not overrun.

Pure but for the directory: `handle(msg, dest)` queues the work, `tick(now)` returns the [(dest, message)] due.
"""
from __future__ import annotations

import collections
import time
from dataclasses import dataclass
from pathlib import Path

from l1quad.mavlink.mav import AUTOPILOT_COMPONENT, MAV, SYSTEM_ID
from autopilot.flightlog import log_sort_key, log_time_utc

CHUNK = 90                # LOG_DATA.data
RATE_HZ = 4000.0          # LOG_DATA (or LOG_ENTRY) per second: 360 kB/s of log
BURST = 64                # at most this many in one tick
MAX_QUEUED = 64           # data requests waiting (re-requests of gaps)
ALL = 0xFFFF              # LOG_REQUEST_LIST.end: the last log


@dataclass(frozen=True)
class Entry:
    """One listed log."""
    id: int
    path: Path
    size: int
    time_utc: int


@dataclass
class _Job:
    kind: str          # "list" or "data"
    dest: object
    id: int            # data: the log; list: the next id to send
    pos: int           # data: the next offset
    end: int           # data: one past the last byte wanted; list: the last id to send


class LogServer:
    """The log protocol of one vehicle over `log_dir` (module docstring)."""

    MESSAGES = ("LOG_REQUEST_LIST", "LOG_REQUEST_DATA", "LOG_REQUEST_END", "LOG_ERASE")

    def __init__(self, log_dir, system_id: int = SYSTEM_ID, component_id: int = AUTOPILOT_COMPONENT,
                 rate_hz: float = RATE_HZ, burst: int = BURST, clock=time.monotonic):
        self.dir = Path(log_dir)
        self.system_id, self.component_id = system_id, component_id
        self.rate_hz, self.burst = rate_hz, burst
        self.clock = clock
        self.entries: list[Entry] | None = None  # the last listing
        self.jobs: collections.deque = collections.deque()
        self.erased = 0
        self._tokens = float(burst)
        self._last = None
        self._file = None  # (id, open file) of the log being sent

    # ---- the directory
    def scan(self) -> list[Entry]:
        """List the directory now (the ids of every later request refer to this listing)."""
        paths = sorted((p for p in self.dir.glob("*.ulg") if p.is_file()), key=log_sort_key) \
            if self.dir.is_dir() else []
        out = []
        for p in paths:
            try:
                st = p.stat()
            except OSError:  # removed meanwhile
                continue
            t = log_time_utc(p)
            out.append(Entry(len(out), p, st.st_size, int(st.st_mtime) if t is None else t))
        self.entries = out
        return out

    def _close_file(self) -> None:
        if self._file is not None:
            self._file[1].close()
            self._file = None

    # ---- requests
    def handle(self, msg, dest) -> None:
        """One received log message from `dest` (whatever the caller needs to answer there)."""
        if msg.target_system not in (0, self.system_id) or msg.target_component not in (0, self.component_id):
            return
        t = msg.get_type()
        if t == "LOG_REQUEST_LIST":
            entries = self.scan()
            self.jobs = collections.deque(j for j in self.jobs if j.kind != "list")
            last = min(msg.end, len(entries) - 1)
            self.jobs.appendleft(_Job("list", dest, msg.start, 0, last))  # before a transfer under way
        elif t == "LOG_REQUEST_DATA":
            self._request_data(msg, dest)
        elif t == "LOG_REQUEST_END":
            self.jobs.clear()
            self._close_file()
        elif t == "LOG_ERASE":
            self.jobs.clear()
            self._close_file()
            for e in self.scan():
                try:
                    e.path.unlink()
                    self.erased += 1
                except OSError:
                    pass
            self.scan()

    def _request_data(self, msg, dest) -> None:
        entries = self.entries if self.entries is not None else self.scan()
        if msg.id >= len(entries):
            return  # no such log (PX4 ignores it too)
        size = entries[msg.id].size
        start = msg.ofs
        end = min(size, start + msg.count)
        if any(j.kind == "data" and j.id != msg.id for j in self.jobs):  # another log: a new download
            self.jobs = collections.deque(j for j in self.jobs if j.kind != "data")
        job = _Job("data", dest, msg.id, start, end)
        if not any(j.kind == "data" and (j.id, j.pos, j.end, j.dest) == (job.id, job.pos, job.end, job.dest)
                   for j in self.jobs) and len(self.jobs) < MAX_QUEUED:
            self.jobs.append(job)

    # ---- sending
    def tick(self, now: float | None = None) -> list:
        """The [(dest, message)] due now (paced; call it often, e.g. every 5 ms)."""
        now = self.clock() if now is None else now
        if self._last is not None:
            self._tokens = min(float(self.burst), self._tokens + max(now - self._last, 0.0) * self.rate_hz)
        self._last = now
        out = []
        while self.jobs and self._tokens >= 1.0:
            job = self.jobs[0]
            msg = self._entry(job) if job.kind == "list" else self._data(job)
            if msg is None:  # the job is finished (or its log went away)
                self.jobs.popleft()
                continue
            out.append((job.dest, msg))
            self._tokens -= 1.0
        return out

    def _entry(self, job: _Job):
        entries = self.entries or []
        if not entries:
            if job.pos:  # the one "no logs" answer was sent
                return None
            job.pos = 1
            return MAV.MAVLink_log_entry_message(0, 0, 0, 0, 0)
        if job.id > job.end:
            return None
        e = entries[job.id]
        job.id += 1
        return MAV.MAVLink_log_entry_message(e.id, len(entries), len(entries) - 1, e.time_utc, e.size)

    def _data(self, job: _Job):
        entries = self.entries or []
        if job.id >= len(entries) or job.pos < 0:
            return None
        size = entries[job.id].size
        if job.pos >= job.end:
            if job.pos >= size:  # the end of the log, not said by a short chunk: count 0 there
                job.pos = -1
                return MAV.MAVLink_log_data_message(job.id, size, 0, bytes(CHUNK))
            return None
        try:
            if self._file is None or self._file[0] != job.id:
                self._close_file()
                self._file = (job.id, open(entries[job.id].path, "rb"))
            fh = self._file[1]
            fh.seek(job.pos)
            data = fh.read(min(CHUNK, job.end - job.pos))
        except OSError:
            self._close_file()
            return None
        if not data:  # the file is shorter than listed (replaced meanwhile): the job ends
            return None
        ofs = job.pos
        job.pos += len(data)
        if len(data) < CHUNK and job.pos >= size:
            job.pos = -1  # a short chunk at the end says it all
        return MAV.MAVLink_log_data_message(job.id, ofs, len(data), data.ljust(CHUNK, b"\0"))
