"""MAVLink telemetry logs (.tlog), the format of QGroundControl, MAVProxy and pymavlink's `mavlogdump.py`.

A .tlog is a sequence of records: an 8-byte big-endian timestamp (microseconds since the Unix epoch) followed by
one raw MAVLink frame. The stamps are the writer's `clock`: wall time by default; the simulator stamps with the
vehicle clock (`vehicle_clock`), as PX4 logs vehicle time, so that a lockstep run that flew 90 s in one second of
wall time spans 90 s in the log and replays at its own pace in MAVExplorer or `mavlogdump.py`.

`TlogWriter.write(data)` takes raw link bytes (any number of frames, possibly split across calls, as TCP delivers
them), cuts them into frames and writes one record per frame; bytes that do not start a
frame are skipped (they are counted by the link's parser, not logged).
"""
from __future__ import annotations

import struct
import time

_TS = struct.Struct(">Q")


def vehicle_clock(time_usec, epoch_s: float | None = None):
    """A `TlogWriter` clock on the vehicle clock: `epoch_s` (Unix seconds; default: now) plus `time_usec()`, the
    vehicle time in microseconds (a callable, read at every record)."""
    epoch = time.time() if epoch_s is None else float(epoch_s)
    return lambda: epoch + time_usec() * 1e-6


class TlogWriter:
    """Appends frames to a .tlog file; `close()` (or the context manager) flushes everything written."""

    def __init__(self, path: str, clock=time.time):
        self.path = path
        self._fh = open(path, "wb")
        self._buf = bytearray()
        self.clock = clock  # the records' time stamps (Unix seconds)
        self.frames = 0

    def write(self, data: bytes, t_s: float | None = None) -> None:
        """Log the frames of `data` (with what a previous call left unfinished), stamped `t_s` (Unix time in
        seconds; default: now)."""
        buf = self._buf
        buf += data
        ts = _TS.pack(int((self.clock() if t_s is None else t_s) * 1e6))
        i, n = 0, len(buf)
        out = []
        while i < n:
            b = buf[i]
            if b == 0xFD:
                if i + 3 > n:
                    break
                size = 12 + buf[i + 1] + (13 if buf[i + 2] & 1 else 0)
            elif b == 0xFE:
                if i + 2 > n:
                    break
                size = 8 + buf[i + 1]
            else:
                i += 1
                continue
            if i + size > n:
                break
            out.append(ts)
            out.append(bytes(buf[i:i + size]))
            self.frames += 1
            i += size
        del buf[:i]
        if out:
            self._fh.write(b"".join(out))

    def close(self) -> None:
        if not self._fh.closed:
            self._fh.flush()
            self._fh.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
