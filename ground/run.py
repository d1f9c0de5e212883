"""`l1quad run`: fly a scenario across the real processes (simulator and autopilot as OS processes, MAVLink
between them, Zenoh telemetry to us), score every run, print a table and write results.json.
"""
from __future__ import annotations

import dataclasses
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

from l1quad import sched, telemetry
from l1quad.procs import spawn
from l1quad.transport import free_port
from ground import scoring
from ground.station.mavclient import MavClient, MavError
from ground.missions import deliver, reference_end
from ground.scenario import Scenario, write_json
from ground.telemetry_sink import TelemetrySink, save_telemetry


class RunError(RuntimeError):
    """A run could not complete; the message says why and what to do."""


def _tail(path: Path, n: int = 8) -> str:
    try:
        lines = path.read_text(errors="replace").strip().splitlines()
    except OSError:
        return ""
    return "\n".join(lines[-n:])


def _wait_vehicle(gcs, ap_p, sim_p, timeout_s: float) -> None:
    """Wait for the autopilot's first HEARTBEAT, giving up early when a child has exited."""
    deadline = time.monotonic() + timeout_s
    while True:
        try:
            gcs.wait_heartbeat(1.0)
            return
        except MavError:
            if ap_p.poll() is not None or sim_p.poll() is not None:
                raise MavError("a process exited before the vehicle was heard") from None
            if time.monotonic() > deadline:
                raise


def stop_processes(procs) -> None:
    """SIGTERM to each child still running (they unwind and flush their logs, `l1quad.procs`), SIGKILL to those
    still running after 5 s."""
    for p in procs:
        if p.poll() is None:
            p.send_signal(signal.SIGTERM)
    deadline = time.monotonic() + 5.0
    for p in procs:
        try:
            p.wait(max(0.1, deadline - time.monotonic()))
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait()


def describe_exit(code) -> str:
    """'exit 4' / 'killed by SIGKILL' for a Popen return code."""
    if code is not None and code < 0:
        try:
            return f"killed by {signal.Signals(-code).name}"
        except ValueError:
            return f"killed by signal {-code}"
    return f"exit {code}"


class RunInterrupted(KeyboardInterrupt):
    """Ctrl-C (or SIGTERM) during a run across the processes: the processes were stopped and what they logged is
    kept; `run_dir`, the number of truth `samples` kept in its telemetry.npz and the vehicle time they reach."""

    def __init__(self, run_dir: Path, samples: int, time_s: float):
        super().__init__(f"interrupted at vehicle time {time_s:.2f} s")
        self.run_dir, self.samples, self.time_s = run_dir, samples, time_s


def _save_partial(run_dir: Path, sink):
    """Save the telemetry that arrived before a failure (telemetry.npz with complete = False).

    Returns (number of truth samples, vehicle time of the last one in s, a sentence saying where the logs are)."""
    try:
        truth, control = sink.arrays()
    except Exception:  # noqa: BLE001 - a failing run must still report its own cause
        return 0, 0.0, ""
    save_telemetry(run_dir / "telemetry.npz", truth, control, complete=False)
    t = float(truth[-1, 0]) * 1e-6 if len(truth) else 0.0
    return len(truth), t, (f"; the {len(truth)} samples up to t = {t:.2f} s are kept in "
                           f"{run_dir / 'telemetry.npz'}, the MAVLink log in {run_dir / 'sim.tlog'}")


def _open_session(listen, connect):
    """The ground's Zenoh session: a router on our loopback endpoint, or a client of the user's router."""
    try:
        return telemetry.open_session(listen, connect, connect_timeout_s=5.0)
    except telemetry.SessionError as exc:
        hint = " (--zenoh-connect)" if connect else " (--zenoh-port)"
        raise RunError(f"{exc}{hint}") from None


def _commands(sc: Scenario, controller: str, run_dir: Path, cfg_path: Path, child_connect: list, gcs_port: int, *,
              speed: float, sim_transport: str, paced: bool, extra_gcs, pin: bool, watchdog_s: float | None,
              watchdog_action: str) -> tuple[list, list]:
    """The simulator's and the autopilot's command lines of `run_processes` (its arguments)."""
    sim_port = free_port()
    py = sys.executable
    zargs = sum((["--zenoh-connect", e] for e in child_connect), []) + ["--zenoh-wait", "15"]
    if watchdog_s is None:
        # the first sensor message waits at the start gate while we deliver the scenario: over an impaired GCS
        # link the MAVLink protocols' retries take longer
        watchdog_s = 60 if sc.faults.gcs_link.active else 10
    sim_cmd = [py, "-m", "sitl", "--config", str(cfg_path), "--port", str(sim_port), "--transport", sim_transport,
               "--watchdog", f"{watchdog_s:g}", "--watchdog-action", watchdog_action,
               "--tlog", str(run_dir / "sim.tlog")] + zargs
    if speed > 0:
        sim_cmd += ["--speed", str(speed)] + (["--lockstep"] if paced else [])
    realtime = speed > 0 and not paced
    pair = sched.cpu_pair() if pin else ()  # the simulator and the autopilot on two CPUs (l1quad.sched)
    sim_cmd += sched.child_args(0, realtime, pair)
    ap_cmd = [py, "-m", "autopilot", "--config", str(cfg_path), "--controller", controller, "--start-gate",
              "--gcs", f"udp:127.0.0.1:{gcs_port}",
              "--sim", f"{sim_transport}:127.0.0.1:{sim_port}", "--log-dir", str(run_dir)] + zargs + \
        sched.child_args(1, realtime, pair)  # the autopilot's ULog beside sim.tlog
    for port in extra_gcs:
        ap_cmd += ["--gcs", f"udp:127.0.0.1:{port}"]
    return sim_cmd, ap_cmd


def _watch(sim_p, ap_p, sink, steps: int, progress) -> bool:
    """Wait for both processes to end, reporting progress; True when the autopilot died mid-flight (the simulator
    still running)."""
    last = 0.0
    while sim_p.poll() is None or ap_p.poll() is None:
        time.sleep(0.01)  # also how late the end of the run is noticed
        if ap_p.poll() not in (None, 0) and sim_p.poll() is None:
            break  # the autopilot died: the caller stops the simulator
        if progress is not None and time.monotonic() - last > 0.5:
            last = time.monotonic()
            progress(len(sink.truth), steps)
    return ap_p.poll() not in (None, 0) and sim_p.poll() is None


def _check_ends(run_dir: Path, sink, sim_p, ap_p, ap_died: bool, logs: dict | None = None):
    """The simulator's done event (an l1quad.telemetry.SimDone) once both processes ended well, else RunError
    (the telemetry so far saved). `logs`: the processes' log files (default run_dir/sim.log, autopilot.log)."""
    logs = logs or {name: run_dir / f"{name}.log" for name in ("sim", "autopilot")}
    done = sink.event("sim", "done")
    if ap_died:
        _, t, kept = _save_partial(run_dir, sink)
        raise RunError(f"the autopilot died mid-flight ({describe_exit(ap_p.returncode)}) at vehicle time "
                       f"{t:.2f} s; the run is void{kept}\n"
                       f"autopilot log:\n{_tail(logs['autopilot'])}")
    if sim_p.returncode not in (0, 3) or done is None:
        kept = _save_partial(run_dir, sink)[2]
        raise RunError(f"the simulator failed ({describe_exit(sim_p.returncode)}){kept}:\n"
                       f"{_tail(logs['sim'])}\n"
                       f"autopilot log:\n{_tail(logs['autopilot'])}")
    if ap_p.returncode not in (0, None):
        raise RunError(f"the autopilot failed ({describe_exit(ap_p.returncode)}):\n"
                       f"{_tail(logs['autopilot'])}")
    return done


def _wait_telemetry(sink, done) -> None:
    """Wait for every sample the processes published to arrive over Zenoh (RunError if they do not)."""
    n = done.samples
    # the control samples the autopilot published (its done event): fewer than the steps in real time or
    # when the sim link loses packets (one control step per bundle received)
    ap_done = sink.event("autopilot", "done")
    nc = ap_done.samples if ap_done is not None else \
        done.sim_link.up.sent if done.sim_link is not None else n
    if not sink.wait_samples(n, nc, 10.0):
        raise RunError(f"telemetry incomplete: {len(sink.truth)}/{n} truth and {len(sink.control)}/{nc} "
                       "control samples arrived over Zenoh")


def _result_row(sc: Scenario, controller: str, truth, control, done, ap_done, wall: float) -> dict:
    """`score_run`'s row with the run's timing, link counters and pictures."""
    row = score_run(sc, controller, truth, control, sim_status=done.status)
    loop_wall = done.wall_time_s or wall  # the simulator's step loop, without process start-up
    row.update(wall_time_s=wall, loop_wall_time_s=loop_wall,
               real_time_factor=row["sim_time_s"] / loop_wall if loop_wall > 0 else None,
               mode="processes", watchdog_events=done.watchdog_events, bad_packets=done.bad_packets)
    if done.sim_link is not None:
        row["sim_link"] = dataclasses.asdict(done.sim_link)
    if ap_done is not None and ap_done.gcs_links is not None:
        row["gcs_links"] = [dataclasses.asdict(g) for g in ap_done.gcs_links]
    if ap_done is not None and ap_done.camera is not None:  # the pictures' count and geotags (autopilot.gcs.camera)
        row["camera"] = ap_done.camera
    return row


def run_processes(sc: Scenario, controller: str, run_dir: Path, *, speed: float = 0.0, zenoh_connect=None,
                  progress=None, sim_transport: str = "tcp", paced: bool = False, extra_gcs=(), during=None,
                  pin: bool = True, zenoh_port: int | None = None, watchdog_s: float | None = None,
                  watchdog_action: str = "stop"):
    """One run of `sc` with `controller` across the processes: (result row, truth array, control array).

    The telemetry arrays are also saved as run_dir/telemetry.npz (`save_telemetry`). `speed` > 0: real time at
    that factor, or with `paced` lockstep no faster than that. `extra_gcs`: more ground-station links of the
    autopilot (udp ports on 127.0.0.1, e.g. a second GCS or a fuzzer). `during()`, when given, is called once the
    flight has started; what it returns, if callable, is called when it ends. With `pin` the simulator and the
    autopilot run on two CPUs (`l1quad.sched`); real time (speed > 0, not paced) also gives them real-time
    priority where permitted. Telemetry: our Zenoh router listens on tcp/127.0.0.1:`zenoh_port` (default: a free
    port), where any subscriber gets every key; with `zenoh_connect` every session is a client of that router
    instead. The simulator's watchdog: `watchdog_s` (default 10 s, 60 s over an impaired GCS link) and
    `watchdog_action` (stop, hold, fall). Ctrl-C: the processes are stopped, their logs and the telemetry so far
    kept, and RunInterrupted raised."""
    run_dir.mkdir(parents=True, exist_ok=True)
    cfg_path = run_dir / "scenario.json"
    write_json(cfg_path, sc.process_config(controller))
    ep = telemetry.endpoint(zenoh_port or free_port())
    listen = [] if zenoh_connect else [ep]
    connect = list(zenoh_connect or [])
    gcs = MavClient(local=("127.0.0.1", 0))  # the autopilot streams to us as to QGroundControl
    sim_cmd, ap_cmd = _commands(sc, controller, run_dir, cfg_path, connect or [ep], gcs.local_address[1],
                                speed=speed, sim_transport=sim_transport, paced=paced, extra_gcs=extra_gcs,
                                pin=pin, watchdog_s=watchdog_s, watchdog_action=watchdog_action)
    stop_during = None
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    try:
        session = _open_session(listen, connect)
    except RunError:
        gcs.close()
        raise
    with session:
        sink = TelemetrySink(session)
        logs = {name: open(run_dir / f"{name}.log", "w") for name in ("sim", "autopilot")}
        procs = []
        wall0 = time.perf_counter()
        try:
            sim_p = spawn(sim_cmd, stdout=logs["sim"], stderr=subprocess.STDOUT, env=env)
            procs.append(sim_p)
            ap_p = spawn(ap_cmd, stdout=logs["autopilot"], stderr=subprocess.STDOUT, env=env)
            procs.append(ap_p)
            try:
                _wait_vehicle(gcs, ap_p, sim_p, 180.0)  # a fresh clone compiles the numba kernels first
                deliver(gcs, sc)
                if during is not None:
                    stop_during = during()
            except (MavError, RuntimeError) as exc:
                raise RunError(f"could not deliver the scenario over MAVLink: {exc}\n"
                               f"simulator log:\n{_tail(run_dir / 'sim.log')}\n"
                               f"autopilot log:\n{_tail(run_dir / 'autopilot.log')}") from None
            ap_died = _watch(sim_p, ap_p, sink, sc.sim.steps, progress)
            if callable(stop_during):
                stop_during()
                stop_during = None
            stop_processes(procs)
            wall = time.perf_counter() - wall0
            done = _check_ends(run_dir, sink, sim_p, ap_p, ap_died)
            _wait_telemetry(sink, done)
        except KeyboardInterrupt:
            stop_processes(procs)  # they unwind on SIGTERM and flush their logs (l1quad.procs)
            for f in logs.values():
                f.flush()
            n, t, _ = _save_partial(run_dir, sink)
            raise RunInterrupted(run_dir, n, t) from None
        finally:
            if callable(stop_during):
                stop_during()
            stop_processes(procs)
            gcs.close()
            for f in logs.values():
                f.close()
        truth, control = sink.arrays()
        sink.close()
    save_telemetry(run_dir / "telemetry.npz", truth, control, complete=True)
    return _result_row(sc, controller, truth, control, done, sink.event("autopilot", "done"), wall), truth, control


def score_run(sc: Scenario, controller: str, truth, control, sim_status: str = "done") -> dict:
    """The result row of one run from its telemetry arrays."""
    obstacles = [(o.center_m, o.radius_m) for o in sc.obstacles]
    fault_t = sc.sim.damage.time_s if sc.sim.damage.enabled else None
    goal = reference_end(sc)
    metrics = scoring.score(truth, control, sc.sim.ts_s, sc.scoring, obstacles=obstacles, fault_time_s=fault_t,
                            goal_m=goal, sim_status=sim_status)
    row = {"scenario": sc.name, "controller": controller, "seed": sc.seed,
           "sim_time_s": metrics["samples"] * sc.sim.ts_s}
    row.update(metrics)
    return row


def _num(key: str, fmt: str):
    return lambda r: format(r[key], fmt) if r.get(key) is not None else "-"


def _diverged(r) -> str:
    if not r.get("diverged"):
        return "no"
    return f"at {r['diverged_at_s']:.1f} s" if r.get("diverged_at_s") is not None else "yes"


# (header, width, cell, shown when): the table's columns, each with its unit
_COLUMNS = (
    ("scenario", -10, lambda r: r["scenario"], lambda rows: True),
    ("controller", -10, lambda r: r["controller"], lambda rows: True),
    ("seed", 4, lambda r: str(r["seed"]), lambda rows: True),
    ("ISE (m^2 s)", 11, _num("ise", ".2f"), lambda rows: True),
    ("IAE (m s)", 9, _num("iae", ".2f"), lambda rows: True),
    ("max err t>={T} s (m)", 16, _num("max_error_after_transient_m", ".3f"), lambda rows: True),
    ("max err after fault (m)", 23, _num("max_error_after_fault_m", ".2f"),
     lambda rows: any(r.get("max_error_after_fault_m") is not None for r in rows)),
    ("clearance (m)", 13, _num("min_obstacle_distance_m", ".2f"),
     lambda rows: any(r.get("min_obstacle_distance_m") is not None for r in rows)),
    ("collided", 8, lambda r: "yes" if r.get("collided") else "no",
     lambda rows: any(r.get("min_obstacle_distance_m") is not None for r in rows)),
    ("diverged", 10, _diverged, lambda rows: True),
    ("RTF", 6, lambda r: f"{r['real_time_factor']:.1f}x" if r.get("real_time_factor") else "-", lambda rows: True),
)


def print_table(rows: list[dict], file=None) -> None:
    """A plain text table of the main metrics, every column with its unit (docs/results.md defines them):
    clearance (the closest approach to an obstacle centre) and collision with obstacles, the largest error after
    the fault with a damage; RTF = simulated time / wall time of the step loop."""
    file = file if file is not None else sys.stdout
    transient = next((r["transient_s"] for r in rows if r.get("transient_s") is not None), 10.0)
    cols = [(h.replace("{T}", f"{transient:g}"), w, cell) for h, w, cell, shown in _COLUMNS if shown(rows)]
    cols = [(h, max(abs(w), len(h)) * (1 if w > 0 else -1), cell) for h, w, cell in cols]

    def line(cells):
        return " ".join(f"{c:<{-w}}" if w < 0 else f"{c:>{w}}" for c, (_, w, _) in zip(cells, cols))

    head = line([h for h, _, _ in cols])
    print(head, file=file)
    print("-" * len(head), file=file)
    for r in rows:
        print(line([cell(r) for _, _, cell in cols]), file=file)


def write_results(out_dir: Path, rows: list[dict], extra: dict | None = None) -> Path:
    """results.json in out_dir, written atomically."""
    out_dir.mkdir(parents=True, exist_ok=True)
    doc = {"schema": "l1quad.results.v1", "runs": rows}
    doc.update(extra or {})
    path = out_dir / "results.json"
    write_json(path, json.loads(json.dumps(doc, default=float)))
    return path
