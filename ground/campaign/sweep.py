"""`l1quad sweep`: a Monte Carlo campaign over seeds (and controllers), in-process and vectorized.

    l1quad sweep wind --controller all --seeds 1-200 [--set KEY=VALUE ...] [--workers N] [--scheduler ADDRESS]

Batches of many vehicles (`ground.campaign.batch`) go to local worker processes (`--workers`, default: the CPU count)
or, with `--scheduler ADDRESS`, to a Dask distributed cluster (`ground.campaign.executors`). The output folder gets
results.json (the schema of `l1quad run`: one row per run, plus `summary` per controller (`ground.campaign.stats`) and
`sweep` with the campaign's figures) and box plots and histograms (PNG, `ground.campaign.plots_sweep`).
"""
from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path
from typing import TYPE_CHECKING

# light imports only: `l1quad --help` registers this parser (the batch engine, scipy.stats and matplotlib are
# imported by the functions that use them; tests/test_cli_startup.py)
from autopilot.laws.catalog import CONTROLLERS
from l1quad.config import ConfigError

if TYPE_CHECKING:
    from ground.scenario import Scenario


def parse_workers(text) -> int:
    """A whole number >= 1 of worker processes; ConfigError otherwise."""
    try:
        n = int(str(text).strip())
    except ValueError:
        raise ConfigError(f"--workers {text!r}: expected a whole number >= 1, e.g. --workers 2") from None
    if n < 1:
        raise ConfigError(f"--workers {text!r}: expected a whole number >= 1, e.g. --workers 2")
    return n


def sweep(sc: Scenario, controllers, seeds, *, workers: int | None = None, scheduler: str | None = None,
          batch: int | None = None, progress=None, meanwhile=None) -> tuple[list[dict], dict]:
    """Fly every (controller, seed) of the campaign on `workers` local processes (default: the CPU count) or on
    the Dask scheduler at `scheduler`; returns (rows ordered by controller then seed, info). `meanwhile()`: work of
    this process's for later, done while the local workers fly (`executors.run_local`)."""
    from ground.campaign import executors
    from ground.campaign.batch import require_vehicle_time_faults
    require_vehicle_time_faults(sc, "l1quad sweep")
    seeds = [int(s) for s in seeds]
    controllers = list(controllers)
    for c in controllers:
        if c not in CONTROLLERS:
            raise ConfigError(f"unknown controller {c!r}; choose one of {', '.join(CONTROLLERS)} or all")
    if workers is None:
        workers = os.cpu_count() or 1
    wall0 = time.perf_counter()
    if scheduler:
        client = executors.connect(scheduler)
        try:
            # the kernels compiled (or loaded) once here and written to numba's cache: the workers of this machine
            # load them instead of each compiling them for minutes, its GIL held, as their first task
            executors.warm_up(sc, controllers[0])
            slots = sum(client.nthreads().values()) or 1
            tasks = executors.make_tasks(sc, controllers, seeds, slots, batch)
            results = executors.run_dask(client, tasks, progress, sc.sim.steps)
        finally:
            client.close()
        where = f"dask {scheduler} ({slots} worker threads)"
    else:
        tasks = executors.make_tasks(sc, controllers, seeds, workers, batch)
        if workers > 1 and len(tasks) > 1:
            executors.warm_up(sc, controllers[0])
        results = executors.run_local(tasks, workers, progress, meanwhile)
        where = f"{min(workers, len(tasks))} local process(es)"
    wall = time.perf_counter() - wall0
    rows = [r for res in results for r in res]
    sim_s = sum(r["sim_time_s"] for r in rows)
    info = {"scenario": sc.name, "controllers": controllers, "seeds": seeds, "runs": len(rows),
            "batches": len(tasks), "batch_sizes": [len(t[2]) for t in tasks], "workers": where,
            "wall_time_s": wall, "simulated_vehicle_s": sim_s,
            "vehicle_seconds_per_wall_s": sim_s / wall if wall > 0 else None}
    return rows, info


def cmd_sweep(args) -> int:
    from l1quad.procs import startup
    with startup():  # the imports with the cyclic GC off, as `l1quad run`'s
        from ground import scenario as scen
        from ground.progress import Progress
        from ground.run import write_results
        from ground.campaign.stats import prefetch, print_summary, summarize
        seeds = scen.parse_seeds(args.seeds)
        workers = parse_workers(args.workers) if args.workers is not None else None
        controllers = list(CONTROLLERS) if args.controller == "all" else [args.controller]
        sc = scen.load(args.scenario, args.set, seed=seeds[0], duration_s=args.duration)
    batch = args.batch
    if batch is not None and batch < 1:
        raise ConfigError(f"--batch {batch}: expected a whole number >= 1")
    out = Path(args.out or f"out/{sc.name}-sweep")
    total = len(seeds) * len(controllers) * sc.sim.steps
    bar = None if args.quiet else Progress(total, f"sweep {sc.name}: {len(controllers)} x {len(seeds)} runs",
                                           unit="vehicle-step")
    try:
        rows, info = sweep(sc, controllers, seeds, workers=workers, scheduler=args.scheduler, batch=batch,
                           progress=bar, meanwhile=prefetch)
    finally:
        if bar is not None:
            bar.close()
    summary = summarize(rows)
    print(f"{sc.name}: {len(rows)} runs, {info['simulated_vehicle_s']:.0f} simulated vehicle-seconds in "
          f"{info['wall_time_s']:.1f} s ({info['vehicle_seconds_per_wall_s']:.0f} vehicle-s per s, "
          f"{info['batches']} batches on {info['workers']})")
    print_summary(summary)
    files = []
    if args.plots:
        from ground.campaign.plots_sweep import figures
        files = figures(rows, out, sc.name)
    path = write_results(out, rows, {"summary": summary, "sweep": info})
    if files:
        print(f"figures: {len(files)} PNG files in {out}/", file=sys.stderr)
    print(f"\nresults: {path}")
    return 0


def add_parser(sub) -> argparse.ArgumentParser:
    """Register `l1quad sweep` on the subparsers of `ground.cli`."""
    p = sub.add_parser("sweep", help="Monte Carlo campaign over seeds, in-process and vectorized",
                       description=__doc__.split("\n\n")[0],
                       formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("scenario", help="a name from scenarios/ (circle, wind, avoidance, damage) or a .toml path")
    p.add_argument("--controller", default="l1-nftstc", choices=list(CONTROLLERS) + ["all"],
                   help="control law: stc, nftstc, l1-stc, l1-nftstc (the paper's), or all four (default l1-nftstc)")
    p.add_argument("--seeds", required=True, help="seeds: A-B, N or a comma list of those, e.g. 1-200")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="override a scenario value, e.g. --set wind.w20_mps=15.4 (repeatable)")
    p.add_argument("--duration", type=float, help="override the scenario's duration (s)")
    p.add_argument("--workers", metavar="N", help="local worker processes (default: the CPU count)")
    p.add_argument("--scheduler", metavar="ADDRESS",
                   help="run the batches on this Dask distributed scheduler, e.g. tcp://127.0.0.1:8786")
    p.add_argument("--batch", type=int, metavar="N",
                   help="vehicles per batch (default: about two batches per worker)")
    p.add_argument("--out", help="output folder (default out/SCENARIO-sweep)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.add_argument("--plots", action=argparse.BooleanOptionalAction, default=False,
                   help="draw the box plots and histograms (OUT/SCENARIO_sweep_*.png); default --no-plots")
    p.set_defaults(func=cmd_sweep)
    return p
