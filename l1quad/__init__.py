"""l1quad: the pieces every process shares, which are the contracts between them.

`frames` converts between the paper's Z-up frames and MAVLink's NED/FRD, `mav` pins the MAVLink dialect,
`telemetry` defines the Zenoh key space and payloads, `config` loads validated frozen dataclasses.
"""
__version__ = "0.1.0"
