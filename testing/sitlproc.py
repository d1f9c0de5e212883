"""`l1quad sitl` as a background process for tests and scripts (`SitlProcess`), and free loopback ports."""
from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import tempfile

from ground.sitl_cmd import Instance
from l1quad.transport import free_port


def free_udp_port() -> int:
    """A free UDP port on 127.0.0.1 (bound and released), e.g. for a ground station to listen on."""
    return free_port(socket.SOCK_DGRAM)


class SitlProcess:
    """`l1quad sitl` as a background process, for scripts and tests: the vehicle streams to each of `gcs_ports`
    (udp 127.0.0.1) and answers there; the simulator and Zenoh get free ports; `instance` sets its system id
    (instance + 1) and Zenoh key space (`Instance`).

    It runs in its own process group, so `stop()` ends the simulator and the autopilot with it even if the
    `l1quad sitl` parent has to be killed. Use as a context manager. `log` is a file (path) for its output.
    `params`: start-up parameters (`--param`); by default the preflight auto-disarm is off (COM_DISARM_PRFLT -1),
    because scripts run the vehicle many times faster than real time, where its 10 s of vehicle time pass
    between two ground-station commands (`PX4_DEFAULTS` keeps PX4's)."""

    SCRIPT_PARAMS = {"COM_DISARM_PRFLT": -1}
    PX4_DEFAULTS: dict = {}

    def __init__(self, gcs_ports, speed: float = 1.0, controller: str = "l1-nftstc", log=None, extra=(),
                 instance: int = 0, params: dict | None = None, log_dir=None):
        self.gcs_ports = list(gcs_ports)
        self.instance = Instance(instance)
        self.sim_port = self.zenoh_port = None  # chosen (free) at start
        self.speed = speed
        self.controller = controller
        self.log = log
        self.extra = list(extra)
        self.params = dict(self.SCRIPT_PARAMS if params is None else params)
        self.proc = None
        self._log_fh = None
        self.log_dir = log_dir  # the flight logs (`--log-dir`); None: a temporary folder, removed at stop()
        self._tmp_logs = None

    def command(self) -> list:
        """Its `l1quad sitl` command line: the instance's system id and key space, free simulator and Zenoh ports
        (`sim_port`, `zenoh_port`), the ground stations on `gcs_ports`."""
        self.sim_port, self.zenoh_port = free_port(), free_port()
        cmd = [sys.executable, "-m", "ground.cli", "sitl", "--speed", str(self.speed), "--controller",
               self.controller, "--instance", str(self.instance.n), "--sim-port", str(self.sim_port),
               "--zenoh-port", str(self.zenoh_port)]
        for p in self.gcs_ports:
            cmd += ["--gcs", f"udp:127.0.0.1:{p}"]
        for name, value in self.params.items():
            cmd += ["--param", f"{name}={value:g}"]
        if self.log_dir is None:
            self._tmp_logs = tempfile.TemporaryDirectory(prefix="l1quad-sitl-logs-")
            self.log_dir = self._tmp_logs.name
        return cmd + ["--log-dir", str(self.log_dir)] + self.extra

    def start(self) -> "SitlProcess":
        out = subprocess.DEVNULL
        if self.log is not None:
            self._log_fh = out = open(self.log, "w")
        self.proc = subprocess.Popen(self.command(), stdin=subprocess.DEVNULL, stdout=out, stderr=subprocess.STDOUT,
                                     env=dict(os.environ, PYTHONUNBUFFERED="1"), start_new_session=True)
        return self

    def running(self) -> bool:
        return self.proc is not None and self.proc.poll() is None

    def stop(self, timeout_s: float = 10.0) -> int | None:
        """SIGTERM (the parent stops its children), then SIGKILL to the whole group if needed; the exit code."""
        p = self.proc
        if p is None:
            return None
        if p.poll() is None:
            p.send_signal(signal.SIGTERM)
            try:
                p.wait(timeout_s)
            except subprocess.TimeoutExpired:
                pass
        if p.returncode != 0:  # killed, failed or hanging: end whatever of its group is left (ours alone)
            try:
                os.killpg(p.pid, signal.SIGKILL)
            except (ProcessLookupError, PermissionError):
                pass
            p.wait(5)
        if self._log_fh is not None:
            self._log_fh.close()
            self._log_fh = None
        if self._tmp_logs is not None:
            self._tmp_logs.cleanup()
            self._tmp_logs = self.log_dir = None
        return p.returncode

    def __enter__(self):
        return self.start()

    def __exit__(self, *exc):
        self.stop()
