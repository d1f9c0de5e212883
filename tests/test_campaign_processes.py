"""Campaigns across the processes (`ground.campaign.pair`): one simulator and one autopilot process fly run after
run, reset over Zenoh between runs (docs/sitl-protocol.md, "Run after run"). The oracle of every run is the same
run on a fresh pair of processes (`ground.run.run_processes`): the same computation, so the same bits."""
import json
from pathlib import Path
import subprocess
import sys

import numpy as np
import pytest

from ground import run as grun, scenario as scen
from ground.campaign.pair import Campaign, ResetRefused, ask
from l1quad import telemetry
from l1quad.procs import RESET_TOPIC

pytestmark = pytest.mark.integration

DURATION_S = 3.0  # long enough for the wind, the laws' adaptation and the TIMESYNC exchange to shape the flight


def test_campaign_over_one_pair_is_bit_identical_to_fresh_pairs(tmp_path):
    """2 seeds x 2 controllers over one pair (the same pids throughout), each run's reset sent ahead as the last
    one ends (`next_run`, as `l1quad run` does; once for another run than the one that follows, which is then
    reset anew): each run's telemetry and row are those of the same run on a fresh pair, to the last bit."""
    scs = [scen.load("wind", seed=seed, duration_s=DURATION_S) for seed in (1, 2)]
    order = [(sc, c, tmp_path / f"pair-{c}-s{sc.seed}") for sc in scs for c in ("stc", "l1-nftstc")]
    ahead = order[1:] + [None]
    ahead[1] = order[3]  # prepared for the last run while the third follows
    runs, pids = {}, set()
    with Campaign() as camp:
        for (sc, c, run_dir), next_run in zip(order, ahead):
            runs[(sc.seed, c)] = camp.run(sc, c, run_dir, next_run=next_run)
            pids.add(camp.pair.pids)
        assert camp.pairs_started == 1
    assert len(pids) == 1
    for sc in scs:
        for c in ("stc", "l1-nftstc"):
            row, truth, control = runs[(sc.seed, c)]
            frow, ftruth, fcontrol = grun.run_processes(sc, c, tmp_path / f"fresh-{c}-s{sc.seed}")
            assert row["samples"] == frow["samples"] == sc.sim.steps
            assert (row["ise"], row["iae"], row["diverged"]) == (frow["ise"], frow["iae"], frow["diverged"])
            # each run's fresh client (`ProcessPair._send_reset`) decoded all and raised nowhere, as a fresh run's
            assert row["ground_client"] == frow["ground_client"] == {"bad_packets": 0, "internal_errors": 0}
            np.testing.assert_array_equal(truth, ftruth)  # exact: the same floating-point operations
            np.testing.assert_array_equal(control, fcontrol)


def test_bad_reset_request_is_refused_and_the_pair_keeps_serving(tmp_path):
    """A reset with bad content gets a one-line error naming what is wrong; the processes keep serving, and the
    next run on them flies as the first did (same seed, same controller: the same bits)."""
    sc = scen.load("circle", duration_s=2.0)
    with Campaign() as camp:
        first, truth1, _ = camp.run(sc, "stc", tmp_path / "a")
        pair = camp.pair
        pids = pair.pids
        bad_config = dict(sc.process_config("stc"), sim={"seed": -1}, autopilot={"controller": "pid"})
        for node, bad_field in (("sim", "sim.seed"), ("autopilot", "autopilot.controller")):
            with pytest.raises(ResetRefused, match="unknown key 'seed'"):
                ask(pair.session, node, {"seed": 3})
            with pytest.raises(ResetRefused, match="give .*end.* alone"):
                ask(pair.session, node, {"config": [], "run_dir": str(tmp_path / "bad")})
            with pytest.raises(ResetRefused, match=bad_field):
                ask(pair.session, node, {"config": bad_config, "run_dir": str(tmp_path / "bad")})
            with pytest.raises(ResetRefused, match="reset request"):  # tables that are not tables
                ask(pair.session, node, {"config": {"sim": 5, "autopilot": 5}, "run_dir": str(tmp_path / "bad")})
            replies = list(pair.session.get(telemetry.key(telemetry.DEFAULT_VEHICLE, f"{node}/{RESET_TOPIC}"),
                                            payload=b"\xff not json", timeout=30.0))
            assert len(replies) == 1 and replies[0].err is not None
            assert "not a JSON object" in json.loads(replies[0].err.payload.to_bytes())["error"]
        assert pair.alive() and pair.pids == pids
        second, truth2, _ = camp.run(sc, "stc", tmp_path / "b")
        assert camp.pair is pair and pair.pids == pids
    assert (second["ise"], second["iae"]) == (first["ise"], first["iae"])
    np.testing.assert_array_equal(truth2, truth1)


def test_a_diverged_run_and_a_dead_process_do_not_poison_the_next_run(tmp_path):
    """A diverged run is reset like any other (the next run on the same pair is a fresh pair's run); a process that
    died between runs is replaced by a fresh pair and the campaign goes on, with the same bits."""
    import signal
    sc = scen.load("circle", duration_s=2.0)
    diverging = scen.load("circle", ["sim.diverge_pos_m=1"], duration_s=2.0)  # leaves a 1 m box in the transient
    with Campaign() as camp:
        bad, _, _ = camp.run(diverging, "stc", tmp_path / "diverged")
        assert bad["diverged"] and bad["samples"] < diverging.sim.steps
        pair = camp.pair
        after, truth_after, _ = camp.run(sc, "stc", tmp_path / "after")
        assert camp.pair is pair
        pair.ap_p.send_signal(signal.SIGKILL)
        pair.ap_p.wait(10)
        again, truth_again, _ = camp.run(sc, "stc", tmp_path / "again")
        assert camp.pair is not pair and camp.pair.alive() and camp.pairs_started == 2
        assert not pair.alive()
    fresh, ftruth, _ = grun.run_processes(sc, "stc", tmp_path / "fresh")
    for row, truth in ((after, truth_after), (again, truth_again)):
        assert (row["ise"], row["iae"], row["diverged"]) == (fresh["ise"], fresh["iae"], False)
        np.testing.assert_array_equal(truth, ftruth)


def test_a_signal_during_a_process_cleanup_does_not_cut_it_short():
    """`l1quad.procs.stopping` at the start of a process's cleanup: a SIGTERM that lands in it (the ground stops the
    pair as the autopilot, its simulator gone, is already closing its logs and its session) is ignored and the
    cleanup runs to its end; before, it raised there, the session stayed open and the interpreter waited for its
    callback threads until the ground's SIGKILL."""
    script = ("import os, signal, time\n"
              "from l1quad import procs\n"
              "procs.install_signal_handlers()\n"
              "try:\n"
              "    pass\n"
              "finally:\n"
              "    procs.stopping()\n"
              "    os.kill(os.getpid(), signal.SIGTERM)\n"
              "    time.sleep(0.05)\n"
              "    print('cleaned up')\n")
    r = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=60)
    assert r.returncode == 0 and r.stdout.strip() == "cleaned up", r.stderr
    unprotected = script.replace("    procs.stopping()\n", "")
    r = subprocess.run([sys.executable, "-c", unprotected], capture_output=True, text=True, timeout=60)
    assert r.returncode != 0 and "cleaned up" not in r.stdout  # the oracle: without it the signal cuts the cleanup


def _script(script: str):
    """`script` run by a fresh interpreter (its signal handlers its own): (exit status, its stdout's lines, all it
    said)."""
    r = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=60)
    return r.returncode, r.stdout.split("\n"), r.stdout + r.stderr


def test_a_signal_during_a_zenoh_put_waits_for_its_end_and_is_not_lost():
    """A SIGTERM that lands while Zenoh's Rust code runs a put was raised there, printed as "Exception ignored"
    and lost: the process flew on with the signals ignored (seen in CI as the autopilot published its done
    event). Inside `l1quad.procs.signals_held` (every put and reply of the processes) the signal waits for the
    call's end and is raised then. The put here is a stand-in that sends the signal and finishes its work."""
    script = ("import os, signal\n"
              "from l1quad import procs, telemetry\n"
              "procs.install_signal_handlers()\n"
              "class Put:\n"
              "    def put(self, payload):\n"
              "        os.kill(os.getpid(), signal.SIGTERM)\n"
              "        for _ in range(1000): pass\n"
              "        print('put finished', flush=True)\n"
              "pub = telemetry.Publisher.__new__(telemetry.Publisher)\n"
              "pub._status, pub._held, pub._clock = Put(), 0, lambda: 0.0\n"
              "pub._guard = procs.signals_held  # as VehicleProcess.open_telemetry gives it\n"
              "try:\n"
              "    pub.event(telemetry.AutopilotStarted(controller='stc'))\n"
              "    print('not raised')\n"
              "except procs.Terminated:\n"
              "    print('raised after it')\n")
    code, lines, said = _script(script)
    assert code == 0 and lines[:2] == ["put finished", "raised after it"], said
    bare = script.replace("    pub.event(telemetry.AutopilotStarted(controller='stc'))\n",
                          "    pub._status.put('x')\n")
    r = subprocess.run([sys.executable, "-c", bare], capture_output=True, text=True, timeout=60)
    assert r.stdout.strip() == "raised after it", r.stdout + r.stderr  # the oracle: unheld, it raises inside


def test_a_ctrl_c_while_the_simulator_logs_its_link_leaves_no_frame_twice():
    """The simulator's .tlog records what came from the autopilot at its next send (`SimLink._log`); a Ctrl-C
    between a record written and the list cleared had the close's last `_log` write those records again (seen in
    CI: a HIL_ACTUATOR_CONTROLS sequence number twice in an interrupted campaign's sim.tlog). Here the first
    record's write sends the SIGINT: it is raised after the records are written and cleared, and closing writes
    each record once."""
    script = ("import os, signal, types\n"
              "from l1quad import procs\n"
              "from sitl.link import SimLink\n"
              "procs.install_signal_handlers()\n"
              "written = []\n"
              "class Tlog:\n"
              "    def write(self, data, t_s=None):\n"
              "        if not written:\n"
              "            os.kill(os.getpid(), signal.SIGINT)\n"
              "        for _ in range(1000): pass\n"
              "        written.append(data)\n"
              "link = types.SimpleNamespace(tlog=Tlog(), _received=[(0.1, b'a'), (0.2, b'b'), (0.3, b'c')])\n"
              "try:\n"
              "    SimLink._log(link, b'sent')\n"
              "except KeyboardInterrupt:\n"
              "    print('raised after', len(written))\n"
              "SimLink._log(link, None)  # the close's\n"
              "print(b''.join(written).decode())\n")
    code, lines, said = _script(script)
    assert code == 0 and lines[:2] == ["raised after 4", "abcsent"], said


def test_the_vehicle_processes_publish_with_their_signals_held(monkeypatch):
    """What `VehicleProcess.open_telemetry` gives the processes' publisher: `signals_held` around each put."""
    import argparse

    from l1quad import procs

    made = {}
    monkeypatch.setattr(telemetry, "open_session", lambda *a, **kw: object())
    monkeypatch.setattr(telemetry, "Publisher", lambda *a, **kw: made.update(kw) or "pub")
    args = argparse.Namespace(no_zenoh=False, zenoh_listen=[], zenoh_connect=["tcp/127.0.0.1:1"], connect_timeout=1,
                              vehicle_id="v1", zenoh_wait=0, cpu=None)
    assert procs.VehicleProcess("l1quad-test", args).open_telemetry("sim", "truth") == "pub"
    assert made["guard"] is procs.signals_held


def test_a_reset_that_cannot_go_ahead_leaves_the_ended_run_standing(monkeypatch):
    """`ProcessPair.prepare` when the ground-station client cannot be opened again (its port taken meanwhile):
    nothing is raised into the run that just ended; nothing is prepared, so the next run's reset sends it anew."""
    from ground.campaign.pair import ProcessPair

    pair = ProcessPair.__new__(ProcessPair)  # the method's own state only: no processes behind it
    pair._prepared = ("an older request", None)
    monkeypatch.setattr(pair, "alive", lambda: True, raising=False)

    def taken(doc):
        raise OSError(98, "Address already in use")
    monkeypatch.setattr(pair, "_send_reset", taken, raising=False)
    sc = scen.load("circle", duration_s=1.0)
    pair.prepare(sc, "stc", Path("/nonexistent/run"))
    assert pair._prepared is None


def test_a_zenoh_port_in_use_is_one_line_and_leaves_no_process_behind(tmp_path, monkeypatch):
    """The pair's processes start before the ground's Zenoh session opens (they connect once it listens): when it
    cannot listen (the port taken), the error names the port and the option, and both processes are stopped."""
    import socket

    from ground.campaign import pair as gpair
    from ground.processes import RunError

    spawned = []
    real_spawn = gpair.spawn
    monkeypatch.setattr(gpair, "spawn", lambda *a, **kw: spawned.append(real_spawn(*a, **kw)) or spawned[-1])
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        port = taken.getsockname()[1]
        with pytest.raises(RunError, match=f"{port}.*--zenoh-port"):
            gpair.ProcessPair(scen.load("circle", duration_s=1.0), "stc", tmp_path / "run", {"zenoh_port": port})
    assert len(spawned) == 2 and all(p.poll() is not None for p in spawned)


def test_the_last_run_over_the_pair_is_asked_to_stop_before_the_results_are_written():
    """`Campaign.stop` after the last run: SIGTERM to each process still running, without waiting (they unwind
    while the ground writes its results and summary); `close` then waits for them."""
    import signal

    from ground.campaign.pair import Campaign, ProcessPair

    class Proc:
        def __init__(self, running):
            self.running, self.signals = running, []

        def poll(self):
            return None if self.running else 0

        def send_signal(self, sig):
            self.signals.append(sig)

    pair = ProcessPair.__new__(ProcessPair)  # the method's own state only: no processes behind it
    pair.procs = [Proc(True), Proc(False)]
    campaign = Campaign.__new__(Campaign)
    campaign.pair = pair
    campaign.stop()
    assert [p.signals for p in pair.procs] == [[signal.SIGTERM], []] and campaign.pair is pair
