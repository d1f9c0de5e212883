"""The calibration protocol (ground.research.calibrate): candidates, cost, rankings, sanity, choice, the fit's optimizer
on a synthetic response with a known optimum, and the scenario file it writes."""
from __future__ import annotations

import math
import shutil

import pytest

from autopilot.laws.params import CONTROLLERS
from ground.research import calibrate as cal
from ground import scenario as scen
from ground.research.paper import TABLE3, WITHOUT_L1
from l1quad.config import ConfigError
from sitl.config import PRESETS_W20_MPS


def synthetic(scale: dict, n: int = 4) -> dict:
    """An evaluation whose means are the paper's cells times scale[controller] (ISE, IAE), equal on every seed."""
    return {c: {"ise": [TABLE3[c][0] * scale.get(c, (1, 1))[0]] * n,
                "iae": [TABLE3[c][1] * scale.get(c, (1, 1))[1]] * n, "diverged": 0} for c in CONTROLLERS}


def test_every_candidate_sets_every_calibrated_key():
    """The fit must not depend on what scenarios/wind.toml ships: each candidate sets all of BASE."""
    for m in cal.MODELS:
        x = [0.5 * (f.lo + f.hi) for f in m.free]
        w = m.wind(x)
        assert set(cal.BASE) <= set(w)
        assert len(m.free) <= 3
        sc = scen.load("wind", m.sets(x))
        for k, v in w.items():
            assert getattr(sc.sim.wind, k) == v, (m.name, k)


def test_mil_candidates_tie_the_20ft_mean_to_w20():
    m = next(m for m in cal.MODELS if m.name == "channels-mil")
    w = m.wind([9.0, 0.4])
    assert (w["mean_profile"], w["mean_speed_mps"], w["gain_per_s"]) == ("log", 9.0, 0.4)
    sev = next(m for m in cal.MODELS if m.name == "channels-mil-severe")
    assert sev.wind([0.3])["mean_speed_mps"] == PRESETS_W20_MPS["severe"]


def test_cost_is_zero_on_the_paper_and_ignores_the_l1_rows():
    assert cal.fit_cost(synthetic({})) == 0.0
    assert cal.fit_cost(synthetic({"l1-stc": (2.0, 3.0), "l1-nftstc": (0.5, 0.5)})) == 0.0
    c = cal.fit_cost(synthetic({"stc": (math.e, 1.0)}))
    assert c == pytest.approx(1.0)
    res = synthetic({})
    res["nftstc"]["diverged"] = 1
    assert cal.fit_cost(res) == cal.FAILED_COST


def test_rankings_count_seeds_in_the_papers_order_on_both_metrics():
    res = synthetic({}, n=3)
    assert cal.rankings(res) == 3
    res["nftstc"]["ise"][1] = 1e3            # NFTSTC worse than STC on seed 2's ISE
    res["l1-stc"]["iae"][2] = 1.0            # L1-STC better than L1-NFTSTC on seed 3's IAE
    assert cal.rankings(res) == 1


def test_sanity():
    drag = next(m for m in cal.MODELS if m.name == "drag")
    assert cal.sanity(drag, [20.0]) == []
    assert "severe" in cal.sanity(drag, [33.5])[0]
    mil = next(m for m in cal.MODELS if m.name == "channels-mil")
    assert "k 2.50" in cal.sanity(mil, [8.0, 2.5])[0]
    mean = next(m for m in cal.MODELS if m.name == "channels-mean")
    assert "exceeds" in cal.sanity(mean, [5.0, 7.0])[0] and cal.sanity(mean, [7.0, 5.0]) == []


def test_choice_is_the_best_sane_cost_and_prefers_fewer_parameters_within_one_percent():
    def r(name, cost, nfree, insane=()):
        return {"name": name, "fit_cost": cost, "free": [{}] * nfree, "insane": list(insane)}
    pick, why = cal.choose([r("a", 0.05, 1, ["W20 too high"]), r("b", 0.08, 2), r("c", 0.0805, 1), r("d", 0.2, 1)])
    assert pick["name"] == "c" and "fewer free parameters" in why
    pick, _ = cal.choose([r("b", 0.08, 2), r("c", 0.09, 1)])
    assert pick["name"] == "b"
    assert cal.choose([r("a", 0.01, 1, ["x"])])[0] is None


@pytest.mark.parametrize("name, optimum", [("channels", [6.3]), ("channels-mil", [11.0, 0.45])])
def test_fit_finds_a_known_optimum(monkeypatch, name, optimum):
    """The optimizer plumbing on a synthetic response: the STC and NFTSTC means equal the paper's at `optimum` and
    move away from it smoothly, so the fit must land there (and predict the L1 rows it was never shown)."""
    model = next(m for m in cal.MODELS if m.name == name)

    def fake(self, m, x, controllers):
        self.count += 1
        d = [(v - o) / (f.hi - f.lo) for v, o, f in zip(x, optimum, m.free)]
        s = math.exp(3.0 * d[0] + (2.0 * d[1] if len(d) > 1 else 0.0))
        t = math.exp(-2.0 * d[0] + (4.0 * d[1] ** 2 if len(d) > 1 else 0.0))
        res = synthetic({"stc": (s, t), "nftstc": (t, s), "l1-stc": (1.03, 0.97)})
        return {c: res[c] for c in controllers}

    monkeypatch.setattr(cal.Evaluator, "__call__", fake)
    r = cal.fit(model, cal.Evaluator(range(1, 5), 1), log=lambda s: None)
    for f, o in zip(model.free, optimum):
        assert r["x"][f.key] == pytest.approx(o, abs=0.01 * (f.hi - f.lo))
    assert r["fit_cost"] < 1e-3
    assert r["residual_pct"]["l1-stc"] == pytest.approx([3.0, -3.0])
    assert set(r["rows"]) == set(CONTROLLERS) and r["rankings"] == 4
    assert cal.accepted(r)["met"]


def test_write_scenario_replaces_the_wind_table(tmp_path):
    path = tmp_path / "wind.toml"
    shutil.copy(scen.find("wind"), path)
    model = next(m for m in cal.MODELS if m.name == "channels-mil")
    r = {"name": model.name, "description": model.description, "x": {"w20_mps": 7.5, "gain_per_s": 0.62},
         "wind": model.wind([7.5, 0.62])}
    doc = {"models": [r], "chosen": model.name, "command": "l1quad calibrate --seeds 1-10 --workers 2",
           "seeds": list(range(1, 11))}
    cal.write_scenario(doc, path)
    text = path.read_text()
    assert text.splitlines().count("[sim.wind]") == 1 and "channels-mil" in text and "[reference]" in text
    sc = scen.load(str(path))
    for k, v in r["wind"].items():
        assert getattr(sc.sim.wind, k) == v
    assert sc.sim.model == "paper" and sc.duration_s == 90.0
    bad = tmp_path / "bad.toml"
    bad.write_text('name = "x"\n')
    with pytest.raises(ConfigError, match="sim.wind"):
        cal.write_scenario(doc, bad)


def test_write_scenario_keeps_the_files_comments_and_layout(tmp_path):
    """Writing the fit the scenario already holds gives the file back byte for byte (its comments, blank lines and
    key order included); another fit changes only the [sim.wind] table, and a comment of the user's stays."""
    original = scen.find("wind").read_text()
    path = tmp_path / "wind.toml"
    path.write_text(original + "# a note of the user's, after the last table\n")
    model = next(m for m in cal.MODELS if m.name == "channels-mil")
    held = scen.load(str(scen.find("wind"))).sim.wind
    x = {"w20_mps": held.w20_mps, "gain_per_s": held.gain_per_s}

    def doc(x):
        r = {"name": model.name, "description": model.description, "x": x, "wind": model.wind(list(x.values()))}
        return {"models": [r], "chosen": model.name, "command": "l1quad calibrate --seeds 1-10 --workers 2",
                "seeds": list(range(1, 11))}

    cal.write_scenario(doc(x), path)
    assert path.read_text() == original + "# a note of the user's, after the last table\n"
    cal.write_scenario(doc({"w20_mps": 7.5, "gain_per_s": 0.62}), path)
    old, new = (t.split("\n[sim.wind]\n") for t in (original, path.read_text()))
    assert new[0] == old[0]  # everything before the table
    after = "\n[reference]\n"
    assert new[1].split(after)[1] == old[1].split(after)[1] + "# a note of the user's, after the last table\n"
    assert "w20_mps = 7.5\n" in new[1] and "gain_per_s = 0.62\n" in new[1]


def test_cli_refuses_unknown_candidates_and_single_seeds():
    from ground.cli import main
    assert main(["calibrate", "--models", "hurricane"]) == 2
    assert main(["calibrate", "--seeds", "3"]) == 2
    assert set(WITHOUT_L1) == {"stc", "nftstc"}
