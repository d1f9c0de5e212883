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

import numpy as np

from l1quad import sched, telemetry
from l1quad.transport import free_port
from . import scoring
from .mavclient import MavClient, MavError
from .missions import deliver, reference_end
from .scenario import Scenario, write_json
from .telemetry_sink import TelemetrySink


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


def _stop(procs) -> None:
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


def _save_partial(run_dir: Path, sink):
    """Save the telemetry that arrived before a failure (telemetry.npz with complete = False).

    Returns (vehicle time of the last sample in s, a sentence saying where the logs are)."""
    try:
        truth, control = sink.arrays()
    except Exception:  # noqa: BLE001 - a failing run must still report its own cause
        return 0.0, ""
    np.savez_compressed(run_dir / "telemetry.npz", truth=truth, control=control, complete=np.array(False))
    t = float(truth[-1, 0]) * 1e-6 if len(truth) else 0.0
    return t, (f"; the {len(truth)} samples up to t = {t:.2f} s are kept in {run_dir / 'telemetry.npz'}, "
               f"the MAVLink log in {run_dir / 'sim.tlog'}")


def run_processes(sc: Scenario, controller: str, run_dir: Path, *, speed: float = 0.0, zenoh_connect=None,
                  progress=None, sim_transport: str = "tcp", paced: bool = False, extra_gcs=(), during=None,
                  pin: bool = True):
    """One run of `sc` with `controller` across the processes: (result row, truth array, control array).

    The telemetry arrays are also saved as run_dir/telemetry.npz (keys truth, control; columns: the schemas).
    `speed` > 0: real time at that factor, or with `paced` lockstep no faster than that. `extra_gcs`: more
    ground-station links of the autopilot (udp ports on 127.0.0.1, e.g. a second GCS or a fuzzer). `during()`,
    when given, is called once the flight has started; what it returns, if callable, is called when it ends.
    With `pin` the simulator and the autopilot run on two CPUs (`l1quad.sched`); real time (speed > 0, not
    paced) also gives them real-time priority where permitted."""
    import zenoh

    run_dir.mkdir(parents=True, exist_ok=True)
    cfg_path = run_dir / "scenario.json"
    write_json(cfg_path, sc.process_config(controller))
    zport = free_port()
    ep = telemetry.endpoint(zport)
    listen = [] if zenoh_connect else [ep]
    connect = list(zenoh_connect or [])
    child_connect = connect or [ep]
    sim_port = free_port()
    py = sys.executable
    zargs = sum((["--zenoh-connect", e] for e in child_connect), []) + ["--zenoh-wait", "15"]
    # the first sensor message waits at the start gate while we deliver the scenario: over an impaired GCS link
    # the MAVLink protocols' retries take longer
    watchdog_s = 60 if sc.faults.gcs_link.active else 10
    sim_cmd = [py, "-m", "sitl", "--config", str(cfg_path), "--port", str(sim_port), "--transport", sim_transport,
               "--watchdog", str(watchdog_s), "--tlog", str(run_dir / "sim.tlog")] + zargs
    if speed > 0:
        sim_cmd += ["--speed", str(speed)] + (["--lockstep"] if paced else [])
    realtime = speed > 0 and not paced
    pair = sched.cpu_pair() if pin else ()  # the simulator and the autopilot on two CPUs (l1quad.sched)
    sim_cmd += sched.child_args(0, realtime, pair)
    gcs = MavClient(local=("127.0.0.1", 0))  # the autopilot streams to us as to QGroundControl
    ap_cmd = [py, "-m", "autopilot", "--config", str(cfg_path), "--controller", controller, "--start-gate",
              "--gcs", f"udp:127.0.0.1:{gcs.local_address[1]}",
              "--sim", f"{sim_transport}:127.0.0.1:{sim_port}"] + zargs + sched.child_args(1, realtime, pair)
    for port in extra_gcs:
        ap_cmd += ["--gcs", f"udp:127.0.0.1:{port}"]
    stop_during = None
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    with zenoh.open(telemetry.session_config(listen, connect)) as session:
        sink = TelemetrySink(session)
        logs = {name: open(run_dir / f"{name}.log", "w") for name in ("sim", "autopilot")}
        procs = []
        wall0 = time.perf_counter()
        try:
            sim_p = subprocess.Popen(sim_cmd, stdout=logs["sim"], stderr=subprocess.STDOUT, env=env)
            procs.append(sim_p)
            ap_p = subprocess.Popen(ap_cmd, stdout=logs["autopilot"], stderr=subprocess.STDOUT, env=env)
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
            steps = sc.sim.steps
            last = 0.0
            while sim_p.poll() is None or ap_p.poll() is None:
                time.sleep(0.01)  # also how late the end of the run is noticed
                if ap_p.poll() not in (None, 0) and sim_p.poll() is None:
                    break  # the autopilot died: stop the simulator below
                if progress is not None and time.monotonic() - last > 0.5:
                    last = time.monotonic()
                    progress(len(sink.truth), steps)
            ap_died = ap_p.poll() not in (None, 0) and sim_p.poll() is None
            if callable(stop_during):
                stop_during()
                stop_during = None
            _stop(procs)
            wall = time.perf_counter() - wall0
            done = sink.event("sim", "done")
            if ap_died:
                t, kept = _save_partial(run_dir, sink)
                raise RunError(f"the autopilot died mid-flight ({describe_exit(ap_p.returncode)}) at vehicle time "
                               f"{t:.2f} s; the run is void{kept}\n"
                               f"autopilot log:\n{_tail(run_dir / 'autopilot.log')}")
            if sim_p.returncode not in (0, 3) or done is None:  # (done: an l1quad.telemetry.SimDone)
                kept = _save_partial(run_dir, sink)[1]
                raise RunError(f"the simulator failed ({describe_exit(sim_p.returncode)}){kept}:\n"
                               f"{_tail(run_dir / 'sim.log')}\n"
                               f"autopilot log:\n{_tail(run_dir / 'autopilot.log')}")
            if ap_p.returncode not in (0, None):
                raise RunError(f"the autopilot failed ({describe_exit(ap_p.returncode)}):\n"
                               f"{_tail(run_dir / 'autopilot.log')}")
            n = done.samples
            # the control samples the autopilot published (its done event): fewer than the steps in real time or
            # when the sim link loses packets (one control step per bundle received)
            ap_done = sink.event("autopilot", "done")
            nc = ap_done.samples if ap_done is not None else \
                done.sim_link.up.sent if done.sim_link is not None else n
            if not sink.wait_samples(n, nc, 10.0):
                raise RunError(f"telemetry incomplete: {len(sink.truth)}/{n} truth and {len(sink.control)}/{nc} "
                               "control samples arrived over Zenoh")
        except KeyboardInterrupt:
            _stop(procs)
            raise
        finally:
            if callable(stop_during):
                stop_during()
            _stop(procs)
            gcs.close()
            for f in logs.values():
                f.close()
        truth, control = sink.arrays()
        sink.close()
    np.savez(run_dir / "telemetry.npz", truth=truth, control=control)  # float64 noise: deflate saves 16 % in 0.7 s
    row = score_run(sc, controller, truth, control, sim_status=done.status)
    loop_wall = done.wall_time_s or wall  # the simulator's step loop, without process start-up
    row.update(wall_time_s=wall, loop_wall_time_s=loop_wall,
               real_time_factor=row["sim_time_s"] / loop_wall if loop_wall > 0 else None,
               mode="processes", watchdog_events=done.watchdog_events, bad_packets=done.bad_packets)
    if done.sim_link is not None:
        row["sim_link"] = dataclasses.asdict(done.sim_link)
    ap_done = sink.event("autopilot", "done")
    if ap_done is not None and ap_done.gcs_links is not None:
        row["gcs_links"] = [dataclasses.asdict(g) for g in ap_done.gcs_links]
    if ap_done is not None and ap_done.camera is not None:  # the pictures' count and geotags (autopilot.camera)
        row["camera"] = ap_done.camera
    return row, truth, control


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


def print_table(rows: list[dict], file=None) -> None:
    """A plain text table of the main metrics."""
    file = file if file is not None else sys.stdout
    head = f"{'scenario':10s} {'controller':10s} {'seed':>4s} {'ISE':>9s} {'IAE':>8s} {'max err':>8s} " \
           f"{'diverged':>9s} {'RTF':>6s}"
    print(head, file=file)
    print("-" * len(head), file=file)
    for r in rows:
        ise = f"{r['ise']:9.2f}" if r.get("ise") is not None else f"{'-':>9s}"
        iae = f"{r['iae']:8.2f}" if r.get("iae") is not None else f"{'-':>8s}"
        mx = f"{r['max_error_m']:8.2f}" if r.get("max_error_m") is not None else f"{'-':>8s}"
        dv = f"{r['diverged_at_s']:.1f} s" if r.get("diverged") and r.get("diverged_at_s") is not None else (
            "yes" if r.get("diverged") else "no")
        rtf = f"{r['real_time_factor']:5.1f}x" if r.get("real_time_factor") else f"{'-':>6s}"
        print(f"{r['scenario']:10s} {r['controller']:10s} {r['seed']:4d} {ise} {iae} {mx} {dv:>9s} {rtf}",
              file=file)


def write_results(out_dir: Path, rows: list[dict], extra: dict | None = None) -> Path:
    """results.json in out_dir, written atomically."""
    out_dir.mkdir(parents=True, exist_ok=True)
    doc = {"schema": "l1quad.results.v1", "runs": rows}
    doc.update(extra or {})
    path = out_dir / "results.json"
    write_json(path, json.loads(json.dumps(doc, default=float)))
    return path
