"""Collects the telemetry of one run from Zenoh: truth and control samples, status events."""
from __future__ import annotations

import json
import threading
import time

import numpy as np

from l1quad import telemetry


class TelemetrySink:
    """Subscribes to one vehicle's truth, control and status keys on an open Zenoh session."""

    def __init__(self, session, vehicle: str = telemetry.DEFAULT_VEHICLE):
        self._lock = threading.Lock()
        self.truth: list[bytes] = []
        self.control: list[bytes] = []
        self.events: list[dict] = []
        self.malformed = 0
        self._subs = [
            session.declare_subscriber(telemetry.key(vehicle, "sim/truth"), self._on(self.truth)),
            session.declare_subscriber(telemetry.key(vehicle, "autopilot/control"), self._on(self.control)),
            session.declare_subscriber(telemetry.key(vehicle, "*/status"), self._on_status),
        ]

    def _on(self, store):
        def cb(sample):
            store.append(sample.payload.to_bytes())
        return cb

    def _on_status(self, sample):
        try:
            ev = json.loads(sample.payload.to_bytes())
            ev["source"] = str(sample.key_expr).split("/")[-2]
        except (ValueError, UnicodeDecodeError):
            self.malformed += 1
            return
        with self._lock:
            self.events.append(ev)

    def event(self, source: str, name: str):
        """The last event `name` from `source` ('sim' or 'autopilot'), or None."""
        with self._lock:
            for ev in reversed(self.events):
                if ev.get("source") == source and ev.get("event") == name:
                    return ev
        return None

    def wait_samples(self, truth_n: int, control_n: int, timeout_s: float) -> bool:
        """Wait until at least this many samples arrived; False on timeout."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if len(self.truth) >= truth_n and len(self.control) >= control_n:
                return True
            time.sleep(0.01)
        return False

    def arrays(self):
        """(truth (N, 41), control (M, 70)) decoded; malformed samples are counted and skipped."""
        out = []
        for store, schema in ((self.truth, "truth"), (self.control, "control")):
            rows = []
            for payload in list(store):
                try:
                    rows.append(telemetry.decode(payload, schema))
                except ValueError:
                    self.malformed += 1
            n = len(telemetry.SCHEMAS[schema])
            out.append(np.array(rows).reshape(-1, n))
        return out[0], out[1]

    def close(self) -> None:
        for s in self._subs:
            s.undeclare()
