"""STATUSTEXT both ways: `status_text` splits a long text into MAVLink 2 chunks, `StatusTextAssembler` joins
them again (the vehicle's servers and the ground client use them)."""
from __future__ import annotations

from l1quad.mavlink.mav import MAV

STATUSTEXT_LEN = 50
_status_ids = [0]


def status_text(severity: int, text: str) -> list:
    """STATUSTEXT message(s) for `text`: one if it fits 50 bytes, else MAVLink 2 chunks sharing a non-zero id."""
    data = text.encode("utf-8", errors="replace")
    if len(data) <= STATUSTEXT_LEN:
        return [MAV.MAVLink_statustext_message(severity, data)]
    _status_ids[0] = _status_ids[0] % 65535 + 1
    chunks = [data[i:i + STATUSTEXT_LEN] for i in range(0, len(data), STATUSTEXT_LEN)][:256]
    msgs = [MAV.MAVLink_statustext_message(severity, c, _status_ids[0], k) for k, c in enumerate(chunks)]
    if len(chunks[-1]) == STATUSTEXT_LEN:  # the receiver knows the text ended only at a NUL: add an empty chunk
        msgs.append(MAV.MAVLink_statustext_message(severity, b"", _status_ids[0], len(chunks)))
    return msgs


class StatusTextAssembler:
    """Reassembles chunked STATUSTEXT (same id, increasing chunk_seq; a chunk shorter than 50 bytes ends it)."""

    MAX_PENDING = 64

    def __init__(self):
        self._parts: dict = {}

    def add(self, msg, source=None) -> str | None:
        """Feed one STATUSTEXT; returns the complete text when it is complete, else None."""
        text = msg.text if isinstance(msg.text, str) else bytes(msg.text).decode("utf-8", "replace")
        text = text.split("\x00", 1)[0]
        ident = getattr(msg, "id", 0) or 0
        if ident == 0:
            return text
        key = (source, ident)
        if key not in self._parts and len(self._parts) >= self.MAX_PENDING:
            self._parts.clear()  # unfinished texts from a lossy or broken link: drop them
        parts = self._parts.setdefault(key, {})
        parts[getattr(msg, "chunk_seq", 0)] = text
        if len(text.encode("utf-8")) < STATUSTEXT_LEN:
            del self._parts[key]
            return "".join(parts[k] for k in sorted(parts))
        return None
