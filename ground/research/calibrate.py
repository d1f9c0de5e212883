"""`l1quad calibrate`: the disclosed calibration of the wind of scenario 1 (what the paper leaves open).

    l1quad calibrate [--models NAME,...] [--seeds 1-10] [--workers 2] [--out docs/calibration.json]
                     [--write-scenario]

The paper gives the turbulence model (Dryden, MIL-F-8785C) but neither its intensity, a mean wind, nor how the
wind acts on the vehicle. The protocol:

1. Candidates (`MODELS`): a coupling of the wind to the vehicle (`sitl.environment.wind`: "drag" or "channels") with at
   most three free parameters among the intensity W20, a mean wind and one scale factor k; every [sim.wind] key
   a candidate touches is set by every candidate (`BASE`), so the fit does not depend on what
   scenarios/wind.toml ships.
2. Fit: the free parameters minimize the sum of squared log ratios of our 10-seed means to the paper's four cells
   WITHOUT L1 (STC and NFTSTC, ISE and IAE), with scipy.optimize on `ground.campaign.sweep.sweep` of those two
   controllers: one parameter, an 8-point grid over its range brackets the best region and bounded Brent refines
   it; two, the same line search (6 points) for the second parameter at each of 6 values of the first (the
   profile, robust in the long valleys where intensity and scale trade off), then Nelder-Mead polishes the best.
   A positive scale (W20, k) is searched on a logarithmic axis, a mean wind from 0 on a linear one. A point where
   a run diverges costs FAILED_COST. Every evaluation flies the same seeds (common random numbers), so the objective is
   a smooth function of the parameters where nothing diverges.
3. Predict: at each candidate's optimum, rounded to 4 significant digits (what the scenario file ships), the four
   controllers fly the same seeds; the L1 rows are predictions, never fitted, and the per-seed rankings are
   counted.
4. Choose: among the physically sane optima (`sanity`: W20 within MIL-F-8785C's low-altitude intensities, up
   to "severe" 45 kt; k at most `K_MAX`; a free mean wind not above W20), the smallest fit cost; the L1 rows do
   not enter the choice. Within 1 % of the best cost, fewer free parameters win.
5. Ship: scenarios/wind.toml gets the chosen [sim.wind] keys with the fit named in a comment (--write-scenario).

The output JSON (default docs/calibration.json) holds every candidate's optimum, its residuals in all eight cells,
its rankings and sanity, the calm circle's rows (the disturbance-free baseline) and the choice; `l1quad report`
turns it into its calibration section.
"""
from __future__ import annotations

import argparse
import json
import math
import statistics
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

# light imports only: `l1quad --help` registers this parser (the wind's presets come with sitl.environment.wind and
# numba, the scenarios with the vehicle's kernels: imported where used; tests/test_cli_startup.py)
from autopilot.laws.catalog import CONTROLLERS
from l1quad.config import ConfigError
from ground.campaign import sweep
from ground.research.paper import METRICS, NAMES, ORDER, TABLE3, WITHOUT_L1

K_MAX = 2.0                        # 1/s: a linear-drag relaxation time of at least 0.5 s
FAILED_COST = 100.0                # a candidate point where a run diverges
GRID_1D = 8                        # grid points that bracket a one-parameter fit
GRID_2D = 6                        # grid points of each axis of a two-parameter fit's profile
DIGITS = 4                         # significant digits of a fitted value (the optimum is evaluated rounded)
BASE = {"enabled": True, "turbulence": True, "preset": "", "w20_mps": 0.0, "mean_speed_mps": 0.0,
        "mean_from_deg": 0.0, "mean_profile": "constant", "coupling": "drag", "gain_per_s": 1.0, "angular": True}


@dataclass(frozen=True)
class Free:
    """A fitted [sim.wind] key: bounds and unit."""
    key: str
    lo: float
    hi: float
    unit: str


@dataclass(frozen=True)
class Model:
    """A candidate: fixed [sim.wind] keys over `BASE`, the free ones, and MIL-F-8785C's tie of the 20-ft mean wind to
    W20 (`mil_mean`: the log profile with mean_speed_mps = W20)."""
    name: str
    description: str
    fixed: dict = field(default_factory=dict)
    free: tuple = ()
    mil_mean: bool = False

    def wind(self, x) -> dict:
        """The [sim.wind] keys at parameters x (one per free key)."""
        w = dict(BASE)
        w.update(self.fixed)
        w.update({f.key: float(v) for f, v in zip(self.free, x)})
        if self.mil_mean:
            from sitl.config import PRESETS_W20_MPS
            w["mean_profile"] = "log"
            w["mean_speed_mps"] = w["w20_mps"] if w["w20_mps"] > 0 else PRESETS_W20_MPS[w["preset"]]
        return w

    def sets(self, x) -> list[str]:
        """--set items of the scenario at x."""
        return [f"wind.{k}={_toml(v)}" for k, v in self.wind(x).items()]


MODELS = (
    Model("drag", "quadratic drag on the air-relative velocity, turbulence only (the previous calibration)",
          {"coupling": "drag"}, (Free("w20_mps", 10.0, 45.0, "m/s"),)),
    Model("drag-mean", "quadratic drag, turbulence and a constant mean wind", {"coupling": "drag"},
          (Free("w20_mps", 10.0, 45.0, "m/s"), Free("mean_speed_mps", 0.0, 20.0, "m/s"))),
    Model("drag-mil", "quadratic drag, MIL-F-8785C wind: log-profile mean with the 20-ft wind W20",
          {"coupling": "drag"}, (Free("w20_mps", 3.0, 45.0, "m/s"),), mil_mean=True),
    Model("channels", "Dryden outputs as d_p, d_eta as they are (k = 1 1/s), no mean wind",
          {"coupling": "channels"}, (Free("w20_mps", 1.0, 15.0, "m/s"),)),
    Model("channels-mean", "channels (k = 1 1/s), turbulence and a constant mean wind", {"coupling": "channels"},
          (Free("w20_mps", 1.0, 15.0, "m/s"), Free("mean_speed_mps", 0.0, 20.0, "m/s"))),
    Model("channels-mil", "channels, MIL-F-8785C wind (log-profile mean, 20-ft wind W20), one scale k",
          {"coupling": "channels"}, (Free("w20_mps", 2.0, 30.0, "m/s"), Free("gain_per_s", 0.02, 3.0, "1/s")),
          mil_mean=True),
) + tuple(
    Model(f"channels-mil-{p}", f"channels, MIL-F-8785C {p} wind (W20 = {kt} kt, log-profile mean), one scale k",
          {"coupling": "channels", "preset": p}, (Free("gain_per_s", 0.02, 3.0, "1/s"),), mil_mean=True)
    for p, kt in (("light", 15), ("moderate", 30), ("severe", 45)))
CALM = Model("calm", "no wind (the undisturbed circle of the same scenario)", {"enabled": False})


def _toml(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, str):
        return json.dumps(v)
    return repr(float(v))


class Evaluator:
    """Flies candidates on the seeds through `sweep.sweep` (a black box), with a cache; counts evaluations."""

    def __init__(self, seeds, workers: int, log=print):
        self.seeds = list(seeds)
        self.workers = workers
        self.log = log
        self.cache: dict = {}
        self.count = 0

    def __call__(self, model: Model, x, controllers) -> dict:
        """{controller: {"ise": [per seed], "iae": [...], "diverged": k}} at x."""
        key = (model.name, tuple(round(float(v), 9) for v in x), tuple(controllers))
        if key not in self.cache:
            from ground import scenario as scen
            sc = scen.load("wind", model.sets(x))
            rows, _ = sweep.sweep(sc, list(controllers), self.seeds, workers=self.workers)
            out = {}
            for c in controllers:
                rs = sorted((r for r in rows if r["controller"] == c), key=lambda r: r["seed"])
                out[c] = {"ise": [r["ise"] for r in rs], "iae": [r["iae"] for r in rs],
                          "diverged": sum(1 for r in rs if r["diverged"])}
            self.cache[key] = out
            self.count += 1
        return self.cache[key]


def means(res: dict) -> dict:
    """{controller: (ISE mean, IAE mean)} of an evaluation."""
    return {c: (statistics.fmean(v["ise"]), statistics.fmean(v["iae"])) for c, v in res.items()}


def fit_cost(res: dict) -> float:
    """Sum of squared log ratios to the paper over the cells without L1 (FAILED_COST when a run diverged)."""
    if any(res[c]["diverged"] for c in WITHOUT_L1):
        return FAILED_COST
    m = means(res)
    return sum(math.log(m[c][j] / TABLE3[c][j]) ** 2 for c in WITHOUT_L1 for j in range(2))


def rankings(res: dict) -> int:
    """Seeds on which both ISE and IAE rank the four controllers in the paper's order."""
    n = len(res[ORDER[0]]["ise"])
    ok = 0
    for i in range(n):
        if all(all(res[a][k][i] < res[b][k][i] for a, b in zip(ORDER, ORDER[1:])) for k in METRICS):
            ok += 1
    return ok


def sanity(model: Model, x) -> list[str]:
    """Why the candidate's optimum is not physically sane (empty: sane)."""
    from sitl.config import PRESETS_W20_MPS
    severe_w20_mps = PRESETS_W20_MPS["severe"]
    w = model.wind(x)
    w20 = w["w20_mps"] if w["w20_mps"] > 0 else PRESETS_W20_MPS.get(w["preset"], 0.0)
    why = []
    if w20 > severe_w20_mps * (1 + 1e-9):
        why.append(f"W20 {w20:.1f} m/s is beyond MIL-F-8785C's severe {severe_w20_mps:.1f} m/s (45 kt)")
    if w["coupling"] == "channels" and w["gain_per_s"] > K_MAX:
        why.append(f"k {w['gain_per_s']:.2f} 1/s is above {K_MAX:g} 1/s (a drag relaxation time under "
                   f"{1 / K_MAX:g} s)")
    if not model.mil_mean and w["mean_speed_mps"] > w20 * (1 + 1e-9):
        why.append(f"the mean wind {w['mean_speed_mps']:.1f} m/s exceeds the 20-ft wind W20 {w20:.1f} m/s")
    return why


def fit(model: Model, ev: Evaluator, log=print) -> dict:
    """Fit one candidate (module docstring, step 2) and predict its eight cells (step 3)."""
    from scipy import optimize

    t0 = time.perf_counter()
    n0 = ev.count
    free = model.free

    def cost_at(x):
        c = fit_cost(ev(model, x, WITHOUT_L1))
        log(f"  {model.name}: " + ", ".join(f"{f.key} {v:.4g}" for f, v in zip(free, x)) + f" -> cost {c:.5f}")
        return c

    def at(u):          # the unit cube onto the bounds: logarithmic for a positive scale, linear from 0
        return [f.lo * (f.hi / f.lo) ** float(v) if f.lo > 0 else f.lo + (f.hi - f.lo) * float(v)
                for f, v in zip(free, u)]
    if len(free) == 1:
        x = at([_line_search(lambda u: cost_at(at([u])), GRID_1D)[0]])
    elif len(free) == 2:    # the profile: the best second parameter for each first one on a grid, then polished
        def best_second(u0):
            u1, c = _line_search(lambda u: cost_at(at([u0, u])), GRID_2D)
            return c, (u0, u1)
        c, u = min(best_second(i / (GRID_2D - 1)) for i in range(GRID_2D))
        if c < FAILED_COST:
            d = [-0.05 if v > 0.5 else 0.05 for v in u]
            r = optimize.minimize(lambda v: cost_at(at(v)), u, method="Nelder-Mead", bounds=[(0.0, 1.0)] * 2,
                                  options={"initial_simplex": [u, (u[0] + d[0], u[1]), (u[0], u[1] + d[1])],
                                           "xatol": 2e-3, "fatol": 1e-5, "maxfev": 20})
            u = tuple(float(v) for v in r.x) if r.fun <= c else u
        x = at(u)
    else:
        x = []
    x = [float(f"{v:.{DIGITS}g}") for v in x]      # what the scenario file ships, exactly
    res = ev(model, x, CONTROLLERS)
    m = means(res)
    return {"name": model.name, "description": model.description,
            "free": [{"key": f.key, "lo": f.lo, "hi": f.hi, "unit": f.unit} for f in free],
            "x": {f.key: v for f, v in zip(free, x)}, "wind": model.wind(x), "sets": model.sets(x),
            "fit_cost": fit_cost(res), "evaluations": ev.count - n0, "wall_time_s": time.perf_counter() - t0,
            "rows": {c: {"ise": m[c][0], "iae": m[c][1], "ise_seeds": res[c]["ise"], "iae_seeds": res[c]["iae"],
                         "diverged": res[c]["diverged"]} for c in CONTROLLERS},
            "residual_pct": {c: [100.0 * (m[c][j] / TABLE3[c][j] - 1.0) for j in range(2)] for c in CONTROLLERS},
            "rankings": rankings(res), "seeds": len(ev.seeds),
            "insane": sanity(model, x) + (["runs diverge at every point tried"] if fit_cost(res) >= FAILED_COST
                                          else [])}


def _line_search(cost, n: int) -> tuple[float, float]:
    """(u, cost) minimizing cost over [0, 1]: an n-point grid brackets the best region (a diverging range is a
    flat plateau at FAILED_COST), bounded Brent refines it."""
    from scipy import optimize

    grid = [i / (n - 1) for i in range(n)]
    costs = [cost(u) for u in grid]
    i = min(range(n), key=costs.__getitem__)
    if costs[i] >= FAILED_COST:
        return grid[i], costs[i]
    r = optimize.minimize_scalar(cost, bounds=(grid[max(i - 1, 0)], grid[min(i + 1, n - 1)]), method="bounded",
                                 options={"xatol": 2e-3, "maxiter": 12})
    return (float(r.x), float(r.fun)) if r.fun <= costs[i] else (grid[i], costs[i])


def choose(results: list[dict]) -> tuple[dict | None, str]:
    """The chosen candidate and the reason (module docstring, step 4)."""
    sane = [r for r in results if not r["insane"]]
    if not sane:
        return None, "no candidate's optimum is physically sane"
    best = min(r["fit_cost"] for r in sane)
    near = [r for r in sane if r["fit_cost"] <= best * 1.01 + 1e-12]
    pick = min(near, key=lambda r: (len(r["free"]), r["fit_cost"]))
    rest = sorted((r for r in sane if r is not pick), key=lambda r: r["fit_cost"])
    why = (f"the smallest fit cost on the four cells without L1 among the physically sane candidates "
           f"({pick['fit_cost']:.4f}" + (f"; next: {rest[0]['name']} {rest[0]['fit_cost']:.4f}" if rest else "")
           + ")" + ("; fewer free parameters within 1 % of the best" if len(near) > 1 else ""))
    return pick, why


def accepted(r: dict) -> dict:
    """The acceptance on a candidate's rows: all eight cells within 10 %, rankings on >= 9 of 10 seeds."""
    cells = {f"{c} {k}": r["residual_pct"][c][j] for c in CONTROLLERS for j, k in enumerate(METRICS)}
    bad = [k for k, v in cells.items() if abs(v) > 10.0]
    need = math.ceil(0.9 * r["seeds"])
    return {"cells_outside_10pct": bad, "rankings": r["rankings"], "rankings_needed": need,
            "met": not bad and r["rankings"] >= need}


def calibrate(models=MODELS, seeds=range(1, 11), workers: int = 2, log=print) -> dict:
    """Run the protocol; returns the JSON document (module docstring)."""
    t0 = time.perf_counter()
    ev = Evaluator(seeds, workers, log)
    calm = means(ev(CALM, [], CONTROLLERS))
    results = []
    for m in models:
        log(f"calibrate: {m.name} ({len(m.free)} free: {', '.join(f.key for f in m.free) or '-'})")
        results.append(fit(m, ev, log))
    pick, why = choose(results)
    return {"protocol": __doc__.split("The protocol:", 1)[1].split("The output JSON", 1)[0].strip(),
            "paper": TABLE3, "seeds": list(ev.seeds), "calm": {c: list(v) for c, v in calm.items()},
            "models": results, "chosen": pick["name"] if pick else None, "why": why,
            "acceptance": accepted(pick) if pick else None, "evaluations": ev.count,
            "wall_time_s": time.perf_counter() - t0,
            "command": "l1quad calibrate --seeds {}-{} --workers {}".format(min(ev.seeds), max(ev.seeds), workers)}


def wind_table(doc: dict):
    """The [sim.wind] table of the chosen candidate (a tomlkit table), with the fit named in a comment."""
    import tomlkit
    r = next(m for m in doc["models"] if m["name"] == doc["chosen"])
    fitted = ", ".join(f"{k} = {v:.4g}" for k, v in r["x"].items()) or "nothing"
    table = tomlkit.table()
    for line in (f"calibrated by `{doc['command']}` (docs/calibration.json, docs/reproduction.md):",
                 f"candidate \"{r['name']}\", {r['description']};",
                 f"fitted {fitted} to the {len(doc['seeds'])}-seed means of the rows WITHOUT L1 only (STC and NFTSTC,",
                 "ISE and IAE); the L1 rows are predictions."):
        table.add(tomlkit.comment(line))
    for k, v in r["wind"].items():
        table.add(k, v)
    table.add(tomlkit.nl())  # the blank line before the next table
    return table


def write_scenario(doc: dict, path: Path) -> Path:
    """Replace the [sim.wind] table of the scenario file at `path` by `wind_table(doc)`; the rest of the file, its
    comments and layout included, stays as it is (tomlkit)."""
    import tomlkit
    from tomlkit.exceptions import TOMLKitError
    try:
        toml_doc = tomlkit.parse(path.read_text())
    except TOMLKitError as exc:
        raise ConfigError(f"{path}: not valid TOML: {exc}") from None
    sim = toml_doc.get("sim")
    if not isinstance(sim, dict) or not isinstance(sim.get("wind"), dict):
        raise ConfigError(f"{path}: no [sim.wind] table to replace")
    sim["wind"] = wind_table(doc)
    path.write_text(tomlkit.dumps(toml_doc))
    return path


def print_summary(doc: dict, file=sys.stdout) -> None:
    """One line per candidate: fitted values, cost, residuals (%) in the eight cells, rankings, sanity."""
    print(f"{'candidate':22s} {'fitted':34s} {'cost':>7s} " + " ".join(f"{NAMES[c]:>13s}" for c in CONTROLLERS)
          + "  rank  sane", file=file)
    for r in doc["models"]:
        x = ", ".join(f"{k.split('_')[0]} {v:.3g}" for k, v in r["x"].items())
        cells = " ".join(f"{r['residual_pct'][c][0]:+6.1f}/{r['residual_pct'][c][1]:+5.1f}" for c in CONTROLLERS)
        print(f"{r['name']:22s} {x:34s} {r['fit_cost']:7.4f} {cells}  {r['rankings']:2d}/{r['seeds']:<2d} "
              f"{'yes' if not r['insane'] else 'no'}", file=file)
    print(f"chosen: {doc['chosen']} ({doc['why']})", file=file)


def cmd_calibrate(args) -> int:
    from ground import scenario as scen
    seeds = scen.parse_seeds(args.seeds)
    if len(seeds) < 2:
        raise ConfigError(f"--seeds {args.seeds!r}: the fit needs seed means, give at least two seeds")
    names = [m.name for m in MODELS]
    chosen = names if not args.models else [s.strip() for s in args.models.split(",") if s.strip()]
    unknown = [n for n in chosen if n not in names]
    if unknown:
        raise ConfigError(f"--models: unknown candidate {unknown[0]!r}; choose from {', '.join(names)}")
    workers = sweep.parse_workers(args.workers)
    log = (lambda s: None) if args.quiet else (lambda s: print(s, file=sys.stderr, flush=True))
    doc = calibrate([m for m in MODELS if m.name in chosen], seeds, workers, log)
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    scen.write_json(out, doc)
    print_summary(doc)
    print(f"\ncalibration: {out} ({doc['evaluations']} evaluations in {doc['wall_time_s']:.0f} s)")
    if args.write_scenario and doc["chosen"]:
        print(f"scenario: {write_scenario(doc, scen.find('wind'))}")
    return 0


def add_parser(sub) -> argparse.ArgumentParser:
    """Register `l1quad calibrate` on the subparsers of `ground.cli`."""
    p = sub.add_parser("calibrate", help="fit the wind of scenario 1 to the paper's rows without L1",
                       description=__doc__.split("\n\n")[0], formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--models", help="comma list of candidates (default all): " + ", ".join(m.name for m in MODELS))
    p.add_argument("--seeds", default="1-10", help="seeds of the means (default 1-10, the paper's table)")
    p.add_argument("--workers", default="2", metavar="N", help="local worker processes (default 2)")
    p.add_argument("--out", default="docs/calibration.json", help="result file (default docs/calibration.json)")
    p.add_argument("--write-scenario", action="store_true",
                   help="write the chosen candidate into scenarios/wind.toml's [sim.wind] table")
    p.add_argument("--quiet", action="store_true", help="no progress output")
    p.set_defaults(func=cmd_calibrate)
    return p

