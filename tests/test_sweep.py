"""ground.campaign.sweep: the vectorized Monte Carlo campaign equals single runs, on local workers and on a Dask
cluster."""
from __future__ import annotations

import io
import json
import math

import pytest

from ground.campaign import batch, inprocess, stats, sweep
from ground import cli, scenario as scen
from ground.progress import Progress
from ground.run import score_run

FIELDS = ("samples", "ise", "iae", "max_error_m", "diverged", "diverged_at_s", "max_tilt_deg",
          "rotor_saturation_pct", "final_error_m", "min_obstacle_distance_m", "collided")


def single_row(name, seed, controller, duration, sets=()):
    sc = scen.load(name, list(sets), seed=seed, duration_s=duration)
    truth, control, summ = inprocess.run(sc, controller)
    return score_run(sc, controller, truth, control, summ["status"])


def assert_rows_agree(batch_row, single):
    assert batch_row["ise"] == pytest.approx(single["ise"], rel=0.01)  # the contract: ISE within 1 %
    for k in FIELDS:                                                    # in fact: the same computation
        assert batch_row[k] == single[k], k


@pytest.mark.parametrize("controller", ["l1-nftstc", "stc"])
def test_sweep_rows_equal_single_in_process_runs(controller):
    """Wind scenario, short: a batch of seeds flown at once gives each seed's single in-process row."""
    sc = scen.load("wind", [], seed=1, duration_s=3.0)
    rows = batch.run_batch(sc, controller, [1, 2])
    assert [r["seed"] for r in rows] == [1, 2]
    for r in rows:
        assert_rows_agree(r, single_row("wind", r["seed"], controller, 3.0))
    assert rows[0]["ise"] != rows[1]["ise"]                            # the seeds do differ


def test_guided_reference_and_clearance_agree():
    """Avoidance: the guidance's reference is vehicle-independent, so one reference serves the whole batch."""
    sc = scen.load("avoidance", [], duration_s=4.0)
    (row,) = batch.run_batch(sc, "l1-nftstc", [sc.seed])
    assert row["min_obstacle_distance_m"] is not None
    assert_rows_agree(row, single_row("avoidance", sc.seed, "l1-nftstc", 4.0))


def test_diverging_vehicles_stop_recording_like_a_single_run():
    """A vehicle leaving the region of interest stops at that step (status diverged), as the simulator does."""
    sets = ["sim.diverge_pos_m=2.0"]
    sc = scen.load("wind", sets, seed=1, duration_s=4.0)
    seen = []
    rows = batch.run_batch(sc, "stc", [1, 2, 3], progress=seen.append)
    for r in rows:
        single = single_row("wind", r["seed"], "stc", 4.0, sets)
        assert single["diverged"] and single["samples"] < sc.sim.steps
        assert_rows_agree(r, single)
    assert sum(seen) == sum(r["samples"] for r in rows)               # progress counts what was flown


@pytest.mark.parametrize("model", ["paper", "rigid-body"])
def test_sim_batch_equals_single_simulations(model):
    """SimBatch (n vehicles, wind drawn ahead in blocks) is the Simulation of each seed, bit for bit."""
    import dataclasses

    import numpy as np

    from sitl.sim import SimBatch, Simulation
    sc = scen.load("wind", [f"model={model!r}", "periodic.enabled=true", "damage.enabled=true",
                            "damage.time_s=0.2"], duration_s=1.0)
    seeds = [4, 5, 6]
    batch = SimBatch(sc.sim, sc.vehicle, seeds, wind_block=16)
    singles = [Simulation(dataclasses.replace(sc.sim, seed=s), sc.vehicle) for s in seeds]
    rng = np.random.default_rng(0)
    hover = sc.vehicle.hover_radps()
    for _ in range(60):
        cmd = hover + rng.uniform(-30, 30, (len(seeds), 4))
        batch.command_all(cmd)
        for i, sim in enumerate(singles):
            sim.command(cmd[i])
            sim.advance()
        batch.advance()
    assert np.array_equal(batch.S, np.vstack([sim.S for sim in singles]))
    assert np.array_equal(batch.U, np.vstack([sim.U for sim in singles]))
    assert np.array_equal(batch.T, np.vstack([sim.T for sim in singles]))


def test_seed_copy_resolves_like_loading_the_seed():
    sc = scen.load("wind", ["wind.w20_mps=12.0"], seed=1, duration_s=2.0)
    assert scen.with_seed(sc, 7).resolved() == scen.load("wind", ["wind.w20_mps=12.0"], seed=7,
                                                          duration_s=2.0).resolved()


@pytest.mark.parametrize("name", ["circle", "wind", "avoidance", "damage"])
def test_a_rows_parameters_are_its_seeds_resolved_scenario(name):
    """The sweep's rows build their parameters from the batch's scenario (`batch.seed_parameters`): the very dict,
    keys in the same order, that the scenario loaded on that seed resolves to, with the controller flown."""
    sc = scen.load(name, [], seed=1, duration_s=2.0)
    for seed in (1, 7, scen.SEED_MAX):
        got = batch.seed_parameters(sc.resolved("stc"), seed)
        want = scen.load(name, [], seed=seed, duration_s=2.0).resolved("stc")
        assert got == want and list(got) == list(want) and list(got["sim"]) == list(want["sim"])
        assert got["autopilot"]["controller"] == "stc" != sc.resolved()["autopilot"]["controller"]


def test_a_sweep_rows_parameters_name_the_controller_it_flew():
    """Each row's parameters are those of its own run (`l1quad run`'s rows: `Scenario.resolved(controller)`), not
    the scenario file's default controller."""
    sc = scen.load("circle", [], duration_s=0.05)
    rows = batch.run_batch(sc, "stc", [3])
    assert rows[0]["parameters"] == batch.seed_parameters(sc.resolved("stc"), 3)
    assert rows[0]["parameters"]["autopilot"]["controller"] == "stc"


def test_the_parent_does_its_own_work_meanwhile_while_the_workers_fly():
    """`meanwhile` (the sweep's summary's imports, `stats.prefetch`) runs in the parent once its workers fly, not
    before them: the workers are alive when it is called, and it is called once."""
    import multiprocessing
    seen = []
    sc = scen.load("circle", [], duration_s=0.2)
    rows, info = sweep.sweep(sc, ["stc"], [1, 2], workers=2, batch=1,
                             meanwhile=lambda: seen.append(len(multiprocessing.active_children())))
    assert info["batches"] == 2 and len(rows) == 2
    assert len(seen) == 1 and seen[0] >= 1


def test_local_workers_match_one_process():
    sc = scen.load("wind", [], duration_s=1.0)
    one, _ = sweep.sweep(sc, ["l1-nftstc"], [1, 2, 3], workers=1)
    two, info = sweep.sweep(sc, ["l1-nftstc"], [1, 2, 3], workers=2, batch=2)
    assert info["batches"] == 2 and info["runs"] == 3
    assert [(r["seed"], r["ise"]) for r in one] == [(r["seed"], r["ise"]) for r in two]


def _listening_addresses():
    import psutil
    me = psutil.Process()
    out = []
    for p in [me] + me.children(recursive=True):
        try:
            out += [c.laddr.ip for c in p.net_connections(kind="inet") if c.status == psutil.CONN_LISTEN]
        except psutil.Error:
            pass
    return out


_DASK_CAMPAIGN = """
import json, sys
import distributed
from ground import scenario as scen
from ground.campaign import sweep
sys.path.insert(0, sys.argv[1])
from test_sweep import _listening_addresses
sc = scen.load("wind", [], duration_s=1.0)
with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1",
                              dashboard_address=None) as cluster:
    done = []
    rows, info = sweep.sweep(sc, ["l1-nftstc", "stc"], [1, 2], scheduler=cluster.scheduler_address,
                             progress=done.append)
    with distributed.Client(cluster.scheduler_address) as client:
        workers = list(client.scheduler_info()["workers"])
    addresses = _listening_addresses()
print(json.dumps({"scheduler": cluster.scheduler_address, "workers": workers, "addresses": addresses,
                  "info": info["workers"], "done": sum(done), "steps": sc.sim.steps,
                  "rows": [[r["controller"], r["seed"], r["ise"]] for r in rows]}))
"""


def test_dask_local_cluster_on_loopback():
    """The campaign on a Dask LocalCluster (2 worker processes, loopback only) gives the local rows. The cluster
    lives in a fresh interpreter of its own, as a user's would (not inside a test runner's worker process)."""
    pytest.importorskip("distributed")
    import subprocess
    import sys
    from pathlib import Path
    here = str(Path(__file__).resolve().parent)
    res = subprocess.run([sys.executable, "-c", _DASK_CAMPAIGN, here], capture_output=True, text=True,
                         timeout=600)  # a hang guard: the campaign takes seconds
    assert res.returncode == 0, res.stderr[-3000:]
    got = json.loads(res.stdout.strip().splitlines()[-1])
    assert got["scheduler"].startswith("tcp://127.0.0.1:")
    assert len(got["workers"]) == 2 and all(w.startswith("tcp://127.0.0.1:") for w in got["workers"])
    assert got["addresses"] and all(a in ("127.0.0.1", "::1") for a in got["addresses"]), got["addresses"]
    assert got["info"].startswith("dask tcp://127.0.0.1:")
    assert got["done"] == 4 * got["steps"]
    sc = scen.load("wind", [], duration_s=1.0)
    local = {(r["controller"], r["seed"]): r["ise"] for c in ("l1-nftstc", "stc")
             for r in batch.run_batch(sc, c, [1, 2])}
    assert {(c, s): ise for c, s, ise in got["rows"]} == local


def test_cli_writes_results_in_the_run_schema(tmp_path, capsys):
    out = tmp_path / "sweep"
    assert cli.main(["sweep", "wind", "--controller", "all", "--seeds", "1-3", "--duration", "1", "--workers", "2",
                     "--out", str(out), "--plots"]) == 0
    captured = capsys.readouterr()
    assert "results:" in captured.out and "ISE mean" in captured.out  # the summary table on stdout
    assert "%" not in captured.err                                     # stderr is no terminal here: no bar
    doc = json.loads((out / "results.json").read_text())
    assert doc["schema"] == "l1quad.results.v1"
    assert len(doc["runs"]) == 12
    assert {(r["controller"], r["seed"]) for r in doc["runs"]} == {(c, s) for c in sweep.CONTROLLERS
                                                                   for s in (1, 2, 3)}
    # every key of an `l1quad run --in-process` row is in a sweep row, with the same meaning
    run_out = tmp_path / "run"
    assert cli.main(["run", "wind", "--in-process", "--duration", "1", "--seed", "2", "--out", str(run_out),
                     "--quiet", "--no-plots"]) == 0
    run_row = json.loads((run_out / "results.json").read_text())["runs"][0]
    sweep_row = next(r for r in doc["runs"] if r["controller"] == "l1-nftstc" and r["seed"] == 2)
    assert set(run_row) <= set(sweep_row)
    for k in FIELDS + ("scenario", "controller", "seed", "sim_time_s", "parameters"):
        assert sweep_row[k] == run_row[k], k
    s = doc["summary"]["l1-nftstc"]
    assert s["runs"] == 3 and s["ise_ci95"][0] < s["ise_mean"] < s["ise_ci95"][1]
    assert s["divergence_rate"] == 0.0 and s["clearance_mean_m"] is None
    assert doc["sweep"]["simulated_vehicle_s"] == pytest.approx(12.0)
    assert sorted(p.name for p in out.glob("*.png")) == ["wind_sweep_box.png", "wind_sweep_hist.png"]


def test_summary_statistics_from_known_numbers():
    rows = [{"controller": "stc", "seed": i, "ise": v, "iae": 2 * v, "diverged": i == 0,
             "min_obstacle_distance_m": 1.0 + v / 10, "collided": False}
            for i, v in enumerate([1.0, 2.0, 3.0, 4.0, 5.0])]
    s = stats.summarize(rows)["stc"]
    half = 2.7764451051977987 * math.sqrt(2.5) / math.sqrt(5)   # t(0.975, 4) s / sqrt(n)
    assert s["runs"] == 5
    assert s["ise_mean"] == pytest.approx(3.0) and s["ise_std"] == pytest.approx(math.sqrt(2.5))
    assert s["ise_ci95"] == pytest.approx([3.0 - half, 3.0 + half])
    assert s["ise_ci95"] == pytest.approx([1.0367, 4.9633], abs=1e-4)
    assert s["iae_mean"] == pytest.approx(6.0) and s["iae_ci95"] == pytest.approx([6.0 - 2 * half, 6.0 + 2 * half])
    assert s["diverged"] == 1 and s["divergence_rate"] == pytest.approx(0.2)
    assert s["divergence_rate_ci95"] == pytest.approx([0.0362, 0.6245], abs=1e-4)   # Wilson, 1 of 5
    assert s["clearance_mean_m"] == pytest.approx(1.3) and s["clearance_min_m"] == pytest.approx(1.1)
    assert s["clearance_ci95_m"] == pytest.approx([1.3 - half / 10, 1.3 + half / 10])
    one = stats.summarize(rows[:1])["stc"]
    assert one["ise_std"] == 0.0 and one["ise_ci95"] is None
    assert stats.wilson(0, 10)[0] == 0.0 and stats.wilson(0, 0) is None


@pytest.mark.parametrize("args, words", [
    (["--seeds", "one-ten"], ["--seeds", "A-B"]),
    (["--seeds", "5-3"], ["--seeds", "no seed"]),
    (["--seeds", "1,1"], ["seed 1", "twice"]),
    (["--seeds", "4294967296"], ["outside"]),
    (["--seeds", "1-2", "--workers", "0"], ["--workers", ">= 1"]),
    (["--seeds", "1-2", "--workers", "two"], ["--workers", "whole number"]),
    (["--seeds", "1-2", "--batch", "0"], ["--batch"]),
])
def test_bad_arguments_fail_with_a_clear_error(args, words, capsys):
    assert cli.main(["sweep", "wind", "--duration", "1", "--quiet", "--no-plots"] + args) == 2
    err = capsys.readouterr().err
    assert err.startswith("l1quad: error:")
    for w in words:
        assert w in err


class _Terminal(io.StringIO):
    def isatty(self):
        return True


def test_progress_bar_is_drawn_on_a_terminal_and_ends_at_the_total():
    term = _Terminal()
    bar = Progress(1000, "sweep", unit="vehicle-step", file=term)
    for _ in range(4):
        bar(250)
    bar.close()
    assert "100%" in term.getvalue() and "1.00k/1.00k" in term.getvalue()
    run = Progress(1, "run", file=term)
    run.update_to(9000, 9000)  # l1quad run: the total is the run's steps, known once it starts
    run.close()
    assert "9.00k/9.00k" in term.getvalue()


@pytest.mark.parametrize("name, sets", [("avoidance", []), ("wind", ["sim.diverge_pos_m=2.0"])])
def test_rows_from_the_recordings_columns_equal_rows_from_its_arrays(name, sets):
    """`score_run_steps` over `Recorder.steps` (what a batch scores) gives `score_run` over `Recorder.arrays` (the
    telemetry arrays a run has), key for key, through obstacles and diverged vehicles."""
    from ground.run import score_run_steps
    sc = scen.load(name, sets, seed=1, duration_s=3.0)
    rec, end, _ = batch.fly(sc, "stc", [1, 2, 3])
    for i, seed in enumerate([1, 2, 3]):
        sci = scen.with_seed(sc, seed)
        status = "diverged" if end[i] < sc.sim.steps else "done"
        want = score_run(sci, "stc", *rec.arrays(i, int(end[i])), status)
        got = score_run_steps(sci, "stc", rec.steps(i, int(end[i])), status)
        assert got == want and list(got) == list(want)
    assert (name == "wind") == bool((end < sc.sim.steps).any())


def test_results_text_is_json_with_a_run_a_line(tmp_path):
    """results.json is the document write_results was given after a round trip through JSON (numpy scalars as
    floats, non-finite floats, odd keys, empties): each run's row on a line of its own, the rest json.dumps(doc,
    indent=2)'s text."""
    import numpy as np
    from ground.run import write_results
    shared = {"wind": {"w20_mps": np.float64(10.23), "on": np.bool_(True)}, "list": [1, (2, 3.5), []]}
    rows = [{"seed": s, "ise": np.float64(s) / 3, "n": np.int64(s), "parameters": {"sim": shared, "seed": s}}
            for s in range(3)]
    extra = {"odd": {1: "é\n\"", 2.5: {}, None: [math.nan, math.inf, -math.inf], False: None,
                     "deep": [[[]], [{"k": -0.0}]]}}
    want = json.loads(json.dumps({"schema": "l1quad.results.v1", "runs": rows, **extra}, default=float))
    text = write_results(tmp_path, rows, extra).read_text()
    assert json.dumps(json.loads(text)) == json.dumps(want)  # the same document (NaN compares unequal to itself)
    lines = text.splitlines()
    i = lines.index('  "runs": [')
    assert lines[i + 1:i + 4] == ["    " + json.dumps(r) + ("," if j < 2 else "") for j, r in enumerate(want["runs"])]
    assert "\n".join(lines[:i] + ['  "runs": [],'] + lines[i + 5:]) == json.dumps(dict(want, runs=[]), indent=2)
    empty = write_results(tmp_path / "empty", [], extra).read_text()
    assert empty == json.dumps(dict(want, runs=[]), indent=2)


def test_batches_are_handed_out_dearest_first_and_rows_come_back_in_order():
    """The terminal surface's laws first, then the linear ones; each law's seeds in order; rows in task order."""
    from ground.campaign import executors
    sc = scen.load("wind", [], duration_s=1.0)
    tasks = executors.make_tasks(sc, ["stc", "nftstc", "l1-stc", "l1-nftstc"], [1, 2, 3, 4], 2, batch=2)
    order = [tasks[i][1:] for i in executors.dearest_first(tasks)]
    assert order == [("nftstc", [1, 2]), ("nftstc", [3, 4]), ("l1-nftstc", [1, 2]), ("l1-nftstc", [3, 4]),
                     ("stc", [1, 2]), ("stc", [3, 4]), ("l1-stc", [1, 2]), ("l1-stc", [3, 4])]
    rows, _ = sweep.sweep(sc, ["stc", "nftstc"], [1, 2, 3], workers=2, batch=2)
    assert [(r["controller"], r["seed"]) for r in rows] == [(c, s) for c in ("stc", "nftstc") for s in (1, 2, 3)]


@pytest.mark.parametrize("sets", [[], ["faults.sim_link.latency_ms=25", "faults.sim_link.loss=0.1"]])
def test_a_sweeps_recording_is_the_full_recordings_columns(sets):
    """A sweep records only the columns scoring reads (the control samples' written in place): they equal the
    same columns of the full recording (every column, as an in-process run keeps it), step for step, bit for bit,
    with the link's delays and losses too (whose samples come late or not at all)."""
    import numpy as np
    sc = scen.load("wind", sets, seed=1, duration_s=2.0)
    full, end_f, _ = batch.fly(sc, "l1-nftstc", [1, 2, 3], full=True)
    some, end_s, _ = batch.fly(sc, "l1-nftstc", [1, 2, 3])
    assert np.array_equal(end_f, end_s)
    tsel = [full.tcols.index(c) for c in some.tcols]
    csel = [full.ccols.index(c) for c in some.ccols]
    assert np.array_equal(some.truth, full.truth[:, :, tsel])
    assert np.array_equal(some.present, full.present)
    assert np.array_equal(some.control, full.control[:, :, csel])
    assert some.present.any() and (bool(sets) == (not some.present.all()))


@pytest.mark.parametrize("full", [True, False])
def test_recorded_control_is_the_autopilots_telemetry_sample(full):
    """What a batch records of each control step (its columns written in place by one kernel) is the sample the
    autopilot process publishes (`Autopilot.fill_control_rows`, the telemetry's own kernel), step for step, bit for
    bit, all columns (an in-process run) or those scoring reads (a sweep); from the pad: arming, spool-up, flight."""
    import numpy as np
    from l1quad.telemetry import CONTROL_FIELDS
    sc = scen.load("wind", [], seed=1, duration_s=3.0)
    b = batch._Batch(sc, "l1-nftstc", [1, 2, 3], full, None)
    sample = np.zeros((3, len(CONTROL_FIELDS)))
    cols = b.rec.ccols
    for k in range(sc.sim.steps):
        t_us = b.sim.time_usec
        b.period(k)
        b.ap.fill_control_rows(sample, b.r_all, t_us)
        assert b.rec.present[k].all()
        assert np.array_equal(b.rec.control[k], sample[:, cols])
    assert sample[:, CONTROL_FIELDS.index("armed")].all()
