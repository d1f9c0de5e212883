"""Real-time behaviour of the two processes at 1x: the autopilot's 100 Hz loop period error and missed
deadlines, sensor-to-actuator latency, the simulator's own pacing and step times.

Run: .venv/bin/python benchmarks/realtime.py                 (90 s of the circle in real time, Zenoh telemetry on)
     options: --duration S, --no-zenoh, --speed X, --warmup S (seconds left out of the statistics, default 1),
              --json FILE, --load N (N CPU hogs `while 1: pass` run beside, as other load on the machine),
              --no-rt (no real-time priority), --no-pin (no CPU pinning)

How it measures without touching the protocol or the processes' code: both processes are this script's children
(`--role sim` / `--role autopilot`), which run the product's own loops, `sitl.link.run(..., lockstep=False)` and
`autopilot.link.ControlLoop.run()`, with the product's `Simulation`, `SimLink`, `SimClient` and `ControlLoop`
subclassed only to take `time.perf_counter()` stamps around the calls the loops already make (the same bytes go
over the same TCP loopback link; with Zenoh on, both publish their telemetry to a subscriber in this process,
as `l1quad run` does). The autopilot is armed on the built-in circle from the first step (as `--arm`). As
`l1quad sitl` starts them, both children are pinned to two CPUs and take real-time priority (`l1quad.sched`:
SCHED_FIFO where permitted, else a lower nice value; the table says which) after a start-up without cyclic GC
(`l1quad.procs.startup_done`).

Figures (after the warm-up, µs unless noted):
* autopilot loop period error: |t_k - t_(k-1) - T_s| of the autopilot's actuator sends (the 100 Hz loop as it
  runs: driven by the simulator's sensor messages); p50, p99, max; `overruns`: periods longer than 1.5 T_s;
* autopilot step latency: HIL_SENSOR received (its bytes returned by recv) -> actuator message sent;
* sensor-to-actuator latency at the simulator: sensor frames of step k sent -> HIL_ACTUATOR_CONTROLS of the same
  time_usec read by the simulator (both processes and two loopback hops); p50, p99, max; where perf_counter is
  CLOCK_MONOTONIC (one clock for both processes, Linux) it is split into its three parts: sensors sent -> their
  bytes in at the autopilot, the autopilot step, actuator sent -> read by the simulator (which reads only when
  it is not busy: integrating, publishing its own telemetry);
* missed deadlines: periods the simulator integrated without the actuator answer of that period (it then holds
  the previous command, as real time does);
* simulator pacing: |period - T_s| of its sensor sends, and its step wall time (integration + disturbances).
The machine has 2 cores, shared by both processes, Zenoh's threads and whatever else runs: CPU steal (/proc/stat)
is reported, as in benchmarks/lockstep.py.
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
PY = sys.executable


# shared with the lockstep benchmark (this folder is on sys.path when a benchmark runs as a script)
from lockstep import _busy_pct, _cpu_times, _steal_pct  # noqa: E402
from l1quad.transport import free_port  # noqa: E402


# ------------------------------------------------------------------------------------------- both children


def _stamp_arrivals(link) -> None:
    """Make `link.endpoint.parse` record `link.arrival` (perf_counter) as the bytes come in, before decoding."""
    parse = link.endpoint.parse

    def stamped_parse(data):
        link.arrival = time.perf_counter()
        return parse(data)
    link.endpoint.parse = stamped_parse

def _startup(args, process: int) -> None:
    """As the product's mains start: no cyclic GC until the loop, pinned to its CPU of the pair."""
    import gc
    gc.disable()
    if args.cpu is not None:
        from l1quad import sched
        sched.pin_self(args.cpu)


def _loop_ready(args) -> str:
    """Start-up done (GC frozen and on again), real-time priority unless --no-rt; returns the scheduling."""
    import os
    from l1quad import procs, sched
    procs.startup_done()
    got = sched.realtime() if args.rt else "normal"
    return got + (f", CPU {args.cpu}" if args.cpu is not None else "") + f", nice {os.getpriority(os.PRIO_PROCESS, 0)}"


# ------------------------------------------------------------------------------------------- the simulator child

def sim_child(args) -> int:
    from l1quad import telemetry
    from l1quad.mavlink.mav import MAV
    from sitl import link as sl
    from sitl.config import SimConfig
    from sitl.sim import Simulation
    from sitl.plant.vehicle import load_vehicle

    act_id = MAV.MAVLINK_MSG_ID_HIL_ACTUATOR_CONTROLS
    perf = time.perf_counter

    class TimedLink(sl.SimLink):
        """SimLink with stamps: every send (one per step: heartbeat + sensor frames), every actuator arrival."""

        def __init__(self, *a, **kw):
            super().__init__(*a, **kw)
            self.send_t = []
            self.act_t = {}
            self.latest_tu = -1
            self.arrival = 0.0
            _stamp_arrivals(self)

        def send(self, data):
            self.send_t.append(perf())
            super().send(data)

        def receive(self, timeout_s):
            msgs = super().receive(timeout_s)
            if msgs:
                now = self.arrival
                for m in msgs:
                    if m.get_msgId() == act_id:
                        self.act_t.setdefault(m.time_usec, now)
                        if m.time_usec > self.latest_tu:
                            self.latest_tu = m.time_usec
            return msgs

    class TimedSim(Simulation):
        """Simulation with stamps: whether the period's own answer was in, and the step's wall time."""
        link = None

        def __init__(self, *a, **kw):
            super().__init__(*a, **kw)
            self.on_time = []
            self.step_s = []

        def advance(self):
            self.on_time.append(self.link is not None and self.link.latest_tu == self.time_usec)
            t0 = perf()
            super().advance()
            self.step_s.append(perf() - t0)

    _startup(args, 0)
    cfg = SimConfig(duration_s=args.duration)
    sim = TimedSim(cfg, load_vehicle())
    sim.warm_up()
    link = TimedLink("tcp", "127.0.0.1", args.port)
    sim.link = link
    session = pub = None
    if args.zenoh:
        import zenoh
        session = zenoh.open(telemetry.session_config([], [args.zenoh]))
        pub = telemetry.Publisher(session, "v1", "sim", "truth")
        pub.wait_for_subscriber(15.0)
    scheduling = _loop_ready(args)
    print(f"sim: ready ({scheduling})", file=sys.stderr, flush=True)
    link.accept(60.0)
    try:
        summary = sl.run(sim, link, pub, lockstep=False, speed=args.speed, watchdog_s=2.0)
    finally:
        link.close()
        if session is not None:
            pub.flush()
            session.close()
    tu = [k * sim.ts_us for k in range(len(link.send_t))]
    latency = [link.act_t[t] - s if t in link.act_t else float("nan") for t, s in zip(tu, link.send_t)]
    Path(args.out).write_text(json.dumps({
        "summary": summary, "scheduling": scheduling, "send_t": link.send_t, "latency_s": latency,
        "on_time": sim.on_time, "step_s": sim.step_s, "ts_s": cfg.ts_s}))
    return 0


# ------------------------------------------------------------------------------------------- the autopilot child

def autopilot_child(args) -> int:
    from autopilot import link as al
    from autopilot.flight import Autopilot
    from autopilot.groundphase import AIRBORNE_START, with_params
    from autopilot.laws.params import ControllerParams
    from l1quad import telemetry

    perf = time.perf_counter

    class TimedClient(al.SimClient):
        """SimClient that stamps when each batch of bytes came in and when each actuator message went out."""
        arrival = 0.0
        current_tu = None

        def __init__(self, *a, **kw):
            self.steps_t = []      # (time_usec, sensor arrival, actuator sent)
            super().__init__(*a, **kw)
            _stamp_arrivals(self)

        def send(self, data):
            super().send(data)
            if self.current_tu is not None:
                self.steps_t.append((self.current_tu, self.arrival, perf()))
                self.current_tu = None

    class TimedLoop(al.ControlLoop):
        """ControlLoop that tells the client which sensor time the next actuator message answers."""

        def on_sensor(self, time_usec, imu=None):
            self.sim.current_tu = time_usec
            super().on_sensor(time_usec, imu)
            self.sim.current_tu = None

    _startup(args, 1)
    core = Autopilot(ControllerParams())
    core.warm_up()
    commander = core.commander
    commander.ground.cfg = with_params(commander.ground.cfg, AIRBORNE_START)  # the paper's start, as --arm
    commander.armed = True
    commander.demo()
    session = pub = None
    if args.zenoh:
        import zenoh
        session = zenoh.open(telemetry.session_config([], [args.zenoh]))
        pub = telemetry.Publisher(session, "v1", "autopilot", "control")
        pub.wait_for_subscriber(15.0)
    scheduling = _loop_ready(args)
    sim = TimedClient(f"tcp:127.0.0.1:{args.port}", 60.0)
    if args.cpu is not None:  # as autopilot.__main__ on a CPU of its own (adaptive: it stops spinning at 1x)
        from l1quad import sched
        sim.spin = sched.SpinWait()
    loop = TimedLoop(core, sim, pub)
    try:
        reason = loop.run()
    finally:
        sim.close()
        if session is not None:
            pub.flush()
            session.close()
    Path(args.out).write_text(json.dumps({"reason": reason, "scheduling": scheduling, "steps": sim.steps_t,
                                          "ts_s": core.params.ts_s}))
    return 0


# ------------------------------------------------------------------------------------------- the parent

def _pct(x) -> dict:
    x = np.asarray([v for v in x if v == v], dtype=float)
    if len(x) == 0:
        return {"p50": None, "p99": None, "max": None, "n": 0}
    return {"p50": float(np.percentile(x, 50)), "p99": float(np.percentile(x, 99)), "max": float(np.max(x)),
            "n": int(len(x))}


def measure(duration_s: float, zenoh: bool = True, speed: float = 1.0, warmup_s: float = 1.0, rt: bool = True,
            pin: bool = True, load: int = 0) -> dict:
    """One real-time run of both processes (real-time priority with `rt`, on two CPUs with `pin`, beside `load`
    CPU hogs); the figures of the module docstring (µs)."""
    from l1quad import sched
    port = free_port()
    tmp = Path(tempfile.mkdtemp(prefix="l1quad-rt-"))
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    session = sink = None
    zargs = []
    if zenoh:
        import zenoh as z

        from ground.telemetry_sink import TelemetrySink
        from l1quad import telemetry
        ep = telemetry.endpoint(free_port())
        session = z.open(telemetry.session_config([ep], []))
        sink = TelemetrySink(session)
        zargs = ["--zenoh", ep]
    me = [PY, str(Path(__file__).resolve())]
    sim_cmd = me + ["--role", "sim", "--port", str(port), "--duration", str(duration_s), "--speed", str(speed),
                    "--out", str(tmp / "sim.json")] + zargs
    ap_cmd = me + ["--role", "autopilot", "--port", str(port), "--out", str(tmp / "ap.json")] + zargs
    pair = sched.cpu_pair() if pin else None
    if pair:
        sim_cmd += ["--cpu", str(pair[0])]
        ap_cmd += ["--cpu", str(pair[1])]
    if rt:
        sim_cmd.append("--rt")
        ap_cmd.append("--rt")
    procs = []
    hogs = [subprocess.Popen([PY, "-c", "while 1: pass"]) for _ in range(load)]
    st0 = _cpu_times()
    try:
        sim_p = subprocess.Popen(sim_cmd, cwd=ROOT, env=env, stderr=subprocess.PIPE, text=True)
        procs.append(sim_p)
        while True:  # the simulator listens once it is warm: start the autopilot then
            line = sim_p.stderr.readline()
            if not line or "sim: ready" in line:
                break
        ap_p = subprocess.Popen(ap_cmd, cwd=ROOT, env=env)
        procs.append(ap_p)
        sim_err = sim_p.stderr.read()
        sim_p.wait(duration_s / speed + 120)
        ap_p.wait(60)
    finally:
        st1 = _cpu_times()
        for p in procs + hogs:
            if p.poll() is None:
                p.kill()
                p.wait()
    if sim_p.returncode != 0 or ap_p.returncode != 0:
        raise RuntimeError(f"real-time run failed (sim {sim_p.returncode}, autopilot {ap_p.returncode}):\n"
                           f"{sim_err[-2000:]}")
    simd = json.loads((tmp / "sim.json").read_text())
    apd = json.loads((tmp / "ap.json").read_text())
    ts = simd["ts_s"]
    skip = int(round(warmup_s / ts))
    send_t = np.asarray(simd["send_t"])
    steps = np.asarray(apd["steps"], dtype=float)            # (time_usec, arrival, sent)
    ap_keep = steps[:, 0] >= skip * ts * 1e6 if len(steps) else np.zeros(0, bool)
    sent = steps[ap_keep, 2]
    period = np.diff(sent)
    lat_sim = np.asarray(simd["latency_s"])[skip:]
    on_time = np.asarray(simd["on_time"], dtype=bool)[skip:]
    sim_period = np.diff(send_t[skip:])
    # the two processes' stamps share one clock where perf_counter is CLOCK_MONOTONIC (Linux): split the latency
    shared = "CLOCK_MONOTONIC" in time.get_clock_info("perf_counter").implementation
    split = {}
    if shared and len(steps):
        k = np.rint(steps[ap_keep, 0] / (ts * 1e6)).astype(int)
        ok = k < len(send_t)
        k, st = k[ok], steps[ap_keep][ok]
        back = send_t[k] + np.asarray(simd["latency_s"])[k]
        split = {"sim_to_autopilot_us": _pct((st[:, 1] - send_t[k]) * 1e6),
                 "autopilot_to_sim_us": _pct((back - st[:, 2]) * 1e6)}
    result = {
        "duration_s": duration_s, "speed": speed, "zenoh": zenoh, "warmup_s": warmup_s, "ts_s": ts,
        "sim_steps": simd["summary"]["steps"], "autopilot_steps": len(steps),
        "autopilot_period_error_us": _pct(np.abs(period - ts / speed) * 1e6),
        "autopilot_overruns": int(np.sum(period > 1.5 * ts / speed)),
        "autopilot_step_latency_us": _pct((steps[ap_keep, 2] - steps[ap_keep, 1]) * 1e6),
        "sensor_to_actuator_latency_us": _pct(lat_sim * 1e6),
        "missed_deadlines": int(np.sum(~on_time)), "periods": int(len(on_time)),
        "unanswered_periods": int(np.sum(~np.isfinite(lat_sim))),
        "sim_period_error_us": _pct(np.abs(sim_period - ts / speed) * 1e6),
        "sim_step_us": _pct(np.asarray(simd["step_s"])[skip:] * 1e6),
        "stale_actuator_messages": simd["summary"].get("stale_actuator_messages"),
        "steal_pct": _steal_pct(st0, st1), "busy_pct": _busy_pct(st0, st1), "cpu_hogs": load,
        "scheduling": {"sim": simd.get("scheduling"), "autopilot": apd.get("scheduling")},
    }
    result.update(split)
    if sink is not None:
        deadline = time.monotonic() + 10
        while time.monotonic() < deadline and (len(sink.truth) < result["sim_steps"]
                                               or len(sink.control) < len(steps)):
            time.sleep(0.05)
        result.update(truth_samples=len(sink.truth), control_samples=len(sink.control))
        sink.close()
        session.close()
    return result


def print_table(r: dict, file=sys.stdout) -> None:
    def row(name, d, unit="µs"):
        if d["p50"] is None:
            print(f"  {name:44s} {'-':>9s}", file=file)
            return
        print(f"  {name:44s} {d['p50']:9.1f} {d['p99']:9.1f} {d['max']:9.1f}  {unit}", file=file)
    print(f"real time x{r['speed']:g}, {r['duration_s']:g} s, Zenoh {'on' if r['zenoh'] else 'off'} "
          f"(first {r['warmup_s']:g} s left out)" +
          (f", CPU steal {r['steal_pct']:.0f} %" if r.get("steal_pct") is not None else "") +
          (f", CPUs {r['busy_pct']:.0f} % busy" if r.get("busy_pct") is not None else "") +
          f", {r.get('cpu_hogs', 0)} CPU hogs beside", file=file)
    sch = r.get("scheduling") or {}
    print(f"  scheduling: simulator {sch.get('sim')}; autopilot {sch.get('autopilot')}", file=file)
    print(f"  {'':44s} {'p50':>9s} {'p99':>9s} {'max':>9s}", file=file)
    row("autopilot 100 Hz loop period error", r["autopilot_period_error_us"])
    row("autopilot step (sensor in -> actuator out)", r["autopilot_step_latency_us"])
    row("sensor-to-actuator latency at the simulator", r["sensor_to_actuator_latency_us"])
    if "sim_to_autopilot_us" in r:
        row("  of which: sensors sent -> in at autopilot", r["sim_to_autopilot_us"])
        row("  autopilot step (as above)", r["autopilot_step_latency_us"])
        row("  actuator sent -> read by the simulator", r["autopilot_to_sim_us"])
    row("simulator period error", r["sim_period_error_us"])
    row("simulator step (integration + disturbances)", r["sim_step_us"])
    print(f"  missed deadlines: {r['missed_deadlines']} of {r['periods']} periods "
          f"(unanswered: {r['unanswered_periods']}); autopilot periods > 1.5 T_s: {r['autopilot_overruns']}; "
          f"steps: sim {r['sim_steps']}, autopilot {r['autopilot_steps']}", file=file)
    if "truth_samples" in r:
        print(f"  telemetry received: {r['truth_samples']} truth, {r['control_samples']} control samples", file=file)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--duration", type=float, default=90.0, help="simulated seconds (default 90)")
    ap.add_argument("--speed", type=float, default=1.0, help="real-time factor (default 1)")
    ap.add_argument("--warmup", type=float, default=1.0, help="seconds left out of the statistics (default 1)")
    ap.add_argument("--no-zenoh", action="store_true", help="no telemetry publishing")
    ap.add_argument("--json", help="write the figures to this file")
    ap.add_argument("--role", choices=("sim", "autopilot"), help=argparse.SUPPRESS)
    ap.add_argument("--port", type=int, help=argparse.SUPPRESS)
    ap.add_argument("--out", help=argparse.SUPPRESS)
    ap.add_argument("--load", type=int, default=0, metavar="N", help="run N CPU hogs beside (default 0)")
    ap.add_argument("--no-rt", action="store_true", help="no real-time priority for the two processes")
    ap.add_argument("--no-pin", action="store_true", help="do not pin the two processes to two CPUs")
    ap.add_argument("--zenoh", help=argparse.SUPPRESS)
    ap.add_argument("--cpu", type=int, help=argparse.SUPPRESS)
    ap.add_argument("--rt", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.role == "sim":
        return sim_child(args)
    if args.role == "autopilot":
        return autopilot_child(args)
    if args.duration <= 0 or args.speed <= 0:
        ap.error("--duration and --speed must be > 0")
    r = measure(args.duration, zenoh=not args.no_zenoh, speed=args.speed, warmup_s=args.warmup, rt=not args.no_rt,
                pin=not args.no_pin, load=args.load)
    print_table(r)
    if args.json:
        Path(args.json).write_text(json.dumps({"realtime": r}, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
