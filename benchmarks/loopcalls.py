"""Where a lockstep period goes across the processes: the wall time of each call of the period, measured inside the
running simulator and autopilot of `l1quad run`, beside the same calls timed alone in a loop.

Run: .venv/bin/python benchmarks/loopcalls.py            (the 90 s wind, L1-NFTSTC, across the processes)
     options: --scenario NAME, --controller NAME, --duration S, --set KEY=VALUE (repeatable), --json FILE

How: `l1quad run` is started with a `sitecustomize` module of this script's own on PYTHONPATH (written into a
temporary folder; the product has no such hook). In the simulator and the autopilot processes it wraps the calls
of `CALLS` with a `time.perf_counter_ns` timer once their module is imported, and writes the totals to a file per
process. Each wrapper costs about half a microsecond, which the figures include.

Figures, per process: each call's µs per call and per period (calls x µs / periods) and its share of the period.
`serial` marks the calls between the message's arrival and the answer's send, the lockstep's critical path; the
others run while the peer works (`send` holds the .tlog's writing after the bytes went out). `alone` is the same
call repeated in a loop of this process on a vehicle built from the same scenario (benchmarks/lockstep.py's
figures are of this kind): the ratio in the loop over alone is what the period's interleaving costs (caches,
branch predictors, the spinning wait's syscalls between two periods). Compare revisions by running this script on
each in turn, in the same minutes; docs/speed.md ("Across the processes") reads the figures.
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

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

# process -> (the module whose import installs the timers, [(module, attribute path, label, serial)]); the first
# entry of each is called once a period (the simulator's `_Run.period`, the lockstep's period; the autopilot's
# `ControlLoop.feed` of a bundle); a label that starts with spaces is part of the call above it
CALLS = {
    "sim": ("sitl.link", [
        ("sitl.link", "_Run.period", "period", False),
        ("sitl.link", "_Run._await", "wait for the answer (the autopilot's work and two hops)", False),
        ("sitl.link", "_Run._dispatch", "answer parsed and applied", True),
        ("sitl.sim", "_advance", "plant, wind, next inputs (kernel)", True),
        ("sitl.sim", "Simulation.diverged", "divergence check", True),
        ("l1quad.vehicletime", "VehicleTime.bundle", "vehicle-time slot", True),
        ("sitl.messages", "MessageBuilder.sensor_frames", "bundle built", True),
        ("sitl.messages", "_encode", "  of it: the encoding kernel", False),
        ("l1quad.transport", "Channel.send_bytes", "bundle sent", True),
        ("sitl.link", "SimLink._log", ".tlog written (after the send)", False),
        ("sitl.sim", "Simulation.fill_truth", "truth sample", False),
        ("l1quad.telemetry", "Publisher.put", "telemetry put", False),
    ]),
    "autopilot": ("autopilot.link", [
        ("autopilot.link", "ControlLoop.feed", "a bundle fed (all below but the waits)", False),
        ("autopilot.link", "SimClient.receive_bytes", "wait for the bundle (the simulator's work and two hops)",
         False),
        ("l1quad.mavlink.reader", "FrameReader.read", "bundle read (kernel)", True),
        ("autopilot.fastpath.step", "ProcessStep.bundle", "steady bundle read and stepped (one kernel)", True),
        ("autopilot.flight", "Autopilot.odometry", "ODOMETRY taken (a bundle not stepped so)", True),
        ("autopilot.flight", "Autopilot.step", "control step (likewise)", True),
        ("autopilot.flight", "Autopilot._step_vehicles", "  of it: modes, failsafes, reference (per vehicle)", False),
        ("autopilot.link", "actuator_payload", "answer packed", True),
        ("autopilot.link", "SimClient.send", "answer sent", True),
        ("autopilot.gcs.server", "GcsServer.after_step", "GCS streams after the step", False),
        ("autopilot.flightlog", "FlightLogger.step", "flight log row", False),
        ("l1quad.telemetry", "Publisher.put", "telemetry put", False),
        ("autopilot.gcs.server", "GcsServer.serve", "GCS links served (every 5 ms)", False),
    ]),
}

HOOK = r'''
"""benchmarks/loopcalls.py's timers (written by it; not part of the product)."""
import atexit, importlib, json, os, sys, time

_CFG = json.loads(os.environ["L1Q_LOOPCALLS"])
_TRIGGERS = {trigger: role for role, (trigger, _calls) in _CFG["calls"].items()}
_ROLE = None  # the process's role: the first trigger module it imports (`python -m sitl` or `-m autopilot`)
_ACC = {}
_pc = time.perf_counter_ns


def _dump():
    if _ACC:
        with open(os.path.join(_CFG["out"], f"{_ROLE}-{os.getpid()}.json"), "w") as fh:
            json.dump(_ACC, fh)


def _wrap(owner, name, label, first):
    f = getattr(owner, name)

    def timed(*a, **k):
        t0 = _pc()
        try:
            return f(*a, **k)
        finally:
            e = _ACC.setdefault(label, [0, 0])
            e[0] += _pc() - t0
            e[1] += 1
            if first and e[1] % 1000 == 0:  # the processes may end without atexit (terminated by the ground)
                _dump()
    setattr(owner, name, timed)


def _install():
    for k, (module, path, label, _serial) in enumerate(_CFG["calls"][_ROLE][1]):
        owner = importlib.import_module(module)
        *outer, name = path.split(".")
        for part in outer:
            owner = getattr(owner, part)
        _wrap(owner, name, label, k == 0)


class _After:
    """Installs the timers once the trigger module's import has finished."""
    def find_spec(self, fullname, path, target=None):
        global _ROLE
        if fullname not in _TRIGGERS:
            return None
        sys.meta_path.remove(self)
        _ROLE = _TRIGGERS[fullname]
        spec = importlib.util.find_spec(fullname)
        run = spec.loader.exec_module

        def exec_module(module):
            run(module)
            _install()
        spec.loader.exec_module = exec_module
        return spec


import importlib.util
sys.meta_path.insert(0, _After())
atexit.register(_dump)
'''


def run_timed(args) -> dict:
    """`l1quad run` with the timers; {process: {label: (total ns, calls)}}, and the run's row."""
    out = Path(tempfile.mkdtemp(prefix="l1quad-loopcalls-"))
    hook = out / "hook"
    hook.mkdir()
    (hook / "sitecustomize.py").write_text(HOOK)
    env = dict(os.environ, L1Q_LOOPCALLS=json.dumps({"out": str(out), "calls": CALLS}),
               PYTHONPATH=os.pathsep.join([str(hook), str(ROOT), os.environ.get("PYTHONPATH", "")]))
    cmd = [str(Path(sys.executable).with_name("l1quad")), "run", args.scenario, "--controller", args.controller,
           "--out", str(out / "run"), "--no-plots", "--quiet", "--duration", f"{args.duration:g}"]
    for s in args.set:
        cmd += ["--set", s]
    subprocess.run(cmd, check=True, env=env, stdout=subprocess.DEVNULL)
    timed = {}
    for role, (_trigger, calls) in CALLS.items():  # the process of each role that ran the periods
        found = [json.loads(p.read_text()) for p in out.glob(f"{role}-*.json")]
        found = [f for f in found if calls[0][2] in f]
        if found:
            timed[role] = max(found, key=lambda f: f[calls[0][2]][1])
    row = json.loads((out / "run" / "results.json").read_text())["runs"][0]
    return {"calls": timed, "row": row}


def per_call_alone(args) -> dict:
    """µs per call of the simulator's kernels and the bundle, repeated in a loop of this process (best of 7)."""
    from ground import scenario as scen
    from l1quad.mavlink.mav import SIM_COMPONENT, SYSTEM_ID, Endpoint
    from sitl import messages
    from sitl.sim import Simulation

    sc = scen.load(args.scenario, list(args.set), duration_s=args.duration)
    sim = Simulation(sc.sim, sc.vehicle)
    messages.warm_up(sim)
    builder = messages.MessageBuilder(sim, Endpoint(SYSTEM_ID, SIM_COMPONENT), sc.faults)

    def best(f, n=2000):
        times = []
        for _ in range(7):
            t0 = time.perf_counter_ns()
            for _ in range(n):
                f()
            times.append((time.perf_counter_ns() - t0) / n / 1e3)
        return min(times)
    return {"plant, wind, next inputs (kernel)": best(sim.advance, 500),
            "bundle built": best(lambda: builder.sensor_frames(False)),
            "divergence check": best(sim.diverged)}


def report(res: dict, alone: dict) -> None:
    sim = res["calls"].get("sim")
    if not sim or CALLS["sim"][1][0][2] not in sim:
        print("no figures from the simulator (did the run start?)")
        return
    periods, ns = sim[CALLS["sim"][1][0][2]][1], sim[CALLS["sim"][1][0][2]][0]
    period_us = ns / periods / 1e3
    print(f"lockstep period (the simulator's): {period_us:.1f} µs, {periods} periods; shares are of it")
    total_serial = 0.0
    for role, (_trigger, calls) in CALLS.items():
        got = res["calls"].get(role)
        if not got:
            print(f"{role}: no figures (did the process start?)")
            continue
        print(f"{role}:")
        print(f"  {'call':58s} {'µs/call':>8s} {'µs/period':>9s} {'share':>6s} {'alone':>6s}")
        serial = 0.0
        for _m, _p, label, is_serial in calls[int(role == "sim"):]:
            if label not in got:
                continue
            ns, n = got[label]
            per = ns / periods / 1e3
            serial += per if is_serial else 0.0
            a = alone.get(label) if role == "sim" else None
            print(f"  {label[:56] + (' *' if is_serial else ''):58s} {ns / n / 1e3:8.2f} {per:9.2f} "
                  f"{100 * per / period_us:5.1f}% {'' if a is None else f'{a:6.2f}'}")
        print(f"  serial calls (*), µs per period: {serial:.1f}")
        total_serial += serial
    print(f"both processes' serial calls: {total_serial:.1f} µs of the period's {period_us:.1f} (the rest: the hops, "
          "the Python between the calls, the timers)")
    row = res["row"]
    print(f"run: {row['sim_time_s']:g} s simulated, flight {row['loop_wall_time_s']:.2f} s "
          f"({row['real_time_factor']:.1f}x with the timers), ISE {row['ise']:.6f}")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--scenario", default="wind")
    ap.add_argument("--controller", default="l1-nftstc")
    ap.add_argument("--duration", type=float, default=90.0)
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    ap.add_argument("--json", type=Path)
    args = ap.parse_args(argv)
    res = run_timed(args)
    alone = per_call_alone(args)
    report(res, alone)
    if args.json:
        args.json.write_text(json.dumps({"loop": res, "alone_us": alone}, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
