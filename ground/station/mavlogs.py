"""Flight logs over MAVLink, ground side: `l1quad-ground logs list` and `logs download [ID|latest] [--out FILE]`
(LOG_REQUEST_LIST -> LOG_ENTRY, LOG_REQUEST_DATA -> LOG_DATA, LOG_REQUEST_END), as QGroundControl's Log Download.

`list_logs(client)` collects the LOG_ENTRY of every id (re-requesting the missing ids one by one when the list
stops short: UDP loses datagrams). `download(client, entry, path)` asks for the whole log and assembles the
LOG_DATA chunks by offset (`Chunks`); when the stream stops with gaps, or before its end, it asks again for the
missing ranges (a few at a time), until every byte up to the end of the log came: the end is the offset of a
chunk shorter than 90 bytes (count 0 included, the spec's "end of log"), else the size LOG_ENTRY gave. The
file is written whole at the end, through a `.part` file renamed into place.
"""
from __future__ import annotations

import os
import sys
import time
from dataclasses import dataclass
from datetime import datetime, timezone
from pathlib import Path

from l1quad.mavlink.mav import MAV
from ground.station.maverrors import MavError, MavTimeout

CHUNK = 90
ALL_BYTES = 0xFFFFFFFF
LIST_RETRY_S = 0.5       # silence after which missing LOG_ENTRY ids are asked for again
DATA_RETRY_S = 0.3       # silence after which missing data is asked for again
MAX_RANGES = 8           # ranges re-requested at once
STALL_S = 10.0           # no new byte for this long: the download fails


@dataclass(frozen=True)
class LogEntry:
    """One log the vehicle lists (LOG_ENTRY)."""
    id: int
    num_logs: int
    time_utc: int
    size: int

    def when(self) -> str:
        """Its start as 'YYYY-MM-DD HH:MM:SS' UTC ('unknown' without a time)."""
        if not self.time_utc:
            return "unknown"
        return datetime.fromtimestamp(self.time_utc, timezone.utc).strftime("%Y-%m-%d %H:%M:%S")

    def default_name(self) -> str:
        """The file name a download gets without --out: log_ID_YYYY-MM-DD_HH_MM_SS.ulg, as QGroundControl names
        them (log_ID.ulg without a time)."""
        if not self.time_utc:
            return f"log_{self.id}.ulg"
        return f"log_{self.id}_" + datetime.fromtimestamp(self.time_utc, timezone.utc).strftime(
            "%Y-%m-%d_%H_%M_%S") + ".ulg"


def list_logs(c, timeout: float = 10.0) -> list[LogEntry]:
    """Every log the vehicle lists, by id ([] when it has none); MavTimeout when it does not answer."""
    c._need_vehicle()
    end = time.monotonic() + timeout
    req = MAV.MAVLink_log_request_list_message(c.target_system, c.target_component, 0, 0xFFFF)
    c.send(req)
    got: dict[int, LogEntry] = {}
    total = last_id = None
    last = time.monotonic()
    while time.monotonic() < end:
        m = c.recv_match("LOG_ENTRY", min(0.1, max(end - time.monotonic(), 0)))
        if m is not None:
            if m.num_logs == 0:
                return []
            total, last_id = m.num_logs, m.last_log_num
            got[m.id] = LogEntry(m.id, m.num_logs, m.time_utc, m.size)
            last = time.monotonic()
            if len(got) >= total:
                return [got[i] for i in sorted(got)]
            continue
        if time.monotonic() - last < LIST_RETRY_S:
            continue
        last = time.monotonic()
        if total is None:
            c.send(req)
            continue
        # ids are 0..n-1 (PX4) or 1..n (ArduPilot), the spec allows both: from id 0, else from the highest id
        first = 0 if 0 in got else max(last_id - total + 1, 0)
        for i in [i for i in range(first, first + total) if i not in got][:MAX_RANGES]:
            c.send(MAV.MAVLink_log_request_list_message(c.target_system, c.target_component, i, i))
    if total is None:
        raise MavTimeout(f"no LOG_ENTRY answered LOG_REQUEST_LIST within {timeout:g} s")
    raise MavTimeout(f"log list incomplete after {timeout:g} s: {len(got)} of {total} entries")


class Chunks:
    """LOG_DATA chunks of one log assembled by offset (pure: no socket)."""

    def __init__(self, size_hint: int | None = None):
        self.parts: dict[int, bytes] = {}
        self.size_hint = size_hint
        self.end: int | None = None  # the end of the log, once a short chunk said it
        self.bytes = 0  # bytes of the distinct chunks received (overlapping chunks counted twice)

    def add(self, ofs: int, count: int, data) -> bool:
        """One LOG_DATA (its `ofs`, `count` and `data`); True when it brought something new."""
        new = False
        if count < CHUNK and (self.end is None or ofs + count < self.end):
            self.end, new = ofs + count, True
        if count and ofs not in self.parts:
            self.parts[ofs] = bytes(data[:count])
            self.bytes += count
            new = True
        return new

    def covered(self) -> list:
        """The received byte ranges [(start, stop)], merged, in order."""
        out = []
        for ofs in sorted(self.parts):
            stop = ofs + len(self.parts[ofs])
            if out and ofs <= out[-1][1]:
                out[-1][1] = max(out[-1][1], stop)
            else:
                out.append([ofs, stop])
        return [tuple(r) for r in out]

    @property
    def size(self) -> int | None:
        """The log's size: where its end was said, else LOG_ENTRY's."""
        return self.end if self.end is not None else self.size_hint

    def received(self) -> int:
        """Bytes received (each once)."""
        return sum(b - a for a, b in self.covered())

    def missing(self, limit: int = MAX_RANGES) -> list:
        """Up to `limit` [(ofs, count)] not received yet; the last one open-ended (count ALL_BYTES) when the end is
        not known or not reached."""
        gaps, pos = [], 0
        for a, b in self.covered():
            if a > pos:
                gaps.append((pos, a - pos))
            pos = max(pos, b)
        size = self.size
        if size is None or pos < size or self.end is None:
            gaps.append((pos, ALL_BYTES))
        return gaps[:limit]

    @property
    def complete(self) -> bool:
        """Every byte up to the end of the log came (an empty log: once its end was said)."""
        size = self.size
        if size == 0:
            return self.end is not None
        # the byte count first: the merge of the ranges runs only when it can succeed
        return size is not None and self.bytes >= size and self.covered() == [(0, size)]

    def data(self) -> bytes:
        """The log's bytes (complete only)."""
        out = bytearray(self.size)
        for ofs, part in self.parts.items():
            stop = min(ofs + len(part), self.size)
            out[ofs:stop] = part[:stop - ofs]
        return bytes(out)


def download(c, entry: LogEntry, path, progress=None, stall_s: float = STALL_S) -> dict:
    """Download log `entry` into `path`: {"bytes", "seconds", "requests"} (re-requests included). MavTimeout when
    no new data came for `stall_s`."""
    c._need_vehicle()
    chunks = Chunks(entry.size)
    t0 = last = last_new = time.monotonic()
    requests = 1

    def ask(ofs, count):
        c.send(MAV.MAVLink_log_request_data_message(c.target_system, c.target_component, entry.id, ofs, count))

    ask(0, ALL_BYTES)
    while not chunks.complete:
        m = c.recv_match("LOG_DATA", 0.05, lambda m: m.id == entry.id)
        now = time.monotonic()
        if m is not None:
            if chunks.add(m.ofs, m.count, m.data):
                last_new = now
            last = now
            if progress is not None:
                progress(chunks.bytes, chunks.size)
            continue
        if now - last_new > stall_s:
            raise MavTimeout(f"log {entry.id}: no data for {stall_s:g} s ({chunks.received()} of "
                             f"{chunks.size} bytes)")
        if now - last >= DATA_RETRY_S:  # the stream stopped: ask for what is missing
            last = now
            for ofs, count in chunks.missing():
                ask(ofs, count)
                requests += 1
    c.send(MAV.MAVLink_log_request_end_message(c.target_system, c.target_component))
    data = chunks.data()
    path = Path(path)
    part = path.with_name(path.name + ".part")
    try:
        part.write_bytes(data)
        os.replace(part, path)
    except OSError as exc:
        raise MavError(f"cannot write {path}: {exc.strerror or exc}") from None
    return {"bytes": len(data), "seconds": time.monotonic() - t0, "requests": requests}


def add_parser(sub):
    """The `logs` subcommand of l1quad-ground."""
    lg = sub.add_parser("logs", help="list or download the vehicle's flight logs (ULog, one per flight)")
    lg.add_argument("action", choices=("list", "download"), help="list the logs, or download one")
    lg.add_argument("log", nargs="?", default="latest", metavar="ID|latest",
                    help="download: the log's id as `logs list` shows it, or latest (default)")
    lg.add_argument("--out", metavar="FILE", help="download: the file to write (default log_ID_DATE.ulg here)")
    return lg


def bad_args(args) -> str | None:
    """What is wrong with a `logs` command line (None: nothing)."""
    if args.action == "download" and not (args.log == "latest" or args.log.isdigit()):
        return f"logs download {args.log!r}: an id from `logs list`, or latest"
    if args.action == "list" and args.out:
        return "logs list takes no --out (logs download --out FILE)"
    return None


def run(c, args, out=sys.stdout) -> int:
    """`logs list` / `logs download` with a connected client; the exit status."""
    entries = list_logs(c, timeout=args.timeout + 5.0)
    if args.action == "list":
        if not entries:
            print("no logs on the vehicle", file=out)
            return 0
        print(f"{'id':>4}  {'start (UTC)':19s}  {'size':>12}", file=out)
        for e in entries:
            print(f"{e.id:4d}  {e.when():19s}  {e.size:12d}", file=out)
        return 0
    if not entries:
        print("l1quad-ground: error: the vehicle has no logs", file=sys.stderr)
        return 1
    if args.log == "latest":
        entry = max(entries, key=lambda e: (e.time_utc, e.id))
    else:
        found = [e for e in entries if e.id == int(args.log)]
        if not found:
            print(f"l1quad-ground: error: no log {args.log} (ids {entries[0].id}..{entries[-1].id})",
                  file=sys.stderr)
            return 1
        entry = found[0]
    path = Path(args.out) if args.out else Path(entry.default_name())
    r = download(c, entry, path)
    rate = r["bytes"] / r["seconds"] / 1000 if r["seconds"] > 0 else 0.0
    print(f"log {entry.id}: {r['bytes']} bytes in {r['seconds']:.1f} s ({rate:.0f} kB/s, "
          f"{r['requests'] - 1} re-requests) -> {path}", file=out)
    return 0
