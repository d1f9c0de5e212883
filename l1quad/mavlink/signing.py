"""MAVLink 2 message signing (https://mavlink.io/en/guide/message_signing.html): key files, signatures, replay state.

Pure (no sockets, no logging, no framing): `l1quad.mavlink.mav.Endpoint.attach_signing` uses a `Signing` to sign what it
sends and to verify what it receives; `autopilot.gcs.server` and `ground.station.mavclient` attach one for
`--signing-key FILE`.

* Key file (`load_key`): exactly 64 hexadecimal characters (surrounding whitespace ignored) are the 32-byte key
  itself; anything else is a passphrase and the key is the SHA-256 of the file's stripped bytes, which is how
  MAVProxy's `signing setup|key PASSPHRASE` derives it, so the same (one-word, ASCII) passphrase in a file here
  and typed into MAVProxy gives the same key. Errors name the file and never show its content.
* Signature: the first 6 bytes of SHA-256(key + frame header + payload + CRC + link id + 48-bit timestamp), the
  incompatibility flag 0x01 set in the header (so the CRC covers it), 13 bytes appended: link id, timestamp,
  signature. Timestamps are 10 µs units since 2015-01-01 00:00 UTC.
* Outgoing timestamps are strictly increasing (max of the wall clock and the last one used + 1) and never fall
  behind the newest timestamp accepted from a peer (the spec's rule, so a peer's later frames compare sanely).
* Incoming frames: the signature is checked first (so a wrong key is told apart from a replay), then the
  timestamp. Replay state is per stream, keyed by (sysid, compid, link id) as the spec says: a frame is accepted
  only with a timestamp greater than the last one accepted on its stream; the first frame of a stream is refused
  when its timestamp is more than 60 s behind our clock. The stream state is updated only after the signature
  checked out, so a forged frame cannot move a stream's timestamp ahead and lock the real sender out (pymavlink's
  `check_signature` updates it before comparing the digest).

The key is kept only as a SHA-256 state primed with it (never as an attribute to print); `repr()` of a `Signing`
does not show it.
"""
from __future__ import annotations

import hashlib
import hmac
import struct
import time

EPOCH_2015_UNIX_S = 1420070400  # 2015-01-01 00:00:00 UTC, the signing epoch
TICKS_PER_S = 100_000  # timestamp unit: 10 µs
NEW_STREAM_MAX_AGE_TICKS = 60 * TICKS_PER_S  # a new stream more than 1 minute behind our clock is refused
KEY_LEN = 32
SIGNATURE_LEN = 13  # link id (1) + timestamp (6) + signature (6)
IFLAG_SIGNED = 0x01

# verify() results (0 = accepted, so a refusal is truthy)
OK, UNSIGNED, BAD_SIGNATURE, REPLAYED, STALE = 0, 1, 2, 3, 4

_LINK_TS = struct.Struct("<BQ")  # link id + 64-bit timestamp; the first 7 bytes are the wire's 1 + 6


class SigningKeyError(ValueError):
    """A key file that cannot be used; the message names the file, never its content."""


def load_key(path: str) -> bytes:
    """The 32-byte signing key in file `path` (64 hex characters, or a passphrase hashed with SHA-256)."""
    try:
        with open(path, "rb") as fh:
            data = fh.read()
    except FileNotFoundError:
        raise SigningKeyError(f"signing key file {path}: no such file") from None
    except IsADirectoryError:
        raise SigningKeyError(f"signing key file {path}: is a directory") from None
    except OSError as exc:
        raise SigningKeyError(f"signing key file {path}: cannot read it: {exc.strerror or type(exc).__name__}") \
            from None
    return key_from_bytes(data, path)


def key_from_bytes(data: bytes, name: str = "<key>") -> bytes:
    """The key that the content `data` of a key file stands for (see `load_key`); `name` is used in errors."""
    text = data.strip()
    if not text:
        raise SigningKeyError(f"signing key file {name}: is empty (expected 64 hex characters or a passphrase)")
    if len(text) == 2 * KEY_LEN:
        try:
            return bytes.fromhex(text.decode("ascii"))
        except (UnicodeDecodeError, ValueError):
            pass  # 64 characters that are not hex: a passphrase like any other
    return hashlib.sha256(text).digest()


def wall_ticks(now_s: float | None = None) -> int:
    """The signing timestamp (10 µs units since 2015-01-01 UTC) of Unix time `now_s` (default: now)."""
    t = time.time() if now_s is None else now_s
    return max(int((t - EPOCH_2015_UNIX_S) * TICKS_PER_S), 0)


class Signing:
    """One key, our outgoing timestamp clock and the replay state of the streams we receive.

    `signature(frame, link_id)` returns the 13 bytes that sign a frame; `verify(buf, start, end, msgid)` checks
    the frame buf[start:end] and returns OK or the refusal reason. `allow_unsigned`: message ids
    accepted without (or with a bad) signature, as the spec's "accept unsigned" callback allows (default none).
    `clock`: Unix time in seconds (tests inject one). One object may serve several links: a shared clock keeps
    every outgoing timestamp unique, a shared stream table refuses a frame replayed onto another link.
    """

    __slots__ = ("_hash", "_last_ticks", "_streams", "_clock", "allow_unsigned")

    def __init__(self, key: bytes, allow_unsigned=(), clock=time.time):
        if len(key) != KEY_LEN:
            raise ValueError(f"a MAVLink signing key has {KEY_LEN} bytes, not {len(key)}")
        self._hash = hashlib.sha256(key)  # the key's hash state, copied per frame (the key is hashed once)
        self._last_ticks = 0
        self._streams: dict = {}  # (sysid, compid, link id) -> last accepted timestamp
        self._clock = clock
        self.allow_unsigned = frozenset(allow_unsigned)

    def __repr__(self) -> str:
        return f"<Signing: {len(self._streams)} streams, key not shown>"

    # -- clock --------------------------------------------------------------------------------------------------
    def now_ticks(self) -> int:
        """Our clock: the wall clock, never behind a timestamp we sent or accepted (10 µs units since 2015)."""
        return max(wall_ticks(self._clock()), self._last_ticks)

    def next_timestamp(self) -> int:
        """The timestamp of the next frame we send: strictly greater than any we sent or accepted."""
        t = max(wall_ticks(self._clock()), self._last_ticks + 1)
        self._last_ticks = t
        return t

    # -- sending ------------------------------------------------------------------------------------------------
    def signature(self, frame, link_id: int, timestamp: int | None = None) -> bytes:
        """The 13 bytes to append to `frame` (a MAVLink 2 frame whose flag 0x01 is set and whose CRC covers it).

        `timestamp` (10 µs units since 2015) defaults to `next_timestamp()`; tests pass one to compare with
        pymavlink byte for byte."""
        tail = _LINK_TS.pack(link_id, self.next_timestamp() if timestamp is None else timestamp)[:7]
        h = self._hash.copy()
        h.update(frame)
        h.update(tail)
        return tail + h.digest()[:6]

    # -- receiving ----------------------------------------------------------------------------------------------
    def verify(self, buf, start: int, end: int, msgid: int) -> int:
        """OK, or why the frame buf[start:end] (CRC already checked) is refused: UNSIGNED, BAD_SIGNATURE,
        REPLAYED (not newer than its stream's last timestamp) or STALE (a new stream > 60 s behind our clock)."""
        if msgid in self.allow_unsigned:
            return OK
        if buf[start] != 0xFD or not buf[start + 2] & IFLAG_SIGNED:  # MAVLink 1 cannot be signed
            return UNSIGNED
        # the signature first, the timestamp rules after: a frame with the wrong key counts as badly signed
        # whatever its timestamp, so the counters tell a wrong key from a replay
        h = self._hash.copy()
        h.update(buf[start:end - 6])
        if not hmac.compare_digest(h.digest()[:6], bytes(buf[end - 6:end])):
            return BAD_SIGNATURE
        s = end - SIGNATURE_LEN
        ts = int.from_bytes(buf[s + 1:s + 7], "little")
        stream = (buf[start + 5], buf[start + 6], buf[s])
        last = self._streams.get(stream)
        if last is not None:
            if ts <= last:
                return REPLAYED
        elif ts + NEW_STREAM_MAX_AGE_TICKS < self.now_ticks():
            return STALE
        self._streams[stream] = ts
        if ts > self._last_ticks:  # the spec: our timestamp follows the newest accepted one
            self._last_ticks = ts
        return OK

