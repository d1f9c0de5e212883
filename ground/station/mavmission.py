"""Mission transfers of the ground client (`MavClient` inherits them): upload, download and clear of missions,
fences and rally points, step by step as https://mavlink.io/en/services/mission.html says.

MISSION_COUNT is resent every 1.5 s, at most 5 times, until the first request; requests are answered with
MISSION_ITEM_INT, legacy MISSION_REQUEST included; if the final ACK is lost the last item is resent; download
requests an item every 0.25 s until it comes. A refusal raises `MissionError` with the MAV_MISSION_RESULT name and
the vehicle's STATUSTEXTs.
"""
from __future__ import annotations

import time
from typing import Sequence

from l1quad.mavlink.mav import MAV
from l1quad.mavlink.mission import MISSION, MISSION_TYPE_NAMES, MissionItem, result_name, validate_all
from ground.station.maverrors import MissionError

ACK_TIMEOUT_S = 1.5     # the spec's default timeout
ITEM_TIMEOUT_S = 0.25   # the spec's mission-item timeout
MAX_RETRIES = 5


class MissionTransfers:
    """Mixin of `MavClient`: needs its `send`, `recv_match`, `_exchange`, `_need_vehicle`, `_for_me`,
    `texts_since`, `target_system` and `target_component`."""

    # -- missions ---------------------------------------------------------------------------------------------
    def upload(self, items: Sequence[MissionItem], mission_type: int = MISSION, timeout: float = 15.0,
               validate: bool = True) -> list[MissionItem]:
        """Upload `items` as plan `mission_type` (renumbered 0..n-1, item 0 current); returns what was sent.

        With `validate`, items this autopilot would refuse raise MissionError before anything is sent.
        """
        self._need_vehicle()
        kind = MISSION_TYPE_NAMES.get(mission_type, str(mission_type))
        items = [it.replace(seq=i, mission_type=mission_type, current=int(i == 0)) for i, it in enumerate(items)]
        if validate:
            v, _ = validate_all(items)
            if not v.ok:
                raise MissionError(f"{kind} not uploaded: {result_name(v.result)}: {v.reason}", v.result)
        n, t0 = len(items), time.monotonic()
        end = t0 + timeout
        count = MAV.MAVLink_mission_count_message(self.target_system, self.target_component, n, mission_type)
        self.send(count)
        sends, last_req, last_activity = 1, -1, time.monotonic()
        tail_resends = 0
        want = ("MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_ACK")
        while True:
            now = time.monotonic()
            if now >= end:
                raise MissionError(f"{kind} upload timed out after {timeout:g} s (last item requested: "
                                   f"{last_req})", None, self.texts_since(t0))
            # waiting for the first request or the final ACK: resend after 1.5 s; mid-upload the vehicle drives
            # the retries (0.25 s re-requests, cancel after ~1.5 s), so 3 s of silence means it gave up
            limit = 2 * ACK_TIMEOUT_S if 0 <= last_req < n - 1 else ACK_TIMEOUT_S
            wait = min(end - now, max(limit - (now - last_activity), 0.01))
            msg = self.recv_match(want, wait, lambda m: m.mission_type == mission_type and self._for_me(m))
            if msg is None:
                if time.monotonic() - last_activity < limit:
                    continue
                last_activity = time.monotonic()
                if last_req < 0:
                    if sends > MAX_RETRIES:
                        raise MissionError(f"{kind} upload failed: the vehicle did not answer MISSION_COUNT "
                                           f"({sends} sent)", None, self.texts_since(t0))
                    self.send(count)
                    sends += 1
                elif last_req == n - 1:
                    if tail_resends >= MAX_RETRIES:
                        raise MissionError(f"{kind} upload failed: no final MISSION_ACK after the last item",
                                           None, self.texts_since(t0))
                    self.send(items[-1].to_msg(self.target_system, self.target_component))  # final ACK lost?
                    tail_resends += 1
                else:
                    raise MissionError(f"{kind} upload failed: the vehicle stopped requesting items after item "
                                       f"{last_req}", None, self.texts_since(t0))
                continue
            last_activity = time.monotonic()
            if msg.get_type() == "MISSION_ACK":
                if msg.type == MAV.MAV_MISSION_ACCEPTED and (n == 0 or last_req == n - 1):
                    return items
                texts = self.texts_since(t0)
                detail = f": {'; '.join(texts)}" if texts else ""
                raise MissionError(f"{kind} upload refused: {result_name(msg.type)}{detail}", msg.type, texts)
            seq = msg.seq
            if seq >= n:
                raise MissionError(f"{kind} upload failed: the vehicle requested item {seq} of {n}", None,
                                   self.texts_since(t0))
            self.send(items[seq].to_msg(self.target_system, self.target_component))
            last_req = seq

    def download(self, mission_type: int = MISSION, timeout: float = 15.0) -> list[MissionItem]:
        """Download plan `mission_type` from the vehicle."""
        self._need_vehicle()
        kind = MISSION_TYPE_NAMES.get(mission_type, str(mission_type))
        t0 = time.monotonic()
        end = t0 + timeout
        def cond(m):
            return getattr(m, "mission_type", 0) == mission_type and self._for_me(m)
        req = MAV.MAVLink_mission_request_list_message(self.target_system, self.target_component, mission_type)
        msg = self._exchange(req, ("MISSION_COUNT", "MISSION_ACK"), cond, ACK_TIMEOUT_S, end)
        if msg is None:
            raise MissionError(f"{kind} download failed: no MISSION_COUNT from the vehicle", None,
                               self.texts_since(t0))
        self._raise_on_ack(msg, f"{kind} download", t0)
        items = []
        for seq in range(msg.count):
            r = MAV.MAVLink_mission_request_int_message(self.target_system, self.target_component, seq, mission_type)
            got = self._exchange(r, ("MISSION_ITEM_INT", "MISSION_ACK"),
                                 lambda m, s=seq: cond(m) and (m.get_type() == "MISSION_ACK" or m.seq == s),
                                 ITEM_TIMEOUT_S, end, retries=2 * MAX_RETRIES)
            if got is None:
                raise MissionError(f"{kind} download failed: item {seq} never came", None, self.texts_since(t0))
            self._raise_on_ack(got, f"{kind} download", t0)
            items.append(MissionItem.from_msg(got))
        self.send(MAV.MAVLink_mission_ack_message(self.target_system, self.target_component,
                                                  MAV.MAV_MISSION_ACCEPTED, mission_type))
        return items

    def clear(self, mission_type: int = MISSION, timeout: float = 10.0) -> None:
        """Clear plan `mission_type` (MAV_MISSION_TYPE_ALL = 255 clears all) on the vehicle."""
        self._need_vehicle()
        kind = MISSION_TYPE_NAMES.get(mission_type, "all plans" if mission_type == 255 else str(mission_type))
        t0 = time.monotonic()
        req = MAV.MAVLink_mission_clear_all_message(self.target_system, self.target_component, mission_type)
        msg = self._exchange(req, "MISSION_ACK", lambda m: m.mission_type == mission_type and self._for_me(m),
                             ACK_TIMEOUT_S, t0 + timeout)
        if msg is None:
            raise MissionError(f"{kind} clear failed: no MISSION_ACK from the vehicle", None, self.texts_since(t0))
        if msg.type != MAV.MAV_MISSION_ACCEPTED:
            self._raise_on_ack(msg, f"{kind} clear", t0)

    def _raise_on_ack(self, msg, what: str, t0: float) -> None:
        if msg.get_type() == "MISSION_ACK":
            texts = self.texts_since(t0)
            detail = f": {'; '.join(texts)}" if texts else ""
            raise MissionError(f"{what} refused: {result_name(msg.type)}{detail}", msg.type, texts)
