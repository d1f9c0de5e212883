"""Errors of the ground client (`ground.station.mavclient`)."""
from __future__ import annotations

from typing import Sequence

from l1quad.mavlink.mission import result_name


class MavError(Exception):
    """Base class of the client's errors."""


class NoVehicle(MavError):
    """No vehicle heard (or none to talk to yet)."""


class MavTimeout(MavError):
    """The vehicle did not answer in time."""


class MissionError(MavError):
    """A mission transfer failed; `result` is the MAV_MISSION_RESULT (None for a timeout)."""

    def __init__(self, message: str, result: int | None = None, statustexts: Sequence[str] = ()):
        super().__init__(message)
        self.result = result
        self.result_name = result_name(result) if result is not None else None
        self.statustexts = list(statustexts)


class ParamError(MavError):
    """A parameter operation failed."""


class ParamRefused(ParamError):
    """The vehicle refused a parameter (set: it answered with the old value `value`); `reason` is its STATUSTEXT."""

    def __init__(self, message: str, name: str = "", value=None, reason: str = ""):
        super().__init__(message)
        self.name, self.value, self.reason = name, value, reason


class ParamUnknown(ParamRefused):
    """The vehicle has no parameter of that name (`name`): it refused it with "unknown parameter NAME"."""

    def __init__(self, message: str, name: str = ""):
        super().__init__(message, name, None, f"unknown parameter {name}")
