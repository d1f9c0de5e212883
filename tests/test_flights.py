"""The report's flight plan (`ground.research.flights`) and the robustness study's searches run on it: the rows a
plan flies are those of the sweeps a table would fly alone, a flight two tables ask for flies once, and the searches
flown round by round find what the sequential search finds."""
from __future__ import annotations

import re

import numpy as np
import pytest

from ground.research import robustness as rb
from ground import scenario as scen
from ground.campaign import sweep
from ground.research import flights

SHORT = ["duration_s=2.0"]  # 2 s of the wind scenario: enough for the rows to differ by seed and case


def test_plan_rows_equal_the_sweeps_flown_alone_and_shared_flights_fly_once():
    gain = scen.load("wind").sim.wind.gain_per_s
    plan = flights.Plan(workers=2)
    a = plan.need("wind", SHORT, "stc", [1, 2, 3, 4])
    b = plan.need("wind", SHORT + [f"wind.gain_per_s={gain!r}"], "stc", [2, 3])  # the shipped value restated
    faulty = SHORT + rb.case_sets(20, 0, 0.05, 1, "robust")
    c = plan.need("wind", faulty, "l1-nftstc", [1, 2, 3])
    plan.fly()
    assert (plan.asked, plan.flown) == (9, 7)
    for handle, sets, law, seeds in ((a, SHORT, "stc", [1, 2, 3, 4]), (c, faulty, "l1-nftstc", [1, 2, 3])):
        alone, _ = sweep.sweep(scen.load("wind", sets), [law], seeds, workers=1)
        got = plan.rows(handle)
        # the same floating-point operations per vehicle whatever the batch: equal to the last bit
        np.testing.assert_array_equal([(r["seed"], r["ise"], r["iae"]) for r in got],
                                      [(r["seed"], r["ise"], r["iae"]) for r in alone])
    assert [r["ise"] for r in plan.rows(b)] == [r["ise"] for r in plan.rows(a)[1:3]]
    plan.need("wind", SHORT, "stc", [3, 4])
    plan.fly()
    assert plan.flown == 7 and len(plan.campaigns) == 1  # nothing new asked: no campaign


def test_tasks_hold_one_configuration_each_and_spread_over_the_workers():
    plan = flights.Plan(workers=2)
    plan.need("wind", SHORT, "stc", range(1, 11))
    plan.need("wind", SHORT, "nftstc", range(1, 4))
    tasks = plan.tasks()
    assert sorted(s for _, c, seeds in tasks for s in seeds if c == "stc") == list(range(1, 11))
    assert len(tasks) >= flights.BATCHES_PER_WORKER * 2 - 1
    sizes = [len(t[2]) for t in tasks]
    assert sizes == sorted(sizes, reverse=True) and max(sizes) - min(sizes) <= 1


@pytest.mark.parametrize("guess", [None, 0, 10, 60, 150, 300])
def test_delay_search_finds_the_threshold_of_a_monotone_oracle(guess):
    # thresholds the upward scan (steps of 40 ms) passes before it would step beyond max_ms
    for threshold in (0, 10, 20, 60, 70, 150, 160, 200):
        m = flights.drive(rb.delay_search(guess), lambda ms, t=threshold: ms <= t)
        assert m["margin_ms"] == threshold and "beyond" not in m
        assert all(ok == (ms <= threshold) for ms, ok in m["tried"].items())


def test_noise_search_finds_the_threshold_of_a_monotone_oracle():
    for threshold in range(0, 10):
        m = flights.drive(rb.noise_search(8), lambda k, t=threshold: k <= t)
        assert m["k"] == min(threshold, 8) and ("beyond" in m) == (threshold >= 8)


def test_measure_flies_the_searches_and_tables_in_rounds_and_shares_their_flights():
    """A runner whose runs diverge above a latency or noise threshold per law: the round-by-round study finds each
    search's sequential answer, flies the fault cases and the ablation with the first round, and each flight once."""
    limit_ms = {"stc": 60, "nftstc": 70, "l1-stc": 10, "l1-nftstc": 20}
    limit_k = {"stc": 8, "nftstc": 8, "l1-stc": 1, "l1-nftstc": 4}
    calls = []

    def runner(name, sets, law, seeds):
        calls.append((tuple(sets), law))
        text = " ".join(sets)
        lat = float((re.search(r"latency_ms=([\d.]+)", text) or [0, 0])[1])
        k = float((re.search(r"odometry_pos_m=\[([\d.e-]+)", text) or [0, 0])[1]) / rb.SIGMA1["odometry_pos_m"]
        bad = lat > limit_ms[law] or round(k) > limit_k[law]
        return [{"seed": s, "ise": 1.0 + s + lat, "iae": 2.0 * s + k, "diverged": bad} for s in seeds]

    plan = flights.RunnerPlan(runner)
    doc = rb.measure([1, 2], runner, parts=("noise", "faults", "ablation"), plan=plan)
    for key, m in doc["noise"].items():
        law = key.split()[1]
        assert m == flights.drive(rb.noise_search(8), lambda k, top=limit_k[law]: k <= top)
    assert len(calls) == len(set(calls))  # the ablation's "robust" row is the fault table's robust flights
    robust = doc["faults"]["nominal"]["robust"]
    assert doc["ablation"]["robust"]["nominal"]["robust"] == {law: robust[law] for law in ("l1-stc", "l1-nftstc")}
    assert doc["faults"]["5 % loss + 20 ms"]["paper"]["stc"] == {"ise": 22.5, "iae": 3.0, "diverged": 0, "n": 2}
    assert len(plan.campaigns) == max(len(m["tried"]) for m in doc["noise"].values())
