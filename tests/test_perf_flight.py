"""benchmarks/perf_flight.py names numba's kernels for perf: its map, written after a short flight in a fresh
interpreter, holds the steady period's kernel and the plant's, each at an address of its own (perf reads
`START SIZE NAME` lines, hexadecimal)."""
from __future__ import annotations

import importlib.util
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

SCRIPT = """
import sys
sys.path.insert(0, "benchmarks")
import perf_flight as pf
pf.keep_libraries()
from ground import scenario as scen
from ground.campaign import batch
batch.fly(scen.load("circle", [], duration_s=0.05), "l1-nftstc", [1, 2])
print(pf.write_map(sys.argv[1]))
"""


def test_demangle_reads_numbas_length_prefixed_parts():
    spec = importlib.util.spec_from_file_location("perf_flight", ROOT / "benchmarks" / "perf_flight.py")
    perf_flight = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(perf_flight)
    assert perf_flight.demangle("_ZN4sitl5plant8dynamics4stepB4v196B54c8tJTIeFIjxB2IKSg") == "sitl.plant.dynamics.step"
    assert perf_flight.demangle("NRT_incref") == "NRT_incref"


def test_the_map_names_the_kernels_of_a_flight(tmp_path):
    out = tmp_path / "perf.map"
    p = subprocess.run([sys.executable, "-c", SCRIPT, str(out)], capture_output=True, text=True, timeout=300,
                       cwd=ROOT)
    assert p.returncode == 0, p.stderr
    rows = [line.split(" ", 2) for line in out.read_text().splitlines()]
    assert int(p.stdout.strip().splitlines()[-1]) == len(rows) > 0
    names = {name for _, _, name in rows}
    assert any(n.startswith("ground.campaign.kernels._period@") for n in names), sorted(names)[:20]
    assert any(n.startswith("sitl.plant.dynamics._substeps_chunk@") for n in names)
    starts = [int(a, 16) for a, _, _ in rows]
    assert starts == sorted(set(starts)) and all(int(size, 16) > 0 for _, size, _ in rows)
