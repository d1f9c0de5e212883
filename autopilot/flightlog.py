"""The vehicle's own flight logger, as PX4's `logger` with SDLOG_MODE 0: a ULog file per flight, from arming to
disarming (and closed when the process ends armed), in the log directory (`l1quad-autopilot --log-dir DIR`).

Per control step (`FlightLogger.step`, from `autopilot.link.ControlLoop`) the logger appends one row to
preallocated arrays: the step's `l1quad.telemetry.CONTROL_FIELDS` sample (the same row goes on to Zenoh), the
estimate and the times (`l1quad.ulog.ROW_FIELDS`), and on a change (or once a second) a status sample; the
parameters' changes (the GCS table's `version` moves), the STATUSTEXTs the vehicle says (`on_statustext`, a
`autopilot.gcs.server.GcsServer` hook) and, when the process has a Zenoh session, the simulator's truth samples
(`TruthTap`, fed by a subscriber of `l1quad/<vehicle>/sim/truth`) and, on a vehicle with a simulated battery, its
samples at 10 Hz go with it. Nothing is built during the flight: at disarming the log's arrays are handed to a writer
thread, which maps them to topics (`l1quad.ulog`) and writes the file with pyulog (`l1quad.ulogfile`), as
`DIR/YYYY-MM-DD_HH_MM_SS.ulg` (UTC of the arming, `_1`, `_2` ... when that name is taken), through a `.part` file
renamed into place; the control loop goes on meanwhile.

A failure to write (a full disk, a removed folder) is said on stderr and to the ground stations and costs that
log only; the vehicle flies on.
"""
from __future__ import annotations

import collections
import math
import os
import re
import sys
import threading
import time
from datetime import datetime, timezone
from pathlib import Path

import numpy as np

from l1quad import __version__, telemetry, ulog, ulogfile
from l1quad.config import ConfigError
from l1quad.mavlink.mav import MAV
from autopilot.commander import px4_custom_mode
from autopilot.gcs.paramserver import ParamServer

CHUNK_STEPS = 6000          # rows per preallocated block (60 s at 100 Hz)
STATUS_PERIOD_US = 1_000_000  # a status sample at least this often (PX4's commander publishes at 1-2 Hz)
BATTERY_PERIOD_US = 100_000   # battery samples at 10 Hz
TRUTH_WAIT_S = 2.0          # how long a closed log waits for the truth samples of its last steps
NAME_FORMAT = "%Y-%m-%d_%H_%M_%S"
NAME_RE = re.compile(r"^(\d{4}-\d{2}-\d{2}_\d{2}_\d{2}_\d{2})(?:_(\d+))?\.ulg$")
NCONTROL = len(telemetry.CONTROL_FIELDS)
NROW = len(ulog.ROW_FIELDS)


def check_log_dir(path: str) -> None:
    """Create the log directory if needed; ConfigError naming it (`--log-dir`) when it cannot be made or
    written."""
    d = Path(path)
    try:
        d.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ConfigError(f"--log-dir {path}: cannot create it: {exc.strerror or exc}") from None
    if not os.access(d, os.W_OK | os.X_OK):
        raise ConfigError(f"--log-dir {path}: not writable")


def log_time_utc(path: Path) -> int | None:
    """UTC seconds since 1970 of a log's start, from its name (`NAME_FORMAT`), or None when it is not ours."""
    m = NAME_RE.match(Path(path).name)
    if m is None:
        return None
    return int(datetime.strptime(m.group(1), NAME_FORMAT).replace(tzinfo=timezone.utc).timestamp())


def log_sort_key(path: Path):
    """Order of the logs in a folder: by start time (our names), then the `_N` suffix, then the name."""
    m = NAME_RE.match(path.name)
    t = log_time_utc(path)
    return (t if t is not None else int(path.stat().st_mtime), int(m.group(2) or 0) if m else 0, path.name)


def battery_of(autopilot):
    """Vehicle 0's simulated battery (its failsafes' `battery`: `voltage_v`, `charge` 0..1 and PX4's `warning`
    level), or None for a vehicle without one."""
    bat = getattr(autopilot.vehicles[0].failsafes, "battery", None)
    return bat if all(hasattr(bat, a) for a in ("voltage_v", "charge", "warning")) else None


class _TruthSink:
    def __init__(self, t0_us: int):
        self.t0, self.t1 = t0_us, math.inf
        self.chunks: list = []
        self.last_us = -math.inf
        self.complete = threading.Event()  # a sample at or past t1 has come (set by the feeding thread)


class TruthTap:
    """The simulator's truth samples for the logs that want them: each open (or just closed) log gets the samples
    of its time span [t0, t1]; samples no log wants are dropped but for the last `BACKLOG` payloads, which a log
    opened after them still gets (the truth of the arming step may come before the step). Fed from Zenoh's thread
    (`put`)."""

    BACKLOG = 64

    def __init__(self):
        self._lock = threading.Lock()
        self._sinks: list = []
        self._recent: collections.deque = collections.deque(maxlen=self.BACKLOG)
        self.bad_payloads = 0

    def put(self, payload: bytes) -> None:
        """One truth payload (`l1quad.telemetry.decode`); a malformed one is counted, never raised."""
        try:
            rows = telemetry.decode(payload, "truth")
        except ValueError:
            self.bad_payloads += 1
            return
        with self._lock:
            self._recent.append(rows)
            for s in self._sinks:
                self._feed(s, rows)

    @staticmethod
    def _feed(s: _TruthSink, rows: np.ndarray) -> None:
        t = rows[:, 0]
        keep = (t >= s.t0) & (t <= s.t1)
        if keep.any():
            s.chunks.append(rows[keep].copy())
        s.last_us = max(s.last_us, float(t[-1]))
        if s.last_us >= s.t1:
            s.complete.set()

    def open(self, t0_us: int) -> _TruthSink:
        sink = _TruthSink(t0_us)
        with self._lock:
            for rows in self._recent:
                self._feed(sink, rows)
            self._sinks.append(sink)
        return sink

    def close(self, sink: _TruthSink, t1_us: int) -> None:
        with self._lock:
            sink.t1 = t1_us
            if sink.last_us >= t1_us:
                sink.complete.set()

    def take(self, sink: _TruthSink, wait_s: float) -> np.ndarray | None:
        """The sink's samples, once the last of its span came (or after `wait_s`); the sink stops receiving."""
        sink.complete.wait(wait_s)
        with self._lock:
            self._sinks.remove(sink)
            chunks = list(sink.chunks)
        if not chunks:
            return None
        rows = np.concatenate(chunks)
        return rows[rows[:, 0] <= sink.t1]  # some came while the span was still open-ended


class _Log:
    """One open log: preallocated blocks of rows and times, status samples, texts, parameter changes."""

    def __init__(self, t0_us: int, wall_s: float, path: Path):
        self.t0, self.t1 = t0_us, t0_us
        self.wall_s = wall_s
        self.path = path
        self.blocks: list = []  # [(times (CHUNK_STEPS, 2) int64, rows (CHUNK_STEPS, NROW))]
        self.n = CHUNK_STEPS    # rows used in the last block (full: a new block at the next row)
        self.status: list = []
        self.status_key = None
        self.status_us = -math.inf
        self.texts: list = []
        self.changes: list = []
        self.params: dict = {}
        self.defaults: dict = {}
        self.param_values: dict = {}
        self.param_version = None
        self.truth = None
        self.battery: list = []
        self.battery_us = -math.inf

    def next_row(self):
        if self.n == CHUNK_STEPS:
            if self.blocks:  # a full block is kept as float32, as the log stores it (half the memory)
                times, rows = self.blocks[-1]
                self.blocks[-1] = (times, rows.astype(np.float32))
            self.blocks.append((np.zeros((CHUNK_STEPS, 2), dtype=np.int64), np.zeros((CHUNK_STEPS, NROW))))
            self.n = 0
        times, rows = self.blocks[-1]
        i = self.n
        self.n = i + 1
        return times[i], rows[i]

    def arrays(self):
        """(times (k, 2), rows (k, NROW)) of every row recorded."""
        k = [CHUNK_STEPS] * (len(self.blocks) - 1) + [self.n]
        return (np.concatenate([b[0][:m] for b, m in zip(self.blocks, k)]),
                np.concatenate([b[1][:m] for b, m in zip(self.blocks, k)]))


class FlightLogger:
    """The flight logger of one vehicle (module docstring). `autopilot`: the `autopilot.flight.Autopilot` (vehicle
    0); `gcs`: its `autopilot.gcs.server.GcsServer` when it has one (the parameters, the STATUSTEXTs); `truth`: a
    `TruthTap` fed from Zenoh, or None."""

    def __init__(self, log_dir, autopilot, gcs=None, truth: TruthTap | None = None, system_id: int = 1,
                 log=None, clock=time.time):
        self.dir = Path(log_dir)
        self.ap = autopilot
        self.gcs = gcs
        self.truth = truth
        self.system_id = system_id
        self.say = log or (lambda s: print(s, file=sys.stderr, flush=True))
        self.clock = clock
        self.written: list[Path] = []   # the logs written so far (by the writer threads)
        self.failed = 0
        self._log: _Log | None = None
        self._pending: list = []        # STATUSTEXTs said since the last step while no log was open
        self._writers: list = []
        self._reserved: set = set()     # names of logs being written
        self._last_us = 0
        self._battery = battery_of(autopilot)
        if gcs is not None:
            gcs.on_statustext.append(self.on_statustext)

    # ---- the control loop's hooks
    def step(self, time_usec: int):
        """Record this control step; returns the step's CONTROL_FIELDS sample (a view, valid until the next step)
        when a log is open, else None. Opens a log at the first armed step, closes it at the first disarmed one
        (which it records)."""
        ap = self.ap
        self._last_us = time_usec
        log = self._log
        armed = ap.vehicles[0].commander.armed
        if log is None:
            if not armed:
                self._pending.clear()  # said on the ground between two steps: no log takes it
                return None
            log = self._open(time_usec)
        times, row = log.next_row()
        times[0] = time_usec
        times[1] = ap.odo_time_us[0]
        ap.fill_log_row(row, time_usec)
        log.t1 = time_usec
        self._status(log, time_usec)
        if self._battery is not None and time_usec - log.battery_us >= BATTERY_PERIOD_US:
            log.battery_us = time_usec
            bat = battery_of(ap)  # (through `Failsafes.battery`: the steady fast path may hold its charge)
            log.battery.append((time_usec, bat.voltage_v, bat.charge, bat.warning))
        params = self.gcs.params if self.gcs is not None else None
        if params is not None and params.version != log.param_version:
            self._param_changes(log, params, time_usec)
        if not armed:
            self._close(log)
        return row[:NCONTROL]

    def on_statustext(self, severity: int, text: str) -> None:
        """A STATUSTEXT the vehicle said (the GCS server's hook): a logged message of the open log."""
        entry = (self._last_us, severity, text)
        (self._log.texts if self._log is not None else self._pending).append(entry)

    def close(self, wait: bool = True) -> None:
        """End of the process: the open log is closed and, with `wait`, every log written before this returns
        (without: its writer runs on, `wait()` joins it)."""
        if self._log is not None:
            self._close(self._log)
        if wait:
            self.wait()

    def wait(self) -> None:
        """Return once every log closed so far is written."""
        for w in self._writers:
            w.join()
        self._writers.clear()

    # ---- opening and closing
    def _unique_path(self, wall_s: float) -> Path:
        base = datetime.fromtimestamp(wall_s, timezone.utc).strftime(NAME_FORMAT)
        n = 0
        while True:
            name = f"{base}.ulg" if n == 0 else f"{base}_{n}.ulg"
            p = self.dir / name
            if name not in self._reserved and not p.exists() and not p.with_name(name + ".part").exists():
                self._reserved.add(name)
                return p
            n += 1

    def _open(self, t_us: int) -> _Log:
        wall = self.clock()
        log = self._log = _Log(t_us, wall, self._unique_path(wall))
        params = self.gcs.params if self.gcs is not None else ParamServer(self.ap.params)
        log.param_values = log.params = params.values()
        log.defaults = {n: params.meta(n).default for n in params.names()}
        log.param_version = params.version
        log.texts = [(t_us, sev, text) for _, sev, text in self._pending]  # said at the arming, before this step
        self._pending.clear()
        if self.truth is not None:
            log.truth = self.truth.open(t_us)
        return log

    def _status(self, log: _Log, t_us: int) -> None:
        c = self.ap.vehicles[0].commander
        g = c.ground
        d = g.detector
        key = (c.armed, c.mode, g.on_ground, d.contact.state, d.maybe.state)
        if key != log.status_key or t_us - log.status_us >= STATUS_PERIOD_US:
            log.status_key, log.status_us = key, t_us
            log.status.append(ulog.StatusSample(t_us, c.armed, px4_custom_mode(c.mode), g.on_ground,
                                                d.contact.state, d.maybe.state))

    def _param_changes(self, log: _Log, params, t_us: int) -> None:
        values = params.values()
        for name, value in values.items():
            if log.param_values.get(name) != value:
                log.changes.append((t_us, name, value))
        log.param_values = values
        log.param_version = params.version

    def _close(self, log: _Log) -> None:
        self._log = None
        c = self.ap.vehicles[0].commander
        log.texts += [(log.t1, sev, text) for sev, text in c.messages]  # said at this step, not yet sent
        if log.truth is not None:
            self.truth.close(log.truth, log.t1)
        w = threading.Thread(target=self._write, args=(log,), name="ulog-writer", daemon=False)
        self._writers = [x for x in self._writers if x.is_alive()]
        w.start()  # then waited for: a signal can interrupt start(), and a thread not started cannot be joined
        self._writers.append(w)

    def flight(self, log: _Log, truth) -> ulog.Flight:
        """The `l1quad.ulog.Flight` of a closed log."""
        times, rows = log.arrays()
        ap = self.ap
        v = ap.params.vehicle
        battery = np.array(log.battery, dtype=float).reshape(-1, len(ulog.BATTERY_FIELDS)) if log.battery else None
        return ulog.Flight(times[:, 0], times[:, 1], rows, log.status, truth, battery, ap.commander.origin,
                           ap.thrust_max_n, v.omega_max_radps, self.system_id)

    def info(self, log: _Log) -> dict:
        """The log's info messages (what ulog_info prints first)."""
        p = self.ap.params
        start = datetime.fromtimestamp(log.wall_s, timezone.utc).strftime("%Y-%m-%dT%H:%M:%SZ")
        return {"sys_name": "l1quad", "ver_sw": __version__, "ver_hw": "SITL", "sys_os_name": sys.platform,
                "time_ref_utc": 0, "sys_uuid": f"l1quad-{self.system_id}", "l1quad_controller": p.controller,
                "l1quad_profile": p.profile, "l1quad_start_utc": start}

    def _failed(self, log: _Log, why: str) -> None:
        self.failed += 1
        self.say(f"autopilot: cannot write the log {log.path}: {why}")
        self.ap.vehicles[0].commander.say(MAV.MAV_SEVERITY_ERROR, f"log not written: {why}")

    def _write(self, log: _Log) -> None:
        try:
            truth = self.truth.take(log.truth, TRUTH_WAIT_S) if log.truth is not None else None
            flight = self.flight(log, truth)
            u = ulogfile.build(ulog.topics(flight), log.t0, self.info(log), log.params, log.defaults, log.changes,
                               log.texts)
            self.dir.mkdir(parents=True, exist_ok=True)
            path = ulogfile.write(u, log.path)
            self.written.append(path)
            self.say(f"autopilot: log {path} ({(log.t1 - log.t0) * 1e-6:.1f} s, {path.stat().st_size} bytes)")
        except OSError as exc:
            self._failed(log, exc.strerror or str(exc))
        except Exception as exc:  # noqa: BLE001 - a log that cannot be built must not stop the vehicle: said, counted
            self._failed(log, f"{type(exc).__name__}: {exc}")
        finally:
            self._reserved.discard(log.path.name)
