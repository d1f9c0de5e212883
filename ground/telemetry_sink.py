"""Collects the telemetry of one run from Zenoh (truth and control samples, status events) and keeps it in a
run's telemetry.npz (`save_telemetry`, `load_telemetry`)."""
from __future__ import annotations

import threading
import time

import numpy as np

from l1quad import telemetry


class SampleStore:
    """The samples of one key in arrival order, as the payloads came (one or more samples each, see
    `l1quad.telemetry`); `len()` is the number of samples."""

    def __init__(self, schema: str):
        self.schema = schema
        self.width = len(telemetry.SCHEMAS[schema])
        self.chunks: list[np.ndarray] = []
        self.malformed = 0
        self._n = 0

    def add(self, payload: bytes) -> None:
        try:
            rows = telemetry.decode(payload, self.schema)
        except ValueError:
            self.malformed += 1
            return
        self.chunks.append(rows)
        self._n += len(rows)

    def __len__(self) -> int:
        return self._n

    def array(self) -> np.ndarray:
        """(N, width) float64, every sample in arrival order."""
        chunks = list(self.chunks)
        return np.concatenate(chunks) if chunks else np.zeros((0, self.width))


class TelemetrySink:
    """Subscribes to one vehicle's truth, control and status keys on an open Zenoh session."""

    def __init__(self, session, vehicle: str = telemetry.DEFAULT_VEHICLE):
        self._lock = threading.Lock()
        self._arrived = threading.Condition(self._lock)  # notified at each status event (`wait_event`)
        self.truth = SampleStore("truth")
        self.control = SampleStore("control")
        self.events: list = []  # (source, typed status event) in arrival order
        self._malformed_events = 0
        self._subs = [
            session.declare_subscriber(telemetry.key(vehicle, "sim/truth"), self._on(self.truth)),
            session.declare_subscriber(telemetry.key(vehicle, "autopilot/control"), self._on(self.control)),
            session.declare_subscriber(telemetry.key(vehicle, "*/status"), self._on_status),
        ]

    @property
    def malformed(self) -> int:
        """Payloads that were not whole samples, and status events that were not JSON objects."""
        return self.truth.malformed + self.control.malformed + self._malformed_events

    def _on(self, store: SampleStore):
        add = store.add

        def cb(sample):
            add(sample.payload.to_bytes())
        return cb

    def _on_status(self, sample):
        source = str(sample.key_expr).split("/")[-2]
        try:
            ev = telemetry.decode_event(source, sample.payload.to_bytes())
        except ValueError:  # not one of the schemas of l1quad.telemetry: counted, never raised into Zenoh
            self._malformed_events += 1
            return
        with self._lock:
            self.events.append((source, ev))
            self._arrived.notify_all()

    def event(self, source: str, name: str):
        """The last status event `name` from `source` ('sim' or 'autopilot'), typed (`l1quad.telemetry`), or None."""
        with self._lock:
            for src, ev in reversed(self.events):
                if src == source and ev.EVENT == name:
                    return ev
        return None

    def wait_event(self, source: str, name: str, timeout_s: float):
        """`event(source, name)`, waiting up to timeout_s for it to come (woken as it arrives, not polled)."""
        deadline = time.monotonic() + timeout_s
        with self._arrived:
            while True:
                for src, ev in reversed(self.events):
                    if src == source and ev.EVENT == name:
                        return ev
                remaining = deadline - time.monotonic()
                if remaining <= 0 or not self._arrived.wait(remaining):
                    return None

    def wait_samples(self, truth_n: int, control_n: int, timeout_s: float) -> bool:
        """Wait until at least this many samples arrived; False on timeout."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if len(self.truth) >= truth_n and len(self.control) >= control_n:
                return True
            time.sleep(0.002)  # the last payloads follow the done events closely
        return False

    def arrays(self):
        """(truth (N, 41), control (M, 70)): every sample in arrival order (malformed payloads were counted and
        skipped on arrival)."""
        return self.truth.array(), self.control.array()

    def close(self) -> None:
        for s in self._subs:
            s.undeclare()


NPZ_SCHEMA = "l1quad.telemetry-npz.v1"


def save_telemetry(path, truth: np.ndarray, control: np.ndarray, complete: bool = True) -> None:
    """A run's telemetry.npz (numpy's .npz, readable without pickle): `truth` (N, 41) and `control` (M, 70)
    float64 in arrival order, their column names `truth_fields` and `control_fields` (the schemas of
    `l1quad.telemetry`: column 0 `time_usec`, the vehicle clock in µs; Z-up frames), `complete` (False: a failed
    or interrupted run) and `schema`. Uncompressed: float64 noise deflates by ~16 % only, for ~0.7 s a run."""
    np.savez(path, truth=truth, control=control,
             truth_fields=np.array(telemetry.TRUTH_FIELDS), control_fields=np.array(telemetry.CONTROL_FIELDS),
             complete=np.array(bool(complete)), schema=np.array(NPZ_SCHEMA))


def load_telemetry(path) -> dict:
    """A telemetry.npz as {"truth": {field: column}, "control": {field: column}, "complete": bool}; a file
    without field names (written before they were stored) gets the current schemas' names."""
    with np.load(path, allow_pickle=False) as z:
        out = {"complete": bool(z["complete"]) if "complete" in z else True}
        for name, fields in (("truth", telemetry.TRUTH_FIELDS), ("control", telemetry.CONTROL_FIELDS)):
            names = [str(f) for f in z[f"{name}_fields"]] if f"{name}_fields" in z else list(fields)
            a = z[name]
            out[name] = {f: a[:, i] for i, f in enumerate(names)}
    return out
