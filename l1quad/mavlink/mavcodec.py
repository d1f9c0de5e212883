"""MAVLink code generation for the hot messages: struct-level codecs built from pymavlink's own per-message metadata.

`FastCodec` (one per message id, `codec(msgid)`) decodes a payload into a `FastMessage` (pymavlink's attribute
names and accessors over plain attributes) and packs one from values in wire order (`packer(**fixed)` packs the
constant stretches once). `l1quad.mavlink.mav.Endpoint` decodes `FAST_MESSAGES` with them and everything else with
pymavlink; the bytes equal pymavlink's (tests/test_mavlink.py).
"""
from __future__ import annotations

import re
import struct

from l1quad.mavlink.dialect import HEADER_LEN_V1, HEADER_LEN_V2, LAZY_ARRAY_MIN, STX_V2, mavlink

_MAP = mavlink.mavlink_map


class FastMessage:
    """Base of the messages `FastCodec` decodes: pymavlink's accessors over plain attributes."""

    __slots__ = ("_seq", "_src_system", "_src_component")
    _msgid = -1
    _msgname = ""
    fieldnames: list = []

    def get_msgId(self) -> int:
        return self._msgid

    def get_type(self) -> str:
        return self._msgname

    def get_srcSystem(self) -> int:
        return self._src_system

    def get_srcComponent(self) -> int:
        return self._src_component

    def get_seq(self) -> int:
        return self._seq

    def get_fieldnames(self) -> list:
        return self.fieldnames

    def pymavlink_message(self):
        """The same message as a pymavlink object (header fields not carried over)."""
        args = []
        for n in self.fieldnames:
            raw = getattr(self, f"_{n}_raw", None)  # char arrays: the bytes, as pymavlink's constructor takes
            args.append(getattr(self, n) if raw is None else raw)
        return _MAP[self._msgid](*args)

    def pack(self, mav, force_mavlink1: bool = False) -> bytes:
        """Frame it again with pymavlink (as pymavlink's `msg.pack(mav)`)."""
        return self.pymavlink_message().pack(mav, force_mavlink1=force_mavlink1)

    def to_dict(self) -> dict:
        d = {"mavpackettype": self._msgname}
        for name in self.fieldnames:
            d[name] = getattr(self, name)
        return d

    def __eq__(self, other) -> bool:
        try:
            return self.get_msgId() == other.get_msgId() and all(
                getattr(self, n) == getattr(other, n) for n in self.fieldnames)
        except AttributeError:
            return NotImplemented

    __hash__ = None

    def __repr__(self) -> str:
        return f"{self._msgname} {{" + ", ".join(f"{n} : {getattr(self, n)!r}" for n in self.fieldnames) + "}"


class FastCodec:
    """Struct-level encoder and decoder of one message type, generated from pymavlink's metadata of `cls`.

    * `struct`: the wire-order `struct.Struct` (pymavlink's `unpacker`); `struct.pack(*values)` takes the fields in
      wire order (`ordered_fieldnames`, i.e. sorted by type size), arrays flattened.
    * `packer(**fixed)`: a faster pack for a message whose `fixed` fields are constant: it takes the remaining
      fields only (wire order, arrays flattened); constant stretches are packed once.
    * `decode(buf, offset, length, seq, sysid, compid)`: the message in buf[offset:offset+length] (zero-padded
      when truncated), an object with the pymavlink attribute names and values: arrays as lists, char arrays as
      this pymavlink gives them (str, with the bytes in `_<name>_raw`). Arrays of `LAZY_ARRAY_MIN` or more
      elements (ODOMETRY's covariances) are unpacked on first access, from a copy of the payload.
    """

    def __init__(self, cls):
        self.cls = cls
        self.msgid = cls.id
        self.name = cls.msgname
        self.crc_extra = cls.crc_extra
        self.struct = cls.unpacker
        self.size = cls.unpacker.size
        types = dict(zip(cls.fieldnames, cls.fieldtypes))
        # (name, items in the unpacked tuple, is an array, is a char array) in wire order
        self.wire = []
        for name, n, alen in zip(cls.ordered_fieldnames, cls.lengths, cls.array_lengths):
            char = types[name] == "char"
            self.wire.append((name, n, bool(alen) and not char and n > 1, char))
        fmt = cls.unpacker.format
        fmt = fmt.decode() if isinstance(fmt, bytes) else fmt
        self._codes = re.findall(r"(\d*)([a-zA-Z?])", fmt[1:] if fmt[0] in "<>=!@" else fmt)
        if len(self._codes) != len(self.wire):
            raise ValueError(f"{self.name}: cannot map {fmt} onto {cls.ordered_fieldnames}")
        # large arrays (ODOMETRY's covariances) are decoded on first access only: the eager struct skips them
        self._lazy = []  # (name, byte offset, struct of the array)
        eager, offset = "<", 0
        for (name, n, array, _char), (count, code) in zip(self.wire, self._codes):
            sub = struct.Struct("<" + count + code)
            if array and n >= LAZY_ARRAY_MIN:
                self._lazy.append((name, offset, sub))
                eager += f"{sub.size}x"
            else:
                eager += count + code
            offset += sub.size
        self._eager = struct.Struct(eager) if self._lazy else self.struct
        # char arrays: pymavlink (2.4.4x) turns them into str and keeps the bytes as _<name>_raw; older versions
        # kept bytes. Ask this pymavlink how its constructor treats them.
        self._char_str, self._char_raw = set(), set()
        chars = [w[0] for w in self.wire if w[3]]
        if chars:
            alens = dict(zip(cls.ordered_fieldnames, cls.array_lengths))
            probe = cls(*(b"" if types[n] == "char" else [0] * alens[n] if alens[n] else 0 for n in cls.fieldnames))
            for n in chars:
                if isinstance(getattr(probe, n), str):
                    self._char_str.add(n)
                if hasattr(probe, f"_{n}_raw"):
                    self._char_raw.add(n)
        self.message_class = self._make_class()
        self._decode_tuple = self._make_decoder()

    def _make_class(self):
        cls = self.cls
        lazy = {name for name, _, _ in self._lazy}
        slots = tuple(n for n in cls.fieldnames if n not in lazy) + tuple(f"_{n}_raw" for n in sorted(self._char_raw))
        if lazy:
            slots += ("_raw",) + tuple(f"_c_{n}" for n in sorted(lazy))
        ns = {"__slots__": slots, "_msgid": cls.id, "_msgname": cls.msgname,
              "fieldnames": list(cls.fieldnames), "__doc__": f"{cls.msgname}, decoded by l1quad.mavlink.mav.FastCodec"}
        for attr, value in (("id", cls.id), ("msgname", cls.msgname)):  # as on pymavlink's classes, unless a
            if attr not in cls.fieldnames:                                  # field has that name (HIL_SENSOR.id)
                ns[attr] = value
        for name, off, sub in self._lazy:
            ns[name] = _lazy_array(name, off, sub)
        return type(f"Fast_{cls.msgname.lower()}", (FastMessage,), ns)

    def _make_decoder(self):
        lines = ["def decode(t, raw, seq, sysid, compid):", "    m = new(C)"]
        lazy = {name for name, _, _ in self._lazy}
        k = 0
        for name, n, array, char in self.wire:
            if name in lazy:
                continue
            if char:
                lines.append(f"    b = t[{k}].rstrip(b'\\x00')")
                if name in self._char_raw:
                    lines.append(f"    m._{name}_raw = b")
                if name in self._char_str:
                    lines.append(f"    m.{name} = b.split(b'\\x00', 1)[0].decode('ascii', errors='replace')")
                else:
                    lines.append(f"    m.{name} = b")
            elif array:
                lines.append(f"    m.{name} = list(t[{k}:{k + n}])")
            else:
                lines.append(f"    m.{name} = t[{k}]")
            k += n
        if lazy:
            lines.append("    m._raw = raw")
        lines += ["    m._seq = seq", "    m._src_system = sysid", "    m._src_component = compid", "    return m"]
        ns = {"new": object.__new__, "C": self.message_class}
        exec("\n".join(lines), ns)  # noqa: S102  (generated from the dialect's metadata, no outside input)
        return ns["decode"]

    def decode(self, buf, offset: int, length: int, seq: int = 0, sysid: int = 0, compid: int = 0):
        """Decode a payload (see the class docstring); struct.error on a malformed payload."""
        size = self.size
        if self._lazy:  # keep a copy of the payload for the arrays decoded later
            raw = bytes(buf[offset:offset + size]) if length >= size else \
                bytes(buf[offset:offset + length]) + bytes(size - length)
            return self._decode_tuple(self._eager.unpack(raw), raw, seq, sysid, compid)
        if length >= size:
            t = self.struct.unpack_from(buf, offset)
        else:  # MAVLink 2 truncated trailing zeros (or a MAVLink 1 frame without extension fields)
            t = self.struct.unpack(bytes(buf[offset:offset + length]) + bytes(size - length))
        return self._decode_tuple(t, None, seq, sysid, compid)

    def decode_frame(self, frame: bytes):
        """Decode one whole frame (no CRC check): a convenience for tests and tools."""
        if frame[0] == STX_V2:
            msgid = frame[7] | frame[8] << 8 | frame[9] << 16
            off, seq, sysid, compid = HEADER_LEN_V2, frame[4], frame[5], frame[6]
        else:
            msgid, off, seq, sysid, compid = frame[5], HEADER_LEN_V1, frame[2], frame[3], frame[4]
        if msgid != self.msgid:
            raise ValueError(f"frame holds message id {msgid}, not {self.name}")
        return self.decode(frame, off, frame[1], seq, sysid, compid)

    def packer(self, **fixed):
        """A pack function over the non-fixed fields (wire order, arrays flattened); see the class docstring."""
        unknown = set(fixed) - {w[0] for w in self.wire}
        if unknown:
            raise ValueError(f"{self.name} has no field {', '.join(sorted(unknown))}")
        segments = []  # [is_fixed, codes, values or arg count]
        for (name, n, array, _char), (count, code) in zip(self.wire, self._codes):
            is_fixed = name in fixed
            if is_fixed:
                v = fixed[name]
                vals = list(v) if array else [v]
                if len(vals) != n:
                    raise ValueError(f"{self.name}.{name} needs {n} values, got {len(vals)}")
            else:
                vals = n
            if segments and segments[-1][0] == is_fixed:
                segments[-1][1] += count + code
                segments[-1][2] += vals  # values (fixed) or argument count
            else:
                segments.append([is_fixed, count + code, vals])
        ns, parts, args, k = {}, [], [], 0
        for i, (is_fixed, codes, vals) in enumerate(segments):
            s = struct.Struct("<" + codes)
            if is_fixed:
                ns[f"C{i}"] = s.pack(*vals)
                parts.append(f"C{i}")
            else:
                names = [f"a{k + j}" for j in range(vals)]
                k += vals
                args += names
                ns[f"S{i}"] = s.pack
                parts.append(f"S{i}({', '.join(names)})")
        if not args:
            const = b"".join(ns[p] for p in parts)
            return lambda: const
        src = f"def pack({', '.join(args)}):\n    return {' + '.join(parts)}\n"
        exec(src, ns)  # noqa: S102  (generated from the dialect's metadata)
        return ns["pack"]


def _lazy_array(name: str, offset: int, sub: struct.Struct) -> property:
    """A message attribute decoded from the kept payload on first access (then the same list every time)."""
    cache = f"_c_{name}"

    def get(self):
        try:
            return getattr(self, cache)
        except AttributeError:
            value = list(sub.unpack_from(self._raw, offset))
            setattr(self, cache, value)
            return value

    def put(self, value):
        setattr(self, cache, value)

    return property(get, put, doc=f"{name} (decoded on first access)")


_CODECS: dict = {}


def codec(msgid: int) -> FastCodec:
    """The (cached) FastCodec of a message id of the dialect."""
    c = _CODECS.get(msgid)
    if c is None:
        c = _CODECS[msgid] = FastCodec(_MAP[msgid])
    return c
