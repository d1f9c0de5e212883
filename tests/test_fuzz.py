"""Hostile input never raises: random bytes, corrupted frames and absurd field values on every MAVLink input."""
import math
import random

import numpy as np
from hypothesis import given, settings, strategies as st

from autopilot.flight import Autopilot
from autopilot.gcs.server import GcsServer
from autopilot.link import measurement_from_odometry
from autopilot.laws.params import ControllerParams
from l1quad.mavlink.mav import MAV, Endpoint
from sitl.link import ActuatorInput
from sitl.config import SimConfig
from sitl.sim import Simulation
from sitl.plant.vehicle import load_vehicle

floats = st.one_of(st.floats(allow_nan=True, allow_infinity=True, width=32), st.sampled_from([0.0, 1e30, -1e30]))


def _frames():
    ep = Endpoint(1, 1)
    return [ep.pack(MAV.MAVLink_hil_actuator_controls_message(10, [0.5] * 16, 129, 1)),
            ep.pack(MAV.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3)),
            ep.pack(MAV.MAVLink_mission_count_message(1, 1, 65535, 0))]


@settings(max_examples=300)
@given(st.binary(max_size=600), st.integers(0, 2**31))
def test_parser_survives_random_and_corrupted_bytes(noise, seed):
    rnd = random.Random(seed)
    good = b"".join(_frames())
    flipped = bytearray(good)
    for _ in range(rnd.randint(0, 6)):
        flipped[rnd.randrange(len(flipped))] ^= 1 << rnd.randrange(8)
    ep = Endpoint(1, 1)
    for chunk in (noise, bytes(flipped), good[: rnd.randrange(len(good))], noise + good):
        ep.parse(chunk)
        assert ep.internal_errors == 0, ep.last_internal_error  # bad input is counted as such, never as a bug
    # after all that the parser still decodes a clean frame
    ep2 = Endpoint(1, 1)
    ep2.parse(noise)
    assert ep2.internal_errors == 0
    assert [m.get_type() for m in ep2.parse(b"\x00" * 300 + good)][-3:] == \
        ["HIL_ACTUATOR_CONTROLS", "HEARTBEAT", "MISSION_COUNT"]


def test_an_internal_error_of_the_splitter_is_counted_apart_from_bad_input(monkeypatch):
    ep = Endpoint(1, 1)

    def broken(data):
        raise KeyError("a bug")

    monkeypatch.setattr(ep, "_parse", broken)
    assert ep.parse(b"\xfd\x00") == []
    assert (ep.internal_errors, ep.bad_packets) == (1, 0) and "KeyError" in ep.last_internal_error


@settings(max_examples=200)
@given(st.lists(floats, min_size=16, max_size=16), st.integers(0, 255))
def test_actuator_values_are_validated(controls, mode):
    sim = Simulation(SimConfig(duration_s=1.0), load_vehicle())
    act = ActuatorInput(800.0)
    before = sim.inputs[0:4].copy()
    msg = MAV.MAVLink_hil_actuator_controls_message(0, controls, mode, 1)
    ok = act.apply(msg, sim)
    cmd = sim.inputs[0:4]
    if not all(math.isfinite(c) for c in controls[:4]):
        assert not ok and act.bad_values == 1
        np.testing.assert_array_equal(cmd, before)  # a NaN command changes nothing
    assert np.all(np.isfinite(cmd)) and np.all((cmd >= 0) & (cmd <= 800.0))


@settings(max_examples=200)
@given(st.lists(floats, min_size=13, max_size=13))
def test_odometry_with_bad_numbers_is_rejected_not_raised_elsewhere(v):
    msg = MAV.MAVLink_odometry_message(0, 1, 12, v[0], v[1], v[2], v[3:7], v[7], v[8], v[9], v[10], v[11], v[12],
                                       [0.0] * 21, [0.0] * 21)
    try:
        pos, vel, eta, eta_dot = measurement_from_odometry(msg)
    except ValueError:
        return
    assert all(math.isfinite(x) for x in pos + vel + eta + eta_dot)


_GCS = None


def _gcs():
    global _GCS
    if _GCS is None:
        _GCS = GcsServer([("127.0.0.1", 9)], Autopilot(ControllerParams()))  # discard port: nothing listens
    return _GCS


@settings(max_examples=300)
@given(st.sampled_from(["COMMAND_LONG", "COMMAND_INT", "PARAM_SET", "MISSION_COUNT", "MISSION_ITEM_INT",
                        "PARAM_REQUEST_READ", "MISSION_REQUEST_INT"]),
       st.lists(floats, min_size=7, max_size=7), st.integers(0, 70000), st.integers(-2**31, 2**31 - 1))
def test_gcs_messages_with_absurd_fields_never_raise(kind, p, n, xy):
    gcs = _gcs()
    link = gcs.links[0]
    u16 = n % 65536
    if kind == "COMMAND_LONG":
        msg = MAV.MAVLink_command_long_message(1, 1, u16, 0, *p)
    elif kind == "COMMAND_INT":
        msg = MAV.MAVLink_command_int_message(1, 1, 0, u16, 0, 0, p[0], p[1], p[2], p[3], xy, xy, p[6])
    elif kind == "PARAM_SET":
        msg = MAV.MAVLink_param_set_message(1, 1, b"TR_K1", p[0], 9)
    elif kind == "MISSION_COUNT":
        msg = MAV.MAVLink_mission_count_message(1, 1, u16, n % 3)
    elif kind == "MISSION_ITEM_INT":
        msg = MAV.MAVLink_mission_item_int_message(1, 1, u16, n % 40, u16, 0, 1, p[0], p[1], p[2], p[3], xy, xy,
                                                   p[6], n % 3)
    elif kind == "PARAM_REQUEST_READ":
        msg = MAV.MAVLink_param_request_read_message(1, 1, b"X" * (n % 17), n % 300 - 1)
    else:
        msg = MAV.MAVLink_mission_request_int_message(1, 1, u16, n % 3)
    frame = Endpoint(255, 190).pack(msg)
    for m in link.endpoint.parse(frame):
        gcs.handle(link, m, ("127.0.0.1", 9))
    assert gcs.bad_commands == 0  # handled (answered or refused), not crashed into the catch-all
    assert math.isfinite(gcs.core.gains.sum())  # no NaN reached the controller's gains


@given(st.sampled_from([MAV.MAV_CMD_REQUEST_MESSAGE, MAV.MAV_CMD_SET_MESSAGE_INTERVAL, MAV.MAV_CMD_DO_SET_MODE,
                        MAV.MAV_CMD_DO_SET_MISSION_CURRENT, MAV.MAV_CMD_COMPONENT_ARM_DISARM]),
       st.sampled_from([math.nan, math.inf, -math.inf, 1e30]), st.sampled_from([math.nan, 0.0, 21196.0]))
@settings(max_examples=60)
def test_integer_command_params_that_are_not_numbers_are_denied(cmd, p1, p2):
    """Found by benchmarks/fuzz.py (atheris): REQUEST_MESSAGE with param1 = NaN reached the handler's catch-all."""
    gcs = _gcs()
    link = gcs.links[0]
    frame = Endpoint(255, 190).pack(MAV.MAVLink_command_long_message(1, 1, cmd, 0, p1, p2, 0, 0, 0, 0, 0))
    for m in link.endpoint.parse(frame):
        gcs.handle(link, m, ("127.0.0.1", 9))
    assert gcs.bad_commands == 0
