"""Mission transfer times over loopback with the tests' in-process vehicle (tests/test_mission_protocol.py): how
soon a lossy upload recovers by retransmission and how soon the vehicle cancels one whose item never arrives.

Run: .venv/bin/python benchmarks/mission_transfer.py [--repeat 5] [--json FILE]

These were wall-clock assertions in the tests (< 8 s and < 4 s); the tests now check the outcome only (the mission
stored, the cancel with its reason) and these figures are printed here instead: median and max seconds.
"""
from __future__ import annotations

import argparse
import collections
import json
import statistics
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path[:0] = [str(ROOT), str(ROOT / "tests")]

from ground.station.mavclient import MavClient, MissionError
from l1quad.mavlink.mission import MISSION
from test_mission_protocol import TinyVehicle, plan


def _timed(drop, items) -> float:
    """Seconds from the upload's start to its end (stored or refused), against a fresh vehicle."""
    client = MavClient(local=("127.0.0.1", 0))
    veh = TinyVehicle(gcs=client.local_address, drop=drop)
    veh.start()
    try:
        client.wait_heartbeat(3.0)
        t0 = time.perf_counter()
        try:
            client.upload(items, MISSION, timeout=10)
        except MissionError:
            pass
        return time.perf_counter() - t0
    finally:
        veh.stop()
        client.close()


def lossy_upload() -> float:
    """6 items with a MISSION_REQUEST_INT, a MISSION_ITEM_INT and the MISSION_ACK each lost once."""
    dropped = collections.Counter()
    lost = {("out", "MISSION_REQUEST_INT", 0), ("in", "MISSION_ITEM_INT", 2), ("out", "MISSION_ACK", 0)}

    def drop(direction, m):
        key = (direction, m.get_type(), getattr(m, "seq", getattr(m, "type", None)))
        if key in lost and dropped[key] == 0:
            dropped[key] += 1
            return True
        return False
    return _timed(drop, plan(6))


def cancelled_upload() -> float:
    """3 items, item 1 never arriving: the vehicle's cancel."""
    return _timed(lambda d, m: d == "in" and m.get_type() == "MISSION_ITEM_INT" and m.seq == 1, plan(3))


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--json", type=Path)
    args = ap.parse_args()
    figures = {}
    for name, fn in (("lossy_upload_s", lossy_upload), ("cancelled_upload_s", cancelled_upload)):
        runs = [fn() for _ in range(args.repeat)]
        figures[name] = {"median": statistics.median(runs), "max": max(runs)}
        print(f"{name:20} median {figures[name]['median']:.3f} s   max {figures[name]['max']:.3f} s   "
              f"({args.repeat} runs)")
    if args.json:
        args.json.write_text(json.dumps(figures, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
