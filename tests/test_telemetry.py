"""Zenoh telemetry: batched payloads arrive whole, in order, every sample once; one sample per payload when slow."""
import time

import numpy as np
import pytest
import zenoh

from ground.telemetry_sink import TelemetrySink
from l1quad import telemetry

pytestmark = pytest.mark.integration


@pytest.fixture
def sessions():
    with __import__("socket").socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    ep = telemetry.endpoint(port)
    sub = zenoh.open(telemetry.session_config([ep], []))
    pub = zenoh.open(telemetry.session_config([], [ep]))
    yield sub, pub
    pub.close()
    sub.close()


def _sample(k, schema="truth"):
    row = np.arange(len(telemetry.SCHEMAS[schema]), dtype=float) + 1000.0 * k
    row[0] = k * 10000
    return row


def test_fast_samples_are_batched_in_order_and_complete(sessions):
    sub, pub_session = sessions
    sink = TelemetrySink(sub)
    pub = telemetry.Publisher(pub_session, telemetry.DEFAULT_VEHICLE, "sim", "truth", max_delay_s=10.0)
    assert pub.wait_for_subscriber(10.0)
    n = 1000
    for k in range(n):
        pub.put(_sample(k))
    pub.event(telemetry.SimInterrupted(time_usec=0, samples=pub.sent))  # flushes the held samples first
    assert sink.wait_samples(n, 0, 10.0)
    truth, control = sink.arrays()
    assert truth.shape == (n, len(telemetry.TRUTH_FIELDS)) and control.shape == (0, len(telemetry.CONTROL_FIELDS))
    np.testing.assert_array_equal(truth, np.array([_sample(k) for k in range(n)]))
    assert pub.sent == n and pub.payloads == 1 + -(-(n - 1) // telemetry.MAX_BATCH)  # the first goes at once
    deadline = time.monotonic() + 5
    while sink.event("sim", "interrupted") is None and time.monotonic() < deadline:
        time.sleep(0.01)
    assert sink.event("sim", "interrupted").samples == n
    sink.close()


def test_slow_samples_go_one_per_payload(sessions):
    sub, pub_session = sessions
    sink = TelemetrySink(sub)
    pub = telemetry.Publisher(pub_session, telemetry.DEFAULT_VEHICLE, "autopilot", "control", max_delay_s=0.002)
    assert pub.wait_for_subscriber(10.0)
    for k in range(5):
        pub.buffer[:] = _sample(k, "control")
        pub.put()
        assert sink.wait_samples(0, k + 1, 5.0)  # sent at once, not held for a batch
        time.sleep(0.003)
    assert pub.payloads == 5
    _, control = sink.arrays()
    np.testing.assert_array_equal(control, np.array([_sample(k, "control") for k in range(5)]))
    sink.close()


def test_decode_and_malformed_payloads():
    n = len(telemetry.TRUTH_FIELDS)
    two = np.arange(2 * n, dtype="<f8")
    np.testing.assert_array_equal(telemetry.decode(two.tobytes(), "truth"), two.reshape(2, n))
    for bad in (b"", b"\x00" * 8, two.tobytes()[:-8]):
        with pytest.raises(ValueError):
            telemetry.decode(bad, "truth")
    from ground.telemetry_sink import SampleStore
    store = SampleStore("truth")
    store.add(two.tobytes())
    store.add(b"\x01\x02")
    assert len(store) == 2 and store.malformed == 1


def test_status_events_round_trip_through_their_schemas():
    done = telemetry.event_from_dict(telemetry.SimDone, dict(
        time_usec=9_000_000, samples=900, status="done", steps=900, sim_time_s=9.0, wall_time_s=0.2, bad_packets=0,
        bad_actuator_values=0, clipped_actuator_values=0, stale_actuator_messages=1, watchdog_events=0,
        autopilot_disconnects=0, sim_link={"up": {"offered": 900, "dropped": 3, "delayed": 0, "sent": 897,
                                                  "in_flight_at_end": 0},
                                           "down": {"offered": 897, "dropped": 2, "delayed": 0,
                                                    "in_flight_at_end": 0}}))
    assert done.sim_link.up.sent == 897 and done.sim_link.down.dropped == 2
    back = telemetry.decode_event("sim", telemetry.encode_event(done).encode())
    assert back == done
    ap = telemetry.AutopilotDone(reason="sim-closed", steps=5, samples=5, saturated_steps=0, bad_state=0,
                                 bad_packets=0, dead_reckoned_steps=0, failsafes=[[1.0, "tilt", "warning"]])
    assert telemetry.decode_event("autopilot", telemetry.encode_event(ap).encode()) == ap


@pytest.mark.parametrize("source, payload, why", [
    ("sim", b"not json", "not JSON"),
    ("sim", b'["done"]', "not an object"),
    ("sim", b'{"event": "landed"}', "unknown sim status event"),
    ("autopilot", b'{"event": "watchdog", "time_usec": 0, "action": "stop", "what": "x"}', "unknown autopilot"),
    ("sim", b'{"event": "interrupted", "time_usec": 0, "samples": 1, "extra": 2}', "unknown field extra"),
    ("sim", b'{"event": "interrupted", "time_usec": 0}', "samples"),
])
def test_status_events_outside_the_schemas_are_refused(source, payload, why):
    with pytest.raises(ValueError, match=why):
        telemetry.decode_event(source, payload)



def _documented_keys() -> list[str]:
    """The keys of docs/telemetry.md's key table, with `<vehicle>` as v1."""
    import re
    from pathlib import Path
    doc = (Path(__file__).resolve().parents[1] / "docs" / "telemetry.md").read_text()
    table = doc[doc.index("## Keys"):doc.index("A sample payload")]
    return [k.replace("<vehicle>", "v1") for k in re.findall(r"`(l1quad/<vehicle>/[a-z/]+)`", table)]


def test_every_documented_key_decodes_from_what_its_publisher_sends():
    """One payload per key, built as its publisher builds it (the samples' bytes, `encode_event` of a status
    event, the camera's `capture_event` as `autopilot.__main__` puts it), decoded by the key."""
    import json
    from autopilot.gcs.camera import capture_event
    from autopilot.payload import Capture
    from l1quad import geo
    from l1quad.procs import RESET_TOPIC
    documented = _documented_keys()
    # the reset keys are queryables (requests, not publications: tests/test_campaign_processes.py sends them)
    resets = [telemetry.key("v1", f"{node}/{RESET_TOPIC}") for node in ("sim", "autopilot")]
    assert sorted(k for k in documented if k in resets) == sorted(resets)
    keys = [k for k in documented if k not in resets]
    assert sorted(k.split("/", 2)[2] for k in keys) == ["autopilot/control", "autopilot/status", "camera/captured",
                                                        "sim/status", "sim/truth"]
    cap = Capture(index=3, time_usec=12_340_000, pos=(10.0, -4.0, 12.0), gimbal=(-90.0, 0.0), by="item 5")
    event = capture_event(cap, geo.DEFAULT_HOME, geo.DEFAULT_HOME)
    payloads = {
        "sim/truth": (np.arange(2 * len(telemetry.TRUTH_FIELDS), dtype="<f8").tobytes(), None),
        "autopilot/control": (np.arange(len(telemetry.CONTROL_FIELDS), dtype="<f8").tobytes(), None),
        "sim/status": (telemetry.encode_event(telemetry.SimInterrupted(time_usec=5, samples=1)).encode(),
                       telemetry.SimInterrupted(time_usec=5, samples=1)),
        "autopilot/status": (telemetry.encode_event(telemetry.AutopilotStarted(controller="stc")).encode(),
                             telemetry.AutopilotStarted(controller="stc")),
        "camera/captured": (json.dumps(event).encode(), None),
    }
    for key in keys:
        payload, expect = payloads[key.split("/", 2)[2]]
        got = telemetry.decode(payload, key)
        if key.endswith(("truth", "control")):
            fields = telemetry.SCHEMAS[key.rsplit("/", 1)[1]]
            np.testing.assert_array_equal(got, np.frombuffer(payload, "<f8").reshape(-1, len(fields)))
        elif key.endswith("captured"):
            assert isinstance(got, telemetry.CameraCaptured) and (got.index, got.time_usec, got.by) == (3, 12_340_000,
                                                                                                      "item 5")
            # the geotag of a picture taken 10 m north, 4 m east, 12 m up of home (geo's inverse gives it back)
            n, e, d = geo.geodetic_to_ned(got.lat, got.lon, got.alt_m, geo.DEFAULT_HOME)
            np.testing.assert_allclose([n, e, -d, got.relative_alt_m], [10.0, 4.0, 12.0, 12.0], atol=1e-6)  # µm
        else:
            assert got == expect
    # the bare last part reads too; a status event by its schema, sim or autopilot
    assert telemetry.decode(payloads["autopilot/status"][0], "status") == telemetry.AutopilotStarted("stc")


@pytest.mark.parametrize("key, payload, why", [
    ("l1quad/v1/camera/captured", b'{"event": "captured", "index": 0}', "CameraCaptured"),
    ("l1quad/v1/camera/captured", b"not json", "not JSON"),
    ("l1quad/v1/sim/status", b'{"event": "started", "controller": "stc"}', "SimStarted"),
    ("l1quad/v1/sim/odometry", b"", "unknown telemetry key"),
])
def test_a_payload_that_is_not_what_its_key_carries_is_a_value_error(key, payload, why):
    with pytest.raises(ValueError, match=why):
        telemetry.decode(payload, key)


def test_every_session_has_multicast_scouting_off_and_no_scouting_delay():
    """The project's rule (multicast off, explicit endpoints), and no scouting delay: a router's `zenoh.open` would
    otherwise wait Zenoh's 500 ms for peers that multicast would have found."""
    import json

    ep = telemetry.endpoint(7447)
    for listen, connect in (([ep], []), ([], [ep])):
        conf = json.loads(str(telemetry.session_config(listen, connect)))
        assert conf["scouting"]["multicast"]["enabled"] is False
        assert conf["scouting"]["delay"] == 0
        assert conf["listen"]["endpoints"] == listen and conf["connect"]["endpoints"] == connect
