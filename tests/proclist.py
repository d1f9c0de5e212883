"""Test helper: live processes by command line (to find a run's children, and check none outlives it)."""
from __future__ import annotations

import os


def live_processes(text: str) -> list[tuple[int, str]]:
    """(pid, command line) of the live (not zombie) processes whose command line contains `text`."""
    out = []
    for d in os.listdir("/proc"):
        if not d.isdigit():
            continue
        try:
            with open(f"/proc/{d}/cmdline", "rb") as fh:
                cmd = fh.read().replace(b"\0", b" ").decode(errors="replace")
            with open(f"/proc/{d}/stat") as fh:
                zombie = fh.read().rsplit(")", 1)[1].split()[0] == "Z"
        except OSError:
            continue
        if text in cmd and not zombie:
            out.append((int(d), cmd))
    return out
