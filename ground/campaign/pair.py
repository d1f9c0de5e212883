"""Campaigns across the processes: one simulator and one autopilot process (`--serve`) fly run after run, reset
over the link between runs (docs/sitl-protocol.md, "Run after run"), so that a campaign costs its flights, not its
process starts. They stay separate processes speaking MAVLink and Zenoh; each run is delivered, armed and started
over MAVLink as a fresh run is, and its row is `ground.run.run_processes`'s for the same run, to the bit."""
from __future__ import annotations

import json
import os
import shutil
import subprocess
import tempfile
import time
from pathlib import Path

from l1quad import telemetry
from l1quad.procs import RESET_TOPIC, spawn
from l1quad.transport import LOCAL, free_port, private_socket_path, remove_socket_folder
from ground.station.mavclient import MavClient, MavError
from ground.missions import deliver
from ground.processes import (CONNECT_TIMEOUT_S, RunError, RunInterrupted, autopilot_died, check_ends,
    command_lines, describe_exit, log_tail, open_session, save_partial, stop_processes, terminate, timed_row,
    wait_telemetry, wait_vehicle)
from ground.run import score_run
from ground.scenario import Scenario, write_json
from ground.telemetry_sink import TelemetrySink, save_telemetry

REPLY_TIMEOUT_S = 60.0  # a reset rebuilds the run's objects (a new controller: its kernels from numba's cache)


class ResetFailed(RuntimeError):
    """A process did not take the new run (it died, or did not answer): the campaign starts fresh ones."""


class ResetRefused(RuntimeError):
    """A process refused a reset request; the message is its one-line reason."""


def query(session, node: str, doc: dict, vehicle: str = telemetry.DEFAULT_VEHICLE, timeout_s: float = REPLY_TIMEOUT_S):
    """Send `doc` (a run request, docs/sitl-protocol.md) to `node` ('sim' or 'autopilot') over Zenoh without
    waiting: the handler of its replies, for `answer`."""
    return session.get(telemetry.key(vehicle, f"{node}/{RESET_TOPIC}"), payload=json.dumps(doc), timeout=timeout_s)


def ask(session, node: str, doc: dict, vehicle: str = telemetry.DEFAULT_VEHICLE,
        timeout_s: float = REPLY_TIMEOUT_S) -> dict:
    """Send `doc` to `node` and return its answer (`query`, `answer`)."""
    return answer(query(session, node, doc, vehicle, timeout_s), node, timeout_s)


def answer(replies, node: str, timeout_s: float = REPLY_TIMEOUT_S) -> dict:
    """The answer among a query's `replies`; ResetRefused with the process's reason, ResetFailed when nobody
    answered within timeout_s."""
    for reply in replies:
        if reply.ok is not None:
            return json.loads(reply.ok.payload.to_bytes())
        try:
            why = json.loads(reply.err.payload.to_bytes()).get("error", "refused")
        except (ValueError, AttributeError):
            why = "refused"
        raise ResetRefused(f"the {node} refused the run: {why}")
    raise ResetFailed(f"the {node} did not answer the reset request within {timeout_s:g} s")


def pair_key(sc: Scenario) -> tuple:
    """What a pair of processes cannot reset (their command lines, the vehicle): runs with the same key share
    one pair, others start new processes."""
    return (str(sc.path), sc.name, sc.sim.model, json.dumps(sc.process_config()["vehicle"], sort_keys=True),
            sc.faults.gcs_link.active)


class ProcessPair:
    """A simulator and an autopilot process started for the run of `sc` with `controller` in `run_dir` and kept
    for the runs after it (`fly`). Their output goes to a hidden folder beside the runs' while they live, and each
    run's part of it to the run's own sim.log and autopilot.log (as a fresh pair's).
    `options`: `ground.run.run_processes`'s keyword arguments of the processes (speed, zenoh_connect,
    sim_transport, paced, extra_gcs, pin, zenoh_port, watchdog_s, watchdog_action)."""

    def __init__(self, sc: Scenario, controller: str, run_dir: Path, options: dict):
        self.key = pair_key(sc)
        self.options = options
        self.runs = 0
        self.closed = False
        self._prepared = None  # (request, replies) of the autopilot's reset sent ahead (`prepare`)
        run_dir.mkdir(parents=True, exist_ok=True)
        cfg_path = run_dir / "scenario.json"
        write_json(cfg_path, sc.process_config(controller))
        ep = telemetry.endpoint(options.get("zenoh_port") or free_port())
        connect = list(options.get("zenoh_connect") or [])
        self.session = None
        self.gcs = MavClient(local=("127.0.0.1", 0))
        o = dict(speed=0.0, sim_transport=LOCAL, paced=False, extra_gcs=(), pin=True, watchdog_s=None,
                 watchdog_action="stop")
        o.update({k: v for k, v in options.items() if k in o and v is not None})
        self.sim_socket = private_socket_path() if o["sim_transport"] == "unix" else None
        sim_cmd, ap_cmd = command_lines(sc, controller, run_dir, cfg_path, connect or [ep], self.gcs.local_address[1],
                                        sim_socket=self.sim_socket, **o)
        self.live_dir = Path(tempfile.mkdtemp(prefix=".l1quad-pair-", dir=run_dir.parent))
        self.log_paths = {name: self.live_dir / f"{name}.log" for name in ("sim", "autopilot")}
        self._logs = {name: open(p, "w") for name, p in self.log_paths.items()}
        self._marks = {name: 0 for name in self.log_paths}  # where the current run's part of each log starts
        self._run_dir = run_dir
        env = dict(os.environ, PYTHONUNBUFFERED="1")
        self.wall0 = time.perf_counter()
        self.procs = []
        try:
            for cmd, name in ((sim_cmd, "sim"), (ap_cmd, "autopilot")):
                self.procs.append(spawn(cmd + ["--serve"], stdout=self._logs[name], stderr=subprocess.STDOUT,
                                        env=env))
            # our session opens while the processes start (half a second each, on the two cores): they connect
            # to it once their imports are done, retrying until it listens (l1quad.telemetry.session_config)
            self.session = open_session([] if connect else [ep], connect)
        except BaseException:
            self.close()
            raise
        self.sim_p, self.ap_p = self.procs

    @property
    def pids(self) -> tuple:
        """(simulator pid, autopilot pid)."""
        return self.sim_p.pid, self.ap_p.pid

    def alive(self) -> bool:
        """Both processes still running."""
        return self.sim_p.poll() is None and self.ap_p.poll() is None

    def logs_tail(self) -> str:
        """The last lines of both processes' logs, for an error message."""
        return (f"simulator log:\n{log_tail(self.log_paths['sim'])}\n"
                f"autopilot log:\n{log_tail(self.log_paths['autopilot'])}")

    def reset(self, sc: Scenario, controller: str, run_dir: Path) -> None:
        """Ask both processes for the next run (the autopilot first: it must hold the simulator's first bundle at
        its start gate; its request may be on its way already, `prepare`), with a fresh ground-station client on
        the same port; ResetFailed / ResetRefused."""
        doc = {"config": sc.process_config(controller), "run_dir": str(run_dir)}
        prepared, self._prepared = self._prepared, None
        if prepared is None or prepared[0] != doc:
            prepared = self._send_reset(doc)
        for node in ("autopilot", "sim"):
            if not self.alive():
                raise ResetFailed(f"a process of the pair exited ({self.describe()})")
            try:
                if node == "autopilot":
                    answer(prepared[1], node)
                else:
                    ask(self.session, node, doc)
            except ResetRefused as exc:
                raise RunError(str(exc)) from None

    def prepare(self, sc: Scenario, controller: str, run_dir: Path) -> None:
        """The next run's reset sent to the autopilot now, without waiting for its answer (`reset` takes it): it
        builds that run while the ground saves and scores the last one."""
        if not self.alive():
            return
        try:
            self._prepared = self._send_reset({"config": sc.process_config(controller), "run_dir": str(run_dir)})
        except OSError:  # the run that just ended stands; the next one's reset (`reset`) sends it again and says why
            self._prepared = None

    def _send_reset(self, doc: dict) -> tuple:
        """(doc, the replies' handler) of the autopilot's reset request, sent with a fresh ground-station client
        (nothing of the last run's exchanges, acks or transfers, waits in the new client's inbox)."""
        port = self.gcs.local_address[1]
        self.gcs.close()
        self.gcs = MavClient(local=("127.0.0.1", port))
        return doc, query(self.session, "autopilot", doc)

    def describe(self) -> str:
        """The processes' state, e.g. 'simulator running, autopilot exit 4'."""
        return ", ".join(f"{name} {'running' if p.poll() is None else describe_exit(p.returncode)}"
                         for name, p in (("simulator", self.sim_p), ("autopilot", self.ap_p)))

    def fly(self, sc: Scenario, controller: str, run_dir: Path, progress=None, during=None, next_run=None):
        """One run (the pair's first, or after a reset): (result row, truth array, control array), as
        `ground.run.run_processes` returns them; telemetry.npz and scenario.json in run_dir. `next_run`: (scenario,
        controller, run folder) of the run this pair flies next, whose reset goes out as this run ends
        (`prepare`)."""
        run_dir.mkdir(parents=True, exist_ok=True)
        write_json(run_dir / "scenario.json", sc.process_config(controller))
        self._run_dir = run_dir
        sink = TelemetrySink(self.session)
        stop_during = None
        try:
            if self.runs:
                self.reset(sc, controller, run_dir)
                self.wall0 = time.perf_counter()
            self.runs += 1
            try:
                wait_vehicle(self.gcs, self.ap_p, self.sim_p, CONNECT_TIMEOUT_S)
                deliver(self.gcs, sc)
                stop_during = during() if during is not None else None
            except (MavError, RuntimeError) as exc:
                raise RunError(f"could not deliver the scenario over MAVLink: {exc}\n{self.logs_tail()}") from None
            self._watch(sink, sc.sim.steps, progress)
            done, ap_done = self._ends(run_dir, sink)
            wall = time.perf_counter() - self.wall0
            wait_telemetry(sink, done)
            truth, control = sink.arrays()
            if next_run is not None:
                self.prepare(*next_run)
        except KeyboardInterrupt:
            self.close()
            n, t, _ = save_partial(run_dir, sink)
            raise RunInterrupted(run_dir, n, t) from None
        finally:
            if callable(stop_during):
                stop_during()
            sink.close()
            self._slice()
        save_telemetry(run_dir / "telemetry.npz", truth, control, complete=True)
        row = score_run(sc, controller, truth, control, sim_status=done.status)
        return timed_row(row, done, ap_done, wall, self.gcs), truth, control

    def _watch(self, sink, steps: int, progress) -> None:
        """Until the simulator's run ends (its done event) or a process exits, reporting progress."""
        last = 0.0
        # woken by the done event as it arrives; the timeout is how late a process's exit is noticed
        while self.alive() and sink.wait_event("sim", "done", 0.05) is None:
            if progress is not None and time.monotonic() - last > 0.5:
                last = time.monotonic()
                progress(len(sink.truth), steps)

    def _ends(self, run_dir: Path, sink):
        """(the simulator's done event, the autopilot's) once the run ended well: the autopilot is asked to end
        its run (its done event, its flight log); RunError otherwise (the telemetry so far saved)."""
        done = sink.event("sim", "done")
        if done is None or not self.alive():  # a process exited: the reasons of a fresh run's failure
            ap_died = autopilot_died(self.sim_p, self.ap_p)
            stop_processes(self.procs)
            check_ends(run_dir, sink, self.sim_p, self.ap_p, ap_died, self.log_paths)
            raise RunError(f"the processes exited after the run ({self.describe()}):\n{self.logs_tail()}")
        try:
            ask(self.session, "autopilot", {"end": True})
        except (ResetFailed, ResetRefused) as exc:
            _, t, kept = save_partial(run_dir, sink)
            raise RunError(f"the autopilot did not end its run ({exc}; {self.describe()}); the run is void{kept}\n"
                           f"{self.logs_tail()}") from None
        # published before the answer; Zenoh may deliver the answer first
        return done, sink.wait_event("autopilot", "done", 10.0)

    def _slice(self) -> None:
        """The current run's part of the processes' output into its folder (sim.log, autopilot.log)."""
        for name, path in self.log_paths.items():
            f = self._logs[name]
            if not f.closed:
                f.flush()
            try:
                with open(path, "rb") as src, open(self._run_dir / f"{name}.log", "ab") as dst:
                    src.seek(self._marks[name])
                    shutil.copyfileobj(src, dst)
                    self._marks[name] = src.tell()
            except OSError:
                pass  # a log we cannot copy must not hide the run's own outcome

    def stop(self) -> None:
        """Ask both processes to stop (SIGTERM) without waiting: they unwind while the ground goes on (its
        results, its summary); `close` then waits for them."""
        terminate(getattr(self, "procs", []))

    def close(self) -> None:
        """Stop both processes (SIGTERM, SIGKILL after 5 s) and close the links and the session (once)."""
        if self.closed:
            return
        self.closed = True
        stop_processes(getattr(self, "procs", []))
        for f in self._logs.values():
            f.close()
        self._slice()  # what the processes said as they stopped belongs to the last run
        shutil.rmtree(self.live_dir, ignore_errors=True)
        remove_socket_folder(getattr(self, "sim_socket", None))
        self.gcs.close()
        if self.session is not None:
            self.session.close()


class Campaign:
    """Runs across the processes, one after another, over as few process pairs as they allow: the runs that share
    a `pair_key` reuse one pair (reset between runs); a run that fails closes its pair (the next run starts fresh
    processes: a failure never poisons the next run) and a pair that cannot take a new run (a process died) is
    replaced by a fresh one for that run. `options`: `ground.run.run_processes`'s keyword arguments (the
    processes' options). A context manager; `close()` stops the processes."""

    def __init__(self, **options):
        self.options = options
        self.pair: ProcessPair | None = None
        self.pairs_started = 0

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    def run(self, sc: Scenario, controller: str, run_dir: Path, progress=None, during=None, next_run=None):
        """One run: (result row, truth, control), as `ground.run.run_processes`. `next_run`: (scenario, controller,
        run folder) of the campaign's next run, if any: when it can share the pair, its reset goes out as this run
        ends (`ProcessPair.prepare`)."""
        if self.pair is not None and (self.pair.key != pair_key(sc) or not self.pair.alive()):
            self.close()
        ahead = next_run if next_run is not None and pair_key(next_run[0]) == pair_key(sc) else None
        for attempt in range(2):
            if self.pair is None:
                self.pair = ProcessPair(sc, controller, run_dir, self.options)
                self.pairs_started += 1
            try:
                return self.pair.fly(sc, controller, run_dir, progress, during, ahead)
            except ResetFailed as exc:
                self.close()
                if attempt:
                    raise RunError(f"fresh processes could not take the run: {exc}") from None
            except BaseException:
                self.close()
                raise

    def stop(self) -> None:
        """The campaign's last run is over: the current pair asked to stop, without waiting (`close` waits)."""
        if self.pair is not None:
            self.pair.stop()

    def close(self) -> None:
        """Stop the current pair, if any."""
        if self.pair is not None:
            pair, self.pair = self.pair, None
            pair.close()
