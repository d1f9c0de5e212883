"""The report's wind sections: the shipped wind in one sentence (`describe`) and the calibration section
(`section`) generated from the document `l1quad calibrate` writes (`ground.research.calibrate`)."""
from __future__ import annotations

import math

from autopilot.laws.params import CONTROLLERS
from sitl.config import KT_MPS, PRESETS_W20_MPS
from sitl.environment.wind import mean_wind, wind_params
from ground.research.paper import METRICS, NAMES, TABLE3, WITHOUT_L1

def knots(mps: float) -> str:
    """A speed in m/s as whole knots, e.g. "65 kt"."""
    return f"{mps / KT_MPS:.0f} kt"


def describe(w, vehicle, altitude_m: float) -> str:
    """One sentence on a wind configuration (`sitl.config.WindConfig`) as the report prints it."""
    w20 = w.w20_effective_mps
    grade = [p for p, v in PRESETS_W20_MPS.items() if v <= w20 * (1 + 1e-9)]
    level = (f"MIL-F-8785C's '{grade[-1]}'" if grade and abs(PRESETS_W20_MPS[grade[-1]] - w20) < 0.05 else
             f"above '{grade[-1]}'" if grade else "below 'light'")
    text = f"Dryden turbulence (MIL-F-8785C low altitude), W20 = {w20:.3g} m/s ({knots(w20)}, {level})"
    if not w.enabled:
        return "no wind"
    if w.mean_speed_mps <= 0:
        text += ", no mean wind"
    elif w.mean_profile == "log":
        _, mx, my = mean_wind(wind_params(w), altitude_m)
        text += (f", MIL-F-8785C log-profile mean wind {w.mean_speed_mps:.3g} m/s at 20 ft "
                 f"({math.hypot(mx, my):.3g} m/s at {altitude_m:g} m) from {w.mean_from_deg:g} deg")
    else:
        text += f", constant mean wind {w.mean_speed_mps:.3g} m/s from {w.mean_from_deg:g} deg"
    drag = f"0.5 rho CdA |v_rel| v_rel (CdA = {vehicle.drag_cda_m2:g} m^2)"
    if w.coupling == "drag":
        return text + f"; the wind acts through the quadratic drag {drag}"
    ang = (f"MIL-F-8785C angular gusts p, q, r (span {w.span_m:g} m) as d_eta = k R^T omega_gust" if w.angular
           else "no angular gusts")
    return (text + f"; the gusts enter the model's disturbance channels d_p = k v_gust and {ang}, "
            f"k = {w.gain_per_s:.3g} 1/s; the mean wind acts through the quadratic drag {drag}")


def _cell(r: dict, c: str) -> str:
    v, p = r["rows"][c], r["residual_pct"][c]
    if v["diverged"]:
        return f"diverges in {v['diverged']} of {r['seeds']} runs"
    return f"{v['ise']:.1f} ({p[0]:+.0f} %) / {v['iae']:.1f} ({p[1]:+.0f} %)"


def section(doc: dict | None, shipped, source: str) -> list[str]:
    """Markdown lines of the report's calibration section from a calibration document (None: not run yet);
    `shipped`: the [sim.wind] config of scenarios/wind.toml, to say whether it is the chosen candidate."""
    lines = ["## Calibration of the wind (what the paper leaves open)", ""]
    if doc is None:
        return lines + [f"Not run yet: `l1quad calibrate` writes {source}.", ""]
    lines += [f"From `{doc['command']}` ({source}: {doc['evaluations']} sweeps of the scenario, "
              f"{doc['wall_time_s'] / 60:.0f} min). The protocol:", "", doc["protocol"], "",
              "Every candidate at its optimum, 10-seed means with the residual against the paper; the L1 columns "
              "are predictions (never fitted); ranking: seeds on which ISE and IAE both rank the four as the paper "
              "does.", "",
              "| candidate | fitted | fit cost | " + " | ".join(
                  f"{NAMES[c]} ISE / IAE{' (predicted)' if c not in WITHOUT_L1 else ''}" for c in CONTROLLERS)
              + " | ranking | physically sane |", "|---|---|---|" + "---|" * len(CONTROLLERS) + "---|---|"]
    for r in doc["models"]:
        fitted = ", ".join(f"{k} {v:.3g}" for k, v in r["x"].items())
        sane = "yes" if not r["insane"] else "no: " + "; ".join(r["insane"])
        lines.append(f"| **{r['name']}**: {r['description']} | {fitted} | {r['fit_cost']:.4f} | "
                     + " | ".join(_cell(r, c) for c in CONTROLLERS) + f" | {r['rankings']}/{r['seeds']} | {sane} |")
    pick = next((r for r in doc["models"] if r["name"] == doc["chosen"]), None)
    lines += [""]
    if pick is None:
        return lines + [f"No candidate chosen: {doc['why']}.", ""]
    same = all(getattr(shipped, k) == v for k, v in pick["wind"].items())
    acc = doc["acceptance"]
    lines += [f"**Chosen: {pick['name']}**, {doc['why']}. scenarios/wind.toml ships it: "
              f"{'yes' if same else 'NO (rerun l1quad calibrate --write-scenario)'}.", "",
              "Acceptance (all eight cells within 10 %, the paper's ranking on at least "
              f"{acc['rankings_needed']} of {pick['seeds']} seeds): "
              + ("met." if acc["met"] else "not met: " + (f"cells outside 10 %: {', '.join(acc['cells_outside_10pct'])}"
                                                         if acc["cells_outside_10pct"] else "all cells within 10 %")
                 + f"; ranking on {acc['rankings']} of {pick['seeds']} seeds."), ""]
    sane = [r for r in doc["models"] if not r["insane"]] or doc["models"]
    lines += ["Best residual any physically sane candidate reaches in each cell (its own optimum):", "",
              "| cell | best residual | candidate |", "|---|---|---|"]
    for c in CONTROLLERS:
        for j, k in enumerate(METRICS):
            best = min(sane, key=lambda r: abs(r["residual_pct"][c][j]))
            lines.append(f"| {NAMES[c]} {k.upper()} | {best['residual_pct'][c][j]:+.1f} % | {best['name']} |")
    calm = doc["calm"]
    share = []
    for r in sane:
        d = [[r["rows"][c][k] - calm[c][j] for j, k in enumerate(METRICS)] for c in WITHOUT_L1]
        share.append((r["name"], d[1][0] / d[0][0], d[1][1] / d[0][1]))
    paper = [[TABLE3[c][j] - calm[c][j] for j in range(2)] for c in WITHOUT_L1]
    lines += ["", _why(calm, paper, share), ""]
    return lines


def _why(calm, paper, share) -> str:
    """The generated reading of the disturbance shares: NFTSTC's added ISE and IAE relative to STC's."""
    ratio = (paper[1][0] / paper[0][0], paper[1][1] / paper[0][1])
    lo = (min(s[1] for s in share), min(s[2] for s in share))
    hi = (max(s[1] for s in share), max(s[2] for s in share))
    head = ("With the calm circle as the disturbance-free baseline (ours: " + ", ".join(
        f"{NAMES[c]} {calm[c][0]:.1f} / {calm[c][1]:.1f}" for c in CONTROLLERS) + "), the wind adds to NFTSTC "
        f"{ratio[0]:.2f} of what it adds to STC in ISE and {ratio[1]:.2f} in IAE in the paper, against "
        f"{lo[0]:.2f}-{hi[0]:.2f} and {lo[1]:.2f}-{hi[1]:.2f} over the sane candidates here. ")
    if hi[0] < ratio[0] and hi[1] < ratio[1]:
        return head + ("Under every coupling, intensity and mean wind tried, our NFTSTC rejects the disturbance "
                       "relatively better than the paper's: a disturbance that gives the paper's STC row leaves our "
                       "NFTSTC row below the paper's, and the fit splits the difference. The controllers, the "
                       "scoring and the initial state are not tuned towards the table, so this stays a difference.")
    if lo[0] > ratio[0] and lo[1] > ratio[1]:
        return head + ("Under every candidate our NFTSTC suffers relatively more from the disturbance than the "
                       "paper's, so the rows without L1 cannot both be met.")
    return head + "The paper's ratios lie within the range the candidates span."
