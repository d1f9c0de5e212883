"""ULog files with pyulog: a `pyulog.core.ULog` built from `l1quad.ulog.Topic`s, parameters and logged messages,
written by pyulog's own `ULog.write_ulog` (pure until `write`).

pyulog (1.3) reads files and writes back what it read; it has no public way to start a log from nothing, so
`build` fills a fresh `ULog(None)` through the same classes its reader fills (`ULog.MessageFormat`,
`ULog._MessageAddLogged` and `ULog.Data`, `ULog.MessageLogging`), i.e. the object pyulog would hold after reading
the file. `FastULog` changes one thing: pyulog packs each data message field by field in Python and writes them
one by one (slow for a long flight); `FastULog` packs the same bytes with numpy, the instants' messages in
subscription order (copied by one compiled call, or message by message when a topic has two samples at one time),
and writes the data section in a few large writes, which is the byte stream pyulog's own
method gives after its stable sort by timestamp (tests/test_ulog.py compares the two). Without those methods
(another pyulog) the stock ones run: slower, the same file.
"""
from __future__ import annotations

import os
import struct
from pathlib import Path

import numpy as np
from pyulog.core import ULog

FILE_VERSION = 1
COMPAT_DEFAULT_PARAMETERS = 1  # compat_flags[0] bit 0: the log holds default parameters (the ULog format)
# ULog's log levels are the ASCII digits of syslog's, which MAVLink's MAV_SEVERITY values equal (0 emergency..7 debug)
LOG_LEVEL_BASE = ord("0")


CHUNK_STAMPS = 16384  # distinct timestamps packed at once (a long log's scratch stays a few tens of MB)


class FastULog(ULog):
    """`ULog` whose data messages are packed with numpy (module docstring)."""

    def _data_sets(self) -> list:
        """(timestamps, messages (n, 5 + record size) uint8) of each data set with samples, in subscription order."""
        sets = []
        for data_set in sorted(self._data_list, key=lambda x: x.msg_id):
            body = _records(data_set)
            n = len(body)
            if n == 0:
                continue
            size = body.dtype.itemsize + 2  # the message id and the fields
            head = np.empty(n, dtype=[("size", "<u2"), ("type", "u1"), ("msg_id", "<u2")])
            head["size"], head["type"], head["msg_id"] = size, self.MSG_TYPE_DATA, data_set.msg_id
            msg = np.empty((n, 5 + body.dtype.itemsize), dtype=np.uint8)
            msg[:, :5] = head.view(np.uint8).reshape(n, 5)
            msg[:, 5:] = body.view(np.uint8).reshape(n, -1)
            sets.append((data_set.data["timestamp"].astype(np.uint64), msg))
        return sets

    def _make_data_items(self):
        """pyulog's items, for its own `_write_data_section` (the general case `_write_data_section` leaves to it:
        a topic with two samples at one time)."""
        sets = self._data_sets()
        return _items_by_message(sets) if sets else []

    def _write_data_section(self, file):
        """pyulog's data section (every item sorted by timestamp, stably: the data first at a tie), written as the
        instants' tables in a few large writes with the other items (logged messages, parameter changes) between
        them where the sort puts them."""
        sets = self._data_sets()
        if not sets or not _by_stamp(sets):
            return super()._write_data_section(file)
        others = (self._make_logged_message_items() + self._make_tagged_logged_message_items()
                  + self._make_dropout_items() + self._make_changed_param_items())
        others.sort(key=lambda x: x[0])
        k = 0
        for u, offsets, chunk in _stamp_chunks(sets):
            view, pos = memoryview(chunk), 0  # written as it is, without a copy
            while k < len(others) and others[k][0] <= u[-1]:
                end = int(offsets[int(np.searchsorted(u, others[k][0], "right"))])  # after the data of its time
                file.write(view[pos:end])
                file.write(others[k][1])
                pos, k = end, k + 1
            file.write(view[pos:])
        for _, buffer in others[k:]:
            file.write(buffer)


def _by_stamp(sets) -> bool:
    """Whether `_stamp_chunks` applies: no set has two samples at one time."""
    return all(len(t) < 2 or bool(np.all(t[1:] > t[:-1])) for t, _ in sets)


def _stamp_chunks(sets):
    """The data section as (timestamps (k,), offsets (k + 1,), uint8 array) chunks of up to CHUNK_STAMPS distinct
    timestamps, when no set has two samples at one time: the bytes of timestamp u[j], its messages in subscription
    order, are chunk[offsets[j]:offsets[j + 1]], packed by one compiled call (`_pack_stamps`) from the sets'
    messages side by side."""
    stamps = _distinct_stamps([t for t, _ in sets])
    widths = np.array([m.shape[1] for _, m in sets], dtype=np.int64)
    flat = np.concatenate([m.reshape(-1) for _, m in sets])
    base = np.concatenate(([0], np.cumsum([m.size for _, m in sets])[:-1])).astype(np.int64)
    pack = _packer()
    for c0 in range(0, len(stamps), CHUNK_STAMPS):
        u = stamps[c0:c0 + CHUNK_STAMPS]
        where = np.full((len(sets), len(u)), -1, dtype=np.int64)  # where[i, j]: set i's sample at u[j], or -1
        for i, (t, _) in enumerate(sets):
            a, b = int(np.searchsorted(t, u[0], "left")), int(np.searchsorted(t, u[-1], "right"))
            where[i, np.searchsorted(u, t[a:b])] = np.arange(a, b)
        offsets = np.zeros(len(u) + 1, dtype=np.int64)
        np.cumsum(widths @ (where >= 0), out=offsets[1:])
        chunk = np.empty(int(offsets[-1]), dtype=np.uint8)
        pack(where, widths, base, flat, offsets, chunk)
        yield u, offsets, chunk


def _distinct_stamps(stamps: list) -> np.ndarray:
    """The sorted union of the sets' timestamps (each strictly increasing, `_by_stamp`; most sets share the
    control step's, so equal arrays are merged once)."""
    distinct: list = []
    for t in stamps:
        if not any(len(t) == len(d) and np.array_equal(t, d) for d in distinct):
            distinct.append(t)
    return distinct[0] if len(distinct) == 1 else np.unique(np.concatenate(distinct))


def _pack_stamps(where, widths, base, flat, offsets, chunk):
    """chunk[offsets[j]:offsets[j + 1]] = the messages of timestamp j in set order: set i's message where[i, j]
    (>= 0: present), widths[i] bytes at flat[base[i] + where[i, j] * widths[i]:]."""
    for j in range(where.shape[1]):
        pos = offsets[j]
        for i in range(where.shape[0]):
            r = where[i, j]
            if r >= 0:
                w = widths[i]
                src = base[i] + r * w
                chunk[pos:pos + w] = flat[src:src + w]
                pos += w


_PACK = []  # `_pack_stamps` compiled, once asked for


def _packer():
    """`_pack_stamps` compiled by numba (imported here: only the autopilot writes logs; a reader never loads it)."""
    if not _PACK:
        from numba import njit
        _PACK.append(njit(cache=True)(_pack_stamps))
    return _PACK[0]


def _items_by_message(sets) -> list:
    """One item per distinct timestamp, its messages ordered by (subscription, sample): the general case."""
    rows, stamps, order = [], [], []
    for t, msg in sets:
        flat, w = msg.tobytes(), msg.shape[1]
        rows += [flat[k:k + w] for k in range(0, len(msg) * w, w)]  # one bytes object per message, in sample order
        stamps.append(t)
        order.append(np.full(len(t), len(order)))
    t = np.concatenate(stamps)
    k = np.concatenate(order)
    idx = np.lexsort((np.concatenate([np.arange(len(s)) for s in stamps]), k, t))  # time, subscription, sample
    ts = t[idx]
    bounds = np.flatnonzero(np.diff(ts)) + 1  # one item per distinct timestamp
    first = np.concatenate(([0], bounds)).tolist()
    ends = first[1:] + [len(idx)]
    ordered = [rows[i] for i in idx.tolist()]
    join = b"".join
    return [(int(ts[a]), join(ordered[a:b])) for a, b in zip(first, ends)]


def _records(data_set) -> np.ndarray:
    """The data set's samples as a packed little-endian structured array in the field order of its format."""
    dt = np.dtype([(f.field_name, ULog._UNPACK_TYPES[f.type_str][2]) for f in data_set.field_data]).newbyteorder("<")
    columns = [data_set.data[f.field_name] for f in data_set.field_data]
    base = columns[0].base
    if isinstance(base, np.ndarray) and base.dtype == dt and all(c.base is base for c in columns):
        return base  # the records pyulog read (or `_data_set` built), every column a view of them: as they are
    n = len(columns[0])
    out = np.empty(n, dtype=dt)
    for f in data_set.field_data:
        out[f.field_name] = data_set.data[f.field_name]
    return out


def _data_set(topic, msg_id: int, formats: dict):
    """The `ULog.Data` of one topic (multi id 0), built as pyulog's reader builds it."""
    add = ULog._MessageAddLogged(struct.pack("<BH", 0, msg_id) + topic.name.encode(), None, formats)
    arr = np.zeros(topic.size, dtype=add.dtype)
    for name in arr.dtype.names:
        arr[name] = topic.columns[name]
    add.buffer = arr.tobytes()
    return ULog.Data(add)


def _info_type(value) -> str:
    if isinstance(value, str):
        return f"char[{len(value.encode())}]"
    if isinstance(value, bool) or not isinstance(value, int):
        raise TypeError(f"info value {value!r}: a str or an int")
    return "int32_t" if -2**31 <= value < 2**31 else "uint64_t"


def build(topics, start_us: int, info: dict | None = None, params: dict | None = None,
          defaults: dict | None = None, changes=(), messages=(), cls=FastULog) -> ULog:
    """A ULog of `topics` (`l1quad.ulog.Topic`, message ids in order) starting at vehicle time `start_us`: `info`
    {key: str or int} (sys_name, ver_sw, ...), `params` {name: int or float} the initial values, `defaults` their
    system defaults, `changes` [(time_us, name, value)], `messages` [(time_us, MAV_SEVERITY, text)] (logged
    messages)."""
    u = cls(None)
    u._file_version = FILE_VERSION
    u._start_timestamp = int(start_us)
    formats = {}
    for tp in topics:
        formats[tp.name] = ULog.MessageFormat(tp.format().encode(), None)
    u._message_formats = formats
    u._data_list = [_data_set(tp, i, formats) for i, tp in enumerate(topics)]
    for key, value in (info or {}).items():
        u._msg_info_dict[key] = value
        u._msg_info_dict_types[key] = _info_type(value)
    u._initial_parameters = dict(params or {})
    if defaults:
        u._default_parameters = {0: dict(defaults)}  # bit 0: the system defaults
        u._compat_flags[0] |= COMPAT_DEFAULT_PARAMETERS  # the file says it has them (ulog_params -d reads it)
    u._changed_parameters = [(int(t), name, value) for t, name, value in changes]
    for t, severity, text in messages:
        data = struct.pack("<BQ", LOG_LEVEL_BASE + int(severity), int(t)) + text.encode("utf-8", "replace")
        u._logged_messages.append(ULog.MessageLogging(data, None))
    return u


def write(ulog: ULog, path) -> Path:
    """Write `ulog` to `path` atomically (a `.part` file renamed into place: readers never see half a log)."""
    path = Path(path)
    part = path.with_name(path.name + ".part")
    with open(part, "wb") as fh:
        ulog.write_ulog(fh)
    os.replace(part, path)
    return path
