"""Fill numba's cache before the test suite (`make test`): every kernel compiled once, here, instead of by both
pytest workers and the processes their first tests start, all at once on a fresh clone (each of them compiling the
same kernels on two shared cores). A warm cache makes this a second or two.

Run: .venv/bin/python -m testing.warm      (from the repository's root)
"""
from __future__ import annotations

import contextlib
import io
import sys
import tempfile
import time

# short flights that reach every kernel: the four laws, both profiles, both plants, the contact ground and the
# paper's clamp, wind, damage, obstacles, a batch of several vehicles (a sweep), link faults, the processes
RUNS = (
    ["run", "circle", "--controller", "all", "--in-process", "--duration", "0.5"],
    ["run", "circle", "--in-process", "--duration", "0.5", "--set", "autopilot.profile=robust"],
    ["run", "damage", "--in-process", "--duration", "0.5", "--set", "model=rigid-body"],
    ["run", "avoidance", "--in-process", "--duration", "0.5"],
    ["sweep", "wind", "--controller", "all", "--seeds", "1-3", "--duration", "0.5", "--workers", "1", "--quiet"],
    ["sweep", "wind", "--seeds", "1-2", "--duration", "0.5", "--workers", "1", "--quiet",
     "--set", "faults.sim_link.latency_ms=20"],
    ["run", "circle", "--duration", "0.5", "--no-plots"],
)


def main() -> int:
    from ground.cli import main as l1quad
    t0 = time.perf_counter()
    print("testing.warm: numba's kernels into its cache (a fresh clone: about two minutes)", file=sys.stderr,
          flush=True)
    with tempfile.TemporaryDirectory(prefix="l1quad-warm-") as out:
        for k, argv in enumerate(RUNS):
            said = io.StringIO()
            with contextlib.redirect_stdout(said):  # the runs' tables: nobody reads them here
                code = l1quad(argv + ["--out", f"{out}/{k}"])
            if code != 0:
                print(said.getvalue() + f"testing.warm: `l1quad {' '.join(argv)}` exited {code}", file=sys.stderr)
                return code
    print(f"testing.warm: numba's cache filled in {time.perf_counter() - t0:.0f} s", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
