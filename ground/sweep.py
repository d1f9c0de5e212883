"""`l1quad sweep`: a Monte Carlo campaign over seeds (and controllers), in-process and vectorized.

    l1quad sweep wind --controller all --seeds 1-200 [--set KEY=VALUE ...] [--workers N] [--scheduler ADDRESS]

Many vehicles fly in one batch through the same pure kernels as a single run: `sitl.sim.SimBatch` (plant
`sitl.dynamics.step`/`observe`, Dryden wind `sitl.wind`, the periodic disturbance and the damage, one seed per
vehicle) and `autopilot.control.step` on n vehicles; no law has a second implementation here. What is the same for
every vehicle of a scenario is computed once per step:

* the reference: the scenario's timed mission (`ground.missions`, flown by `autopilot.commander.Commander` as in
  `ground.inprocess`). A timed mission never waits for the vehicle and the potential-field guidance runs on its
  own guide point (`autopilot.guidance`), so the reference depends on the plan only; `reference_plan` samples it
  once per control step, exactly as `FlightCore` would (`ConfigError` for a mission that is not timed);
* the periodic disturbance and the damage (`sitl.disturbances`, inside `SimBatch`).

A vehicle whose state leaves the region of interest stops recording at that step, as the single run stops
(status "diverged"); its batch slot then idles on the initial state. Each run is scored by `ground.run.score_run`
on telemetry arrays of the `l1quad.telemetry` schemas holding the columns scoring reads, so a sweep row equals the
`l1quad run --in-process` row of the same seed and configuration (tests/test_sweep.py).

Batches go to local worker processes (`--workers`, default: the CPU count) or, with `--scheduler ADDRESS`, to a
Dask distributed cluster (`pip install "dask[distributed]"`). The output folder gets results.json (the schema of
`l1quad run`: one row per run, plus `summary` per controller and `sweep` with the campaign's figures) and box
plots and histograms (PNG).

Summary statistics per controller (`summarize`): mean, sample standard deviation and the 95 % confidence interval
of the mean, mean +- t(0.975, n - 1) s / sqrt(n) (Student's t), of ISE, IAE and clearance (the minimum distance to
an obstacle centre, scenarios with obstacles); the divergence rate k / n with its 95 % Wilson score interval.
"""
from __future__ import annotations

import argparse
import dataclasses
import math
import multiprocessing
import os
import queue as queue_mod
import sys
import time
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from pathlib import Path

import numpy as np

from autopilot import control as ctl
from autopilot.commander import Commander
from autopilot.params import CONTROLLERS, gain_vector
from l1quad.config import ConfigError
from l1quad.telemetry import CONTROL_FIELDS, CONTROL_INDEX as CI, TRUTH_FIELDS, TRUTH_INDEX as TI
from sitl import dynamics as dyn
from sitl.sim import SimBatch
from . import scenario as scen
from .inprocess import require_no_faults
from .missions import configure_commander
from .run import RunError, write_results, score_run

MAX_BATCH = 256                    # vehicles per batch at most
REC_BUDGET = 200_000_000           # bytes of recording per batch at most (48 bytes per vehicle and step)
PROGRESS_EVERY = 250               # steps between progress reports of a batch
SEED_MAX = 2 ** 32 - 1

# the measurement is truth[0:9] (pos, vel, eta) and truth[T_ETAD:T_ETAD+3]
if (dyn.T_POS, dyn.T_VEL, dyn.T_ETA) != (0, 3, 6):  # pragma: no cover - a layout change must be noticed
    raise ImportError("sitl.dynamics truth layout changed: update ground.sweep.run_batch")

# recorded per vehicle and step: what scoring reads (position, tilt, saturation)
_REC_POS, _REC_QXY, _REC_SAT, _NREC = 0, 3, 5, 6


# ---------------------------------------------------------------------------------------------------- inputs

def parse_seeds(text: str) -> list[int]:
    """'3', 'A-B' or a comma list of those -> seeds, each 0..2^32-1 and given once; ConfigError otherwise."""
    from .cli import parse_seeds as parse
    seeds = parse(text)
    for s in seeds:
        if not 0 <= s <= SEED_MAX:
            raise ConfigError(f"--seeds {text!r}: seed {s} is outside 0..{SEED_MAX}")
    seen = set()
    for s in seeds:
        if s in seen:
            raise ConfigError(f"--seeds {text!r}: seed {s} is given twice")
        seen.add(s)
    return seeds


def parse_workers(text) -> int:
    """A whole number >= 1 of worker processes; ConfigError otherwise."""
    try:
        n = int(str(text).strip())
    except ValueError:
        raise ConfigError(f"--workers {text!r}: expected a whole number >= 1, e.g. --workers 2") from None
    if n < 1:
        raise ConfigError(f"--workers {text!r}: expected a whole number >= 1, e.g. --workers 2")
    return n


def with_seed(sc: scen.Scenario, seed: int) -> scen.Scenario:
    """`sc` flown on `seed`: what `scenario.load(..., seed=seed)` resolves to (the seed of every random source)."""
    raw = dict(sc.raw)
    raw["seed"] = int(seed)
    return dataclasses.replace(sc, seed=int(seed), sim=dataclasses.replace(sc.sim, seed=int(seed)), raw=raw)


# ---------------------------------------------------------------------------------------------------- one batch

def reference_plan(sc: scen.Scenario, pos0, vel0):
    """The scenario's reference at every control step, as `FlightCore` samples it from the Commander in
    `ground.inprocess`: (R (steps, 10): p_d, v_d, a_d, psi_d; armed (steps,) bool). `pos0`, `vel0`: the vehicles'
    (common) position and velocity at t = 0, where the mission starts."""
    steps, ts = sc.sim.steps, sc.sim.ts_s
    commander = Commander(home=sc.sim.home)
    configure_commander(commander, sc)
    if not commander.timed:
        raise ConfigError(f"{sc.name}: a sweep needs a timed mission (its reference must not wait for the vehicle)")
    R = np.zeros((steps, 10))
    armed = np.zeros(steps, dtype=bool)
    for k in range(steps):
        t = k * ts
        if k == 0:  # what the in-process run (and the ground over MAVLink) does before the first step
            commander.update(t, tuple(pos0), tuple(vel0))
            commander.arm(None)
            commander.start_mission()
        armed[k] = commander.armed
        p, v, a, yaw = commander.sample(t, None)  # timed mission, guidance on its guide point: no vehicle input
        r = R[k]
        r[0:3] = p
        r[3:6] = v
        r[6:9] = a
        r[9] = yaw
    tr = commander.trajectory
    if tr is not None and tr.landed:
        raise ConfigError(f"{sc.name}: a sweep cannot fly a mission that lands (the commander then follows the "
                          "vehicle)")
    return R, armed


def run_batch(sc: scen.Scenario, controller: str, seeds, progress=None) -> list[dict]:
    """Fly `sc` with `controller` on every seed of `seeds` at once; returns one `score_run` row per seed.

    `progress(vehicle_steps)`, when given, is called every PROGRESS_EVERY steps with the vehicle-steps done since
    the last call."""
    wall0 = time.perf_counter()
    seeds = [int(s) for s in seeds]
    n = len(seeds)
    steps = sc.sim.steps
    sim = SimBatch(sc.sim, sc.vehicle, seeds)
    params = dataclasses.replace(sc.autopilot, controller=controller)
    G = gain_vector(params)
    C = ctl.new_state(n)
    Y = np.zeros((n, 12))
    Rk = np.zeros((n, 10))
    W = np.zeros((n, 4))
    D = np.zeros((n, ctl.ND))
    cmd = np.zeros((n, 4))
    omax_nominal = params.vehicle.omega_max_radps     # FlightCore's normalisation of the commands
    omax_plant = sc.vehicle.omega_max_radps           # and the simulator's scale back to rad/s
    T = sim.T
    ref, armed = reference_plan(sc, T[0, dyn.T_POS:dyn.T_POS + 3].copy(), T[0, dyn.T_VEL:dyn.T_VEL + 3].copy())
    rec = np.empty((steps, n, _NREC))
    end = np.full(n, steps)
    alive = np.ones(n, dtype=bool)
    reported = 0
    etad = slice(dyn.T_ETAD, dyn.T_ETAD + 3)
    qxy = slice(dyn.T_QUAT + 1, dyn.T_QUAT + 3)
    for k in range(steps):
        dead = sim.diverged_mask()
        if dead.any():
            newly = dead & alive
            end[newly] = k
            alive &= ~dead
            if not alive.any():
                break
            sim.S[dead] = sim.S0        # idle the lost vehicles on a finite state; nothing of them is recorded
            C[dead] = 0.0
        r = rec[k]
        r[:, _REC_POS:_REC_POS + 3] = T[:, 0:3]
        r[:, _REC_QXY:_REC_QXY + 2] = T[:, qxy]
        Y[:, 0:9] = T[:, 0:9]
        Y[:, 9:12] = T[:, etad]
        Rk[:] = ref[k]
        ctl.step(G, C, Y, Rk, W, D)
        r[:, _REC_SAT] = D[:, ctl.D_SAT]
        if armed[k]:
            np.divide(W, omax_nominal, out=cmd)
            np.multiply(cmd, omax_plant, out=cmd)
        else:
            cmd[:] = 0.0
        sim.command_all(cmd)
        sim.advance()
        if progress is not None and (k + 1) % PROGRESS_EVERY == 0:
            done = int(alive.sum()) * (k + 1) + int(end[~alive].sum())
            progress(done - reported)
            reported = done
    if progress is not None:
        progress(int(end.sum()) - reported)
    wall = time.perf_counter() - wall0
    return _score(sc, controller, seeds, ref, rec, end, wall)


def _score(sc, controller, seeds, ref, rec, end, wall) -> list[dict]:
    """One `score_run` row per vehicle from the recorded columns, in the telemetry schemas."""
    steps = sc.sim.steps
    ts_us = int(round(sc.sim.ts_s * 1e6))
    truth = np.zeros((steps, len(TRUTH_FIELDS)))
    control = np.zeros((steps, len(CONTROL_FIELDS)))
    times = np.arange(steps, dtype=np.int64) * ts_us
    truth[:, 0] = times
    control[:, 0] = times
    ip, iq, ir, isat = TI["pos_m_x"], TI["quat_x"], CI["ref_pos_m_x"], CI["saturated_rotors"]
    if (TI["quat_y"], TI["pos_m_z"]) != (iq + 1, ip + 2):  # pragma: no cover
        raise ImportError("l1quad.telemetry layout changed: update ground.sweep._score")
    control[:, ir:ir + 3] = ref[:, 0:3]
    rows = []
    n = len(seeds)
    for i, seed in enumerate(seeds):
        m = int(end[i])
        truth[:, ip:ip + 3] = rec[:, i, _REC_POS:_REC_POS + 3]
        truth[:, iq:iq + 2] = rec[:, i, _REC_QXY:_REC_QXY + 2]
        control[:, isat] = rec[:, i, _REC_SAT]
        sci = with_seed(sc, seed)
        row = score_run(sci, controller, truth[:m], control[:m], "diverged" if m < steps else "done")
        share = wall / n
        row.update(wall_time_s=share, mode="sweep", batch_size=n,
                   real_time_factor=row["sim_time_s"] / share if share > 0 else None)
        row["parameters"] = sci.resolved()
        rows.append(row)
    return rows


# ---------------------------------------------------------------------------------------------------- workers

_progress_queue = None


def _init_worker(q) -> None:
    global _progress_queue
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
    cap = max(1, min(MAX_BATCH, REC_BUDGET // max(1, sc.sim.steps * _NREC * 8)))
    if batch is None:
        total = len(seeds) * len(controllers)
        batch = math.ceil(total / (2 * max(1, slots)))
    batch = max(1, min(batch, cap))
    tasks = []
    for c in controllers:
        for i in range(0, len(seeds), batch):
            tasks.append((sc, c, list(seeds[i:i + batch])))
    return tasks


def warm_up(sc: scen.Scenario, controller: str) -> None:
    """Load every numba kernel of a batch (from numba's cache) in this process, so forked workers inherit them."""
    two = 2 * sc.sim.ts_s
    short = dataclasses.replace(sc, duration_s=two, sim=dataclasses.replace(sc.sim, duration_s=two))
    run_batch(short, controller, [sc.seed])


def _terminate(pool) -> None:
    """Stop a ProcessPoolExecutor's workers now (Ctrl-C, a failed batch): nothing waits for running batches."""
    for p in list((getattr(pool, "_processes", None) or {}).values()):
        if p.is_alive():
            p.terminate()
    pool.shutdown(wait=True, cancel_futures=True)


def _run_local(tasks, workers: int, progress):
    """Tasks over `workers` local processes (in this process for one worker); rows in task order. The workers are
    forked where the platform can (they inherit the loaded kernels, see `warm_up`); Ctrl-C or a failing batch
    stops them."""
    if workers <= 1 or len(tasks) <= 1:
        return [run_batch(sc, c, s, progress=progress) for sc, c, s in tasks]
    methods = multiprocessing.get_all_start_methods()
    ctx = multiprocessing.get_context("fork" if "fork" in methods else "spawn")
    q = ctx.Queue()
    pool = ProcessPoolExecutor(max_workers=min(workers, len(tasks)), mp_context=ctx, initializer=_init_worker,
                               initargs=(q,))
    try:
        futures = {pool.submit(_run_task, t): i for i, t in enumerate(tasks)}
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


def _connect(address: str):
    try:
        from distributed import Client
    except ImportError:
        raise ConfigError('--scheduler needs Dask distributed: pip install "dask[distributed]"') from None
    try:
        return Client(address, timeout="15s")
    except (OSError, TimeoutError, ValueError) as exc:
        raise RunError(f"cannot reach the Dask scheduler at {address}: {exc}") from None


def _run_dask(client, tasks, progress, steps: int):
    """Tasks on a Dask distributed client; rows in task order (progress per finished batch)."""
    from distributed import as_completed
    futures = [client.submit(_run_task, t, pure=False) for t in tasks]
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


def sweep(sc: scen.Scenario, controllers, seeds, *, workers: int | None = None, scheduler: str | None = None,
          batch: int | None = None, progress=None) -> tuple[list[dict], dict]:
    """Fly every (controller, seed) of the campaign on `workers` local processes (default: the CPU count) or on
    the Dask scheduler at `scheduler`; returns (rows ordered by controller then seed, info)."""
    require_no_faults(sc, "l1quad sweep")
    seeds = [int(s) for s in seeds]
    controllers = list(controllers)
    for c in controllers:
        if c not in CONTROLLERS:
            raise ConfigError(f"unknown controller {c!r}; choose one of {', '.join(CONTROLLERS)} or all")
    if workers is None:
        workers = os.cpu_count() or 1
    wall0 = time.perf_counter()
    if scheduler:
        client = _connect(scheduler)
        try:
            slots = sum(client.nthreads().values()) or 1
            tasks = make_tasks(sc, controllers, seeds, slots, batch)
            results = _run_dask(client, tasks, progress, sc.sim.steps)
        finally:
            client.close()
        where = f"dask {scheduler} ({slots} worker threads)"
    else:
        tasks = make_tasks(sc, controllers, seeds, workers, batch)
        if workers > 1 and len(tasks) > 1:
            warm_up(sc, controllers[0])
        results = _run_local(tasks, workers, progress)
        where = f"{min(workers, len(tasks))} local process(es)"
    wall = time.perf_counter() - wall0
    rows = [r for res in results for r in res]
    sim_s = sum(r["sim_time_s"] for r in rows)
    info = {"scenario": sc.name, "controllers": controllers, "seeds": seeds, "runs": len(rows),
            "batches": len(tasks), "batch_sizes": [len(t[2]) for t in tasks], "workers": where,
            "wall_time_s": wall, "simulated_vehicle_s": sim_s,
            "vehicle_seconds_per_wall_s": sim_s / wall if wall > 0 else None}
    return rows, info


# ---------------------------------------------------------------------------------------------------- statistics

def _t975(dof: int) -> float:
    from scipy.stats import t
    return float(t.ppf(0.975, dof))


def mean_ci(values) -> dict:
    """n, mean, sample std and the 95 % t confidence interval of the mean of `values` (None entries skipped)."""
    x = np.asarray([v for v in values if v is not None and math.isfinite(v)], dtype=float)
    n = len(x)
    if n == 0:
        return {"n": 0, "mean": None, "std": None, "ci95": None, "min": None, "max": None}
    mean = float(np.mean(x))
    if n == 1:
        return {"n": 1, "mean": mean, "std": 0.0, "ci95": None, "min": mean, "max": mean}
    std = float(np.std(x, ddof=1))
    half = _t975(n - 1) * std / math.sqrt(n)
    return {"n": n, "mean": mean, "std": std, "ci95": [mean - half, mean + half], "min": float(np.min(x)),
            "max": float(np.max(x))}


def wilson(k: int, n: int, z: float = 1.959963984540054) -> list[float] | None:
    """95 % Wilson score interval of a proportion k / n (None for n = 0)."""
    if n == 0:
        return None
    p = k / n
    den = 1.0 + z * z / n
    centre = (p + z * z / (2 * n)) / den
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / den
    return [max(0.0, centre - half), min(1.0, centre + half)]


def summarize(rows: list[dict]) -> dict:
    """Per controller: ISE, IAE and clearance statistics and the divergence rate (module docstring). The keys of
    `l1quad run --seeds` (runs, ise_mean, ise_std, iae_mean, iae_std, diverged) are among them."""
    out = {}
    for c in dict.fromkeys(r["controller"] for r in rows):
        rs = [r for r in rows if r["controller"] == c]
        ise, iae = mean_ci(r.get("ise") for r in rs), mean_ci(r.get("iae") for r in rs)
        clear = mean_ci(r.get("min_obstacle_distance_m") for r in rs)
        k = sum(1 for r in rs if r.get("diverged"))
        out[c] = {
            "runs": len(rs),
            "ise_mean": ise["mean"], "ise_std": ise["std"], "ise_ci95": ise["ci95"],
            "ise_min": ise["min"], "ise_max": ise["max"],
            "iae_mean": iae["mean"], "iae_std": iae["std"], "iae_ci95": iae["ci95"],
            "diverged": k, "divergence_rate": k / len(rs) if rs else None, "divergence_rate_ci95": wilson(k, len(rs)),
            "clearance_mean_m": clear["mean"], "clearance_std_m": clear["std"], "clearance_ci95_m": clear["ci95"],
            "clearance_min_m": clear["min"],
            "collided": sum(1 for r in rs if r.get("collided")),
        }
    return out


# ---------------------------------------------------------------------------------------------------- output

def figures(rows: list[dict], out_dir: Path, scenario: str) -> list[Path]:
    """Box plots of ISE, IAE (and clearance) per controller and ISE histograms (PNG, Agg); the files written."""
    from .plots import COLORS, LABELS, _plt
    plt = _plt()
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    controllers = list(dict.fromkeys(r["controller"] for r in rows))
    metrics = [("ise", "ISE (m^2 s)"), ("iae", "IAE (m s)")]
    if any(r.get("min_obstacle_distance_m") is not None for r in rows):
        metrics.append(("min_obstacle_distance_m", "clearance (m)"))

    def values(c, key):
        return [r[key] for r in rows if r["controller"] == c and r.get(key) is not None
                and math.isfinite(r[key])]

    written = []
    fig, axes = plt.subplots(1, len(metrics), figsize=(4.2 * len(metrics), 4.2))
    axes = np.atleast_1d(axes)
    for ax, (key, label) in zip(axes, metrics):
        data = [values(c, key) for c in controllers]
        keep = [i for i, d in enumerate(data) if d]
        if keep:
            bp = ax.boxplot([data[i] for i in keep], patch_artist=True)
            ax.set_xticks(range(1, len(keep) + 1), [LABELS.get(controllers[i], controllers[i]) for i in keep])
            for patch, i in zip(bp["boxes"], keep):
                patch.set_facecolor(COLORS.get(controllers[i], "tab:gray"))
                patch.set_alpha(0.6)
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
    n = len({r["seed"] for r in rows})
    fig.suptitle(f"{scenario}: {n} seeds")
    fig.tight_layout()
    path = out_dir / f"{scenario}_sweep_box.png"
    fig.savefig(path, dpi=110)
    plt.close(fig)
    written.append(path)

    fig, axes = plt.subplots(1, 2, figsize=(10, 4))
    for ax, (key, label) in zip(axes, metrics[:2]):
        every = [x for c in controllers for x in values(c, key)]
        if not every:
            continue
        most = max(len(values(c, key)) for c in controllers)
        bins = np.histogram_bin_edges(every, bins=max(5, min(40, 2 * int(math.sqrt(most)))))
        for c in controllers:
            v = values(c, key)
            if v:
                ax.hist(v, bins=bins, alpha=0.5, color=COLORS.get(c, "tab:gray"), label=LABELS.get(c, c))
        ax.set_xlabel(label)
        ax.set_ylabel("runs")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    fig.suptitle(f"{scenario}: distribution over {n} seeds")
    fig.tight_layout()
    path = out_dir / f"{scenario}_sweep_hist.png"
    fig.savefig(path, dpi=110)
    plt.close(fig)
    written.append(path)
    return written


def _fmt(v, spec):
    return format(v, spec) if v is not None else "-"


def print_summary(summary: dict, file=sys.stdout) -> None:
    """Table of the per-controller statistics."""
    head = (f"{'controller':10s} {'runs':>5s} {'ISE mean':>9s} {'std':>8s} {'95% CI':>19s} {'IAE mean':>9s} "
            f"{'std':>7s} {'diverged':>9s} {'rate 95% CI':>13s} {'clearance':>9s}")
    print(head, file=file)
    print("-" * len(head), file=file)
    for c, s in summary.items():
        ci = s["ise_ci95"]
        ci_s = f"[{ci[0]:.2f}, {ci[1]:.2f}]" if ci else "-"
        rci = s["divergence_rate_ci95"]
        rci_s = f"[{rci[0]:.2f}, {rci[1]:.2f}]" if rci else "-"
        print(f"{c:10s} {s['runs']:5d} {_fmt(s['ise_mean'], '9.2f')} {_fmt(s['ise_std'], '8.2f')} {ci_s:>19s} "
              f"{_fmt(s['iae_mean'], '9.2f')} {_fmt(s['iae_std'], '7.2f')} {s['diverged']:>4d}/{s['runs']:<4d} "
              f"{rci_s:>13s} {_fmt(s['clearance_mean_m'], '9.2f')}", file=file)


class ProgressBar:
    """A one-line progress bar on stderr (or `file`), in vehicle-steps."""

    def __init__(self, total: int, label: str, file=None, width: int = 30):
        self.total = max(1, int(total))
        self.label = label
        self.done = 0
        self.file = file
        self.width = width
        self.t0 = time.perf_counter()
        self._last = -1.0
        self._drawn = -1

    def __call__(self, inc: int) -> None:
        self.done = min(self.total, self.done + int(inc))
        now = time.perf_counter()
        if now - self._last > 0.1 or self.done >= self.total:
            self._last = now
            self.draw()

    def draw(self) -> None:
        if self.done == self._drawn == self.total:
            return
        self._drawn = self.done
        frac = self.done / self.total
        fill = int(round(frac * self.width))
        el = time.perf_counter() - self.t0
        eta = el * (1 - frac) / frac if frac > 0 else float("nan")
        eta_s = f"{eta:5.0f} s" if math.isfinite(eta) else "    ? s"
        print(f"\r  {self.label} [{'#' * fill}{'.' * (self.width - fill)}] {100 * frac:5.1f} %  "
              f"{el:6.1f} s elapsed, ETA {eta_s}", end="", file=self.file or sys.stderr, flush=True)

    def close(self) -> None:
        self.draw()
        print("", file=self.file or sys.stderr, flush=True)


def cmd_sweep(args) -> int:
    seeds = parse_seeds(args.seeds)
    workers = parse_workers(args.workers) if args.workers is not None else None
    controllers = list(CONTROLLERS) if args.controller == "all" else [args.controller]
    sc = scen.load(args.scenario, args.set, seed=seeds[0], duration_s=args.duration)
    batch = args.batch
    if batch is not None and batch < 1:
        raise ConfigError(f"--batch {batch}: expected a whole number >= 1")
    out = Path(args.out or f"out/{sc.name}-sweep")
    total = len(seeds) * len(controllers) * sc.sim.steps
    bar = None if args.quiet else ProgressBar(total, f"sweep {sc.name}: {len(controllers)} x {len(seeds)} runs")
    try:
        rows, info = sweep(sc, controllers, seeds, workers=workers, scheduler=args.scheduler, batch=batch,
                           progress=bar)
    finally:
        if bar is not None:
            bar.close()
    summary = summarize(rows)
    print(f"{sc.name}: {len(rows)} runs, {info['simulated_vehicle_s']:.0f} simulated vehicle-seconds in "
          f"{info['wall_time_s']:.1f} s ({info['vehicle_seconds_per_wall_s']:.0f} vehicle-s per s, "
          f"{info['batches']} batches on {info['workers']})")
    print_summary(summary)
    files = [] if args.no_plots else figures(rows, out, sc.name)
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
    p.add_argument("--controller", default="l1-nftstc", choices=list(CONTROLLERS) + ["all"])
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
    p.add_argument("--no-plots", action="store_true", help="write no figures")
    p.set_defaults(func=cmd_sweep)
    return p
