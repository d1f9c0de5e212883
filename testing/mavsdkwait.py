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


async def listen_udp(sdk, tries: int = 10) -> int:
    """The port on 127.0.0.1 where `sdk` (a `mavsdk.asyncio.Mavsdk`) now listens (udpin), for the vehicle to be
    started towards after it. A port found free and released can be taken by any ephemeral bind on the machine
    before MAVSDK binds it (BIND_ERROR once in CI, with the vehicle started first); bound here before the vehicle
    exists, a taken port costs only another try."""
    from mavsdk.asyncio.exceptions import MavsdkConnectionError

    from testing.sitlproc import free_udp_port
    for _ in range(tries):
        port = free_udp_port()
        try:
            await sdk.add_any_connection(f"udpin://127.0.0.1:{port}")
            return port
        except MavsdkConnectionError as exc:
            if "BIND_ERROR" not in str(exc):
                raise
    raise OSError(f"MAVSDK could bind none of {tries} free UDP ports on 127.0.0.1")
