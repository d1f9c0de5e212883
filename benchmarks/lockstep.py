"""Lockstep speed across the processes (simulator and autopilot over MAVLink on TCP loopback; `l1quad run` with
its ground station and scoring), and the per-call cost of the hot MAVLink encode/decode functions.

Run: .venv/bin/python benchmarks/lockstep.py            (90 s wind: without Zenoh, with Zenoh, `l1quad run wind`
                                                         and `l1quad run circle`)
     .venv/bin/python benchmarks/lockstep.py --quick    (per-call costs and one run without Zenoh)
     options: --duration S, --repeat N (best of N), --only calls|plain|zenoh|cli, --scenario NAME (repeatable;
              default wind and circle: the first one for the plain and Zenoh runs), --no-pin, --cpu, --json FILE,
              --set KEY=VALUE (repeatable: the plain and Zenoh runs with e.g. faults.sim_link.loss=0.05),
              --ulog (the plain and Zenoh runs with the autopilot's flight log: --log-dir, one log of the run),
              --transport tcp|unix (the plain and Zenoh runs' simulator link; default tcp, PX4's)

Figures:
* per call (µs, best of several batches after a warm-up): the simulator's encoding of one step (ODOMETRY,
  HIL_STATE_QUATERNION, HIL_SENSOR, + HIL_GPS at 10 Hz), the autopilot's parse of it, the actuator message both
  ways, and pymavlink's own encode/decode of the same messages for comparison.
* plain / Zenoh runs (`python -m sitl --config SCENARIO` and `python -m autopilot --config SCENARIO --arm`: the
  scenario's plant, wind and gains, the built-in circle, no ground station, no .tlog; pinned to two CPUs as
  `l1quad run` pins them unless --no-pin): `loop` is the simulator's own step-loop wall time ("simulated in"),
  from its first sensor message to its last step; `steady` is the µs per step between the simulator's progress
  reports at step 500 and the last one, i.e. the per-step round trip once warm; RTF = simulated time / wall time
  of each. With --cpu: the CPU time per step of both processes (net of a 1-step run's CPU).
* `l1quad run SCENARIO --controller l1-nftstc --no-plots` (the product: ground station over MAVLink, start gate,
  .tlog, Zenoh telemetry to the scoring subscriber), three wall times and their RTF (90 s / wall):
  - flight: the simulator's step loop (the RTF `l1quad run` prints): from its first sensor message, which waits
    at the start gate while the ground delivers parameters, mission and arming (~10-30 ms), to its last step;
    no start-up in it, i.e. the steady-state RTF of the flight;
  - run: `wall_time_s` of results.json, from spawning the simulator and the autopilot to both having exited
    (their start-up: interpreter, imports, numba cache loads, Zenoh sessions; the delivery; the flight; their
    exit);
  - command: the whole `l1quad run` process from exec to exit (also the ground's own imports and Zenoh session,
    the scoring and writing telemetry.npz and results.json), the end-to-end figure a user waits for;
  plus the CPU seconds of all three processes and the share of the machine others used meanwhile.
The machine has 2 cores: the processes and Zenoh's threads share them, so other load skews every figure, and so
does the hypervisor: "CPU steal" is the share of CPU time given to other virtual machines during the run, "others"
the share of both CPUs busy with processes not ours (from /proc/stat); figures taken while others use more than
a few percent are slower than the code. Use --repeat (the best is reported, all are in the JSON).
"""
from __future__ import annotations

import argparse
import json
import os
import re
import resource
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path
from l1quad.transport import free_port, private_socket_path, remove_socket_folder

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

PY = sys.executable


def per_call_us(fn, n: int = 2000, repeat: int = 5) -> float:
    """Best-of-`repeat` mean µs per call of fn over n calls."""
    fn()
    best = float("inf")
    for _ in range(repeat):
        t0 = time.perf_counter()
        for _ in range(n):
            fn()
        best = min(best, (time.perf_counter() - t0) / n)
    return best * 1e6


def call_costs() -> dict:
    """Per-call cost (µs) of the hot encode/decode functions, ours and pymavlink's."""
    from autopilot import link as al
    from l1quad.mavlink import mav
    from l1quad.mavlink.mav import MAV, Endpoint, SIM_COMPONENT, SYSTEM_ID
    from sitl import link as sl
    from sitl import messages
    from sitl.config import SimConfig
    from sitl.sim import Simulation
    from sitl.plant.vehicle import load_vehicle

    sim = Simulation(SimConfig(), load_vehicle())
    sim.command([500.0, 520.0, 480.0, 505.0])
    for _ in range(120):
        sim.advance()
    sim_ep = Endpoint(SYSTEM_ID, SIM_COMPONENT, wanted=sl.SimLink.WANTED)
    ap_ep = Endpoint(SYSTEM_ID, mav.AUTOPILOT_COMPONENT, wanted=al.SimClient.WANTED)
    builder = messages.MessageBuilder(sim, sim_ep)
    step = builder.sensor_frames(False)
    step_gps = builder.sensor_frames(True)
    msgs = {m.get_type(): m for m in Endpoint().parse(step_gps)}
    odo = ap_ep.parse(step)[0]
    act_codec = mav.codec(MAV.MAVLINK_MSG_ID_HIL_ACTUATOR_CONTROLS)
    cmd = (0.51, 0.52, 0.49, 0.5)
    act_frame = ap_ep.frame(act_codec, al.actuator_payload(1234567, cmd, 129))
    act = sl.ActuatorInput(sim.vehicle.omega_max_radps)
    act_msg = sim_ep.parse(act_frame)[0]

    pm = MAV.MAVLink(None, srcSystem=1, srcComponent=1)
    pm.robust_parsing = True
    frames_by_type = {}
    rest = bytearray(step_gps)
    while rest:
        n = 12 + rest[1] + (13 if rest[2] & 1 else 0)
        frames_by_type[Endpoint().parse(bytes(rest[:n]))[0].get_type()] = bytes(rest[:n])
        rest = rest[n:]
    pm_act = MAV.MAVLink_hil_actuator_controls_message(1234567, list(cmd) + [0.0] * 12, 129, 1)

    out = {
        "sim: sensor_frames (one step, no GPS)": per_call_us(lambda: builder.sensor_frames(False)),
        "sim: sensor_frames (one step, with HIL_GPS)": per_call_us(lambda: builder.sensor_frames(True)),
        "sim: heartbeat frame": per_call_us(builder.heartbeat),
        "ap: Endpoint.parse of one step (ODOMETRY+HIL_SENSOR decoded, HSQ skipped)":
            per_call_us(lambda: ap_ep.parse(step)),
        "ap: Endpoint.parse of one step with HIL_GPS": per_call_us(lambda: ap_ep.parse(step_gps)),
        "ap: measurement_from_odometry": per_call_us(lambda: al.measurement_from_odometry(odo)),
        "ap: HIL_ACTUATOR_CONTROLS payload + frame":
            per_call_us(lambda: ap_ep.frame(act_codec, al.actuator_payload(1234567, cmd, 129))),
        "sim: Endpoint.parse of HIL_ACTUATOR_CONTROLS": per_call_us(lambda: sim_ep.parse(act_frame)),
        "sim: ActuatorInput.apply": per_call_us(lambda: act.apply(act_msg, sim)),
    }
    crc_data = step[1:10 + step[1]]
    out["CRC of one ODOMETRY frame: pymavlink x25crc (+ crc_extra)"] = per_call_us(
        lambda: MAV.x25crc(crc_data + b"\x5b").crc)
    out["CRC of one ODOMETRY frame: fastcrc mcrf4xx (+ crc_extra)"] = per_call_us(
        lambda: mav.crc_x25(crc_data, 91))
    ref_ep = Endpoint()
    for name in ("ODOMETRY", "HIL_SENSOR", "HIL_STATE_QUATERNION", "HIL_GPS"):
        fr = frames_by_type[name]
        out[f"Endpoint.parse one {name} frame"] = per_call_us(lambda fr=fr: ref_ep.parse(fr))
        out[f"pymavlink parse_buffer one {name} frame"] = per_call_us(lambda fr=fr: pm.parse_buffer(fr))
    out["pymavlink: ODOMETRY pack"] = per_call_us(lambda: msgs["ODOMETRY"].pack(pm))
    out["pymavlink: HIL_ACTUATOR_CONTROLS pack"] = per_call_us(lambda: pm_act.pack(pm))
    out["pymavlink: parse_buffer of one step (all decoded)"] = per_call_us(lambda: pm.parse_buffer(step))
    out.update(flight_log_costs())
    return out


def flight_log_costs() -> dict:
    """The flight log's cost: per control step (`FlightLogger.step`, armed: one row recorded, against the
    `fill_control` the loop pays for its Zenoh sample without a log), and the writer's time for 90 s of flight."""
    import numpy as np

    from autopilot.flight import Autopilot
    from autopilot.flightlog import FlightLogger
    from autopilot.gcs.server import GcsServer
    from autopilot.laws.params import ControllerParams

    ap = Autopilot(ControllerParams())
    gcs = GcsServer([], ap, log=lambda s: None)
    with tempfile.TemporaryDirectory(prefix="l1quad-bench-log-") as folder:
        logger = FlightLogger(folder, ap, gcs, log=lambda s: None)
        odo = np.zeros((1, 13))
        odo[0, 3] = 1.0
        ap.odometry(0, odo)
        ap.commander.arm(None)
        ap.step(0)
        t = [0]

        def record():
            t[0] += 10_000
            logger.step(t[0])
        buf = np.zeros(70)
        out = {"ap: fill_control (the Zenoh sample without a flight log)":
               per_call_us(lambda: ap.fill_control(buf, t[0])),
               "ap: FlightLogger.step (armed: a row recorded, the Zenoh sample with it)": per_call_us(record)}
        log = logger._log
        log.blocks, log.n, log.t0 = [], 6000, t[0]  # a fresh log of 90 s
        for _ in range(9000):
            record()
        logger._log = None
        t0 = time.perf_counter()
        logger._write(log)
        out["ap: flight log of 90 s built and written (writer thread, µs)"] = (time.perf_counter() - t0) * 1e6
        gcs.close()
    return out




def _cpu_times():
    """(steal, total, busy) jiffies of all CPUs from /proc/stat, or None where there is none (busy: user, nice,
    system, irq, softirq)."""
    try:
        with open("/proc/stat") as fh:
            vals = [int(v) for v in fh.readline().split()[1:]]
    except (OSError, ValueError):
        return None
    return vals[7] if len(vals) > 7 else 0, sum(vals[:8]), sum(vals[:3]) + sum(vals[5:7])


def _busy_pct(t0, t1):
    """Share of all CPUs' time spent running something (anyone's) between two _cpu_times()."""
    if t0 is None or t1 is None or t1[1] == t0[1]:
        return None
    return 100.0 * (t1[2] - t0[2]) / (t1[1] - t0[1])


def _steal_pct(t0, t1):
    """Share of CPU time the hypervisor gave to others between two _cpu_times() (noisy-neighbour indicator)."""
    if t0 is None or t1 is None or t1[1] == t0[1]:
        return None
    return 100.0 * (t1[0] - t0[0]) / (t1[1] - t0[1])


def _children_cpu_s() -> float:
    """User + system CPU seconds of the waited-for children so far."""
    r = resource.getrusage(resource.RUSAGE_CHILDREN)
    return r.ru_utime + r.ru_stime


SETS: list = []  # --set overrides of the plain and Zenoh runs (e.g. injected faults)
ULOG: list = []  # [True]: the plain and Zenoh runs' autopilot writes its flight log (--ulog)
TRANSPORT = ["tcp"]  # the plain and Zenoh runs' simulator link (--transport): PX4's TCP, or a Unix socket


def _scenario_config(scenario: str, duration_s: float, folder: str) -> str:
    """The resolved scenario as the processes take it (`--config`), written into folder; its path."""
    from ground import scenario as scen

    sc = scen.load(scenario, sets=SETS, duration_s=duration_s)
    path = Path(folder) / f"{scenario}.json"
    scen.write_json(path, sc.process_config("l1-nftstc"))
    return str(path)


def _sched_args(process: int, pin: bool) -> list[str]:
    """The CPU placement `l1quad run` gives the simulator (0) / autopilot (1), unless pin is off."""
    if not pin:
        return []
    from l1quad import sched

    return sched.child_args(process, False, sched.cpu_pair(seed=0))


def lockstep_run(duration_s: float, zenoh: bool, scenario: str = "wind", pin: bool = True) -> dict:
    """One lockstep run of `scenario` across the two processes; figures as in the module docstring."""
    port = free_port()
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    zargs = ["--no-zenoh"]
    session = sink = None
    if zenoh:
        import zenoh as z

        from ground.telemetry_sink import TelemetrySink
        from l1quad import telemetry

        ep = telemetry.endpoint(free_port())
        session = z.open(telemetry.session_config([ep], []))
        sink = TelemetrySink(session)
        zargs = ["--zenoh-connect", ep, "--zenoh-wait", "15"]
    cfg_dir = tempfile.TemporaryDirectory(prefix="l1quad-bench-")
    cfg = _scenario_config(scenario, duration_s, cfg_dir.name)
    if TRANSPORT[0] == "unix":
        path = private_socket_path()
        link, spec = ["--transport", "unix", "--socket", str(path)], f"unix:{path}"
    else:
        link, spec = ["--port", str(port)], f"tcp:127.0.0.1:{port}"
    sim_cmd = [PY, "-m", "sitl", "--config", cfg] + link + ["--progress", "--watchdog", "20"] + zargs + \
        _sched_args(0, pin)
    ap_cmd = [PY, "-m", "autopilot", "--config", cfg, "--sim", spec, "--arm",
              "--controller", "l1-nftstc"] + zargs + _sched_args(1, pin)
    if ULOG:  # armed from the first step: one log of the whole run, written when the simulator closes the link
        ap_cmd += ["--log-dir", cfg_dir.name]
    marks: list[tuple[int, float]] = []
    lines: list[str] = []
    cpu0 = _children_cpu_s()
    st0 = _cpu_times()
    try:
        sim_p = subprocess.Popen(sim_cmd, cwd=ROOT, env=env, stderr=subprocess.PIPE, stdout=subprocess.DEVNULL,
                                 text=True)
        ap_p = subprocess.Popen(ap_cmd, cwd=ROOT, env=env, stderr=subprocess.PIPE, stdout=subprocess.DEVNULL,
                                text=True)
        ap_err: list[str] = []
        reader = threading.Thread(target=lambda: ap_err.extend(ap_p.stderr), daemon=True)
        reader.start()
        for line in sim_p.stderr:
            now = time.perf_counter()
            lines.append(line.rstrip())
            m = re.match(r"sim: (\d+)/\d+ steps", line)
            if m:
                marks.append((int(m.group(1)), now))
        sim_p.wait(60)
        ap_p.wait(60)
        reader.join(5)
        cpu = _children_cpu_s() - cpu0
        steal = _steal_pct(st0, _cpu_times())
    finally:
        for p in (locals().get("sim_p"), locals().get("ap_p")):
            if p is not None and p.poll() is None:
                p.kill()
                p.wait()
    cfg_dir.cleanup()
    if TRANSPORT[0] == "unix":
        remove_socket_folder(path)
    done = [ln for ln in lines if "simulated in" in ln]
    if sim_p.returncode != 0 or not done:
        raise RuntimeError("lockstep run failed:\n" + "\n".join(lines[-10:] + ap_err[-10:]))
    m = re.search(r"(\d+) steps, ([\d.]+) s simulated in ([\d.]+) s", done[-1])
    steps, sim_s, loop_s = int(m.group(1)), float(m.group(2)), float(m.group(3))
    row = {"scenario": scenario, "zenoh": zenoh, "pinned": pin, "steps": steps, "sim_time_s": sim_s,
           "loop_wall_s": loop_s, "loop_rtf": sim_s / loop_s if loop_s > 0 else None,
           "loop_us_per_step": loop_s / steps * 1e6, "cpu_s": cpu, "steal_pct": steal}
    warm = [mk for mk in marks if mk[0] >= 500]
    if len(warm) >= 2:
        (k0, t0), (k1, t1) = warm[0], warm[-1]
        us = (t1 - t0) / (k1 - k0) * 1e6
        row.update(steady_us_per_step=us, steady_rtf=sim_s / steps / (us * 1e-6))
    if sink is not None:
        deadline = time.monotonic() + 10
        while time.monotonic() < deadline and (len(sink.truth) < steps or len(sink.control) < steps):
            time.sleep(0.05)
        row.update(truth_samples=len(sink.truth), control_samples=len(sink.control))
        sink.close()
        session.close()
    return row


def cli_run(duration_s: float, scenario: str = "wind") -> dict:
    """`l1quad run SCENARIO --controller l1-nftstc --no-plots`: its flight, run and command wall times (module
    docstring)."""
    with tempfile.TemporaryDirectory(prefix="l1quad-bench-") as out:
        # `l1quad run ...`, importing from ROOT (so a copy of the tree benchmarks its own code)
        cmd = [PY, "-c", "import sys; from ground.cli import main; sys.exit(main(sys.argv[1:]))", "run", scenario,
               "--controller", "l1-nftstc", "--out", out, "--quiet", "--no-plots"]
        if duration_s != 90.0:
            cmd += ["--duration", str(duration_s)]
        st0 = _cpu_times()
        cpu0 = _children_cpu_s()
        t0 = time.perf_counter()
        p = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=600)
        command_s = time.perf_counter() - t0
        cpu = _children_cpu_s() - cpu0
        st1 = _cpu_times()
        if p.returncode != 0:
            raise RuntimeError(f"l1quad run failed ({p.returncode}):\n{p.stdout[-2000:]}\n{p.stderr[-2000:]}")
        row = json.loads((Path(out) / "results.json").read_text())["runs"][0]
    sim_s = row["sim_time_s"]
    flight = row.get("loop_wall_time_s") or sim_s / row["real_time_factor"]
    return {"scenario": scenario, "ise": row["ise"], "iae": row["iae"], "sim_time_s": sim_s,
            "flight_wall_s": flight, "flight_rtf": sim_s / flight, "rtf": row["real_time_factor"],
            "run_wall_s": row["wall_time_s"], "run_rtf": sim_s / row["wall_time_s"],
            "command_wall_s": command_s, "command_rtf": sim_s / command_s, "cpu_s": cpu,
            "bad_packets": row.get("bad_packets"), "steal_pct": _steal_pct(st0, st1),
            "others_pct": _others_pct(st0, st1, cpu)}


def _others_pct(t0, t1, own_cpu_s: float):
    """Share of both CPUs busy with processes other than ours (own_cpu_s of CPU) between two _cpu_times()."""
    if t0 is None or t1 is None or t1[1] == t0[1]:
        return None
    hz = os.sysconf("SC_CLK_TCK")
    return max(0.0, 100.0 * ((t1[2] - t0[2]) - own_cpu_s * hz) / (t1[1] - t0[1]))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--duration", type=float, default=90.0, help="simulated seconds per run (default 90)")
    ap.add_argument("--repeat", type=int, default=1, help="runs of each kind; the best is reported")
    ap.add_argument("--only", choices=("calls", "plain", "zenoh", "cli"), action="append",
                    help="run only these parts (repeatable)")
    ap.add_argument("--quick", action="store_true", help="per-call costs and one run without Zenoh")
    ap.add_argument("--json", help="write the figures to this file")
    ap.add_argument("--cpu", action="store_true",
                    help="also CPU time per step of both processes (a short extra run measures start-up)")
    ap.add_argument("--root", help="benchmark the processes of another copy of the tree (default: this one)")
    ap.add_argument("--scenario", action="append", help="scenario of the cross-process runs (repeatable; default "
                    "wind and circle for `l1quad run`, the first for the plain and Zenoh runs)")
    ap.add_argument("--no-pin", action="store_true", help="plain and Zenoh runs: leave the CPU placement to the OS")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                    help="plain and Zenoh runs with this override, e.g. --set faults.sim_link.loss=0.05")
    ap.add_argument("--ulog", action="store_true",
                    help="plain and Zenoh runs with the autopilot's flight log (--log-dir): its per-step cost")
    ap.add_argument("--transport", choices=("tcp", "unix"), default="tcp",
                    help="plain and Zenoh runs' simulator link: tcp (PX4's, default) or unix (l1quad run's pair)")
    args = ap.parse_args(argv)
    SETS[:] = args.set
    ULOG[:] = [True] if args.ulog else []
    TRANSPORT[:] = [args.transport]
    if args.root:
        global ROOT
        ROOT = Path(args.root).resolve()
    scenarios = args.scenario or ["wind", "circle"]
    pin = not args.no_pin
    parts = args.only or (["calls", "plain"] if args.quick else ["calls", "plain", "zenoh", "cli"])
    result: dict = {}
    if "calls" in parts:
        costs = call_costs()
        result["per_call_us"] = costs
        print("per call (µs)")
        for name, us in costs.items():
            print(f"  {name:74s} {us:8.2f}")
    for kind in ("plain", "zenoh"):
        if kind not in parts:
            continue
        zen = kind == "zenoh"
        rows = [lockstep_run(args.duration, zen, scenarios[0], pin) for _ in range(args.repeat)]
        best = min(rows, key=lambda r: r.get("steady_us_per_step", r["loop_us_per_step"]))
        if args.cpu:  # CPU per step of both processes, net of start-up (a 1-step run's CPU)
            base = min(lockstep_run(0.01, zen, scenarios[0], pin)["cpu_s"] for _ in range(2))
            for r in rows:
                r["cpu_us_per_step"] = (r["cpu_s"] - base) / r["steps"] * 1e6
            best["startup_cpu_s"] = base
        result[f"lockstep_{kind}"] = {"best": best, "runs": rows}
        label = "with Zenoh telemetry" if zen else "without Zenoh"
        print(f"lockstep {args.duration:g} s {scenarios[0]}, simulator + autopilot {label}"
              f"{', pinned to 2 CPUs' if pin else ''} (best of {len(rows)}):")
        steal = f"  (CPU steal {best['steal_pct']:.0f} %)" if best.get("steal_pct") is not None else ""
        print(f"  loop   {best['loop_wall_s']:7.2f} s  {best['loop_us_per_step']:7.1f} µs/step  RTF "
              f"{best['loop_rtf']:6.1f}x{steal}")
        if "steady_us_per_step" in best:
            print(f"  steady {best['steady_us_per_step']:7.1f} µs/step  RTF {best['steady_rtf']:6.1f}x")
        if "cpu_us_per_step" in best:
            print(f"  CPU    {best['cpu_us_per_step']:7.1f} µs/step (both processes, net of "
                  f"{best['startup_cpu_s']:.2f} s start-up CPU)")
        if "truth_samples" in best:
            print(f"  telemetry received: {best['truth_samples']} truth, {best['control_samples']} control samples")
    if "cli" in parts:
        result["l1quad_run"] = {}
        for k, scenario in enumerate(scenarios):
            rows = [cli_run(args.duration, scenario) for _ in range(args.repeat if k == 0 else 1)]
            best = max(rows, key=lambda r: r["flight_rtf"])
            result["l1quad_run"][scenario] = {"best": best, "runs": rows}
            print(f"l1quad run {scenario} --controller l1-nftstc (best of {len(rows)}; ISE {best['ise']:.2f}, "
                  f"IAE {best['iae']:.2f}, bad packets {best['bad_packets']}):")
            print(f"  flight   {best['flight_wall_s']:6.2f} s  RTF {best['flight_rtf']:5.1f}x  (the simulator's step "
                  "loop: steady state, no start-up)")
            print(f"  run      {best['run_wall_s']:6.2f} s  RTF {best['run_rtf']:5.1f}x  (processes spawned -> exited)")
            print(f"  command  {best['command_wall_s']:6.2f} s  RTF {best['command_rtf']:5.1f}x  (l1quad run, exec -> "
                  f"exit); CPU {best['cpu_s']:.2f} s" +
                  (f"; CPU steal {best['steal_pct']:.0f} %" if best.get("steal_pct") is not None else "") +
                  (f", others {best['others_pct']:.0f} %" if best.get("others_pct") is not None else ""))
    if args.json:
        Path(args.json).write_text(json.dumps(result, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
