"""The report's wind sections (ground.research.report_wind): generated from a calibration document, no number typed
in."""
from __future__ import annotations

import re

from autopilot.laws.params import CONTROLLERS
from ground.research import calibrate as cal
from ground.research import report_wind
from ground import scenario as scen
from ground.research.paper import TABLE3


def _doc():
    def cand(name, x, scale, insane=()):
        m = next(m for m in cal.MODELS if m.name == name)
        rows = {c: {"ise": TABLE3[c][0] * scale[c][0], "iae": TABLE3[c][1] * scale[c][1], "diverged": 0}
                for c in CONTROLLERS}
        return {"name": name, "description": m.description, "x": {f.key: v for f, v in zip(m.free, x)},
                "wind": m.wind(x), "fit_cost": 0.01 * len(name), "rows": rows, "seeds": 10, "rankings": 9,
                "free": [{}] * len(m.free), "insane": list(insane),
                "residual_pct": {c: [100 * (scale[c][j] - 1) for j in range(2)] for c in CONTROLLERS}}
    good = {"stc": (1.17, 1.0), "nftstc": (0.93, 0.83), "l1-stc": (0.98, 0.98), "l1-nftstc": (1.0, 0.98)}
    bad = {c: (1.3, 0.88) for c in CONTROLLERS}
    models = [cand("drag", [36.8], bad, ["W20 36.8 m/s is beyond severe"]), cand("channels-mil-light", [0.644], good)]
    calm = {"stc": [91.4, 18.6], "nftstc": [71.2, 14.5], "l1-stc": [85.0, 17.6], "l1-nftstc": [61.7, 13.0]}
    doc = {"models": models, "chosen": "channels-mil-light", "why": "the smallest cost", "calm": calm,
           "command": "l1quad calibrate --seeds 1-10 --workers 2", "evaluations": 7, "wall_time_s": 120.0,
           "protocol": "1. Candidates ...", "seeds": list(range(1, 11))}
    doc["acceptance"] = cal.accepted(models[1])
    return doc


def test_section_lists_every_candidate_the_choice_and_the_acceptance():
    doc = _doc()
    shipped = scen.load("wind", next(m for m in cal.MODELS if m.name == "channels-mil-light").sets([0.644])).sim.wind
    text = "\n".join(report_wind.section(doc, shipped, "docs/calibration.json"))
    assert "**drag**" in text and "**channels-mil-light**" in text
    assert "**Chosen: channels-mil-light**" in text and "ships it: yes" in text
    assert "not met: cells outside 10 %: stc ise, nftstc iae" in text
    assert "+17.0 %" in text                                      # the best residual of STC ISE among the sane
    # the disturbance shares are computed: paper (101.6 - 71.2) / (149.2 - 91.4)
    assert f"{(101.6 - 71.2) / (149.2 - 91.4):.2f} of what it adds to STC in ISE" in text
    other = scen.load("wind").sim.wind
    assert "NO (rerun" in "\n".join(report_wind.section(doc, other, "x")) or other == shipped
    assert "Not run yet" in "\n".join(report_wind.section(None, shipped, "docs/calibration.json"))


def test_describe_states_the_shipped_wind_with_its_numbers():
    m = next(m for m in cal.MODELS if m.name == "channels-mil-light")
    sc = scen.load("wind", m.sets([0.644]))
    text = report_wind.describe(sc.sim.wind, sc.vehicle, 5.0)
    assert "W20 = 7.72 m/s (15 kt, MIL-F-8785C's 'light')" in text
    assert "k = 0.644 1/s" in text and "log-profile mean wind 7.72 m/s at 20 ft" in text
    h5 = float(re.search(r"\(([\d.]+) m/s at 5 m\)", text).group(1))
    assert 7.0 < h5 < 7.72
    drag = scen.load("wind", ["wind.coupling=\"drag\"", "wind.w20_mps=33.5", "wind.mean_speed_mps=0"])
    assert "above 'severe'" in report_wind.describe(drag.sim.wind, drag.vehicle, 5.0)
    assert report_wind.knots(33.5) == "65 kt"
