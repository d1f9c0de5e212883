"""The soak (issue #5): the wind scenario flown while a hostile GCS sends 100,000 datagrams to the vehicle and the
simulator link runs with 5 % loss and 20 ms latency; prints what was sent, how the vehicle counted it, and the
flight's metrics.

Run: .venv/bin/python benchmarks/soak.py                      (100,000 datagrams at 20,000/s, lockstep paced x10)
     options: --datagrams N --rate HZ --speed X --controller NAME --json FILE --out DIR
"""
from __future__ import annotations

import argparse
import json
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from testing.soak import run_soak  # noqa: E402


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--datagrams", type=int, default=100_000)
    p.add_argument("--rate", type=float, default=20_000.0, help="hostile datagrams per second")
    p.add_argument("--speed", type=float, default=10.0, help="lockstep paced at this factor of the wall clock")
    p.add_argument("--controller", default="nftstc",
                   help="default nftstc: the L1 variants diverge at this link delay, fuzzed or not (README)")
    p.add_argument("--out", help="run folder (default: a temporary one)")
    p.add_argument("--json", help="write the figures to this file")
    args = p.parse_args(argv)
    out = Path(args.out) if args.out else Path(tempfile.mkdtemp(prefix="l1quad-soak-"))
    fig, _ = run_soak(out, controller=args.controller, datagrams=args.datagrams, rate_hz=args.rate,
                      speed=args.speed)
    acc = fig["counted_bad"] + fig["counted_unknown"] + fig["counted_messages"]
    print(f"soak: {fig['scenario']} with {fig['controller']}, sim link {', '.join(fig['sets'])}, "
          f"lockstep x{fig['speed']:g}")
    print(f"  hostile datagrams sent {fig['hostile_sent']} in {fig['hostile_send_wall_s']:.1f} s "
          f"({', '.join(f'{k} {v}' for k, v in fig['hostile_sent_by_kind'].items())})")
    print(f"  vehicle: received {fig['received']}, kernel-dropped {fig['kernel_dropped']}; counted bad "
          f"{fig['counted_bad']} + unknown {fig['counted_unknown']} + refused messages {fig['counted_messages']} "
          f"= {acc} (sent corrupt {fig['sent_corrupt']}, absurd {fig['sent_absurd']})")
    print(f"  flight: {fig['flight_samples']} samples, ISE {fig['ise']:.2f}, IAE {fig['iae']:.2f}, "
          f"diverged {fig['diverged']}; sim link {json.dumps(fig['sim_link'])}; wall {fig['wall_s']:.1f} s")
    if args.json:
        Path(args.json).write_text(json.dumps(fig, indent=2))
    ok = fig["received"] + fig["kernel_dropped"] == fig["hostile_sent"] and acc == fig["received"]
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
