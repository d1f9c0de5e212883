"""Plain MAVLink 2 frames read into numeric rows by one compiled call: a vehicle process's hot path.

In lockstep a vehicle process receives the same few messages every period (the autopilot: the simulator's
ODOMETRY, HIL_SENSOR, HIL_STATE_QUATERNION, HIL_GPS, HEARTBEAT). `FrameReader.read(data)` checks and reads all
of them in one numba call: each frame's header, its X.25 checksum with the message's crc_extra, and for the
messages it was asked for, the named fields (a MAVLink 2 payload truncated of its trailing zeros reads as
zero-extended, as the spec says) into an int64 row and a float64 row (float32 fields widened exactly, as Python's
struct does). The messages it was not asked for are checked and skipped.

It reads only what needs no judgement: a buffer of complete, unsigned MAVLink 2 frames, back to back, of ids the
dialect knows, every checksum right, with nothing left over from an earlier read. Anything else (a frame cut by
the stream, junk, a bad checksum, a signed or MAVLink 1 frame, a message asked for but longer than the dialect
says, an unsigned 64-bit value beyond int64, more frames than `capacity`) returns None having changed nothing, and
the caller hands the same bytes to `Endpoint.parse`, which judges and counts them. For the buffers it reads, the
endpoint's counters move as `Endpoint.parse` would move them (`good_packets`, `ignored_packets`), and the values
equal the decoded messages' attributes (tests/test_reader.py holds both to `Endpoint.parse` and pymavlink).

Imported by the vehicle processes only: a ground station never loads numba (tests/test_cli_startup.py).
"""
from __future__ import annotations

import numpy as np
from numba import njit

from l1quad.mavlink.dialect import HEADER_LEN_V2, STX_V2
from l1quad.mavlink.mav import _CRC_EXTRA, Endpoint, codec  # _CRC_EXTRA: msgid -> bytes((crc_extra,))
from l1quad.mavlink.mavcodec import FastCodec
from l1quad.mavlink.records import crc_accumulate, crc_byte

# struct codes -> (numpy type read, byte size); a kind's field is read through a view of that type
_TYPES = {"f": (np.float32, 4), "d": (np.float64, 8), "q": (np.int64, 8), "Q": (np.uint64, 8), "i": (np.int32, 4),
          "I": (np.uint32, 4), "h": (np.int16, 2), "H": (np.uint16, 2), "b": (np.int8, 1), "B": (np.uint8, 1)}
_CODES = {c: k for k, c in enumerate("fdqQiIhHbB")}
NOT_WANTED, FALLBACK = -1, -2  # kind_of values besides the kinds 0.. of the messages asked for
_MAX_PAYLOAD = 255


def _field_columns(fc: FastCodec, names) -> list[tuple[int, int]]:
    """(byte offset, type code) of each named field of fc's payload, array fields expanded ("q" -> q[0..3])."""
    at, offset = {}, 0
    for (name, n, array, char), (_count, code) in zip(fc.wire, fc._codes):
        size = _TYPES[code][1] if code in _TYPES else 1
        at[name] = (offset, code, n if array else 1, char)
        offset += size * (n if array else 1)
    cols = []
    for name in names:
        if name not in at:
            raise ValueError(f"{fc.name} has no field {name!r}")
        off, code, n, char = at[name]
        if char or code not in _TYPES:
            raise ValueError(f"{fc.name}.{name}: only numeric fields are read")
        size = _TYPES[code][1]
        if off % size:  # MAVLink orders fields by size, so each is aligned within the payload; a view needs that
            raise ValueError(f"{fc.name}.{name} is not aligned in the payload")
        cols.extend((off + k * size, _CODES[code]) for k in range(n))
    return cols


class FrameReader:
    """Reads the buffers of plain frames it can (module docstring) for one `Endpoint`.

    `messages`: msgid -> (int field names, float field names), the messages to read, each a kind numbered in
    that order. After `read(data)` returned k: `kinds[:k]` is each frame's kind (`NOT_WANTED` for a message
    checked and skipped), `ints[:k]` and `floats[:k]` the frames' fields in the order named (integers as int64,
    floats as float64; a kind's unused columns are left as they were)."""

    def __init__(self, endpoint: Endpoint, messages: dict, capacity: int = 32):
        self.endpoint = endpoint
        table = max(_CRC_EXTRA) + 1
        self._kind_of = np.full(table, FALLBACK, dtype=np.int64)
        self._extra = np.zeros(table, dtype=np.int64)
        self._full = np.zeros(table, dtype=np.int64)
        for mid, extra in _CRC_EXTRA.items():
            self._extra[mid] = extra[0]
            wanted = endpoint.wanted is None or mid in endpoint.wanted
            self._kind_of[mid] = FALLBACK if wanted else NOT_WANTED  # wanted but not read here: parse judges it
        specs = []
        for kind, (mid, (int_names, float_names)) in enumerate(messages.items()):
            fc = codec(mid)
            self._kind_of[mid] = kind if endpoint.wanted is None or mid in endpoint.wanted else NOT_WANTED
            self._full[mid] = fc.size
            specs.append((_field_columns(fc, int_names), _field_columns(fc, float_names)))
        width_i = max([len(i) for i, _ in specs] + [1])
        width_f = max([len(f) for _, f in specs] + [1])
        self._int_cols = np.full((len(specs), width_i, 2), -1, dtype=np.int64)
        self._float_cols = np.full((len(specs), width_f, 2), -1, dtype=np.int64)
        for kind, (ic, fcols) in enumerate(specs):
            if any(code in (_CODES["f"], _CODES["d"]) for _, code in ic):
                raise ValueError("float fields are read as floats, not ints")
            if ic:
                self._int_cols[kind, :len(ic)] = ic
            if fcols:
                self._float_cols[kind, :len(fcols)] = fcols
        self._pad = np.zeros(_MAX_PAYLOAD + 1, dtype=np.uint8)
        self.kinds = np.zeros(capacity, dtype=np.int64)
        self.ints = np.zeros((capacity, width_i), dtype=np.int64)
        self.floats = np.zeros((capacity, width_f))
        self._counts = np.zeros(2, dtype=np.int64)
        # `_read`'s arrays in its order, for a compiled caller that reads a buffer itself (then `counted`)
        self.arrays = (self._kind_of, self._extra, self._full, self._int_cols, self._float_cols, self._pad,
                       self.kinds, self.ints, self.floats, self._counts)

    def plain(self, data) -> bool:
        """Whether `data` may be read here: the endpoint verifies no signatures and holds nothing of an earlier
        buffer, and there is data (else it is `Endpoint.parse`'s)."""
        ep = self.endpoint
        mav = ep.mav
        return ep._verify is None and len(mav.buf) <= mav.buf_index and bool(data)

    def counted(self) -> None:
        """After `_read` read a buffer on `arrays` (k >= 0): the endpoint's counters moved as `Endpoint.parse` would
        move them."""
        ep = self.endpoint
        ep.good_packets += int(self._counts[0])
        ep.ignored_packets += int(self._counts[1])

    def read(self, data) -> int | None:
        """The number of frames read from `data` (bytes), or None (nothing read, nothing counted): hand `data` to
        `Endpoint.parse`."""
        if not self.plain(data):
            return None
        k = _read(data, *self.arrays)
        if k < 0:
            return None
        self.counted()
        return k

    def warm_up(self) -> None:
        """Compile (or load from numba's cache) the kernel now, before a lockstep's watchdog is running: one call on
        a byte that is not a frame (nothing read, nothing counted)."""
        _read(b"\x00", self._kind_of, self._extra, self._full, self._int_cols, self._float_cols, self._pad,
              self.kinds, self.ints, self.floats, self._counts)


@njit(cache=True)
def _value(pad, off, code):
    """The field of type `code` (`_CODES`) at byte `off` of the zero-extended payload `pad`, as a float64."""
    if code == 0:
        return np.float64(pad.view(np.float32)[off // 4])
    if code == 1:
        return pad.view(np.float64)[off // 8]
    return np.float64(_int_value(pad, off, code))


@njit(cache=True)
def _int_value(pad, off, code):
    """The integer field of type `code` at byte `off` of `pad` as an int64 (a uint64 as its bits: `_read` has
    refused those beyond int64 before)."""
    if code == 2 or code == 3:
        return pad.view(np.int64)[off // 8]
    if code == 4:
        return np.int64(pad.view(np.int32)[off // 4])
    if code == 5:
        return np.int64(pad.view(np.uint32)[off // 4])
    if code == 6:
        return np.int64(pad.view(np.int16)[off // 2])
    if code == 7:
        return np.int64(pad.view(np.uint16)[off // 2])
    if code == 8:
        return np.int64(pad.view(np.int8)[off])
    return np.int64(pad[off])


@njit(cache=True)
def _read(buf, kind_of, extra, full, int_cols, float_cols, pad, kinds, ints, floats, counts):
    """Frames of buf into kinds/ints/floats (FrameReader); -1 at the first thing that is not a plain frame."""
    n = len(buf)
    i = 0
    k = 0
    good = 0
    skipped = 0
    while i < n:
        if buf[i] != STX_V2 or n - i < HEADER_LEN_V2 + 2 or buf[i + 2] != 0:  # not MAVLink 2, cut, or flagged
            return -1
        mlen = buf[i + 1]
        msgid = buf[i + 7] | (buf[i + 8] << 8) | (buf[i + 9] << 16)
        if msgid >= kind_of.shape[0] or kind_of[msgid] == -2 or k == kinds.shape[0]:
            return -1
        crc_at = i + HEADER_LEN_V2 + mlen
        if crc_at + 2 > n:
            return -1
        crc = crc_byte(extra[msgid], crc_accumulate(buf, i + 1, crc_at, 0xFFFF))
        if crc != (buf[crc_at] | (buf[crc_at + 1] << 8)):
            return -1
        kind = kind_of[msgid]
        kinds[k] = kind
        if kind < 0:
            skipped += 1
        else:
            size = full[msgid]
            if mlen > size:
                return -1
            p = i + HEADER_LEN_V2
            for b in range(size):
                pad[b] = buf[p + b] if b < mlen else 0
            for c in range(int_cols.shape[1]):
                off = int_cols[kind, c, 0]
                if off < 0:
                    break
                code = int_cols[kind, c, 1]
                if code == 3 and pad[off + 7] >= 128:  # a uint64 beyond int64: Python's int is exact, ours not
                    return -1
                ints[k, c] = _int_value(pad, off, code)
            for c in range(float_cols.shape[1]):
                off = float_cols[kind, c, 0]
                if off < 0:
                    break
                floats[k, c] = _value(pad, off, float_cols[kind, c, 1])
            good += 1
        k += 1
        i = crc_at + 2
    counts[0] = good
    counts[1] = skipped
    return k
