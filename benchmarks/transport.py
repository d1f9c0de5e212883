"""The floor of one lockstep hop: a ping-pong of simulator-sized messages between two processes on loopback, each
pinned to a CPU of its own and reading without blocking as `l1quad.sched.SpinWait` does, for TCP (the simulator
link `l1quad run` uses, as PX4's), UDP and a Unix stream socket.

Run: .venv/bin/python benchmarks/transport.py     (options: --rounds N, --repeat N (best of N), --json FILE)

Figures per transport: the round trip (µs: a 250-byte bundle one way, a 60-byte answer back, i.e. what one lockstep
period pays besides both processes' work) and the mean cost of one send() on each side (µs). On a 2-core machine
with other load, read the ratios between transports measured in the same run.
"""
from __future__ import annotations

import argparse
import json
import os
import socket
import sys
import time
from pathlib import Path

BUNDLE, ANSWER = b"x" * 250, b"y" * 60


def _pair(kind: str):
    """Two connected sockets of `kind` on loopback."""
    if kind == "unix":
        return socket.socketpair(socket.AF_UNIX, socket.SOCK_STREAM)
    if kind == "udp":
        a, b = (socket.socket(socket.AF_INET, socket.SOCK_DGRAM) for _ in range(2))
        a.bind(("127.0.0.1", 0))
        b.bind(("127.0.0.1", 0))
        a.connect(b.getsockname())
        b.connect(a.getsockname())
        return a, b
    with socket.socket() as listener:
        listener.bind(("127.0.0.1", 0))
        listener.listen(1)
        b = socket.create_connection(listener.getsockname())
        a, _ = listener.accept()
    for s in (a, b):
        s.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
    return a, b


def _recv_spinning(s) -> None:
    while True:
        try:
            if s.recv(65536, socket.MSG_DONTWAIT):
                return
        except BlockingIOError:
            pass


def _pin(cpu: int) -> None:
    if hasattr(os, "sched_setaffinity") and cpu < (os.cpu_count() or 1):
        os.sched_setaffinity(0, {cpu})


def ping_pong(kind: str, rounds: int) -> dict:
    """One ping-pong of `rounds` periods: {round_trip_us, send_us (ours), peer_send_us}."""
    a, b = _pair(kind)
    r, w = os.pipe()
    pid = os.fork()
    if pid == 0:  # the autopilot's side: answer each bundle
        a.close()
        _pin(1)
        spent = 0
        for _ in range(rounds):
            _recv_spinning(b)
            t = time.perf_counter_ns()
            b.send(ANSWER)
            spent += time.perf_counter_ns() - t
        os.write(w, str(spent / rounds / 1e3).encode())
        os._exit(0)
    b.close()
    _pin(0)
    spent = 0
    t0 = time.perf_counter()
    for _ in range(rounds):
        t = time.perf_counter_ns()
        a.send(BUNDLE)
        spent += time.perf_counter_ns() - t
        _recv_spinning(a)
    wall = time.perf_counter() - t0
    os.waitpid(pid, 0)
    peer = float(os.read(r, 64).decode())
    os.close(r)
    os.close(w)
    a.close()
    return {"round_trip_us": wall / rounds * 1e6, "send_us": spent / rounds / 1e3, "peer_send_us": peer}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--rounds", type=int, default=20000)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--json", type=Path)
    args = ap.parse_args(argv)
    best: dict = {}
    for _ in range(max(1, args.repeat)):  # rounds interleaved across transports
        for kind in ("tcp", "udp", "unix"):
            got = ping_pong(kind, args.rounds)
            if kind not in best or got["round_trip_us"] < best[kind]["round_trip_us"]:
                best[kind] = got
    print(f"{'transport':10s} {'round trip us':>14s} {'send us':>8s} {'answer send us':>15s}")
    for kind, f in best.items():
        print(f"{kind:10s} {f['round_trip_us']:14.1f} {f['send_us']:8.1f} {f['peer_send_us']:15.1f}")
    if args.json:
        args.json.write_text(json.dumps(best, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
