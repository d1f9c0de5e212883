"""Robustness beyond the paper: delay margins and noise tolerance of the four laws in both profiles, predicted and
measured, the ISE under the fault cases, and what each element of the robust profile contributes.

* predicted (`predict`): the linearized closed loop of `autopilot.analysis.margins` at the operating amplitudes of each
  law's nominal wind flight (seed 1, after 20 s): per channel the largest loop delay D_up + D_down (periods) with
  spectral radius < 1 (the onset), its phase-margin value, the bound over the amplitudes a run reaches before it
  counts as lost (the loss), for the robust profile the margin with the delay compensated; and the one-way latency
  that predicts (a one-way latency of L ms is ceil(L / 10 ms) periods each way);
* measured (`delay_search`, `noise_search`): the largest one-way sim-link latency (10 ms steps) and the
  largest multiple k of sigma1 (ODOMETRY noise per axis and sample: 0.02 m, 0.05 m/s, 0.005 rad, 0.01 rad/s) that fly
  the wind scenario on every seed without divergence, searched from the prediction;
* the fault cases (`ask_faults`, `fault_table`): mean ISE / IAE and divergences per law and profile; the ablation: the
  robust profile with one element off at a time.

A runner flies a scenario with `--set` values on seeds and returns result rows: `sweep_runner` (default; the batched
sweep, which flies the processes' flight: ground.campaign.batch) or `process_runner` (`l1quad run`). The robust profile
measures the loop delay on the link itself (TIMESYNC, `autopilot.laws.delay`) unless told not to. `l1quad report` writes
the section "Robustness beyond the paper" from `measure`'s document (`section`, `ground.research.plots_robustness`);
`benchmarks/margins.py` prints it.
"""
from __future__ import annotations

import dataclasses
import functools
import json
import math
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

from autopilot.analysis import margins as mg
from autopilot.laws.params import CONTROLLERS, PROFILES, gain_vector
from l1quad.telemetry import CONTROL_INDEX as CI, TRUTH_INDEX as TI
from ground.campaign import inprocess, sweep
from ground import scenario
from ground.research import flights
from ground.scoring import ScoringConfig
from ground.research.paper import NAMES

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
            "no lead (l1_lead_s 0)": {"l1_lead_s": 0.0},
            "no delay compensation (delay_compensation 0)": {"delay_compensation": 0}}


def case_sets(latency_ms=0.0, jitter_ms=0.0, loss=0.0, noise_k=0.0, profile="paper", robust=None,
              measured=True) -> list[str]:
    """--set values of a fault case flown with `profile` (`robust`: RobustParams overrides; `measured` False: the
    robust profile compensates no delay, else the one it measures on the link with TIMESYNC)."""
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
        sets.append('autopilot.profile="robust"')
        if not measured:
            sets.append("autopilot.robust.delay_periods=0")
        sets += [f"autopilot.robust.{k}={v:g}" for k, v in (robust or {}).items()]
    return sets


def sweep_runner(name, sets, controller, seeds, workers=None):
    """The batched sweep (the processes' flight, in this process: ground.campaign.batch), on local workers."""
    return sweep.sweep(scenario.load(name, sets), [controller], list(seeds), workers=workers)[0]


def process_runner(name, sets, controller, seeds):
    """`l1quad run` across the processes, the seeds one after the other."""
    with tempfile.TemporaryDirectory(prefix="l1quad-margins-") as out:
        cmd = [sys.executable, "-m", "ground.cli", "run", name, "--controller", controller, "--seeds",
               ",".join(str(s) for s in seeds), "--no-plots", "--quiet", "--out", out]
        for s in sets:
            cmd += ["--set", s]
        proc = subprocess.run(cmd, capture_output=True, text=True)
        path = Path(out) / "results.json"
        if not path.exists():
            raise RuntimeError(f"l1quad run failed ({proc.returncode}): {proc.stderr[-2000:]}")
        return json.loads(path.read_text())["runs"]


RUNNERS = {"sweep": sweep_runner, "processes": process_runner}


@functools.lru_cache(maxsize=None)
def operating_amplitudes(controller: str, profile: str):
    """(translation, rotation) `Amplitudes` of the nominal wind flight (seed 1, t >= 20 s, in-process; flown once
    per law and profile: the prediction and the figures both need them)."""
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
    """`mg.bounded_margin` over the amplitudes the run can reach before it counts as lost (the scoring's error and
    tilt limits): the loss of the loop when its falling sliding gains cannot stop the oscillation."""
    sc = ScoringConfig()
    return mg.bounded_margin(G, ch, at, ar, tc_s=tc_s, limits=(sc.diverge_error_m, math.radians(sc.diverge_tilt_deg)))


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



def _probe(tried: dict, probe):
    """One probe of a search: asks whether `probe` flies every seed (yields it; 0 flies without a flight) unless it
    was tried; a search delegates to it with `yield from`."""
    if probe not in tried:
        tried[probe] = probe == 0 or bool((yield probe))
    return tried[probe]


def delay_search(guess_ms=None, max_ms=300):
    """The largest one-way latency (10 ms steps, <= max_ms) that flies every seed, as a search that yields the
    latencies it needs flown and is sent whether they fly: the guess and the next step first, then bisection.
    Returns {'margin_ms', 'tried': {ms: flies}}."""
    tried: dict = {}
    lo, hi = 0, None
    if guess_ms is not None:
        g = min(max(int(guess_ms), 0), max_ms)
        if (yield from _probe(tried, g)):
            lo = g
            if g + 10 <= max_ms and not (yield from _probe(tried, g + 10)):
                return {"margin_ms": g, "tried": tried}
        else:
            hi = g
    if hi is None:
        step = 40
        probe = lo + step
        while probe <= max_ms and (yield from _probe(tried, probe)):
            lo, probe = probe, probe + step
        hi = probe if probe <= max_ms else None
        if hi is None:
            return {"margin_ms": lo, "tried": tried, "beyond": max_ms}
    while hi - lo > 10:
        mid = lo + 10 * ((hi - lo) // 20)
        if (yield from _probe(tried, mid)):
            lo = mid
        else:
            hi = mid
    return {"margin_ms": lo, "tried": tried}


def noise_search(k_max=8):
    """The largest integer multiple k <= k_max of sigma1 that flies every seed (bisection), as a search like
    `delay_search`. Returns {'k', 'tried': {k: flies}}."""
    tried: dict = {}
    lo, hi = 0, k_max + 1
    if (yield from _probe(tried, k_max)):
        return {"k": k_max, "tried": tried, "beyond": k_max}
    while hi - lo > 1:
        mid = (lo + hi) // 2
        lo, hi = (mid, hi) if (yield from _probe(tried, mid)) else (lo, mid)
    return {"k": lo, "tried": tried}


def ask_faults(plan, laws, profiles, seeds, cases=CASES, robust=None) -> dict:
    """Ask `plan` for the fault cases: {case: {profile: {law: handle}}}."""
    return {case: {prof: {law: plan.need(SCENARIO, case_sets(lat, jit, loss, k, prof, robust), law, seeds)
                          for law in laws} for prof in profiles}
            for case, (lat, jit, loss, k) in cases.items()}


def fault_table(plan, asked: dict, log=None) -> dict:
    """{case: {profile: {law: mean ISE, IAE, diverged count}}} of the flights `ask_faults` asked for."""
    out: dict = {}
    for case, per in asked.items():
        for prof, handles in per.items():
            for law, handle in handles.items():
                rows = plan.rows(handle)
                r = out.setdefault(case, {}).setdefault(prof, {})[law] = {
                    "ise": float(np.mean([r["ise"] for r in rows])), "iae": float(np.mean([r["iae"] for r in rows])),
                    "diverged": sum(bool(r["diverged"]) for r in rows), "n": len(rows)}
                if log is not None:
                    log(f"  {case:26s} {prof:6s} {law:9s} ISE {r['ise']:10.2f} IAE {r['iae']:8.2f} diverged "
                        f"{r['diverged']}/{len(rows)}")
    return out


def _searches(doc, parts, laws, profiles) -> dict:
    """{(part, key): (search, its probe's --set values, law, what to log at its end)} of the delay margins (the
    robust profile also without the delay measured) and the noise tolerances, with `doc`'s entries in order."""
    out = {}
    if "delay" in parts:
        doc["measured_delay"] = {}
        for key, pr in doc["predicted"].items():
            prof, law = key.split()
            variants = [("", True, pr["one_way_ms"])]
            if prof == "robust":
                variants.append((" (delay not measured)", False, pr["one_way_uncompensated_ms"]))
            for label, measured, guess in variants:
                doc["measured_delay"][key + label] = None
                out[("measured_delay", key + label)] = (
                    delay_search(guess), lambda ms, p=prof, m=measured: case_sets(ms, profile=p, measured=m), law,
                    lambda m, k=key + label, g=guess: f"delay margin {k}: {m['margin_ms']} ms (predicted {g} ms)")
    if "noise" in parts:
        doc["noise"] = {}
        for prof in profiles:
            for law in laws:
                doc["noise"][f"{prof} {law}"] = None
                out[("noise", f"{prof} {law}")] = (
                    noise_search(), lambda k, p=prof: case_sets(noise_k=k, profile=p), law,
                    lambda m, k=f"{prof} {law}": f"noise tolerance {k}: {m['k']} x sigma1")
    return out


def _run_searches(plan, searches: dict, seeds, doc, say) -> None:
    """Every search one probe a round, the probes of a round flown together and with whatever else the plan was
    asked for; each search's result into doc[part][key]."""
    asked, answer = {}, {name: None for name in searches}
    while answer:
        for name, flies in list(answer.items()):
            search, sets_of, law, said = searches[name]
            try:
                probe = next(search) if flies is None else search.send(flies)
            except StopIteration as stop:
                doc[name[0]][name[1]] = stop.value
                say(said(stop.value))
                continue
            asked[name] = plan.need(SCENARIO, sets_of(probe), law, seeds)
        plan.fly()
        answer = {name: plan.flies(handle) for name, handle in asked.items()}
        asked = {}
    plan.fly()  # the tables, when no search asked


def measure(seeds, runner=sweep_runner, laws=CONTROLLERS, profiles=PROFILES,
            parts=("predict", "delay", "noise", "faults", "ablation"), log=None, plan=None) -> dict:
    """Everything of the section, measured on `seeds`: {"predicted", "measured_delay", "noise", "faults",
    "ablation"} (each part on request); the robust profile's delay margin also without the delay measured. The
    flights go to `plan` (`ground.research.flights`; default: the sweep's plan, or `runner`'s): the fault cases,
    the ablation and every search's first probe in one campaign, then the searches' next probes, round by round."""
    say = log or (lambda s: None)
    if plan is None:
        plan = flights.Plan(log=log) if runner is sweep_runner else flights.RunnerPlan(runner, log)
    seeds = list(seeds)
    doc: dict = {"seeds": seeds, "laws": list(laws), "profiles": list(profiles)}
    if {"predict", "delay"} & set(parts):
        doc["predicted"] = {f"{p} {law}": predict(law, p) for p in profiles for law in laws}
        say("predicted: " + ", ".join(f"{k} {v['one_way_ms']} ms" for k, v in doc["predicted"].items()))
    searches = _searches(doc, parts, laws, profiles)
    l1 = [x for x in laws if x.startswith("l1-")]
    faults = ask_faults(plan, laws, profiles, seeds) if "faults" in parts else None
    ablation = ({name: ask_faults(plan, l1, ["robust"], seeds, robust=over) for name, over in ABLATION.items()}
                if "ablation" in parts else None)
    _run_searches(plan, searches, seeds, doc, say)
    if faults is not None:
        doc["faults"] = fault_table(plan, faults, log)
    if ablation is not None:
        doc["ablation"] = {name: fault_table(plan, asked, log) for name, asked in ablation.items()}
    say("flight plan: " + plan.summary())
    return doc


BEGIN, END = "<!-- robustness:begin -->", "<!-- robustness:end -->"


def _cell(r) -> str:
    """ISE / IAE of a fault-table entry, or how many seeds diverged."""
    if r["diverged"]:
        return f"{r['diverged']}/{r['n']} diverged"
    return f"{r['ise']:.2f} / {r['iae']:.2f}"


def _best(entries: dict, key: str) -> str:
    """The law with the lowest mean `key` among those without divergence (or '-')."""
    ok = {law: r[key] for law, r in entries.items() if not r["diverged"]}
    return NAMES[min(ok, key=ok.get)] if ok else "-"


def _delay_lines(doc, span) -> list[str]:
    lines = ["### Delay margins, predicted and measured", "",
             "Largest one-way latency (10 ms steps) with which every seed flies the wind scenario without "
             "divergence (tilt > 90 deg or error > 20 m). Predicted: the onset (the largest loop delay D with "
             "a stable linearization at the law's operating amplitudes), the loss (the largest D at which some "
             "amplitude the run can reach is stable), and the one-way latency that loss allows.", "",
             "| profile, law | onset D | loss D | predicted | measured | within one period |",
             "|---|---|---|---|---|---|"]
    for key, m in doc["measured_delay"].items():
        base = key.replace(" (delay not measured)", "")
        pr = doc["predicted"][base]
        unmeasured = key != base
        pred_ms = pr["one_way_uncompensated_ms"] if unmeasured else pr["one_way_ms"]
        plain = unmeasured or "compensated_periods" not in pr
        onset = pr["onset_periods"] if plain else "-"
        loss = pr["loss_periods"] if plain else pr["compensated_periods"]
        meas = f"{m['margin_ms']} ms" + (f" (>= {m['beyond']} ms tried)" if "beyond" in m else "")
        ok = "yes" if abs(m["margin_ms"] - pred_ms) <= 10 else "no"
        prof, law = base.split()
        lines.append(f"| {prof} {NAMES[law]}{' (delay not measured)' if unmeasured else ''} | {onset} | {loss} "
                     f"| {pred_ms} ms | {meas} | {ok} |")
    return lines + [""]


def _noise_lines(doc, span) -> list[str]:
    lines = ["### Noise tolerance", "", "Largest whole multiple k of sigma1 with which every seed flies.", "",
             "| law | " + " | ".join(f"{p} profile" for p in doc["profiles"]) + " |",
             "|---|" + "---|" * len(doc["profiles"])]
    for law in doc["laws"]:
        cells = [(f">= {m['k']}" if "beyond" in m else str(m["k"]))
                 for m in (doc["noise"][f"{p} {law}"] for p in doc["profiles"])]
        lines.append(f"| {NAMES[law]} | " + " | ".join(cells) + " |")
    return lines + [""]


def _fault_lines(doc, span) -> list[str]:
    lines = ["### ISE / IAE under the fault cases", "",
             f"Means over {span} (m^2 s / m s); a case in which some seed diverged shows how many.", "",
             "| case | profile | " + " | ".join(NAMES[law] for law in doc["laws"]) + " | lowest ISE | lowest IAE |",
             "|---|---|" + "---|" * (len(doc["laws"]) + 2)]
    for case, per in doc["faults"].items():
        for p, entries in per.items():
            lines.append(f"| {case} | {p} | " + " | ".join(_cell(entries[law]) for law in doc["laws"])
                         + f" | {_best(entries, 'ise')} | {_best(entries, 'iae')} |")
    return lines + [""]


def _nominal_lines(nominal10) -> list[str]:
    lines = ["### The robust profile's cost without faults (seeds 1-10, the nominal wind)", "",
             "| law | paper ISE / IAE | robust ISE / IAE | ISE change | IAE change |", "|---|---|---|---|---|"]
    for law in ("l1-stc", "l1-nftstc"):
        a, b = nominal10["paper"][law], nominal10["robust"][law]
        lines.append(f"| {NAMES[law]} | {a['ise']:.2f} / {a['iae']:.2f} | {b['ise']:.2f} / {b['iae']:.2f} | "
                     f"{100 * (b['ise'] - a['ise']) / a['ise']:+.1f} % | "
                     f"{100 * (b['iae'] - a['iae']) / a['iae']:+.1f} % |")
    return lines + [""]


def _ablation_lines(doc, span) -> list[str]:
    cases = list(next(iter(doc["ablation"].values())))
    l1 = [law for law in doc["laws"] if law.startswith("l1-")]
    lines = ["### What each element of the robust profile contributes (ablation)", "",
             "The robust profile with one element switched off at a time (`autopilot.robust.*`), the L1 laws, "
             f"means over {span}: ISE / IAE, or how many seeds diverged.", "",
             "| robust profile | " + " | ".join(f"{c}: {NAMES[law]}" for c in cases for law in l1) + " |",
             "|---|" + "---|" * (len(cases) * len(l1))]
    for name, table in doc["ablation"].items():
        lines.append(f"| {name} | " + " | ".join(_cell(table[c]["robust"][law]) for c in cases for law in l1) + " |")
    return lines + [""]


PARTS_BEFORE_NOMINAL = {"measured_delay": _delay_lines, "noise": _noise_lines, "faults": _fault_lines}


def section(doc: dict, figures=(), nominal10: dict | None = None, wall_s: float | None = None) -> list[str]:
    """The markdown lines of "Robustness beyond the paper" from `measure`'s document (between the section markers).
    `nominal10`: {profile: {law: row means}} of the nominal wind scenario over seeds 1-10."""
    seeds = doc["seeds"]
    span = f"seeds {seeds[0]}-{seeds[-1]}" if seeds == list(range(seeds[0], seeds[-1] + 1)) else f"{len(seeds)} seeds"
    lines = [BEGIN, "## Robustness beyond the paper", "",
             "The paper names communication delay and noisy measurements as its future work. The wind scenario "
             "(90 s) flown with the simulator link impaired (`faults.sim_link`: one-way latency L applied to each "
             "direction and quantized up to whole 10 ms periods, so a command acts D = 2 ceil(L / 10 ms) periods "
             "after the state it answers) and with Gaussian ODOMETRY noise (sigma1 per axis and sample: "
             + ", ".join(f"{k.replace('odometry_', '')} {v:g}" for k, v in SIGMA1.items()) + "), in both "
             "profiles: the paper's (Table 2, the laws as printed) and the opt-in robust one (docs/robustness.md: "
             "the design, the model and why each element). Every number below is measured on "
             f"{span} by `l1quad report --only robustness` (the batched sweep, which flies the processes' flight) "
             "or predicted by the linearized closed loop (`autopilot.analysis.margins`).", ""]
    for part, lines_of in PARTS_BEFORE_NOMINAL.items():
        if part in doc:
            lines += lines_of(doc, span)
    if nominal10:
        lines += _nominal_lines(nominal10)
    if "ablation" in doc:
        lines += _ablation_lines(doc, span)
    if figures:
        lines += ["Figures: " + ", ".join(f"[{Path(p).name}](figures/{Path(p).name})" for p in figures), ""]
    if wall_s is not None:
        lines += [f"This section: measured in {wall_s:.0f} s, regenerated alone by "
                  "`.venv/bin/l1quad report --only robustness`."]
    lines.append(END)
    return lines
