"""The README runs as printed: every command line of its `sh` blocks, its MAVProxy line and its Zenoh snippet.

The commands are read from README.md (not copied here), and each runs with the few changes a test needs, listed in
`adapt`: short durations and fewer seeds, free loopback ports instead of the default ones (which a developer's own
vehicle may hold), an end to what otherwise runs until Ctrl-C. What takes minutes by design (`l1quad report`, the
benchmarks) is checked to parse as printed. A command that fails here fails for a user in the same way.
"""
from __future__ import annotations

import os
import re
import shlex
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from ground import cli
from ground.station.mavclient import MavClient
from ground.run import free_port
from testing.sitlproc import free_udp_port
from l1quad import telemetry

pytestmark = pytest.mark.integration

ROOT = Path(__file__).resolve().parents[1]
README = (ROOT / "README.md").read_text()
BIN = Path(sys.executable).parent


def sh_commands() -> list[str]:
    """Every command line in the README's ```sh blocks, comments stripped, in order."""
    out = []
    for block in re.findall(r"```sh\n(.*?)```", README, re.S):
        for line in block.splitlines():
            line = re.sub(r"\s+#.*$", "", line).strip()
            if line and not line.startswith("#"):
                out.append(line)
    return out


def python_snippet() -> str:
    blocks = re.findall(r"```python\n(.*?)```", README, re.S)
    assert len(blocks) == 1, "the README has one Python snippet (the Zenoh subscriber)"
    return blocks[0]


def mavproxy_line() -> str:
    (line,) = re.findall(r"`(mavproxy\.py [^`]*)`", README)
    return line


COMMANDS = sh_commands()


def _kind(cmd: str) -> str:
    words = cmd.split()
    if words[0] == "make":
        return "make"
    if words[0].endswith("l1quad-ground"):
        return "ground"
    if words[0].endswith("/python"):
        return "benchmark"
    if words[0].endswith("/l1quad"):
        return words[1]
    return words[0]


def test_the_readme_has_the_commands_this_test_knows():
    """A new kind of command in the README needs a way to run it here."""
    kinds = {_kind(c) for c in COMMANDS}
    assert kinds <= {"make", "run", "sweep", "report", "calibrate", "sitl", "ground", "benchmark", "printf"}, kinds
    assert {"run", "sweep", "sitl", "ground"} <= kinds


def _argv(cmd: str) -> list[str]:
    """The words of one command, `.venv/bin/X` as this interpreter's X."""
    words = shlex.split(cmd)
    return [str(BIN / w.split("/")[-1]) if w.startswith(".venv/bin/") else w for w in words]


def _set_option(argv, flag, value, after=None):
    """argv with `flag value` (replaced when present, else inserted after the word `after` or appended)."""
    if flag in argv:
        argv[argv.index(flag) + 1] = value
    elif after is not None:
        i = argv.index(after) + 1
        argv[i:i] = [flag, value]
    else:
        argv += [flag, value]
    return argv


def _adapt_run(argv, kind):
    """l1quad run / sweep: a short flight, two to four seeds, figures only where the command is about them."""
    if "--duration" not in argv:
        argv += ["--duration", "1"]
    if "--seeds" in argv:
        argv[argv.index("--seeds") + 1] = "1-2" if kind == "run" else "1-4"
    if kind == "run" and ("--seeds" in argv or any("faults" in a for a in argv)) and "--plots" not in argv:
        argv.append("--plots")  # the fault and seeds lines draw the figures (opt-in: ~1 s per figure when loaded)
    return argv


def _check_finished(p, what):
    out = p.stdout + p.stderr
    assert p.returncode == 0, f"{what}: exit {p.returncode}\n{out[-3000:]}"
    assert "Traceback" not in out, f"{what}:\n{out[-3000:]}"
    return out


@pytest.mark.parametrize("cmd", [c for c in COMMANDS if _kind(c) == "run" and "--zenoh-port" not in c])
def test_run_commands(cmd, tmp_path):
    """Each `l1quad run` line (the one with --zenoh-port runs with the snippet, below)."""
    import json
    argv = _adapt_run(_argv(cmd), "run")
    p = subprocess.run(argv, cwd=tmp_path, capture_output=True, text=True, timeout=400)
    out = _check_finished(p, cmd)
    assert "ISE (m^2 s)" in p.stdout and "results:" in p.stdout
    (results,) = tmp_path.glob("out/*/results.json")
    doc = json.loads(results.read_text())
    assert doc["complete"] is True and doc["status"] == "done" and len(doc["runs"]) == doc["planned_runs"]
    for row in doc["runs"]:
        _check_run_files(results.parent, row)
    pngs = list(results.parent.glob("*.png"))
    if "--plots" not in argv:
        assert not pngs
    else:
        assert len(pngs) >= 8 and "figures:" in p.stdout
        assert p.stdout.index("figures:") > p.stdout.index("ISE (m^2 s)")  # after the table
        if "--seeds" in argv:
            assert (results.parent / f"{doc['runs'][0]['scenario']}_error_seeds.png").exists()
    assert out


def _check_run_files(out: Path, row: dict) -> None:
    """A row's parameters name the controller that flew, as the run's own scenario.json does; across the processes
    its sim.tlog is stamped with the vehicle clock (read by pymavlink, as MAVExplorer and mavlogdump.py read it)."""
    import json
    from pymavlink import mavutil
    assert row["parameters"]["autopilot"]["controller"] == row["controller"]
    if row["mode"] != "processes":
        return
    run_dir = out / f"{row['scenario']}-{row['controller']}-s{row['seed']}"
    assert row["parameters"]["autopilot"] == json.loads((run_dir / "scenario.json").read_text())["autopilot"]
    log = mavutil.mavlink_connection(str(run_dir / "sim.tlog"))
    first, n = None, 0
    while (m := log.recv_match(type="HIL_SENSOR")) is not None:
        first = first or (m._timestamp, m.time_usec)
        assert m._timestamp - first[0] == pytest.approx((m.time_usec - first[1]) * 1e-6, abs=2e-6)
        n += 1
    # a lockstep run flies far faster than the wall clock, yet its log spans its vehicle time; over a lossy link
    # the bundles lost were never sent, so never logged; in real time the first steps fly on while the ground
    # delivers the plan at the start gate, unanswered and so not scored
    if "sim_link" in row:
        assert 0.8 * row["samples"] < n < row["samples"]
    elif row.get("real_time_factor") and row["real_time_factor"] < 2.0:
        assert row["samples"] <= n <= row["samples"] + 50
    else:
        assert n == row["samples"]


def _dask_cluster():
    distributed = pytest.importorskip("distributed")
    return distributed.LocalCluster(n_workers=1, threads_per_worker=1, processes=False, host="127.0.0.1",
                                    scheduler_port=free_port(), dashboard_address=None)


@pytest.mark.parametrize("cmd", [c for c in COMMANDS if _kind(c) == "sweep"])
def test_sweep_commands(cmd, tmp_path):
    argv = _adapt_run(_argv(cmd), "sweep")
    cluster = None
    if "--scheduler" in argv:  # the README's cluster address: one of ours on a free loopback port
        cluster = _dask_cluster()
        argv[argv.index("--scheduler") + 1] = cluster.scheduler_address
    try:
        p = subprocess.run(argv, cwd=tmp_path, capture_output=True, text=True, timeout=400)
    finally:
        if cluster is not None:
            cluster.close()
    _check_finished(p, cmd)
    assert "ISE mean" in p.stdout and list(tmp_path.glob("out/*/results.json"))


@pytest.mark.parametrize("cmd", [c for c in COMMANDS if _kind(c) in ("report", "calibrate", "benchmark", "make")])
def test_long_commands_parse_as_printed(cmd):
    """`l1quad report`, `l1quad calibrate` and the benchmarks take minutes by design: their command lines are checked
    to parse (the CLI's arguments by our parser, each benchmark script by itself with --help); make targets to
    exist."""
    argv = _argv(cmd)
    kind = _kind(cmd)
    if kind in ("report", "calibrate"):
        args = cli.build_parser().parse_args(argv[1:])
        assert args.command == kind
        return
    if kind == "make":
        p = subprocess.run(["make", "-n", *argv[1:]], cwd=ROOT, capture_output=True, text=True, timeout=60)
    else:
        script = ROOT / argv[1]
        assert script.exists(), cmd
        p = subprocess.run([sys.executable, str(script), "--help"], cwd=ROOT, capture_output=True, text=True,
                           timeout=120)
        for flag in [a for a in argv[2:] if a.startswith("--")]:
            assert flag in p.stdout, f"{cmd}: {flag} is not an option of {argv[1]}"
    assert p.returncode == 0, p.stdout + p.stderr


# ---- the ground-station section: vehicles of `l1quad sitl`, on free ports --------------------------------------

class Vehicles:
    """The README's `l1quad sitl` lines started in order, each on free ports: its simulator link, Zenoh router and
    API port (standing for 14540 + N), and every vehicle's ground-station stream to one shared port (standing for
    14550, where PX4 SITL's instances all send); an instance started again is another example (a fresh shared
    port). `l1quad-ground` lines talk to the shared port unless they name a port."""

    def __init__(self, tmp: Path):
        self.tmp = tmp
        self.procs = []
        self.ports = {}  # README ground-station port -> ours
        self.instances = set()
        self.gcs = self.zenoh = None
        (tmp / "examples").symlink_to(ROOT / "examples")

    def start(self, cmd: str) -> None:
        argv = _argv(cmd)
        inst = int(argv[argv.index("--instance") + 1]) if "--instance" in argv else 0
        if self.gcs is None or inst in self.instances:
            self.gcs, self.instances = free_udp_port(), set()
        self.instances.add(inst)
        api, self.zenoh = free_udp_port(), free_port()
        self.ports.update({14550: self.gcs, 14540 + inst: api})
        argv += ["--sim-port", str(free_port()), "--zenoh-port", str(self.zenoh), "--gcs",
                 f"udp:127.0.0.1:{self.gcs}", "--gcs", f"udp:127.0.0.1:{api}"]
        log = open(self.tmp / f"sitl{len(self.procs)}.log", "w")
        p = subprocess.Popen(argv, cwd=self.tmp, stdout=log, stderr=subprocess.STDOUT, start_new_session=True,
                             env=dict(os.environ, PYTHONUNBUFFERED="1"))
        self.procs.append((p, log, cmd))
        with MavClient(local=("127.0.0.1", api)) as c:  # up: its first HEARTBEAT (a fresh clone compiles)
            hb = c.wait_heartbeat(120.0)
        assert hb.get_srcSystem() == inst + 1

    def ground(self, cmd: str):
        """Run one `l1quad-ground` command (of a `&&` chain) against the vehicle it addresses."""
        argv = _argv(cmd)
        if "--listen" in argv:
            argv[argv.index("--listen") + 1] = str(self.ports[int(argv[argv.index("--listen") + 1])])
        else:
            argv[1:1] = ["--listen", str(self.gcs)]
        if "watch" in argv and "--seconds" not in argv:
            argv += ["--seconds", "2"]
        return subprocess.run(argv, cwd=self.tmp, capture_output=True, text=True, timeout=120)

    def stop(self) -> list:
        codes = []
        for p, log, cmd in reversed(self.procs):
            if p.poll() is None:
                os.killpg(p.pid, signal.SIGINT)  # Ctrl-C in its terminal
                try:
                    p.wait(30)
                except subprocess.TimeoutExpired:
                    os.killpg(p.pid, signal.SIGKILL)
                    p.wait()
            log.close()
            codes.append((cmd, p.returncode, Path(log.name).read_text()))
        return codes


def test_ground_station_section_runs_as_printed(tmp_path):
    """The `l1quad sitl` and `l1quad-ground` lines (both blocks: plain and signed) in the README's order, then
    Ctrl-C to each vehicle: exit 130 and no traceback."""
    v = Vehicles(tmp_path)
    ran = []
    try:
        for line in [c for c in COMMANDS if _kind(c) in ("sitl", "ground", "printf")]:
            for cmd in [part.strip() for part in line.split("&&")]:
                kind = _kind(cmd)
                if kind == "sitl":
                    v.start(cmd)
                elif kind == "ground":
                    p = v.ground(cmd)
                    _check_finished(p, cmd)
                else:
                    subprocess.run(cmd, shell=True, cwd=tmp_path, check=True, timeout=30)
                ran.append(cmd)
    finally:
        codes = v.stop()
    assert any("takeoff" in c for c in ran) and any("signing-key" in c for c in ran)
    for cmd, code, log in codes:
        assert code == 130 and "Traceback" not in log, f"{cmd}: exit {code}\n{log[-2000:]}"


def test_mavproxy_line_runs_as_printed(tmp_path):
    """MAVProxy (installed by `make` as the README says) connects, loads every module of the line and gets the
    parameters."""
    mavproxy = BIN / "mavproxy.py"
    assert mavproxy.exists(), "MAVProxy is not installed: see the README's MAVProxy line (make installs it)"
    v = Vehicles(tmp_path)
    try:
        v.start(".venv/bin/l1quad sitl --speed 2")
        argv = _argv(mavproxy_line())
        argv[0] = str(mavproxy)
        argv = [a.replace("udpin:127.0.0.1:14550", f"udpin:127.0.0.1:{v.gcs}") for a in argv]
        argv += ["--non-interactive", f"--state-basedir={tmp_path}"]  # no console, its logs in tmp
        log = tmp_path / "mavproxy.out"
        with open(log, "w") as fh:
            p = subprocess.Popen(argv, cwd=tmp_path, stdout=fh, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                                 start_new_session=True)
            end = time.monotonic() + 60
            while time.monotonic() < end and not re.search(r"Received \d+ parameters", log.read_text()):
                time.sleep(0.5)
            os.killpg(p.pid, signal.SIGTERM)
            p.wait(30)
        out = log.read_text()
    finally:
        v.stop()
    assert "Detected vehicle 1:1" in out, out[-2000:]
    assert re.search(r"Received \d+ parameters", out), out[-2000:]
    assert "Failed to load module" not in out and "Traceback" not in out, out[-2000:]


# ---- the Zenoh snippet --------------------------------------------------------------------------------------

SNIPPET_SECONDS = 3.0


def _snippet(endpoint: str, variant: str) -> str:
    """The README's snippet with our endpoint and a shorter wait; `variant`: as printed (a client), a peer
    (`mode="peer"`, as its comment says), or a peer with Zenoh's default configuration (what another language's
    Zenoh opens) but multicast scouting off (the project's rule)."""
    code = python_snippet()
    assert 'connect=["tcp/127.0.0.1:7447"]' in code and "time.sleep(10)" in code
    code = code.replace("tcp/127.0.0.1:7447", endpoint).replace("time.sleep(10)", f"time.sleep({SNIPPET_SECONDS})")
    call = f'session_config(connect=["{endpoint}"])'
    assert call in code
    if variant == "peer":
        code = code.replace(call, f'session_config(connect=["{endpoint}"], mode="peer")')
    elif variant == "default-config":
        code = code.replace(call, "_conf()")
        code = ("import json, zenoh\n\ndef _conf():\n    c = zenoh.Config()\n"
                "    c.insert_json5('scouting/multicast/enabled', 'false')\n"
                f"    c.insert_json5('connect/endpoints', json.dumps([{endpoint!r}]))\n    return c\n\n") + code
    return code


def _samples(out: str) -> dict:
    """The vehicle times (s) printed per key."""
    times = {"truth": [], "control": []}
    for line in out.splitlines():
        m = re.match(r"(truth|control)\s+t =\s+([-\d.]+) s", line)
        if m:
            times[m.group(1)].append(float(m.group(2)))
    return times


def _assert_100_hz(times: dict, out: str, least: int):
    for key, t in times.items():
        assert len(t) >= least, f"{key}: {len(t)} samples\n{out[-1500:]}"
        steps = np.round(np.diff(t), 2)
        assert np.all(steps == 0.01), f"{key}: gaps or repeats in the vehicle clock: {sorted(set(steps))[:5]}"


@pytest.fixture(scope="module")
def vehicle(tmp_path_factory):
    v = Vehicles(tmp_path_factory.mktemp("zenoh"))
    v.start(".venv/bin/l1quad sitl")
    yield v
    v.stop()


@pytest.mark.parametrize("variant", ["as printed", "peer", "default-config"])
def test_zenoh_snippet_gets_both_keys_at_100_hz_from_l1quad_sitl(vehicle, variant, tmp_path):
    script = tmp_path / "snippet.py"
    script.write_text(_snippet(telemetry.endpoint(vehicle.zenoh), variant))
    p = subprocess.run([sys.executable, str(script)], capture_output=True, text=True, timeout=60)
    out = _check_finished(p, f"the README's snippet ({variant})")
    # real time at 1x: 100 samples per second of each key, consecutive on the vehicle clock
    _assert_100_hz(_samples(out), out, least=int(50 * SNIPPET_SECONDS))


def _wait_for(path: Path, texts, timeout_s: float, what: str) -> str:
    """The text of `path` once it holds every one of `texts` (AssertionError naming `what` after `timeout_s`)."""
    end = time.monotonic() + timeout_s
    while not all(t in (out := path.read_text()) for t in texts):
        assert time.monotonic() < end, f"{what}: {[t for t in texts if t not in out]} never printed\n{out[-1500:]}"
        time.sleep(0.2)
    return out


def test_zenoh_snippet_prints_every_key_of_a_camera_mission(tmp_path):
    """The snippet, as printed but for the endpoint and its end (a stop file instead of 10 s), subscribed while
    `l1quad sitl` flies examples/camera_mission.plan: both sample keys, each picture's geotag, then the status
    events of an autopilot that stops and is restarted (`--respawn`: the simulator's watchdog and
    `autopilot-connected`, the new autopilot's `started`): every key printed, no traceback."""
    import psutil
    v = Vehicles(tmp_path)
    stop, out_path, err_path = tmp_path / "stop", tmp_path / "snippet.out", tmp_path / "snippet.err"
    sub = None
    try:
        # at x8 the preflight auto-disarm's 10 s pass in 1.25 s of wall time, less than `arm` and `start` take as
        # two commands on a loaded machine: off for this test of the telemetry (tests/test_ground_e2e.py has it on)
        v.start(".venv/bin/l1quad sitl --speed 8 --respawn --param COM_DISARM_PRFLT=-1")
        code = _snippet(telemetry.endpoint(v.zenoh), "as printed").replace(
            f"time.sleep({SNIPPET_SECONDS})", f"while not __import__('os').path.exists({str(stop)!r}): time.sleep(0.1)")
        (tmp_path / "snippet.py").write_text(code)
        with open(out_path, "w") as out, open(err_path, "w") as err:
            sub = subprocess.Popen([sys.executable, "-u", str(tmp_path / "snippet.py")], stdout=out, stderr=err)
        _wait_for(out_path, ["truth   t =", "control t ="], 60, "the snippet")
        for cmd in ("mission upload examples/camera_mission.plan", "arm", "start"):
            for _ in range(20):  # arming waits for the simulator's first state
                if (r := v.ground(f".venv/bin/l1quad-ground {cmd}")).returncode == 0:
                    break
                time.sleep(0.3)
            assert r.returncode == 0, f"{cmd}: {r.stdout}{r.stderr}"
        _wait_for(out_path, ["l1quad/v1/camera/captured CameraCaptured(index=1"], 120, "the camera mission")
        (autopilot,) = [c for c in psutil.Process(v.procs[0][0].pid).children(recursive=True)
                        if "autopilot" in c.cmdline()]
        autopilot.terminate()  # the simulator's watchdog on its disconnect; l1quad sitl restarts it
        out = _wait_for(out_path, ["l1quad/v1/sim/status Watchdog(", "l1quad/v1/sim/status AutopilotConnected(",
                                   "l1quad/v1/autopilot/status AutopilotStarted("], 90, "the autopilot's restart")
        stop.touch()
        assert sub.wait(30) == 0
    finally:
        stop.touch()
        if sub is not None and sub.poll() is None:
            sub.kill()
        v.stop()
    assert "Traceback" not in err_path.read_text(), err_path.read_text()
    keys = {line.split()[0] for line in out.splitlines() if line.startswith("l1quad/")}
    assert keys == {f"l1quad/v1/{k}" for k in ("camera/captured", "autopilot/status", "sim/status")}, keys
    times = _samples(out)
    assert min(len(t) for t in times.values()) > 100


def test_zenoh_snippet_gets_both_keys_from_l1quad_run(tmp_path):
    """`l1quad run --zenoh-port PORT` (the README's line, with a free port): the snippet started first waits for
    the run's router and gets every sample of both keys from then on."""
    (line,) = [c for c in COMMANDS if _kind(c) == "run" and "--zenoh-port" in c]
    port = free_port()
    argv = _set_option(_argv(line), "--zenoh-port", str(port)) + ["--duration", "2", "--no-plots"]
    script = tmp_path / "snippet.py"
    script.write_text(_snippet(telemetry.endpoint(port), "as printed").replace(
        f"time.sleep({SNIPPET_SECONDS})", "time.sleep(10)"))  # as printed: the run is over within 10 s
    sub = subprocess.Popen([sys.executable, str(script)], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        time.sleep(1.0)
        run = subprocess.run(argv, cwd=tmp_path, capture_output=True, text=True, timeout=300)
        out, err = sub.communicate(timeout=120)
    finally:
        if sub.poll() is None:
            sub.kill()
    _check_finished(run, line)
    assert sub.returncode == 0 and "Traceback" not in err, err
    times = _samples(out)
    _assert_100_hz(times, out, least=100)
    assert times["truth"][-1] == pytest.approx(1.99)  # to the run's last step
