"""The soak: a scenario flown across the processes while a hostile GCS floods the vehicle, with an
impaired simulator link. `benchmarks/soak.py` runs it and prints the figures; tests/test_soak.py asserts them.

Accounting: the hostile GCS has a GCS link of its own (`--gcs`), so every datagram that link receives is
hostile: each is counted once by the autopilot, as a bad packet, an unknown-id packet or a decoded (absurd,
refused) message, or else the kernel dropped it for a full receive buffer (SO_RXQ_OVFL).
"""
from __future__ import annotations

import time
from pathlib import Path

from ground import scenario as scen
from testing.hostile import CORRUPT, HostileGcs
from ground.run import run_processes


def run_soak(out_dir: Path, *, scenario: str = "wind", controller: str = "nftstc", datagrams: int = 100_000,
             rate_hz: float = 20_000.0, speed: float = 10.0, sets=("faults.sim_link.loss=0.05",
                                                                   "faults.sim_link.latency_ms=20"), seed: int = 1):
    """Fly `scenario` (lockstep paced at `speed`) with the sim link impaired by `sets` while `datagrams` hostile
    datagrams go to a GCS link of the vehicle. Returns (figures dict, the run's result row)."""
    sc = scen.load(scenario, sets=list(sets))
    fuzzer = HostileGcs(seed=seed, count=datagrams, rate_hz=rate_hz)
    t0 = time.perf_counter()
    try:
        row, _, _ = run_processes(sc, controller, Path(out_dir) / f"{sc.name}-{controller}-soak", speed=speed,
                                  paced=True, extra_gcs=[fuzzer.port], during=lambda: fuzzer.start() and None)
    finally:
        fuzzer.stop()
    wall = time.perf_counter() - t0
    link = next(g for g in row.get("gcs_links", []) if g["remote"].endswith(f":{fuzzer.port}"))
    sent_corrupt = sum(fuzzer.sent[k] for k in CORRUPT)
    figures = {
        "scenario": sc.name, "controller": controller, "sets": list(sets), "speed": speed,
        "hostile_sent": fuzzer.total, "hostile_sent_by_kind": dict(fuzzer.sent), "hostile_send_wall_s": fuzzer.wall_s,
        "hostile_error": repr(fuzzer.error) if fuzzer.error else None,
        "received": link["datagrams"], "kernel_dropped": link["kernel_dropped"],
        "counted_bad": link["bad_packets"], "counted_unknown": link["unknown_packets"],
        "counted_messages": link["messages"], "sent_corrupt": sent_corrupt, "sent_absurd": fuzzer.sent["absurd"],
        "flight_samples": row["samples"], "ise": row["ise"], "iae": row["iae"], "diverged": row["diverged"],
        "sim_link": row.get("sim_link"), "wall_s": wall,
    }
    return figures, row
