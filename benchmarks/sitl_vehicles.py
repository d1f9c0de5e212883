"""Several `l1quad sitl` vehicles on one machine: each vehicle clock's rate, second by second, as a ground station
sees it (ATTITUDE.time_boot_ms over the wall clock), and a stall's aftermath.

Run: .venv/bin/python benchmarks/sitl_vehicles.py                  (three vehicles at x6, x16 and x16 for 12 s)
     options: --speeds A,B,...  --seconds S  --stall S (vehicle 0's autopilot stopped for S seconds first, SIGSTOP,
              then its clock's rate per half second after it: a paced lockstep makes up at most
              l1quad.vehicletime.CATCH_UP_S of the lost time)  --json FILE

Each vehicle's processes take real-time priority where permitted and are pinned one per CPU, as `l1quad sitl`
places them; on two CPUs three vehicles share each CPU. A vehicle whose clock runs far below its --speed in some
second was starved there by the others (the figure to read: the lowest second of each vehicle).
"""
from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))


def _rates(samples, window_s: float) -> list[float]:
    """The clock's rate (vehicle s per wall s) over consecutive windows of the (wall s, time_boot_ms) samples."""
    out, j = [], 0
    while j < len(samples):
        k = j
        while k < len(samples) and samples[k][0] - samples[j][0] < window_s:
            k += 1
        if k < len(samples):
            out.append((samples[k][1] - samples[j][1]) / 1000.0 / (samples[k][0] - samples[j][0]))
        j = k
    return out


def _autopilot_pid(sitl) -> int:
    """The process id of the autopilot of `sitl` (a testing.sitlproc.SitlProcess): the one on its simulator port."""
    out = subprocess.run(["pgrep", "-f", f"autopilot --sim .*:{sitl.sim_port}"], capture_output=True, text=True)
    return int(out.stdout.split()[0])


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--speeds", default="6,16,16", help="one --speed per vehicle (default 6,16,16)")
    ap.add_argument("--seconds", type=float, default=12.0, help="wall seconds measured (default 12)")
    ap.add_argument("--stall", type=float, default=0.0, help="stop vehicle 0's autopilot this long first (s)")
    ap.add_argument("--json", type=Path, help="write the figures here")
    args = ap.parse_args(argv)
    from pymavlink import mavutil
    from testing.sitlproc import SitlProcess, free_udp_port

    speeds = [float(x) for x in args.speeds.split(",")]
    vehicles, links = [], []
    try:
        for i, speed in enumerate(speeds):
            port = free_udp_port()
            vehicles.append(SitlProcess([port], speed=speed, instance=i).start())
            links.append(mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}"))
        for link in links:
            if link.recv_match(type="ATTITUDE", blocking=True, timeout=60) is None:
                print("a vehicle sent no ATTITUDE within 60 s", file=sys.stderr)
                return 1
        out = {"speeds": speeds}
        pid = _autopilot_pid(vehicles[0]) if args.stall > 0 else None
        if pid is not None:
            os.kill(pid, signal.SIGSTOP)
            time.sleep(args.stall)
        for link in links:  # what they sent before (unread, buffered): not this measurement's
            while link.recv_match(blocking=False) is not None:
                pass
        if pid is not None:
            os.kill(pid, signal.SIGCONT)
        samples = [[] for _ in speeds]
        end = time.time() + args.seconds
        while time.time() < end:
            for i, link in enumerate(links):
                m = link.recv_match(type="ATTITUDE", blocking=False)
                while m is not None:
                    samples[i].append((time.time(), m.time_boot_ms))
                    m = link.recv_match(type="ATTITUDE", blocking=False)
            time.sleep(0.005)
        if args.stall > 0:
            out["after_stall_half_seconds"] = _rates(samples[0], 0.5)
            print(f"vehicle 0 after a {args.stall:g} s stall, x per half second: "
                  + " ".join(f"{r:.1f}" for r in out["after_stall_half_seconds"]))
        out["vehicles"] = []
        for i, (speed, s) in enumerate(zip(speeds, samples)):
            rates = _rates(s, 1.0)
            out["vehicles"].append({"speed": speed, "per_second": rates, "lowest": min(rates, default=0.0)})
            print(f"vehicle {i} at --speed {speed:g}: lowest second x{min(rates, default=0.0):.2f}, "
                  f"{len(rates)} seconds: " + " ".join(f"{r:.2f}" for r in rates))
        if args.json:
            args.json.write_text(json.dumps(out, indent=1))
    finally:
        for v in vehicles:
            v.stop()
    return 0


if __name__ == "__main__":
    sys.exit(main())
