"""The vehicle side of the MAVLink mission protocol, for missions (0), geofences (1) and rally points (2).

Pure: no sockets, no clocks. The link feeds every received message to `handle(msg, now_s, sender)` and sends the
returned messages back to `sender` (an opaque key of the GCS link, e.g. its UDP address); it calls `tick(now_s)`
regularly (>= 20 Hz) and sends each returned `(sender, msg)`.

Protocol decisions (https://mavlink.io/en/services/mission.html; PX4's mavlink_mission.cpp behaves the same):

* Upload: MISSION_COUNT -> MISSION_REQUEST_INT(0..n-1) -> MISSION_ITEM_INT -> final MISSION_ACK. Every item is
  checked on arrival with `l1quad.mavlink.mission.validate_item` (and the list with `validate_sequence` at the end); the
  first bad item ends the upload with a STATUSTEXT (the reason) and a MISSION_ACK carrying its MAV_MISSION_RESULT.
  The new list replaces the stored one only after the last item was accepted, in the same step that answers
  MISSION_ACK(ACCEPTED): a failed or abandoned upload leaves the stored plan untouched. MISSION_COUNT 0 clears.
* One upload at a time, owned by its sender: a MISSION_COUNT from another sender while one runs gets
  MAV_MISSION_DENIED; a new MISSION_COUNT from the owner restarts its upload (a GCS retrying).
* Timeouts: a missing item is re-requested every `item_timeout_s` (0.25 s, the spec's item timeout, as PX4) up
  to `max_retries` (5) times; then the upload is cancelled with MISSION_ACK(MAV_MISSION_OPERATION_CANCELLED) and a
  STATUSTEXT, about 1.5 s after the last sign of life.
* Out-of-sequence items: an item ahead of the expected one is dropped and the expected one re-requested at once;
  an old duplicate (seq below the expected one) is dropped silently, because its request is already pending and
  answering it again would double every later exchange. A repeat of the last item after the final ACK (the GCS
  missed the ACK) is answered with the ACK again.
* Download: MISSION_REQUEST_LIST -> MISSION_COUNT; MISSION_REQUEST_INT and the legacy MISSION_REQUEST are both
  answered with MISSION_ITEM_INT from a snapshot taken at the list request, so a commit mid-download cannot mix
  two plans. Downloads are stateless otherwise; the GCS drives the retries. Legacy MISSION_ITEM uploads are
  accepted (float coordinates encoded to the INT form).
* Every reply echoes `mission_type` (QGroundControl drops replies that do not). Capacity defaults to 500 items per
  plan type; a larger MISSION_COUNT (65535 included) gets MAV_MISSION_NO_SPACE. Partial lists get
  MAV_MISSION_UNSUPPORTED. MISSION_CLEAR_ALL with MAV_MISSION_TYPE_ALL clears all three.
* MISSION_SET_CURRENT: stores the seq, calls `on_set_current(seq)` and answers MISSION_CURRENT; an index outside
  the mission gets a STATUSTEXT (the spec's failure path). `set_current(seq)` does the same for
  MAV_CMD_DO_SET_MISSION_CURRENT handled elsewhere.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable, Hashable, Mapping

from l1quad.mavlink.mav import AUTOPILOT_COMPONENT, MAV, SYSTEM_ID
from l1quad.mavlink.mission import (ItemError, MISSION, MISSION_TYPE_NAMES, MISSION_TYPES, MissionItem, result_name,
                            status_text, validate_all, validate_item, validate_sequence)

DEFAULT_CAPACITY = 500
ITEM_TIMEOUT_S = 0.25
MAX_RETRIES = 5
DOWNLOAD_IDLE_S = 5.0
MISSION_PLANNER_COMPONENT = MAV.MAV_COMP_ID_MISSIONPLANNER  # 190, QGC's own id; PX4 accepts it as a target too


@dataclass
class _Upload:
    sender: Hashable
    sysid: int
    compid: int
    mission_type: int
    count: int
    items: list = field(default_factory=list)
    current: int = 0
    last_sent_s: float = 0.0
    retries: int = 0

    @property
    def next_seq(self) -> int:
        return len(self.items)


@dataclass
class _Download:
    items: tuple
    last_s: float


class MissionServer:
    """Mission, fence and rally storage behind the MAVLink mission protocol (see the module docstring)."""

    def __init__(self, system_id: int = SYSTEM_ID, component_id: int = AUTOPILOT_COMPONENT,
                 capacity: int | Mapping[int, int] = DEFAULT_CAPACITY,
                 on_change: Callable[[int, tuple], None] | None = None,
                 on_set_current: Callable[[int], None] | None = None,
                 item_timeout_s: float = ITEM_TIMEOUT_S, max_retries: int = MAX_RETRIES):
        self.system_id, self.component_id = system_id, component_id
        cap = capacity if isinstance(capacity, Mapping) else {t: capacity for t in MISSION_TYPES}
        self.capacity = {t: int(cap.get(t, DEFAULT_CAPACITY)) for t in MISSION_TYPES}
        self.on_change, self.on_set_current = on_change, on_set_current
        self.item_timeout_s, self.max_retries = item_timeout_s, max_retries
        self._missions: dict[int, tuple] = {t: () for t in MISSION_TYPES}
        self.current_seq = 0
        self._upload: _Upload | None = None
        self._last_done: tuple | None = None  # (sender, mission_type, count) of the last completed upload
        self._downloads: dict[tuple, _Download] = {}
        self.errors, self.last_error = 0, ""  # messages whose handling raised (a bug or a malformed message)

    # -- state ------------------------------------------------------------------------------------------------
    @property
    def missions(self) -> Mapping[int, tuple]:
        """The committed plans: `missions[mission_type] -> tuple[MissionItem, ...]` (a copy of the mapping)."""
        return dict(self._missions)

    @property
    def busy(self) -> bool:
        """True while an upload is in progress."""
        return self._upload is not None

    def load(self, mission_type: int, items) -> None:
        """Replace a plan locally (e.g. from a file at start-up); validated like an upload, raises ValueError."""
        items = tuple(it.replace(seq=i, mission_type=mission_type, current=0) for i, it in enumerate(items))
        if mission_type not in MISSION_TYPES:
            raise ValueError(f"mission type {mission_type} is not one of {MISSION_TYPES}")
        if len(items) > self.capacity[mission_type]:
            raise ValueError(f"{len(items)} items exceed the {MISSION_TYPE_NAMES[mission_type]} capacity "
                             f"of {self.capacity[mission_type]}")
        v, seq = validate_all(items)
        if not v.ok:
            raise ValueError(f"{result_name(v.result)}: {v.reason}")
        self._commit(mission_type, items, 0)

    def set_current(self, seq: int) -> bool:
        """Make mission item `seq` the current one (calls `on_set_current`); False if it is not in the mission."""
        if not 0 <= seq < len(self._missions[MISSION]):
            return False
        self.current_seq = seq
        if self.on_set_current is not None:
            try:
                self.on_set_current(seq)
            except Exception as exc:  # noqa: BLE001 - a callback bug is counted, not raised
                self.errors += 1
                self.last_error = f"on_set_current: {type(exc).__name__}: {exc}"
        return True

    def mission_current_msg(self, mission_state: int = 0, mission_mode: int = 0):
        """A MISSION_CURRENT for the stream (total = UINT16_MAX without a mission, as PX4)."""
        n = len(self._missions[MISSION])
        return MAV.MAVLink_mission_current_message(self.current_seq, n if n else 65535, mission_state, mission_mode)

    # -- protocol ---------------------------------------------------------------------------------------------
    def handle(self, msg, now_s: float, sender: Hashable) -> list:
        """Replies (to `sender`) to one received message; messages not for the mission protocol give []."""
        t = msg.get_type()
        handler = self._HANDLERS.get(t)
        if handler is None:
            return []
        try:
            if not self._for_us(msg):
                return []
            return handler(self, msg, now_s, sender)
        except Exception as exc:  # noqa: BLE001 - a malformed message must never take the vehicle's link loop down
            self.errors += 1
            self.last_error = f"{t}: {type(exc).__name__}: {exc}"
            return []

    def tick(self, now_s: float) -> list:
        """Re-requests and timeouts: a list of (sender, msg) to send."""
        out = []
        up = self._upload
        if up is not None and now_s - up.last_sent_s >= self.item_timeout_s:
            if up.retries < self.max_retries:
                up.retries += 1
                up.last_sent_s = now_s
                out.append((up.sender, self._request(up)))
            else:
                self._upload = None
                reason = (f"{MISSION_TYPE_NAMES[up.mission_type]} upload cancelled: item {up.next_seq} not received "
                          f"after {self.max_retries + 1} requests")
                msgs = status_text(MAV.MAV_SEVERITY_WARNING, reason)
                msgs.append(self._ack(up.sysid, up.compid, MAV.MAV_MISSION_OPERATION_CANCELLED, up.mission_type))
                out.extend((up.sender, m) for m in msgs)
        for key in [k for k, d in self._downloads.items() if now_s - d.last_s > DOWNLOAD_IDLE_S]:
            del self._downloads[key]
        return out

    # -- helpers ----------------------------------------------------------------------------------------------
    def _for_us(self, msg) -> bool:
        ts = getattr(msg, "target_system", 0)
        tc = getattr(msg, "target_component", 0)
        return ts in (0, self.system_id) and tc in (0, self.component_id, MISSION_PLANNER_COMPONENT)

    @staticmethod
    def _ack(sysid, compid, result, mission_type):
        return MAV.MAVLink_mission_ack_message(sysid, compid, result, mission_type)

    def _refuse(self, msg, result, mission_type, reason) -> list:
        out = status_text(MAV.MAV_SEVERITY_WARNING, reason) if reason else []
        out.append(self._ack(msg.get_srcSystem(), msg.get_srcComponent(), result, mission_type))
        return out

    @staticmethod
    def _request(up: _Upload):
        return MAV.MAVLink_mission_request_int_message(up.sysid, up.compid, up.next_seq, up.mission_type)

    def _commit(self, mission_type: int, items: tuple, current: int) -> None:
        self._missions[mission_type] = items
        if mission_type == MISSION:
            self.current_seq = current if 0 <= current < len(items) else 0
        if self.on_change is not None:
            try:
                self.on_change(mission_type, items)
            except Exception as exc:  # noqa: BLE001 - the commit stands and is acknowledged; the callback's bug is recorded
                self.errors += 1
                self.last_error = f"on_change: {type(exc).__name__}: {exc}"

    # -- upload -----------------------------------------------------------------------------------------------
    def _on_count(self, msg, now_s, sender):
        mt = getattr(msg, "mission_type", 0)
        if mt not in MISSION_TYPES:
            return self._refuse(msg, MAV.MAV_MISSION_UNSUPPORTED, mt, f"mission type {mt} is not supported")
        up = self._upload
        if up is not None and up.sender != sender:
            return self._refuse(msg, MAV.MAV_MISSION_DENIED, mt,
                                f"upload denied: another GCS is uploading a {MISSION_TYPE_NAMES[up.mission_type]}")
        self._upload = None
        if msg.count > self.capacity[mt]:
            return self._refuse(msg, MAV.MAV_MISSION_NO_SPACE, mt,
                                f"{MISSION_TYPE_NAMES[mt]} of {msg.count} items exceeds capacity "
                                f"{self.capacity[mt]}")
        if msg.count == 0:
            self._commit(mt, (), 0)
            self._last_done = None
            return [self._ack(msg.get_srcSystem(), msg.get_srcComponent(), MAV.MAV_MISSION_ACCEPTED, mt)]
        up = _Upload(sender, msg.get_srcSystem(), msg.get_srcComponent(), mt, msg.count, last_sent_s=now_s)
        self._upload = up
        return [self._request(up)]

    def _on_item(self, msg, now_s, sender):
        mt = getattr(msg, "mission_type", 0)
        up = self._upload
        if up is None or up.sender != sender:
            done = self._last_done
            if done is not None and done == (sender, mt, msg.seq + 1):
                return [self._ack(msg.get_srcSystem(), msg.get_srcComponent(), MAV.MAV_MISSION_ACCEPTED, mt)]
            result = MAV.MAV_MISSION_DENIED if up is not None else MAV.MAV_MISSION_ERROR
            return [self._ack(msg.get_srcSystem(), msg.get_srcComponent(), result, mt)]
        if mt != up.mission_type:
            return []  # a stale item of another transfer
        if msg.seq != up.next_seq:
            if msg.seq < up.next_seq:
                return []
            up.last_sent_s = now_s
            return [self._request(up)]
        try:
            item = MissionItem.from_msg(msg)
        except ItemError as exc:
            return self._fail(up, exc.result, str(exc))
        v = validate_item(item)
        if not v.ok:
            return self._fail(up, v.result, v.reason)
        if item.current:
            up.current = item.seq
        up.items.append(item.replace(current=0))
        if up.next_seq < up.count:
            up.retries, up.last_sent_s = 0, now_s
            return [self._request(up)]
        v, _ = validate_sequence(up.items)
        if not v.ok:
            return self._fail(up, v.result, v.reason)
        self._upload = None
        self._last_done = (sender, up.mission_type, up.count)
        self._commit(up.mission_type, tuple(up.items), up.current)
        return [self._ack(up.sysid, up.compid, MAV.MAV_MISSION_ACCEPTED, up.mission_type)]

    def _fail(self, up: _Upload, result: int, reason: str) -> list:
        self._upload = None
        out = status_text(MAV.MAV_SEVERITY_WARNING, f"{MISSION_TYPE_NAMES[up.mission_type]} refused: {reason}")
        out.append(self._ack(up.sysid, up.compid, result, up.mission_type))
        return out

    def _on_ack(self, msg, now_s, sender):
        mt = getattr(msg, "mission_type", 0)
        up = self._upload
        if up is not None and up.sender == sender and up.mission_type == mt and msg.type != MAV.MAV_MISSION_ACCEPTED:
            self._upload = None  # the GCS cancelled (or failed) its upload
        self._downloads.pop((sender, mt), None)
        return []

    # -- download ---------------------------------------------------------------------------------------------
    def _on_request_list(self, msg, now_s, sender):
        mt = getattr(msg, "mission_type", 0)
        if mt not in MISSION_TYPES:
            return self._refuse(msg, MAV.MAV_MISSION_UNSUPPORTED, mt, f"mission type {mt} is not supported")
        items = self._missions[mt]
        self._downloads[(sender, mt)] = _Download(items, now_s)
        return [MAV.MAVLink_mission_count_message(msg.get_srcSystem(), msg.get_srcComponent(), len(items), mt)]

    def _on_request(self, msg, now_s, sender):
        mt = getattr(msg, "mission_type", 0)
        if mt not in MISSION_TYPES:
            return self._refuse(msg, MAV.MAV_MISSION_UNSUPPORTED, mt, f"mission type {mt} is not supported")
        d = self._downloads.get((sender, mt))
        if d is not None:
            d.last_s = now_s
        items = d.items if d is not None else self._missions[mt]
        if msg.seq >= len(items):
            return self._refuse(msg, MAV.MAV_MISSION_INVALID_SEQUENCE, mt,
                                f"requested {MISSION_TYPE_NAMES[mt]} item {msg.seq} of {len(items)}")
        item = items[msg.seq]
        item = item.replace(current=int(mt == MISSION and msg.seq == self.current_seq))
        return [item.to_msg(msg.get_srcSystem(), msg.get_srcComponent())]

    # -- clear, partial, current ------------------------------------------------------------------------------
    def _on_clear(self, msg, now_s, sender):
        mt = getattr(msg, "mission_type", 0)
        if mt == MAV.MAV_MISSION_TYPE_ALL:
            types = MISSION_TYPES
        elif mt in MISSION_TYPES:
            types = (mt,)
        else:
            return self._refuse(msg, MAV.MAV_MISSION_UNSUPPORTED, mt, f"mission type {mt} is not supported")
        up = self._upload
        if up is not None and up.mission_type in types:
            if up.sender != sender:
                return self._refuse(msg, MAV.MAV_MISSION_DENIED, mt, "clear denied: another GCS is uploading")
            self._upload = None
        for t in types:
            self._commit(t, (), 0)
        self._last_done = None
        return [self._ack(msg.get_srcSystem(), msg.get_srcComponent(), MAV.MAV_MISSION_ACCEPTED, mt)]

    def _on_partial(self, msg, now_s, sender):
        mt = getattr(msg, "mission_type", 0)
        return self._refuse(msg, MAV.MAV_MISSION_UNSUPPORTED, mt, "partial mission lists are not supported")

    def _on_set_current(self, msg, now_s, sender):
        if self.set_current(msg.seq):
            return [self.mission_current_msg()]
        n = len(self._missions[MISSION])
        return status_text(MAV.MAV_SEVERITY_WARNING, f"set current refused: item {msg.seq} not in mission of {n}")

    _HANDLERS = {
        "MISSION_COUNT": _on_count,
        "MISSION_ITEM_INT": _on_item,
        "MISSION_ITEM": _on_item,
        "MISSION_ACK": _on_ack,
        "MISSION_REQUEST_LIST": _on_request_list,
        "MISSION_REQUEST_INT": _on_request,
        "MISSION_REQUEST": _on_request,
        "MISSION_CLEAR_ALL": _on_clear,
        "MISSION_WRITE_PARTIAL_LIST": _on_partial,
        "MISSION_REQUEST_PARTIAL_LIST": _on_partial,
        "MISSION_SET_CURRENT": _on_set_current,
    }
