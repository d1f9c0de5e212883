"""Waits a MAVSDK client needs against any PX4-like vehicle (the tests' MAVSDK flights share them)."""
from __future__ import annotations

import asyncio


async def autopilot_type_once(system, expected, timeout_s=10.0):
    """The system's autopilot type once it is `expected`, or what it still is after `timeout_s` (a hang guard).

    MAVSDK's `first_autopilot` returns on component 1's first message of any kind, but it learns the autopilot type
    (and the vehicle type, and so which custom modes to send) only from that component's HEARTBEAT, which may come up
    to a heartbeat period later when a stream message happens to arrive first.
    """
    loop = asyncio.get_running_loop()
    end = loop.time() + timeout_s
    kind = await system.autopilot_type()
    while kind != expected and loop.time() < end:
        await asyncio.sleep(0.05)
        kind = await system.autopilot_type()
    return kind
