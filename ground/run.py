"""`l1quad run`: fly a scenario across the real processes (simulator and autopilot as OS processes, MAVLink
between them, Zenoh telemetry to us), score every run, print a table and write results.json.
"""
from __future__ import annotations

import os
import subprocess
import sys
import time
from pathlib import Path

from l1quad import telemetry
from l1quad.procs import spawn
from l1quad.transport import LOCAL, private_socket_path, remove_socket_folder
from l1quad.transport import free_port  # noqa: F401  (imported from here by tests and tools)
from ground import scoring
from ground.station.mavclient import MavClient, MavError
from ground.missions import deliver, reference_end
from ground.processes import (CONNECT_TIMEOUT_S, RunError, RunInterrupted, autopilot_died, check_ends,
    command_lines, log_tail, open_session, save_partial, stop_processes, timed_row, wait_telemetry, wait_vehicle)
from ground.processes import describe_exit  # noqa: F401  (its home is ground.processes; `l1quad sitl` imports it here)
from ground.scenario import Scenario, write_json
from ground.telemetry_sink import TelemetrySink, save_telemetry


def _watch(sim_p, ap_p, sink, steps: int, progress) -> bool:
    """Wait for both processes to end, reporting progress; True when the autopilot died mid-flight
    (`ground.processes.autopilot_died`)."""
    last = 0.0
    while sim_p.poll() is None or ap_p.poll() is None:
        time.sleep(0.01)  # also how late the end of the run is noticed
        if autopilot_died(sim_p, ap_p):
            break  # the caller stops the simulator, if it still runs
        if progress is not None and time.monotonic() - last > 0.5:
            last = time.monotonic()
            progress(len(sink.truth), steps)
    return autopilot_died(sim_p, ap_p)


def run_processes(sc: Scenario, controller: str, run_dir: Path, *, speed: float = 0.0, zenoh_connect=None,
                  progress=None, sim_transport: str = LOCAL, paced: bool = False, extra_gcs=(), during=None,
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
    sim_socket = private_socket_path() if sim_transport == "unix" else None
    sim_cmd, ap_cmd = command_lines(sc, controller, run_dir, cfg_path, connect or [ep], gcs.local_address[1],
                                    speed=speed, sim_transport=sim_transport, paced=paced, extra_gcs=extra_gcs,
                                    pin=pin, watchdog_s=watchdog_s, watchdog_action=watchdog_action,
                                    sim_socket=sim_socket)
    stop_during = None
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    try:
        session = open_session(listen, connect)
    except RunError:
        gcs.close()
        remove_socket_folder(sim_socket)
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
            stop_during = _start(gcs, sc, sim_p, ap_p, run_dir, during)
            ap_died = _watch(sim_p, ap_p, sink, sc.sim.steps, progress)
            if callable(stop_during):
                stop_during()
                stop_during = None
            stop_processes(procs)
            wall = time.perf_counter() - wall0
            done = check_ends(run_dir, sink, sim_p, ap_p, ap_died)
            wait_telemetry(sink, done)
        except KeyboardInterrupt:
            stop_processes(procs)  # they unwind on SIGTERM and flush their logs (l1quad.procs)
            for f in logs.values():
                f.flush()
            n, t, _ = save_partial(run_dir, sink)
            raise RunInterrupted(run_dir, n, t) from None
        finally:
            if callable(stop_during):
                stop_during()
            stop_processes(procs)
            gcs.close()
            for f in logs.values():
                f.close()
            remove_socket_folder(sim_socket)
        truth, control = sink.arrays()
        sink.close()
    save_telemetry(run_dir / "telemetry.npz", truth, control, complete=True)
    return timed_row(score_run(sc, controller, truth, control, sim_status=done.status), done,
                     sink.event("autopilot", "done"), wall, gcs), truth, control


def _start(gcs, sc: Scenario, sim_p, ap_p, run_dir: Path, during):
    """The vehicle heard, the scenario delivered, `during()` called (what it returned); RunError with both logs'
    tails when it cannot be delivered."""
    try:
        wait_vehicle(gcs, ap_p, sim_p, CONNECT_TIMEOUT_S)
        deliver(gcs, sc)
        return during() if during is not None else None
    except (MavError, RuntimeError) as exc:
        raise RunError(f"could not deliver the scenario over MAVLink: {exc}\n"
                       f"simulator log:\n{log_tail(run_dir / 'sim.log')}\n"
                       f"autopilot log:\n{log_tail(run_dir / 'autopilot.log')}") from None


def score_run(sc: Scenario, controller: str, truth, control, sim_status: str = "done") -> dict:
    """The result row of one run from its telemetry arrays."""
    return _row(sc, controller, scoring.score(truth, control, sc.sim.ts_s, sc.scoring, sim_status=sim_status,
                                              **scenario_places(sc)))


def score_run_steps(sc: Scenario, controller: str, steps: dict, sim_status: str = "done",
                    places: dict | None = None) -> dict:
    """`score_run` of a run whose every step has its control sample, from the steps' columns (`steps`: the
    arguments of `ground.scoring.score_steps` from time_us to saturated): the same row, without the arrays.
    `places`: `scenario_places(sc)`, when the caller has it (a batch's seeds share it)."""
    return _row(sc, controller, scoring.score_steps(ts_s=sc.sim.ts_s, cfg=sc.scoring, sim_status=sim_status,
                                                    **steps, **(places or scenario_places(sc))))


def scenario_places(sc: Scenario) -> dict:
    """The scenario's obstacles, fault time and goal, as `ground.scoring.score` takes them (the seed changes
    none of them)."""
    return {"obstacles": [(o.center_m, o.radius_m) for o in sc.obstacles],
            "fault_time_s": sc.sim.damage.time_s if sc.sim.damage.enabled else None, "goal_m": reference_end(sc)}


def _row(sc: Scenario, controller: str, metrics: dict) -> dict:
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
    """results.json in out_dir, written atomically (`ground.scenario.write_json`: numpy scalars as floats), a run's
    row a line."""
    out_dir.mkdir(parents=True, exist_ok=True)
    doc = {"schema": "l1quad.results.v1", "runs": rows}
    doc.update(extra or {})
    path = out_dir / "results.json"
    write_json(path, doc, one_per_line=("runs",))
    return path
