"""What a run across the processes needs, whether its simulator and autopilot are started for it
(`ground.run.run_processes`) or reused run after run (`ground.campaign.pair`): their command lines, the ground's Zenoh
session, waiting for the vehicle, the checks of a run's end, its telemetry and its timed row, and stopping the
processes. Errors are `RunError` (what to do, in words) and `RunInterrupted` (Ctrl-C)."""
from __future__ import annotations

import dataclasses
import signal
import subprocess
import sys
import time
from pathlib import Path

from l1quad import sched, telemetry
from l1quad.procs import LINK_FAILED
from l1quad.transport import free_port
from ground.station.mavclient import MavError
from ground.scenario import Scenario
from ground.telemetry_sink import save_telemetry

# how long the first vehicle may take to be heard: on a fresh clone both processes compile numba's kernels before
# they talk (the simulator before it listens, so the autopilot waits as long for it)
CONNECT_TIMEOUT_S = 180.0


class RunError(RuntimeError):
    """A run could not complete; the message says why and what to do."""


def log_tail(path: Path, n: int = 8) -> str:
    """The last `n` lines of a process's log (empty when it cannot be read), for an error message."""
    try:
        lines = path.read_text(errors="replace").strip().splitlines()
    except OSError:
        return ""
    return "\n".join(lines[-n:])


def wait_vehicle(gcs, ap_p, sim_p, timeout_s: float) -> None:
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


def autopilot_died(sim_p, ap_p) -> bool:
    """The autopilot ended badly while the simulator flew on, or the simulator ended of it (its link failed when the
    autopilot went: both may have exited by the time anyone looks)."""
    return ap_p.poll() not in (None, 0) and sim_p.poll() in (None, LINK_FAILED)


def terminate(procs) -> None:
    """SIGTERM to each child still running (they unwind and flush their logs, `l1quad.procs`), without waiting."""
    for p in procs:
        if p.poll() is None:
            p.send_signal(signal.SIGTERM)


def stop_processes(procs) -> None:
    """`terminate`, then SIGKILL to those still running after 5 s."""
    terminate(procs)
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


def save_partial(run_dir: Path, sink):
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


def open_session(listen, connect):
    """The ground's Zenoh session: a router on our loopback endpoint, or a client of the user's router."""
    try:
        return telemetry.open_session(listen, connect, connect_timeout_s=5.0)
    except telemetry.SessionError as exc:
        hint = " (--zenoh-connect)" if connect else " (--zenoh-port)"
        raise RunError(f"{exc}{hint}") from None


def command_lines(sc: Scenario, controller: str, run_dir: Path, cfg_path: Path, child_connect: list, gcs_port: int,
                  *, speed: float, sim_transport: str, paced: bool, extra_gcs, pin: bool, watchdog_s: float | None,
                  watchdog_action: str, sim_socket: Path | None = None) -> tuple[list, list]:
    """The simulator's and the autopilot's command lines of a run (`ground.run.run_processes`'s arguments; the
    ground listens for the autopilot's GCS stream on `gcs_port`). `sim_transport` "unix" links them at the socket
    `sim_socket` (`l1quad.transport.private_socket_path`), tcp and udp on a free loopback port."""
    if sim_transport == "unix":
        link, sim_spec = ["--transport", "unix", "--socket", str(sim_socket)], f"unix:{sim_socket}"
    else:
        sim_port = free_port()
        link = ["--port", str(sim_port), "--transport", sim_transport]
        sim_spec = f"{sim_transport}:127.0.0.1:{sim_port}"
    py = sys.executable
    zargs = sum((["--zenoh-connect", e] for e in child_connect), []) + ["--zenoh-wait", "15"]
    if watchdog_s is None:
        # the first sensor message waits at the start gate while we deliver the scenario: over an impaired GCS
        # link the MAVLink protocols' retries take longer
        watchdog_s = 60 if sc.faults.gcs_link.active else 10
    sim_cmd = [py, "-m", "sitl", "--config", str(cfg_path)] + link + [
               "--watchdog", f"{watchdog_s:g}", "--watchdog-action", watchdog_action,
               "--tlog", str(run_dir / "sim.tlog")] + zargs
    if speed > 0:
        sim_cmd += ["--speed", str(speed)] + (["--lockstep"] if paced else [])
    realtime = speed > 0 and not paced
    pair = sched.cpu_pair() if pin else ()  # the simulator and the autopilot on two CPUs (l1quad.sched)
    sim_cmd += sched.child_args(0, realtime, pair)
    ap_cmd = [py, "-m", "autopilot", "--config", str(cfg_path), "--controller", controller, "--start-gate",
              "--gcs", f"udp:127.0.0.1:{gcs_port}",
              "--sim", sim_spec, "--log-dir", str(run_dir),
              "--connect-timeout", f"{CONNECT_TIMEOUT_S:g}"] + zargs + \
        sched.child_args(1, realtime, pair)  # the autopilot's ULog beside sim.tlog
    for port in extra_gcs:
        ap_cmd += ["--gcs", f"udp:127.0.0.1:{port}"]
    return sim_cmd, ap_cmd


def check_ends(run_dir: Path, sink, sim_p, ap_p, ap_died: bool, logs: dict | None = None):
    """The simulator's done event (an l1quad.telemetry.SimDone) once both processes ended well, else RunError
    (the telemetry so far saved). `logs`: the processes' log files (default run_dir/sim.log, autopilot.log)."""
    logs = logs or {name: run_dir / f"{name}.log" for name in ("sim", "autopilot")}
    done = sink.event("sim", "done")
    if ap_died:
        _, t, kept = save_partial(run_dir, sink)
        raise RunError(f"the autopilot died mid-flight ({describe_exit(ap_p.returncode)}) at vehicle time "
                       f"{t:.2f} s; the run is void{kept}\n"
                       f"autopilot log:\n{log_tail(logs['autopilot'])}")
    if sim_p.returncode not in (0, 3) or done is None:
        kept = save_partial(run_dir, sink)[2]
        raise RunError(f"the simulator failed ({describe_exit(sim_p.returncode)}){kept}:\n"
                       f"{log_tail(logs['sim'])}\n"
                       f"autopilot log:\n{log_tail(logs['autopilot'])}")
    if ap_p.returncode not in (0, None):
        raise RunError(f"the autopilot failed ({describe_exit(ap_p.returncode)}):\n"
                       f"{log_tail(logs['autopilot'])}")
    return done


def wait_telemetry(sink, done) -> None:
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


def timed_row(row: dict, done, ap_done, wall: float, gcs=None) -> dict:
    """A run's scored row (`ground.run.score_run`) with the run's timing, link counters and pictures: `done` and
    `ap_done` the simulator's and the autopilot's done events, `wall` the run's wall time (s); with `gcs`, the
    run's ground-station client (`ground.station.mavclient.MavClient`), its counters as `ground_client`."""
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
    if gcs is not None:  # what the ground's own client could not decode, and its own bugs, counted apart
        row["ground_client"] = {"bad_packets": gcs.bad_packets, "internal_errors": gcs.internal_errors}
        if gcs.internal_errors:
            row["ground_client"]["last_internal_error"] = gcs.ep.last_internal_error
    return row


def client_error_lines(rows) -> list[str]:
    """One line for each run whose ground-station client raised handling a decoded frame (`timed_row`'s
    `ground_client`): a bug of ours, never bad input, said beside the run's result, which stands."""
    lines = []
    for r in rows:
        c = r.get("ground_client") or {}
        if c.get("internal_errors"):
            lines.append(f"l1quad: {r['scenario']} {r['controller']} seed {r['seed']}: {c['internal_errors']} "
                         f"internal error(s) in the ground's MAVLink client, a bug (please report it); the last: "
                         f"{c.get('last_internal_error', '')}")
    return lines
