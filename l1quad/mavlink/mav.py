"""pymavlink, pinned: MAVLink 2 with the `common` dialect, and the framing helpers every link module uses.

Every process talks MAVLink through this module only (`sitl.link`, `autopilot.link`, `ground.station.mavclient`), so the
dialect and protocol version are decided once. `Endpoint` frames and parses MAVLink with counters of what could
not be parsed, so that bad input is counted, never raised.

Fast path (the lockstep link runs ~10^4 round trips per simulated minute, so per-message cost matters):

* `Endpoint.parse` splits the received bytes into frames itself (MAVLink 2, 0xFD, and MAVLink 1, 0xFE), checks
  each frame's CRC (X.25 / CRC-16-MCRF4XX with the message's crc_extra, via `fastcrc`, the C routine pymavlink
  itself uses) and keeps a partial frame for the next call, so frames split across TCP reads are reassembled.
  Messages outside the endpoint's `wanted` set are skipped after the CRC check without being decoded (counted in
  `ignored_packets`); ids the dialect does not know are skipped too (`unknown_packets`). Garbage, bad CRCs,
  undecodable frames count in `bad_packets` (one per corrupt stretch, not per byte) and the splitter resyncs on
  the next start marker.
* The hot messages (`FAST_MESSAGES`: ODOMETRY, HIL_SENSOR, HIL_ACTUATOR_CONTROLS) are decoded by `FastCodec`,
  generated from pymavlink's own per-message metadata (wire struct, field order, array lengths, crc_extra): the
  result has the pymavlink message's attribute names (arrays as lists) and `get_msgId()`, `get_type()`,
  `get_srcSystem()`, ... . Truncated MAVLink 2 payloads are zero-padded as the spec says. Everything else is
  decoded by pymavlink (`MAVLink.decode`), so its objects are the usual pymavlink messages.
* `Endpoint.frame(codec, payload)` frames a payload packed with `FastCodec.struct` / `FastCodec.packer`
  (MAVLink 2, trailing zeros truncated, next sequence number); `Endpoint.pack(msg)` does the same for any
  pymavlink message object. Both share one sequence counter (`mav.seq`), incremented per frame.

A partial frame waiting for more bytes is kept in `mav.buf` (from `mav.buf_index`), where pymavlink keeps it, so a
datagram user can see and drop it.

Signing (`attach_signing(l1quad.mavlink.signing.Signing, link_id)`, for the GCS links): every frame sent is signed and
every frame received is verified before it is decoded; unsigned, badly signed and replayed frames are dropped and
counted (`unsigned_refused`, `bad_signature`, `replayed`; a new stream too old counts as replayed). Without it an
endpoint works as before, at the same cost (the sim link's hot path pays one local `is None` test per accepted frame)
and accepts signed frames without checking them, as the spec says a system without signing does.
"""
from __future__ import annotations

import math
import re
import struct

from l1quad.mavlink.dialect import HEADER_LEN_V1, HEADER_LEN_V2, IFLAG_SIGNED, SIGNATURE_LEN, STX_V1, STX_V2, mavlink  # noqa: F401
from l1quad.mavlink.mavcodec import FastCodec, FastMessage, codec  # noqa: F401  (the codecs' public face: mav.codec(...))
from l1quad.mavlink.signing import BAD_SIGNATURE, UNSIGNED

try:  # the C CRC pymavlink itself uses when available (a dependency of l1quad)
    from fastcrc.crc16 import mcrf4xx as _crc16
except ImportError:  # pragma: no cover - fall back to pymavlink's own (pure Python) implementation
    def _crc16(data, initial=0xFFFF):
        c = mavlink.x25crc()
        c.crc = initial
        c.accumulate(bytes(data))
        return c.crc

MAV = mavlink
SYSTEM_ID = 1
AUTOPILOT_COMPONENT = 1  # MAV_COMP_ID_AUTOPILOT1
SIM_COMPONENT = 51  # a simulator's own component id (PX4 simulators use a non-autopilot id as well)
GCS_SYSTEM_ID = 255

# HIL_SENSOR.fields_updated: acc (0-2), gyro (3-5), mag (6-8), abs_pressure 9, pressure_alt 11, temperature 12
HIL_SENSOR_ALL = 0x1FF | (1 << 9) | (1 << 11) | (1 << 12)
HIL_ACTUATOR_LOCKSTEP = 1
MODE_ARMED = mavlink.MAV_MODE_FLAG_SAFETY_ARMED  # 128
FORCE_DISARM = 21196  # MAV_CMD_COMPONENT_ARM_DISARM param2 that forces a disarm in flight (the spec's, PX4's)


# accepted unsigned when signing is on: what SiK-style radios inject on the link themselves (PX4 and ArduPilot let
# it through as well); nothing acts on it here
SIGNING_UNSIGNED_OK = frozenset({mavlink.MAVLINK_MSG_ID_RADIO_STATUS})

FAST_MESSAGES = (mavlink.MAVLINK_MSG_ID_ODOMETRY, mavlink.MAVLINK_MSG_ID_HIL_SENSOR,
                 mavlink.MAVLINK_MSG_ID_HIL_ACTUATOR_CONTROLS)

_STX = re.compile(b"[\xfd\xfe]")
_CRC = struct.Struct("<H")
_HDR = struct.Struct("<BBxxB")  # STX, payload length, incompat and compat flags 0, sequence
_MAP = mavlink.mavlink_map
_CRC_EXTRA = {mid: bytes((cls.crc_extra,)) for mid, cls in _MAP.items()}
_PYMAVLINK = object()  # decoder marker: decode with pymavlink
_WAIT, _JUNK, _FRAME = 0, 1, 2  # what the bytes at a position are: a frame cut short, junk, a frame


def crc_x25(data, crc_extra: int) -> int:
    """The MAVLink checksum of `data` (a frame without its start marker and CRC) with `crc_extra`."""
    return _crc16(bytes((crc_extra,)), _crc16(data))


class Endpoint:
    """One MAVLink codec (our system/component ids) with parse-error counters.

    `parse(data)` returns the well-formed messages in `data` and counts the rest; `pack(msg)` and
    `frame(codec, payload)` frame a message. `wanted`: the message ids `parse` returns (None = all); others are
    CRC-checked and skipped. `fast`: the ids decoded by `FastCodec` instead of pymavlink.
    """

    def __init__(self, system_id: int = SYSTEM_ID, component_id: int = AUTOPILOT_COMPONENT, *,
                 wanted=None, fast=FAST_MESSAGES):
        self.mav = mavlink.MAVLink(None, srcSystem=system_id, srcComponent=component_id)
        self.mav.robust_parsing = True
        self.system_id = system_id
        self.component_id = component_id
        self.bad_packets = 0
        self.internal_errors = 0  # exceptions inside the splitter: bugs, never bad input (tests assert zero)
        self.last_internal_error = ""
        self.good_packets = 0
        self.ignored_packets = 0
        self.unknown_packets = 0
        self.wanted = None if wanted is None else frozenset(wanted)
        fast = {mid: codec(mid).decode for mid in fast}
        # msgid -> (crc_extra byte, decoder: a FastCodec's, _PYMAVLINK, or None = not wanted)
        self._table = {mid: (extra, None if self.wanted is not None and mid not in self.wanted else
                             fast.get(mid, _PYMAVLINK)) for mid, extra in _CRC_EXTRA.items()}
        self._ids = bytes((system_id, component_id))
        self._tails: dict = {}  # msgid -> the header's last 5 bytes (sysid, compid, msgid)
        self._resync = False  # inside a corrupt stretch: do not count it twice
        self.signing = None  # an l1quad.mavlink.signing.Signing once attach_signing() was called
        self._verify = None  # its verify(), looked up once per parse() call
        self.link_id = 0
        self.unsigned_refused = 0
        self.bad_signature = 0
        self.replayed = 0  # replayed timestamps and new streams older than 60 s

    def attach_signing(self, signing, link_id: int = 0) -> None:
        """Sign every frame sent with `signing` (an `l1quad.mavlink.signing.Signing`) as link `link_id`, and refuse
        received frames that are unsigned, badly signed or replayed (see the module docstring)."""
        if not 0 <= link_id <= 255:
            raise ValueError(f"link id {link_id} is not in 0..255")
        self.signing = signing
        self._verify = signing.verify
        self.link_id = link_id
        # instance attributes shadow the unsigned methods: the unsigned endpoint's frame() and pack() stay as they
        # were, without even a test of whether signing is on
        unsigned_frame, unsigned_pack = Endpoint.frame.__get__(self), Endpoint.pack.__get__(self)
        self.frame = lambda codec_, payload: self._signed(unsigned_frame(codec_, payload))
        self.pack = lambda msg: self._signed(unsigned_pack(msg))

    def _signed(self, frame: bytes) -> bytes:
        """An unsigned MAVLink 2 frame with the signed flag set, its CRC redone over it and the signature added."""
        f = bytearray(frame[:-2])
        f[2] |= IFLAG_SIGNED
        f += _CRC.pack(_crc16(_CRC_EXTRA[f[7] | f[8] << 8 | f[9] << 16], _crc16(f[1:])))
        f += self.signing.signature(f, self.link_id)
        return bytes(f)

    def _refuse(self, why: int) -> None:
        """Count a frame the signing check refused (`why`: an l1quad.mavlink.signing result)."""
        if why == UNSIGNED:
            self.unsigned_refused += 1
        elif why == BAD_SIGNATURE:
            self.bad_signature += 1
        else:
            self.replayed += 1

    # -- receiving ------------------------------------------------------------------------------------------
    def parse(self, data) -> list:
        """Messages decoded from `data` (plus any partial frame kept from before); bad input is counted."""
        try:
            return self._parse(data)
        except Exception as exc:  # noqa: BLE001 - a bug here must not take a process down, nor pass for bad input
            self.internal_errors += 1
            self.last_internal_error = f"{type(exc).__name__}: {exc}"
            self.mav.buf = bytearray()
            self.mav.buf_index = 0
            return []

    def parse_datagram(self, data) -> list:
        """`parse` for a datagram transport (UDP): a datagram holds whole frames, so a frame cut at its end is
        corrupt (counted), never the start of the next datagram's, and each datagram's corruption counts anew."""
        self._resync = False
        out = self.parse(data)
        if self.mav.buf:
            if not self._resync:
                self.bad_packets += 1
            self.mav.buf = bytearray()
            self.mav.buf_index = 0
        self._resync = False
        return out

    def _parse(self, data) -> list:
        mav = self.mav
        if len(mav.buf) > mav.buf_index:
            buf = mav.buf[mav.buf_index:]
            buf += data
        else:
            buf = data
        n = len(buf)
        out = []
        i = 0
        resync = self._resync
        verify = self._verify
        frame_at = self._frame_at
        bad = 0
        while i < n:
            status, i_next = frame_at(buf, i, n, out, verify)
            if status == _WAIT:
                break
            if status == _JUNK:  # one bad packet per run of junk, however long
                if not resync:
                    bad += 1
                    resync = True
            else:
                resync = False
            i = i_next
        if i < n:
            mav.buf = bytearray(buf[i:])
        elif mav.buf:
            mav.buf = bytearray()
        mav.buf_index = 0
        self._resync = resync
        self.bad_packets += bad
        return out

    def _frame_at(self, buf, i: int, n: int, out: list, verify) -> tuple[int, int]:
        """(_WAIT | _JUNK | _FRAME, where to look next) for the bytes at buf[i:n]; a frame's message, if it is
        wanted, decodes and signs off, is appended to `out`."""
        # literals on purpose here: 0xFD / 0xFE start markers, 10 / 6 header bytes, 13 signature bytes
        c = buf[i]
        if c == 0xFD:
            if n - i < 10:
                return _WAIT, i
            mlen = buf[i + 1]
            flags = buf[i + 2]
            if flags > 1:  # an incompatibility flag we do not know (only 1 = signed is): the spec says drop
                return _JUNK, i + 1
            h = i + 4  # seq, sysid, compid
            crc_at = i + 10 + mlen
            end = crc_at + 15 if flags else crc_at + 2
            msgid = buf[i + 7] | buf[i + 8] << 8 | buf[i + 9] << 16
        elif c == 0xFE:
            if n - i < 6:
                return _WAIT, i
            mlen = buf[i + 1]
            h = i + 2
            crc_at = i + 6 + mlen
            end = crc_at + 2
            msgid = buf[i + 5]
        else:  # garbage up to the next start marker
            m = _STX.search(buf, i)
            return _JUNK, (m.start() if m else n)
        if end > n:  # incomplete: wait for more, unless a complete valid frame follows (then this is junk)
            return (_JUNK, i + 1) if self._valid_frame_after(buf, i + 1, n) else (_WAIT, i)
        followed = end == n or buf[end] == 0xFD or buf[end] == 0xFE  # the next frame starts right after
        info = self._table.get(msgid)
        if info is None:  # an id the dialect does not know: no crc_extra to check it with
            if followed:
                self.unknown_packets += 1
                return _FRAME, end
            return _JUNK, i + 1
        extra, dec = info
        if _crc16(extra, _crc16(buf[i + 1:crc_at])) != buf[crc_at] | buf[crc_at + 1] << 8:
            # a real frame with a corrupt payload ends where the next one starts: skip it whole
            return _JUNK, (end if followed and end < n else i + 1)
        if dec is None:  # not wanted: skipped undecoded
            self.ignored_packets += 1
        elif verify is not None and (why := verify(buf, i, end, msgid)):  # signing on: refused, undecoded
            self._refuse(why)
        else:
            self._decode(buf, i, end, h, mlen, dec, out)
        return _FRAME, end

    def _decode(self, buf, i: int, end: int, h: int, mlen: int, dec, out: list) -> None:
        """Append the message of the CRC-valid frame buf[i:end] to `out` (a payload that does not decode counts
        as a bad packet); `h` is where its sequence, system and component ids are."""
        try:
            if dec is _PYMAVLINK:
                out.append(self.mav.decode(bytearray(buf[i:end])))
            else:
                out.append(dec(buf, h + (6 if buf[i] == 0xFD else 4), mlen, buf[h], buf[h + 1], buf[h + 2]))
            self.good_packets += 1
        except (mavlink.MAVError, struct.error):
            self.bad_packets += 1

    @staticmethod
    def _valid_frame_after(buf, start: int, n: int) -> bool:
        """True when a complete frame with a valid CRC starts in buf[start:n]."""
        while True:
            m = _STX.search(buf, start)
            if m is None:
                return False
            i = m.start()
            start = i + 1
            if buf[i] == STX_V2:
                if n - i < HEADER_LEN_V2 or buf[i + 2] & ~IFLAG_SIGNED:
                    continue
                crc_at = i + HEADER_LEN_V2 + buf[i + 1]
                end = crc_at + 2 + (SIGNATURE_LEN if buf[i + 2] & IFLAG_SIGNED else 0)
                msgid = buf[i + 7] | buf[i + 8] << 8 | buf[i + 9] << 16
            else:
                if n - i < HEADER_LEN_V1:
                    continue
                crc_at = i + HEADER_LEN_V1 + buf[i + 1]
                end = crc_at + 2
                msgid = buf[i + 5]
            extra = _CRC_EXTRA.get(msgid)
            if end > n or extra is None:
                continue
            if _crc16(extra, _crc16(buf[i + 1:crc_at])) == buf[crc_at] | buf[crc_at + 1] << 8:
                return True

    # -- sending --------------------------------------------------------------------------------------------
    def frame(self, codec_: FastCodec, payload: bytes) -> bytes:
        """The MAVLink 2 frame of a packed payload, with our ids and the next sequence number.

        Trailing zero bytes are truncated (MAVLink 2; at least one byte stays), as pymavlink does."""
        p = payload.rstrip(b"\x00") or b"\x00"
        mav = self.mav
        seq = mav.seq
        mav.seq = (seq + 1) & 0xFF
        mid = codec_.msgid
        tail = self._tails.get(mid)
        if tail is None:
            tail = self._tails[mid] = self._ids + bytes((mid & 0xFF, (mid >> 8) & 0xFF, mid >> 16))
        f = _HDR.pack(STX_V2, len(p), seq) + tail + p
        return f + _CRC.pack(_crc16(_CRC_EXTRA[mid], _crc16(f[1:])))

    def pack(self, msg) -> bytes:
        """The MAVLink 2 frame of a pymavlink message, with our ids and the next sequence number."""
        mav = self.mav
        data = msg.pack(mav)
        mav.seq = (mav.seq + 1) & 0xFF
        return data


def encode_int32(v: int) -> float:
    """Bytewise INT32 parameter encoding (PX4's): the float whose four bytes are those of int32 `v`."""
    return struct.unpack("<f", struct.pack("<i", int(v)))[0]


def decode_int32(f: float) -> int:
    """The int32 whose bytes are float `f` (inverse of `encode_int32`)."""
    return struct.unpack("<i", struct.pack("<f", f))[0]


def to_float32(v: float) -> float:
    """`v` rounded to the nearest float32 (what a MAVLink float field carries); overflow gives +-inf, NaN stays
    NaN."""
    try:
        return struct.unpack("<f", struct.pack("<f", v))[0]
    except (OverflowError, struct.error):
        return math.copysign(math.inf, v)


def clamp_i16(v: float) -> int:
    """Rounded and clamped to int16 (NaN -> 0)."""
    if v >= 32767.0:
        return 32767
    if v <= -32768.0:
        return -32768
    return round(v) if v == v else 0


def clamp_u16(v: float) -> int:
    """Rounded and clamped to uint16 (NaN -> 0)."""
    if v >= 65535.0:
        return 65535
    if v <= 0.0:
        return 0
    return round(v) if v == v else 0


def wire_float32(a):
    """The float64 array `a` rounded in place to what a MAVLink float field carries (IEEE float32); returns it."""
    a[...] = a.astype("<f4")
    return a
