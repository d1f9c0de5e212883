"""The simulator's side of an `autopilot.link.ControlLoop` without a socket, for the tests that feed it bundles."""
from __future__ import annotations

from autopilot.link import SimClient, bundle_reader
from l1quad.mavlink import mav
from l1quad.mavlink.mav import Endpoint


class SentToSim:
    """Stands in for the loop's `SimClient`: its endpoint and compiled reader, and what the loop sends, kept."""

    def __init__(self):
        self.endpoint = Endpoint(mav.SYSTEM_ID, mav.AUTOPILOT_COMPONENT, wanted=SimClient.WANTED)
        self.reader = bundle_reader(self.endpoint)
        self.sent: list[bytes] = []

    def send(self, data: bytes) -> None:
        self.sent.append(data)
