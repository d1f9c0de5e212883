"""`l1quad-ground watch`: one status line of the vehicle, as a person reads it.

    ARMED  Mission   item 3/7   N   12.3 m  E   -4.0 m  alt   5.0 m   speed  2.1 m/s   heading  90 deg   12 pictures

Modes by PX4's names (as QGroundControl shows them), the altitude above home (up, not NED's down), no "-0.0". On a
terminal the line is redrawn in place (cleared to its end, so a shorter line leaves nothing behind); into a pipe or
a file one line a second. The vehicle's STATUSTEXTs print on lines of their own.

Without the vehicle's HEARTBEAT for `LINK_LOST_S` (QGroundControl's 3.5 s before it says "communication lost"),
`[link lost: ...]` prints on a line of its own and the stale status line gives way to the time since the last
HEARTBEAT (on a terminal; a pipe gets nothing more); the next HEARTBEAT prints `[link regained after S s]`.
"""
from __future__ import annotations

import math
import time

from l1quad.mavlink.mav import MAV

# PX4 custom modes (main, sub) -> the name QGroundControl shows
PX4_MODES = {(1, 0): "Manual", (2, 0): "Altitude", (3, 0): "Position", (4, 1): "Ready", (4, 2): "Takeoff",
             (4, 3): "Hold", (4, 4): "Mission", (4, 5): "Return", (4, 6): "Land", (4, 8): "Follow Me",
             (4, 9): "Precision Land", (5, 0): "Acro", (6, 0): "Offboard", (7, 0): "Stabilized"}
CAMERA = MAV.MAV_COMP_ID_CAMERA
LINK_LOST_S = 3.5  # QGroundControl's heartbeat timeout: "communication lost" after this long without one
STREAMED = ("HEARTBEAT", "GLOBAL_POSITION_INT", "LOCAL_POSITION_NED", "VFR_HUD", "MISSION_CURRENT", "STATUSTEXT",
            "CAMERA_IMAGE_CAPTURED")


def mode_name(custom_mode: int) -> str:
    """PX4's name of a HEARTBEAT custom_mode (main << 16 | sub << 24)."""
    main, sub = (custom_mode >> 16) & 0xFF, (custom_mode >> 24) & 0xFF
    return PX4_MODES.get((main, sub)) or PX4_MODES.get((main, 0)) or f"mode {main}.{sub}"


def num(x: float, width: int, digits: int = 1) -> str:
    """`x` right-aligned in `width` with `digits` decimals; never "-0.0"."""
    s = f"{x:.{digits}f}"
    if float(s) == 0.0:
        s = s.lstrip("-")
    return s.rjust(width)


def status_line(state: dict) -> str:
    """The line of the last messages (`state`: message type -> message)."""
    hb, gp, lp, hud, mc = (state.get(k) for k in ("HEARTBEAT", "GLOBAL_POSITION_INT", "LOCAL_POSITION_NED",
                                                  "VFR_HUD", "MISSION_CURRENT"))
    parts = []
    if hb is not None:
        parts.append("ARMED   " if hb.base_mode & MAV.MAV_MODE_FLAG_SAFETY_ARMED else "disarmed")
        parts.append(f"{mode_name(hb.custom_mode):<14s}")
    if mc is not None:
        if mc.total in (0, 65535):
            parts.append("no mission ")
        elif mc.seq >= mc.total:
            parts.append("mission done".ljust(11))
        else:
            parts.append(f"item {mc.seq + 1}/{mc.total}".ljust(11))  # 1-based, as QGroundControl numbers them
    if lp is not None:
        parts.append(f"N {num(lp.x, 7)} m  E {num(lp.y, 7)} m")
    if gp is not None:
        parts.append(f"alt {num(gp.relative_alt / 1000.0, 6)} m")
    elif lp is not None:
        parts.append(f"alt {num(-lp.z, 6)} m")
    if hud is not None:
        parts.append(f"speed {num(hud.groundspeed, 5)} m/s")
        parts.append(f"heading {hud.heading:3d} deg")
    elif lp is not None:
        parts.append(f"speed {num(math.hypot(lp.vx, lp.vy), 5)} m/s")
    pics = state.get("pictures")
    if pics:
        parts.append(f"{pics} picture{'s' if pics != 1 else ''}")
    return "   ".join(parts)


class _Screen:
    """The terminal's status line (redrawn in place on a tty, once a second otherwise) and the lines of events."""

    def __init__(self, out):
        self.out, self.tty = out, out.isatty()
        self.drawn = False  # the status line is on the screen (a tty)
        self.last_print = -math.inf

    def say(self, text: str) -> None:
        """A line of its own (the status line, if drawn, is cleared first)."""
        self.out.write(("\r\033[K" if self.tty and self.drawn else "") + f"[{text}]\n")
        self.drawn = False

    def show(self, line: str, now: float, lost: bool) -> None:
        """The status line at time `now` (not repeated in a log while the link is lost)."""
        if self.tty:
            self.out.write("\r" + line + "\033[K")
            self.drawn = True
        elif now - self.last_print >= 1.0 and not lost:
            self.out.write(line + "\n")
            self.last_print = now
        self.out.flush()

    def close(self) -> None:
        if self.drawn:
            self.out.write("\n")


def watch(client, seconds: float, out, clock=time.monotonic) -> int:
    """Print the status line until `seconds` have passed (0: until Ctrl-C); returns 0. `clock`: the monotonic
    clock the link's timeout and the line's period run on."""
    end = clock() + seconds if seconds else math.inf
    screen = _Screen(out)
    state: dict = {"HEARTBEAT": client.last_heartbeat} if getattr(client, "last_heartbeat", None) else {}
    last_hb = clock() if state else None  # the connection waited for a HEARTBEAT: the link is up from here
    lost = False
    last_text = time.monotonic()  # the client stamps STATUSTEXTs on its own clock
    while clock() < end:
        m = client.recv_match(STREAMED, 0.5)
        if m is not None:
            t = m.get_type()
            comp = m.get_srcComponent()
            if t == "STATUSTEXT":  # reassembled by the client (long texts come in chunks)
                for when, _sev, text in list(client.statustexts):
                    if when > last_text:
                        screen.say(text)
                        last_text = when
            elif t == "CAMERA_IMAGE_CAPTURED":
                state["pictures"] = max(state.get("pictures", 0), m.image_index + 1)
            elif t == "HEARTBEAT" and comp != client.target_component:
                pass  # the camera's heartbeat
            else:
                state[t] = m
                if t == "HEARTBEAT":
                    if lost:
                        screen.say(f"link regained after {clock() - last_hb:.1f} s")
                        lost = False
                    last_hb = clock()
        now = clock()
        if not lost and last_hb is not None and now - last_hb > LINK_LOST_S:
            lost = True
            screen.say(f"link lost: no HEARTBEAT from the vehicle for {LINK_LOST_S:g} s")
        line = f"link lost: no HEARTBEAT for {now - last_hb:.0f} s" if lost else status_line(state)
        if line:
            screen.show(line, now, lost)
    screen.close()
    return 0
