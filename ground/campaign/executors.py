"""Where the batches of a campaign run: local worker processes, or a Dask distributed cluster.

`make_tasks` cuts a campaign into (scenario, controller, seeds) batches; `run_local` flies them on forked worker
processes (progress through a queue), `run_dask` on a Dask scheduler (`pip install "dask[distributed]"`). Rows come
back in task order whatever finishes first.
"""
from __future__ import annotations

import dataclasses
import math
import multiprocessing
import signal
import queue as queue_mod
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait

from autopilot.laws.catalog import LAWS
from l1quad.config import ConfigError
from l1quad.procs import numba_without_blas_probe
from ground import scenario as scen
from ground.campaign.batch import REC_BYTES_PER_STEP, run_batch
from ground.run import RunError

MAX_BATCH = 256                    # vehicles per batch at most
REC_BUDGET = 200_000_000           # bytes of recording per batch at most
# a vehicle-step's relative cost by the law's surface: the terminal surface's fractional powers cost ~13 % more
# (wind and circle, 100 vehicles: 3.65 against 3.2 us); only the order the batches are handed out depends on it
TERMINAL_SURFACE_COST = 1.13


_progress_queue = None


def _init_worker(q) -> None:
    """A worker ignores Ctrl-C (the terminal sends it to the whole process group: the parent stops the workers,
    `_terminate`) and ends on SIGTERM without unwinding (a forked worker inherits the parent's handlers)."""
    global _progress_queue
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    _progress_queue = q


def _run_task(task) -> list[dict]:
    """Worker entry: task = (scenario, controller, seeds); progress to the pool's queue when there is one."""
    sc, controller, seeds = task
    q = _progress_queue
    progress = (lambda inc: q.put(inc)) if q is not None else None
    return run_batch(sc, controller, seeds, progress=progress)


def make_tasks(sc, controllers, seeds, slots: int, batch: int | None = None) -> list[tuple]:
    """(scenario, controller, seeds) batches: `batch` vehicles each, or by default about two batches per worker
    slot over the whole campaign; at most MAX_BATCH vehicles and about REC_BUDGET bytes of recording a batch."""
    cap = max(1, min(MAX_BATCH, REC_BUDGET // max(1, sc.sim.steps * REC_BYTES_PER_STEP)))
    if batch is None:
        total = len(seeds) * len(controllers)
        batch = math.ceil(total / (2 * max(1, slots)))
    batch = max(1, min(batch, cap))
    tasks = []
    for c in controllers:
        for i in range(0, len(seeds), batch):
            tasks.append((sc, c, list(seeds[i:i + batch])))
    return tasks


def task_cost(task) -> float:
    """A batch's estimated cost, in vehicle-steps of the linear surface's laws."""
    sc, controller, seeds = task
    law = LAWS.get(controller)
    return len(seeds) * sc.sim.steps * (TERMINAL_SURFACE_COST if law is not None and law.terminal_surface else 1.0)


def dearest_first(tasks) -> list[int]:
    """The tasks' indices, the dearest first (ties in task order): handed out so, the last batches to start are
    the cheapest and the workers end together (longest processing time first)."""
    return sorted(range(len(tasks)), key=lambda i: -task_cost(tasks[i]))


def warm_up(sc: scen.Scenario, controller: str) -> None:
    """Load every numba kernel of a batch (from numba's cache) in this process, so forked workers inherit them:
    three steps, the start gate's, the first per-vehicle step's and a steady one (`kernels._period`)."""
    numba_without_blas_probe()
    three = 3 * sc.sim.ts_s
    short = dataclasses.replace(sc, duration_s=three, sim=dataclasses.replace(sc.sim, duration_s=three))
    run_batch(short, controller, [sc.seed])


def _terminate(pool) -> None:
    """Stop a ProcessPoolExecutor's workers now (Ctrl-C, a failed batch): nothing waits for running batches."""
    for p in list((getattr(pool, "_processes", None) or {}).values()):
        if p.is_alive():
            p.terminate()
    pool.shutdown(wait=True, cancel_futures=True)


def run_local(tasks, workers: int, progress, meanwhile=None):
    """Tasks over `workers` local processes (in this process for one worker); rows in task order. The workers are
    forked where the platform can (they inherit the loaded kernels, see `warm_up`); Ctrl-C or a failing batch
    stops them. `meanwhile()`, when given, runs here once they fly (what only this process needs later)."""
    if workers <= 1 or len(tasks) <= 1:
        return [run_batch(sc, c, s, progress=progress) for sc, c, s in tasks]
    methods = multiprocessing.get_all_start_methods()
    ctx = multiprocessing.get_context("fork" if "fork" in methods else "spawn")
    q = ctx.Queue()
    pool = ProcessPoolExecutor(max_workers=min(workers, len(tasks)), mp_context=ctx, initializer=_init_worker,
                               initargs=(q,))
    try:
        futures = {pool.submit(_run_task, tasks[i]): i for i in dearest_first(tasks)}
        if meanwhile is not None:
            meanwhile()
        results = [None] * len(tasks)
        pending = set(futures)
        while pending:
            done, pending = wait(pending, timeout=0.2, return_when=FIRST_COMPLETED)
            _drain(q, progress)
            for f in done:
                results[futures[f]] = f.result()   # a failed batch raises here (BrokenProcessPool if one died)
        _drain(q, progress)
        pool.shutdown(wait=True)
        return results
    except BaseException:
        _terminate(pool)
        raise
    finally:
        q.close()


def _drain(q, progress) -> None:
    while True:
        try:
            inc = q.get_nowait()
        except (queue_mod.Empty, OSError, EOFError, ValueError):
            return
        if progress is not None:
            progress(inc)


def connect(address: str):
    try:
        from distributed import Client
    except ImportError:
        raise ConfigError('--scheduler needs Dask distributed: pip install "dask[distributed]"') from None
    try:
        return Client(address, timeout="15s")
    except (OSError, TimeoutError, ValueError) as exc:
        raise RunError(f"cannot reach the Dask scheduler at {address}: {exc}") from None


def run_dask(client, tasks, progress, steps: int):
    """Tasks on a Dask distributed client; rows in task order (progress per finished batch)."""
    from distributed import as_completed
    # the scheduler starts the higher priorities first: the dearest batches (`dearest_first`)
    futures = [client.submit(_run_task, t, pure=False, priority=int(task_cost(t))) for t in tasks]
    index = {f.key: i for i, f in enumerate(futures)}
    results = [None] * len(tasks)
    try:
        for f in as_completed(futures):
            i = index[f.key]
            results[i] = f.result()
            if progress is not None:
                progress(len(tasks[i][2]) * steps)
    except BaseException:
        client.cancel(futures)
        raise
    return results
