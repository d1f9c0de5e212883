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

