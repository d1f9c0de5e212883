"""Long fuzz of every MAVLink input (the test suite runs a CI-sized version: tests/test_fuzz.py).

Run: .venv/bin/python benchmarks/fuzz.py                 (60 s, coverage-guided with atheris if installed)
     .venv/bin/python benchmarks/fuzz.py --seconds 600 --json out/fuzz.json
     .venv/bin/pip install atheris                       (the coverage-guided engine; otherwise hypothesis)

Targets, each fed the same input bytes:
* the autopilot's GCS input: `Endpoint.parse` of a GCS link, then `GcsServer.handle` of every decoded message
  (parameters, missions, fences, commands): it must never raise and never reach its catch-all (`bad_commands`);
* the simulator's actuator input: `Endpoint.parse` of the sim link, then `ActuatorInput.apply`: rotor commands
  must stay finite and in [0, omega_max];
* the autopilot's state input: `Endpoint.parse` of the sim client, then `measurement_from_odometry`: a ValueError
  or a finite measurement, nothing else.
Inputs are random bytes, and (so the fuzzer reaches the handlers, not only the CRC check) valid frames of the
messages each input decodes, built from the input bytes with pymavlink, then truncated or bit-flipped by it.
Prints executions, executions per second, distinct messages reached and findings (a finding is an exception
with its input saved to --crash-dir).
"""
from __future__ import annotations

import argparse
import json
import math
import os
import struct
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

os.environ.setdefault("MAVLINK20", "1")


def _import_targets():
    """Our modules under test (imported late, so that atheris can instrument them and only them)."""
    global Autopilot, GcsServer, measurement_from_odometry, ControllerParams, MAV, Endpoint, ActuatorInput
    global SimConfig, Simulation, load_vehicle
    from autopilot.flight import Autopilot
    from autopilot.gcs.server import GcsServer
    from autopilot.link import measurement_from_odometry
    from autopilot.laws.params import ControllerParams
    from l1quad.mavlink.mav import MAV, Endpoint
    from sitl.link import ActuatorInput
    from sitl.config import SimConfig
    from sitl.sim import Simulation
    from sitl.plant.vehicle import load_vehicle

GCS_KINDS = ("COMMAND_LONG", "COMMAND_INT", "PARAM_SET", "PARAM_REQUEST_READ", "PARAM_REQUEST_LIST",
             "MISSION_COUNT", "MISSION_ITEM_INT", "MISSION_REQUEST_INT", "MISSION_REQUEST_LIST", "MISSION_ACK",
             "MISSION_CLEAR_ALL", "HEARTBEAT", "PING")


class Targets:
    """The three inputs, with the state they keep between inputs (as a running process would)."""

    def __init__(self):
        self.gcs = GcsServer([("127.0.0.1", 9)], Autopilot(ControllerParams()), log=lambda s: None)
        self.link = self.gcs.links[0]
        self.sim = Simulation(SimConfig(duration_s=1.0), load_vehicle())
        self.act = ActuatorInput(800.0)
        self.sim_ep = Endpoint(1, 1)
        self.state_ep = Endpoint(1, 1)
        self.client = Endpoint(255, 190)
        self.mav1 = MAV.MAVLink(None, srcSystem=255, srcComponent=190)
        self.reached: set[str] = set()

    def frames_from(self, data: bytes) -> bytes:
        """Valid frames whose fields come from `data` (so that the handlers, not only the CRC, are fuzzed)."""
        if len(data) < 8:
            return b""
        pad = data + bytes(64)
        f = struct.unpack_from("<7f", pad, 1)
        i = struct.unpack_from("<iH", pad, 29)
        kind = GCS_KINDS[data[0] % len(GCS_KINDS)]
        C = MAV
        u16 = i[1]
        msg = {
            "COMMAND_LONG": lambda: C.MAVLink_command_long_message(1, 1, u16, 0, *f),
            "COMMAND_INT": lambda: C.MAVLink_command_int_message(1, 1, data[5] % 40, u16, 0, 0, *f[:4], i[0], i[0],
                                                               f[6]),
            "PARAM_SET": lambda: C.MAVLink_param_set_message(1, 1, bytes(pad[35:51]).split(b"\0")[0][:16] or b"X",
                                                           f[0], data[6] % 12),
            "PARAM_REQUEST_READ": lambda: C.MAVLink_param_request_read_message(1, 1, bytes(pad[35:51])[:16],
                                                                             i[0] % 400 - 1),
            "PARAM_REQUEST_LIST": lambda: C.MAVLink_param_request_list_message(1, 1),
            "MISSION_COUNT": lambda: C.MAVLink_mission_count_message(1, 1, u16, data[3] % 4),
            "MISSION_ITEM_INT": lambda: C.MAVLink_mission_item_int_message(1, 1, u16 % 8, data[4] % 40, u16,
                                                                         data[5] % 2, 1, *f[:4], i[0], i[0], f[6],
                                                                         data[3] % 4),
            "MISSION_REQUEST_INT": lambda: C.MAVLink_mission_request_int_message(1, 1, u16, data[3] % 4),
            "MISSION_REQUEST_LIST": lambda: C.MAVLink_mission_request_list_message(1, 1, data[3] % 4),
            "MISSION_ACK": lambda: C.MAVLink_mission_ack_message(1, 1, data[4] % 32, data[3] % 4),
            "MISSION_CLEAR_ALL": lambda: C.MAVLink_mission_clear_all_message(1, 1, data[3] % 4),
            "HEARTBEAT": lambda: C.MAVLink_heartbeat_message(data[3] % 40, 8, 0, 0, 0, 3),
            "PING": lambda: C.MAVLink_ping_message(i[0] & 0xFFFFFFFF, u16, 0, 0),
        }[kind]()
        # MAVLink 1 and 2 mixed: every other input as a MAVLink 1 frame (extensions dropped, as v1 does)
        frame = bytearray(msg.pack(self.mav1, force_mavlink1=True) if data[2] & 1 else self.client.pack(msg))
        if data[7] & 3 == 1 and frame:  # bit flip
            frame[data[6] % len(frame)] ^= 1 << (data[5] % 8)
        elif data[7] & 3 == 2:  # truncation
            frame = frame[: data[6] % max(1, len(frame))]
        return bytes(frame)

    def run(self, data: bytes) -> None:
        """One input through every target; raises on a finding."""
        framed = self.frames_from(data)
        for chunk in (data, framed):
            for m in self.link.endpoint.parse(chunk):
                self.reached.add(m.get_type())
                self.gcs.handle(self.link, m, ("127.0.0.1", 9))
            if self.gcs.bad_commands:
                raise AssertionError(f"GcsServer.handle reached its catch-all on {chunk!r}")
            for m in self.sim_ep.parse(chunk):
                if m.get_msgId() == MAV.MAVLINK_MSG_ID_HIL_ACTUATOR_CONTROLS:
                    self.act.apply(m, self.sim)
                    cmd = self.sim.inputs[0:4]
                    if not all(math.isfinite(c) and 0.0 <= c <= 800.0 for c in cmd):
                        raise AssertionError(f"rotor command {cmd} from {chunk!r}")
            for m in self.state_ep.parse(chunk):
                if m.get_msgId() == MAV.MAVLINK_MSG_ID_ODOMETRY:
                    try:
                        meas = measurement_from_odometry(m)
                    except ValueError:
                        continue
                    vals = [v for part in meas if part is not None for v in part]
                    if not all(math.isfinite(v) for v in vals):
                        raise AssertionError(f"non-finite measurement from {chunk!r}")


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--seconds", type=float, default=60.0, help="fuzzing time (default 60 s)")
    p.add_argument("--engine", choices=("auto", "atheris", "hypothesis"), default="auto")
    p.add_argument("--crash-dir", default="out/fuzz-crashes", help="where inputs that raised are saved")
    p.add_argument("--json", help="write the figures to this file")
    args = p.parse_args(argv)
    engine = args.engine
    if engine == "auto":
        try:
            import atheris  # noqa: F401
            engine = "atheris"
        except ImportError:
            engine = "hypothesis"
    if engine == "atheris":
        import atheris
        # the numba kernels stay uninstrumented: numba compiles their bytecode, which must stay its own
        with atheris.instrument_imports(include=["l1quad", "autopilot", "sitl"],
                                        exclude=["autopilot.laws.control", "sitl.plant.dynamics",
                                                 "sitl.environment.wind", "sitl.sim"]):
            _import_targets()
    else:
        _import_targets()
    targets = Targets()
    stats = {"executions": 0, "findings": 0}
    crash_dir = Path(args.crash_dir)
    t0 = time.perf_counter()

    def one(data: bytes) -> None:
        stats["executions"] += 1
        try:
            targets.run(data)
        except Exception as exc:  # noqa: BLE001 - a finding: keep the input
            stats["findings"] += 1
            crash_dir.mkdir(parents=True, exist_ok=True)
            (crash_dir / f"finding-{stats['findings']}.bin").write_bytes(data)
            print(f"finding {stats['findings']}: {type(exc).__name__}: {exc}"[:300], file=sys.stderr)
            targets.gcs.bad_commands = 0
        if stats["executions"] % 20000 == 0:
            el = time.perf_counter() - t0
            print(f"fuzz: {stats['executions']} executions in {el:.0f} s, {len(targets.reached)} message types",
                  file=sys.stderr, flush=True)

    def finish() -> int:
        el = time.perf_counter() - t0
        figures = {"engine": engine, "seconds": round(el, 1), "executions": stats["executions"],
                   "executions_per_s": round(stats["executions"] / el), "findings": stats["findings"],
                   "message_types_reached": sorted(targets.reached),
                   "bad_packets_counted": targets.link.endpoint.bad_packets + targets.sim_ep.bad_packets
                   + targets.state_ep.bad_packets}
        print(f"fuzz ({engine}): {figures['executions']} executions in {el:.0f} s ({figures['executions_per_s']}/s);"
              f" {len(targets.reached)} message types reached; {figures['bad_packets_counted']} bad packets "
              f"counted; findings: {figures['findings']}", flush=True)
        if args.json:
            Path(args.json).parent.mkdir(parents=True, exist_ok=True)
            Path(args.json).write_text(json.dumps(figures, indent=2))
        return 1 if figures["findings"] else 0

    if engine == "atheris":
        def timed(data: bytes) -> None:
            one(data)
            if time.perf_counter() - t0 > args.seconds:
                sys.stderr.flush()
                os._exit(finish())  # libFuzzer's own time limit would exit from C, before our figures

        atheris.Setup([sys.argv[0], "-max_len=600", "-print_final_stats=0"], timed)
        atheris.Fuzz()
    from hypothesis import HealthCheck, given, settings, strategies as st

    @settings(max_examples=5000, deadline=None, database=None, suppress_health_check=list(HealthCheck))
    @given(st.binary(max_size=600))
    def fuzz(data):
        one(data)
    while time.perf_counter() - t0 < args.seconds:
        fuzz()
    return finish()



if __name__ == "__main__":
    sys.exit(main())
