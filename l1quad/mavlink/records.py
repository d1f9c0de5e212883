"""MAVLink payloads as numpy records, framed by a compiled kernel: the simulator's hot path (`sitl.messages`).

`record_dtype(codec)` is a message's payload as a packed little-endian numpy record generated from pymavlink's
metadata (the `l1quad.mavlink.mavcodec.FastCodec`'s wire order, struct codes and array lengths): its fields have the
message's names and its bytes are the payload's, so a compiled kernel fills a message by field name (`rec.lat = ...`)
and frames its bytes. `frame_payload` (numba) frames one payload as `l1quad.mavlink.mav.Endpoint.frame` does:
MAVLink 2, trailing zero bytes truncated (one stays), the X.25 checksum with the message's crc_extra
(tests/test_mavlink.py compares the bytes with pymavlink's).

Imported by the simulator only: a ground station never loads numba (tests/test_cli_startup.py).
"""
from __future__ import annotations

import sys

import numpy as np
from numba import njit

from l1quad.mavlink.dialect import HEADER_LEN_V2, STX_V2
from l1quad.mavlink.mavcodec import FastCodec

# struct codes -> numpy scalar types (little-endian, as MAVLink's wire)
_NUMPY = {"Q": "<u8", "q": "<i8", "I": "<u4", "i": "<i4", "H": "<u2", "h": "<i2", "B": "u1", "b": "i1",
          "f": "<f4", "d": "<f8"}


def record_dtype(codec: FastCodec) -> np.dtype:
    """The payload of `codec`'s message as a packed numpy record: one field per message field, in wire order, arrays
    as sub-arrays; its itemsize is the payload's full length. ValueError for a message with char fields."""
    fields = []
    for (name, n, array, char), (_count, code) in zip(codec.wire, codec._codes):
        if char:
            raise ValueError(f"{codec.name}.{name}: char fields have no record layout here")
        fields.append((name, _NUMPY[code], (n,)) if array else (name, _NUMPY[code]))
    dt = np.dtype(fields)
    if dt.itemsize != codec.size:  # a packed record is the wire struct; anything else is a layout we misread
        raise ValueError(f"{codec.name}: record of {dt.itemsize} bytes for a {codec.size}-byte payload")
    return dt


def native() -> bool:
    """Whether records of little-endian fields are native here (numba compiles native byte order only)."""
    return sys.byteorder == "little"


@njit(cache=True)
def crc_byte(b, crc):
    """The X.25 (CRC-16/MCRF4XX) checksum `crc` carried over one byte `b` (MAVLink's `crc_accumulate`)."""
    tmp = (b ^ (crc & 0xFF)) & 0xFF
    tmp = (tmp ^ (tmp << 4)) & 0xFF
    return ((crc >> 8) ^ (tmp << 8) ^ (tmp << 3) ^ (tmp >> 4)) & 0xFFFF


def _crc_table() -> np.ndarray:
    """The (256,) table of the byte-at-a-time X.25 update: crc' = (crc >> 8) ^ TABLE[(crc ^ b) & 0xFF]."""
    return np.array([crc_byte.py_func(b, 0) for b in range(256)], dtype=np.int64)


CRC_TABLE = _crc_table()


@njit(cache=True)
def crc_accumulate(buf, start, end, crc):
    """`crc_byte` over buf[start:end], a table lookup per byte (`CRC_TABLE`)."""
    for i in range(start, end):
        crc = (crc >> 8) ^ CRC_TABLE[(crc ^ buf[i]) & 0xFF]
    return crc


@njit(cache=True)
def frame_payload(buf, pos, raw, start, size, seq, sysid, compid, msgid, crc_extra):
    """Frame the payload raw[start:start + size] (uint8) at buf[pos:] as MAVLink 2 with sequence number `seq`:
    the trailing zero bytes truncated (at least one stays), the checksum over the header's bytes after the start
    marker, the payload and crc_extra. Returns the position after the frame."""
    n = size
    while n > 1 and raw[start + n - 1] == 0:
        n -= 1
    buf[pos] = STX_V2
    buf[pos + 1] = n
    buf[pos + 2] = 0  # incompatibility flags: unsigned
    buf[pos + 3] = 0  # compatibility flags
    buf[pos + 4] = seq & 0xFF
    buf[pos + 5] = sysid
    buf[pos + 6] = compid
    buf[pos + 7] = msgid & 0xFF
    buf[pos + 8] = (msgid >> 8) & 0xFF
    buf[pos + 9] = (msgid >> 16) & 0xFF
    p = pos + HEADER_LEN_V2
    for i in range(n):
        buf[p + i] = raw[start + i]
    end = p + n
    crc = crc_byte(crc_extra, crc_accumulate(buf, pos + 1, end, 0xFFFF))
    buf[end] = crc & 0xFF
    buf[end + 1] = crc >> 8
    return end + 2
