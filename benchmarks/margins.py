"""Delay margins and noise tolerance of the four laws in both profiles: predicted (`autopilot.margins`) and measured.

Run: .venv/bin/python benchmarks/margins.py [--runner emulated|processes] [--seeds 1-3] [--only PARTS]
         [--laws stc,...] [--profiles paper,robust] [--json FILE] [--figures DIR]
     PARTS (comma list, default all): predict, delay, noise, faults, ablation, figures

* predict: the linearized closed loop at the operating amplitudes of each law's nominal wind flight (seed 1, after
  20 s, in-process): per channel the largest total loop delay (periods) with spectral radius < 1 (the onset), the
  fractional margin from the phase margin, the bound over the amplitudes a run reaches before it counts as lost
  (the loss), for the robust profile the margin with the delay compensated, and the one-way latency that predicts
  (a one-way latency of L ms is ceil(L / 10) periods each way);
* delay: the largest one-way sim-link latency (10 ms steps) that flies the wind scenario on every seed without
  divergence, searched from the prediction (it and the next step first, then bisection); the robust profile also
  with the delay not measured (compensating none);
* noise: the largest multiple k of sigma1 (ODOMETRY: 0.02 m, 0.05 m/s, 0.005 rad, 0.01 rad/s per axis and sample)
  that flies every seed (integer k, bisection);
* faults: the issue's fault cases, mean ISE / IAE and divergences per law and profile;
* ablation: the robust profile with one element off at a time, same cases, the L1 laws;
* figures: margin against the L1 bandwidth omega_c and predictor pole a_s (paper profile), spectral radius against
  delay (PNG into --figures).

A runner is a function runner(scenario_name, sets, controller, seeds) -> result rows (the `l1quad run` schema:
'ise', 'iae', 'diverged', ...). `processes` flies `l1quad run` across the processes, one seed after the other;
`emulated` flies `benchmarks/linkemu.py` in this process (the same link and noise models, ~1 s a run). The batched
sweep with faults fits the same signature: `lambda name, sets, c, seeds: sweep.sweep(scenario.load(name, sets),
[c], seeds)[0]`. The robust profile is told the loop delay the link imposes (`autopilot.robust.delay_periods`,
what `autopilot.delay.LoopDelayEstimator` measures) until the processes feed it the measured one.
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import math
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from autopilot import control as ctl  # noqa: E402
from autopilot import margins as mg  # noqa: E402
from autopilot.params import CONTROLLERS, PROFILES, gain_vector  # noqa: E402
from ground import inprocess, scenario  # noqa: E402
from l1quad.telemetry import CONTROL_INDEX as CI, TRUTH_INDEX as TI  # noqa: E402

SCENARIO = "wind"
SIGMA1 = {"odometry_pos_m": 0.02, "odometry_vel_mps": 0.05, "odometry_att_rad": 0.005, "odometry_rates_radps": 0.01}
CASES = {  # the acceptance cases: (one-way latency ms, jitter ms, loss, noise multiple of sigma1)
    "nominal": (0, 0, 0.0, 0), "50 ms + 5 ms jitter": (50, 5, 0.0, 0), "3 sigma1 noise": (0, 0, 0.0, 3),
    "5 % loss + 20 ms": (20, 0, 0.05, 0), "20 ms + sigma1 + 2 % loss": (20, 0, 0.02, 1)}
ABLATION = {"robust": {}, "raw rate (rate_tau_s 0)": {"rate_tau_s": 0.0},
            "translation predictor: command (l1_input_translation 0)": {"l1_input_translation": 0},
            "translation predictor: no blend (l1_blend_radps 0)": {"l1_blend_radps": 0.0},
            "rotation predictor: command (l1_input_rotation 0)": {"l1_input_rotation": 0},
            "one-stage filter at 10 rad/s": {"l1_filter_order": 1, "translation_omega_c": 10.0},
            "no delay compensation (delay_compensation 0)": {"delay_compensation": 0}}


# ------------------------------------------------------------------------------------------------ scenarios

def loop_delay_periods(latency_ms: float, jitter_ms: float = 0.0, ts_s: float = 0.01) -> int:
    """The loop delay D_up + D_down a link imposes: each way the latency (and half the jitter, the median)
    quantized up to whole periods, as the simulator applies it."""
    if latency_ms <= 0.0 and jitter_ms <= 0.0:
        return 0
    return 2 * math.ceil((latency_ms + 0.5 * jitter_ms) * 1e-3 / ts_s - 1e-6)


def case_sets(latency_ms=0.0, jitter_ms=0.0, loss=0.0, noise_k=0.0, profile="paper", robust=None,
              measured=True) -> list[str]:
    """--set values of a fault case flown with `profile` (`robust`: RobustParams overrides; `measured` False: the
    robust profile is not told the loop delay and compensates none)."""
    sets = []
    if latency_ms:
        sets.append(f"faults.sim_link.latency_ms={latency_ms:g}")
    if jitter_ms:
        sets.append(f"faults.sim_link.jitter_ms={jitter_ms:g}")
    if loss:
        sets.append(f"faults.sim_link.loss={loss:g}")
    if noise_k:
        sets += [f"faults.noise.{k}=[{v * noise_k:g},{v * noise_k:g},{v * noise_k:g}]" for k, v in SIGMA1.items()]
    if profile == "robust":
        told = min(loop_delay_periods(latency_ms, jitter_ms), ctl.NBUF - 1) if measured else 0
        sets += ['autopilot.profile="robust"',  # what autopilot.delay measures, at most the buffer
                 f"autopilot.robust.delay_periods={told}"]
        sets += [f"autopilot.robust.{k}={v:g}" for k, v in (robust or {}).items()]
    return sets


# ------------------------------------------------------------------------------------------------ runners

def emulated_runner(name, sets, controller, seeds):
    """`benchmarks/linkemu.py`: the processes' link and noise models in this process."""
    import linkemu
    return [linkemu.run(scenario.load(name, sets, seed=s), controller)[0] for s in seeds]


def process_runner(name, sets, controller, seeds):
    """`l1quad run` across the processes, the seeds one after the other."""
    with tempfile.TemporaryDirectory(prefix="l1quad-margins-") as out:
        cmd = [str(ROOT / ".venv" / "bin" / "l1quad"), "run", name, "--controller", controller, "--seeds",
               ",".join(str(s) for s in seeds), "--no-plots", "--quiet", "--out", out]
        for s in sets:
            cmd += ["--set", s]
        proc = subprocess.run(cmd, capture_output=True, text=True)
        path = Path(out) / "results.json"
        if not path.exists():
            raise RuntimeError(f"l1quad run failed ({proc.returncode}): {proc.stderr[-2000:]}")
        return json.loads(path.read_text())["runs"]


RUNNERS = {"emulated": emulated_runner, "processes": process_runner}


def flies(runner, sets, controller, seeds) -> tuple[bool, list]:
    rows = runner(SCENARIO, sets, controller, seeds)
    return not any(r["diverged"] for r in rows), rows


# ------------------------------------------------------------------------------------------------ prediction

def operating_amplitudes(controller: str, profile: str):
    """(translation, rotation) `Amplitudes` of the nominal wind flight (seed 1, t >= 20 s, in-process)."""
    sc = scenario.load(SCENARIO, case_sets(profile=profile))
    truth, control, _ = inprocess.run(sc, controller)
    k = truth[:, 0] >= 20e6
    t, c = truth[k], control[k]

    def cols(tab, idx, name):
        return tab[:, idx[name + "_x"]:idx[name + "_x"] + 3]
    rot_ed = t[:, TI["rates_radps_x"]:TI["rates_radps_x"] + 3] - cols(c, CI, "eta_cmd_rate_radps")
    return (mg.operating_amplitudes(cols(c, CI, "err_pos_m"), cols(c, CI, "err_vel_mps"), cols(c, CI, "sigma_p")),
            mg.operating_amplitudes(cols(c, CI, "err_eta_rad"), rot_ed, cols(c, CI, "sigma_eta")))


def params_of(controller: str, profile: str, robust=None):
    sc = scenario.load(SCENARIO, case_sets(profile=profile, robust=robust))
    return dataclasses.replace(sc.autopilot, controller=controller)


def _bounded(G, ch, at, ar, tc_s):
    """`mg.bounded_margin` over the amplitudes the run can reach before it counts as lost (20 m of error, 90 deg
    of tilt): the loss of the loop when its falling sliding gains cannot stop the oscillation."""
    sr = [s for s in (1, 3, 10, 30, 100, 300) if s * ar.e <= math.pi / 2] or [1]
    st = [s for s in (1, 3, 10, 30, 100, 300, 1000) if s * at.e <= 20.0] or [1]
    best = -1
    for a in st:
        for b in sr:
            m = mg.channel_model(G, ch, at.scaled(a), ar.scaled(b), tc_s=tc_s)
            if best >= 0 and mg.spectral_radius(m, best + 1) >= 1.0 - 1e-9:
                continue
            best = max(best, mg.delay_margin(m, 40))
    return best


def predict(controller: str, profile: str, tc_s: float = 0.01) -> dict:
    """Predicted margins of one law and profile (periods of total loop delay; module docstring): per channel the
    operating-point margin (onset), its phase-margin value, the bound over amplitudes (loss), and for the robust
    profile the margin with the delay compensated (measured exactly)."""
    at, ar = operating_amplitudes(controller, profile)
    G = gain_vector(params_of(controller, profile))
    robust = profile == "robust"
    out = {"amplitudes": {"translation": list(at), "rotation": list(ar)}, "channels": {}}
    for ch in mg.CHANNELS:
        m = mg.channel_model(G, ch, at, ar, tc_s=tc_s)
        pdm = mg.phase_delay_margin(m)
        row = {"margin_periods": mg.delay_margin(m, 40), "phase_margin_periods": None if pdm is None else pdm[2],
               "bounded_periods": _bounded(G, ch, at, ar, tc_s)}
        if robust:
            row["compensated_periods"] = mg.delay_margin(m, 40, matched=True)
        out["channels"][ch] = row
    rows = out["channels"].values()
    out["onset_periods"] = min(r["margin_periods"] for r in rows)
    out["loss_periods"] = min(r["bounded_periods"] for r in rows)
    out["one_way_uncompensated_ms"] = 10 * (out["loss_periods"] // 2)
    if robust:
        out["compensated_periods"] = min(r["compensated_periods"] for r in rows)
        # beyond the buffer the residual delay is not compensated: the loss is the buffer plus what the loop
        # survives uncompensated, which the linear model puts at the buffer's end
        out["one_way_ms"] = 10 * (out["compensated_periods"] // 2)
    else:
        out["one_way_ms"] = out["one_way_uncompensated_ms"]
    return out


# ------------------------------------------------------------------------------------------------ measurement

def delay_margin_ms(runner, controller, profile, seeds, guess_ms=None, max_ms=300, measured=True) -> dict:
    """The largest one-way latency (10 ms steps, <= max_ms) that flies every seed: the guess and the next step
    first, then bisection. {'margin_ms', 'tried': {ms: flies}}."""
    tried = {}

    def ok(ms):
        if ms not in tried:
            tried[ms] = ms == 0 or flies(runner, case_sets(ms, profile=profile, measured=measured), controller,
                                         seeds)[0]
        return tried[ms]

    lo, hi = 0, None
    if guess_ms is not None:
        g = min(max(int(guess_ms), 0), max_ms)
        if ok(g):
            lo = g
            if g + 10 <= max_ms and not ok(g + 10):
                return {"margin_ms": g, "tried": tried}
        else:
            hi = g
    if hi is None:
        step = 40
        probe = lo + step
        while probe <= max_ms and ok(probe):
            lo, probe = probe, probe + step
        hi = probe if probe <= max_ms else None
        if hi is None:
            return {"margin_ms": lo, "tried": tried, "beyond": max_ms}
    while hi - lo > 10:
        mid = lo + 10 * ((hi - lo) // 20)
        if ok(mid):
            lo = mid
        else:
            hi = mid
    return {"margin_ms": lo, "tried": tried}


def noise_tolerance(runner, controller, profile, seeds, k_max=8) -> dict:
    """The largest integer multiple k <= k_max of sigma1 that flies every seed (bisection)."""
    tried = {}

    def ok(k):
        if k not in tried:
            tried[k] = k == 0 or flies(runner, case_sets(noise_k=k, profile=profile), controller, seeds)[0]
        return tried[k]
    lo, hi = 0, k_max + 1
    if ok(k_max):
        return {"k": k_max, "tried": tried, "beyond": k_max}
    while hi - lo > 1:
        mid = (lo + hi) // 2
        lo, hi = (mid, hi) if ok(mid) else (lo, mid)
    return {"k": lo, "tried": tried}


def fault_table(runner, laws, profiles, seeds, cases=CASES, robust=None) -> dict:
    """{case: {profile: {law: mean ISE, IAE, diverged count}}}."""
    out = {}
    for case, (lat, jit, loss, k) in cases.items():
        out[case] = {}
        for prof in profiles:
            out[case][prof] = {}
            for law in laws:
                rows = runner(SCENARIO, case_sets(lat, jit, loss, k, prof, robust), law, seeds)
                out[case][prof][law] = {"ise": float(np.mean([r["ise"] for r in rows])),
                                        "iae": float(np.mean([r["iae"] for r in rows])),
                                        "diverged": sum(bool(r["diverged"]) for r in rows), "n": len(rows)}
                print(f"  {case:26s} {prof:6s} {law:9s} ISE {out[case][prof][law]['ise']:10.2f} IAE "
                      f"{out[case][prof][law]['iae']:8.2f} diverged {out[case][prof][law]['diverged']}/{len(rows)}",
                      flush=True)
    return out


# ------------------------------------------------------------------------------------------------ figures

def figures(out_dir: Path) -> list[Path]:
    """margins_wc_as.png (paper L1-NFTSTC lateral margin against omega_c and a_s of each loop) and
    margins_rho.png (spectral radius against loop delay, both profiles, the four laws)."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    out_dir.mkdir(parents=True, exist_ok=True)
    paths = []
    at, ar = operating_amplitudes("l1-nftstc", "paper")
    base = params_of("l1-nftstc", "paper")
    wcs = np.array([1, 2, 3, 5, 7, 10, 15, 20, 30, 40])
    ass = np.array([1, 2, 5, 10, 20, 50, 100])
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.2))
    for ax, loop in zip(axes, ("translation", "rotation")):
        grid = np.empty((len(ass), len(wcs)))
        for i, a in enumerate(ass):
            for j, w in enumerate(wcs):
                lg = dataclasses.replace(getattr(base, loop), omega_c=float(w), a_s=float(a))
                G = gain_vector(dataclasses.replace(base, **{loop: lg}))
                grid[i, j] = min(mg.delay_margin(mg.channel_model(G, ch, at, ar), 20) for ch in mg.CHANNELS)
        im = ax.imshow(grid, origin="lower", aspect="auto", cmap="viridis", vmin=-1, vmax=10)
        for i in range(len(ass)):
            for j in range(len(wcs)):
                ax.text(j, i, f"{int(grid[i, j])}", ha="center", va="center", color="w", fontsize=8)
        ax.set_xticks(range(len(wcs)), [str(w) for w in wcs])
        ax.set_yticks(range(len(ass)), [str(a) for a in ass])
        ax.set_xlabel(f"{loop} omega_c (rad/s)")
        ax.set_ylabel(f"{loop} a_s (1/s)")
        ax.set_title(f"{loop} loop's omega_c and a_s varied")
    fig.suptitle("paper L1-NFTSTC: predicted loop-delay margin (periods; the other loop at Table 2; Table 2: "
                 "omega_c 10, a_s 5 / 10)")
    fig.colorbar(im, ax=axes, label="largest stable D_up + D_down (periods)")
    p = out_dir / "margins_wc_as.png"
    fig.savefig(p, dpi=110)
    plt.close(fig)
    paths.append(p)
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.2), sharey=True)
    for ax, prof in zip(axes, PROFILES):
        for law in CONTROLLERS:
            at, ar = operating_amplitudes(law, prof)
            G = gain_vector(params_of(law, prof))
            d = np.arange(0, 25)
            rho = [max(mg.spectral_radius(mg.channel_model(G, ch, at, ar, comp_delay=int(k) if prof == "robust"
                                                           else 0), int(k)) for ch in mg.CHANNELS) for k in d]
            ax.plot(d, rho, marker=".", label=law)
        ax.axhline(1.0, color="k", lw=0.8)
        ax.set_xlabel("loop delay D_up + D_down (periods of 10 ms)")
        ax.set_title(f"{prof} profile" + (" (delay compensated)" if prof == "robust" else ""))
        ax.grid(alpha=0.3)
        ax.legend()
    axes[0].set_ylabel("spectral radius of the linearized closed loop")
    p = out_dir / "margins_rho.png"
    fig.savefig(p, dpi=110)
    plt.close(fig)
    paths.append(p)
    return paths


def faults_figure(table: dict, out_dir: Path) -> Path:
    """margins_faults.png: mean ISE per fault case, law and profile (log scale; runs that diverged hatched)."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    cases = list(table)
    profiles = list(table[cases[0]])
    laws = list(table[cases[0]][profiles[0]])
    fig, ax = plt.subplots(figsize=(12, 4.5))
    width = 0.8 / (len(laws) * len(profiles))
    for i, (prof, law) in enumerate((p, w) for p in profiles for w in laws):
        x = np.arange(len(cases)) + (i - (len(laws) * len(profiles) - 1) / 2) * width
        ise = [table[c][prof][law]["ise"] for c in cases]
        div = [table[c][prof][law]["diverged"] > 0 for c in cases]
        bars = ax.bar(x, ise, width, label=f"{prof} {law}", color=f"C{laws.index(law)}",
                      alpha=0.45 if prof == "paper" else 1.0)
        for b, d in zip(bars, div):
            if d:
                b.set_hatch("xx")
    ax.set_yscale("log")
    ax.set_xticks(range(len(cases)), cases)
    ax.set_ylabel("mean ISE (m^2 s); hatched: some seed diverged")
    ax.set_title("wind scenario under the fault cases: paper profile (pale) and robust profile (solid)")
    ax.legend(ncol=2, fontsize=8)
    ax.grid(axis="y", alpha=0.3)
    p = out_dir / "margins_faults.png"
    fig.savefig(p, dpi=110, bbox_inches="tight")
    plt.close(fig)
    return p


# ------------------------------------------------------------------------------------------------ main

def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--runner", choices=tuple(RUNNERS), default="emulated")
    ap.add_argument("--seeds", default="1-3")
    ap.add_argument("--laws", default=",".join(CONTROLLERS))
    ap.add_argument("--profiles", default=",".join(PROFILES))
    ap.add_argument("--only", default="predict,delay,noise,faults,ablation,figures")
    ap.add_argument("--json", help="write the figures to this file")
    ap.add_argument("--figures", default=str(ROOT / "docs" / "figures"))
    ap.add_argument("--faults-json", help="draw the faults figure from this earlier --json output")
    args = ap.parse_args()
    from ground.cli import parse_seeds
    seeds, laws, profiles = parse_seeds(args.seeds), args.laws.split(","), args.profiles.split(",")
    parts, runner = set(args.only.split(",")), RUNNERS[args.runner]
    doc = {"runner": args.runner, "seeds": seeds}
    t0 = time.perf_counter()
    if parts & {"predict", "delay"}:
        doc["predicted"] = {f"{p} {law}": predict(law, p) for p in profiles for law in laws}
        print(f"{'profile law':18s} {'lateral':>8s} {'vertical':>8s} {'yaw':>5s} {'PM-based':>9s} {'onset':>6s} "
              f"{'loss':>5s} {'compensated':>11s} {'one-way ms':>10s} {'uncomp. ms':>10s}")
        for key, pr in doc["predicted"].items():
            ch = pr["channels"]
            pm = min(r["phase_margin_periods"] or 99 for r in ch.values())
            print(f"{key:18s} {ch['lateral']['margin_periods']:8d} {ch['vertical']['margin_periods']:8d} "
                  f"{ch['yaw']['margin_periods']:5d} {pm:9.2f} {pr['onset_periods']:6d} {pr['loss_periods']:5d} "
                  f"{pr.get('compensated_periods', '-'):>11} {pr['one_way_ms']:10d} "
                  f"{pr['one_way_uncompensated_ms']:10d}", flush=True)
    if "delay" in parts:
        doc["measured_delay"] = {}
        for key, pr in doc["predicted"].items():
            prof, law = key.split()
            variants = [("", True, pr["one_way_ms"])]
            if prof == "robust":
                variants.append((" (delay not measured)", False, pr["one_way_uncompensated_ms"]))
            for label, measured, guess in variants:
                doc["measured_delay"][key + label] = m = delay_margin_ms(runner, law, prof, seeds, guess,
                                                                         measured=measured)
                print(f"measured {key + label:38s} margin {m['margin_ms']} ms (predicted {guess} ms)  tried "
                      + " ".join(f"{ms}:{'ok' if f else 'DIV'}" for ms, f in sorted(m["tried"].items())),
                      flush=True)
    if "noise" in parts:
        doc["noise"] = {}
        for prof in profiles:
            for law in laws:
                doc["noise"][f"{prof} {law}"] = m = noise_tolerance(runner, law, prof, seeds)
                print(f"noise {prof:6s} {law:9s} flies {m['k']} x sigma1  tried "
                      + " ".join(f"{k}:{'ok' if f else 'DIV'}" for k, f in sorted(m["tried"].items())), flush=True)
    if "faults" in parts:
        print("faults:")
        doc["faults"] = fault_table(runner, laws, profiles, seeds)
    if "ablation" in parts:
        print("ablation (robust profile, one element off):")
        doc["ablation"] = {name: fault_table(runner, [x for x in laws if x.startswith("l1-")], ["robust"], seeds,
                                             robust=over) for name, over in ABLATION.items()}
    if "figures" in parts:
        doc["figures"] = [str(p) for p in figures(Path(args.figures))]
        table = doc.get("faults") or (json.loads(Path(args.faults_json).read_text())["faults"]
                                      if args.faults_json else None)
        if table:
            doc["figures"].append(str(faults_figure(table, Path(args.figures))))
        print("figures:", *doc["figures"])
    doc["wall_s"] = time.perf_counter() - t0
    print(f"done in {doc['wall_s']:.0f} s")
    if args.json:
        Path(args.json).write_text(json.dumps(doc, indent=1, default=float))


if __name__ == "__main__":
    main()
