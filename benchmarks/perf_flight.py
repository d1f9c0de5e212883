"""A native profile of a batch's flight: which compiled kernel, libm function or interpreter part the time goes to,
by Linux perf, with numba's kernels named.

Run: perf record -F 3000 -D 3000 -o /tmp/flight.perf .venv/bin/python benchmarks/perf_flight.py
     perf report -i /tmp/flight.perf --no-children --sort sym
     options: --scenario NAME (default wind), --vehicles N (default 100), --duration S (default 90),
              --controller NAME, --no-fused (the period's kernels called one by one, `batch.fly(..., fused=False)`)

perf cannot name code that numba compiled at run time: it shows `[JIT] tid N` and an address. Once a warm-up
flight has loaded the kernels from numba's cache, this script writes /tmp/perf-PID.map, the file perf reads for
such code: each function of each loaded kernel's library, from its start to the next one, named `module.function
@library` (the library is the kernel numba compiled it into: what one call inlined shows under its caller's
library). Then, after a pause, it flies the measured flight, prints its µs per vehicle-step and ends at once.
`-D 3000` (ms) keeps the start-up and the warm-up out of the profile. The map relies on numba's internals (the
libraries' bitcode, kept as they load from the cache): a tool of this repository's speed work, not part of the
product; a kernel whose library it cannot read shows as an address.
"""
from __future__ import annotations

import argparse
import os
import re
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from numba.core import codegen  # noqa: E402
from numba.core.dispatcher import Dispatcher  # noqa: E402

LIBRARIES = []


def keep_libraries() -> None:
    """From now on, keep each library numba loads from its cache (before the first kernel loads)."""
    unserialize = codegen.CPUCodeLibrary._unserialize.__func__

    def keep(cls, cg, state):
        lib = unserialize(cls, cg, state)
        LIBRARIES.append(lib)
        return lib

    codegen.CPUCodeLibrary._unserialize = classmethod(keep)


def demangle(name: str) -> str:
    """`module.function` of numba's Itanium-style mangled name (its length-prefixed parts), else the name."""
    m = re.match(r"_ZN(.*)", name)
    if not m:
        return name
    s, i, parts = m.group(1), 0, []
    while i < len(s) and s[i].isdigit():
        j = i
        while s[j].isdigit():
            j += 1
        n = int(s[i:j])
        parts.append(s[j:j + n])
        i = j + n
    return ".".join(parts)


def _libraries() -> list:
    """The libraries loaded from numba's cache (kept as they load) and those of the kernels compiled here."""
    libs = list(LIBRARIES)
    for mod in list(sys.modules.values()):
        for obj in list(getattr(mod, "__dict__", {}).values()):
            if isinstance(obj, Dispatcher):
                libs += [cres.library for cres in obj.overloads.values()]
    return libs


def write_map(path: Path) -> int:
    """perf's map of every function defined in the loaded libraries; returns how many."""
    starts = {}
    for lib in _libraries():
        module = getattr(lib, "_shared_module", None) or lib._final_module
        for f in module.functions:
            if not f.is_declaration:
                address = lib.get_pointer_to_function(f.name)
                if address:
                    starts[address] = f"{demangle(f.name)}@{demangle(lib.name.split('$')[0])}"
    rows = sorted(starts.items())
    with open(path, "w") as fh:
        for i, (address, name) in enumerate(rows):
            gap = rows[i + 1][0] - address if i + 1 < len(rows) else 0
            fh.write(f"{address:x} {gap if 0 < gap < 1 << 20 else 4096:x} {name}\n")
    return len(rows)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--scenario", default="wind")
    ap.add_argument("--vehicles", type=int, default=100)
    ap.add_argument("--duration", type=float, default=90.0)
    ap.add_argument("--controller", default="l1-nftstc")
    ap.add_argument("--no-fused", dest="fused", action="store_false")
    args = ap.parse_args()
    keep_libraries()
    from ground import scenario as scen
    from ground.campaign import batch
    sc = scen.load(args.scenario, [], duration_s=args.duration)
    batch.fly(sc, args.controller, [1, 2], fused=args.fused)  # the kernels loaded (their libraries kept)
    path = Path(f"/tmp/perf-{os.getpid()}.map")
    print(f"{write_map(path)} functions named in {path}", file=sys.stderr)
    time.sleep(0.5)
    seeds = list(range(1, args.vehicles + 1))
    t0 = time.perf_counter()
    batch.fly(sc, args.controller, seeds, fused=args.fused)
    wall = time.perf_counter() - t0
    print(f"{args.scenario}, {args.vehicles} vehicles x {sc.sim.steps} steps: {wall:.2f} s, "
          f"{wall / (args.vehicles * sc.sim.steps) * 1e6:.3f} us per vehicle-step", file=sys.stderr)
    sys.stderr.flush()
    os._exit(0)  # no exit: its collections would walk every object the loads made, inside the profile


if __name__ == "__main__":
    main()
