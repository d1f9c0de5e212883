"""What a person meets at the command line: every option explained (with its default), every mistake one line
and exit 2 (or 1 for a run that cannot happen), no traceback."""
from __future__ import annotations

import argparse
import io
import subprocess
import sys

import pytest

from ground import __main__ as ground_main, cli
from ground.progress import Progress
from ground.run import free_port


def _subparsers(parser):
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            yield from action.choices.items()


def _options(parser):
    return [a for a in parser._actions if not isinstance(a, (argparse._HelpAction, argparse._SubParsersAction))]


@pytest.mark.parametrize("prog, parser", [("l1quad", cli.build_parser()),
                                          ("l1quad-ground", ground_main.build_parser())])
def test_every_option_says_what_it_does_and_its_default(prog, parser):
    undocumented, no_default = [], []
    for name, sub in _subparsers(parser):
        for a in _options(sub):
            label = f"{prog} {name} {'/'.join(a.option_strings) or a.dest}"
            if not a.help:
                undocumented.append(label)
            elif a.default not in (None, False, [], argparse.SUPPRESS) and "default" not in a.help:
                no_default.append(f"{label} (default {a.default!r})")
    for a in _options(parser):
        label = f"{prog} {'/'.join(a.option_strings)}"
        if not a.help:
            undocumented.append(label)
        elif a.default not in (None, False, [], argparse.SUPPRESS) and "default" not in a.help:
            no_default.append(label)
    assert not undocumented, undocumented
    assert not no_default, no_default


def test_every_l1quad_command_has_a_description():
    for name, sub in _subparsers(cli.build_parser()):
        assert sub.description and len(sub.description) > 40, name


def _l1quad(*argv, timeout=120):
    return subprocess.run([sys.executable, "-m", "ground.cli", *argv], capture_output=True, text=True,
                          timeout=timeout)


@pytest.mark.parametrize("argv, text", [
    (["run", "circle", "--duration", "0"], "--duration 0: must be > 0 s"),
    (["run", "circle", "--speed", "0"], "--speed 0: must be > 0"),
    (["run", "circle", "--speed", "-1"], "--speed -1: must be > 0"),
    (["run", "circle", "--in-process", "--speed", "1"], "--speed is about real time between the processes"),
    (["run", "circle", "--in-process", "--zenoh-port", "9"], "--zenoh-port is about telemetry over Zenoh"),
    (["run", "circle", "--seeds", "1-3", "--seed", "5"], "--seed 5 and --seeds 1-3: give one of them"),
    (["run", "circle", "--watchdog", "0"], "--watchdog 0: must be > 0 s"),
    (["run", "circle", "--set", "duration_s=0"], "l1quad run needs an end"),
    (["sitl", "--speed", "0"], "--speed 0: must be > 0"),
])
def test_mistakes_get_one_line_and_exit_2(argv, text, capsys, monkeypatch):
    from l1quad import procs
    monkeypatch.setattr(procs, "spawn", None)  # nothing may start
    assert cli.main(argv) == 2
    err = capsys.readouterr().err
    assert text in err and err.strip().count("\n") == 0, err  # one line


@pytest.mark.integration
def test_a_missing_zenoh_router_is_named_as_such(tmp_path):
    """--zenoh-connect to a router that is not there: said in those words (not as a MAVLink delivery failure)."""
    ep = f"tcp/127.0.0.1:{free_port()}"
    p = _l1quad("run", "circle", "--duration", "1", "--zenoh-connect", ep, "--out", str(tmp_path), "--quiet")
    assert p.returncode == 1 and "Traceback" not in p.stderr, p.stderr
    assert f"no Zenoh router answered on {ep}" in p.stderr and "MAVLink" not in p.stderr, p.stderr


class _Terminal(io.StringIO):
    def isatty(self):
        return True


def test_a_run_progress_bar_ends_at_100_percent(tmp_path, monkeypatch):
    """The bar of each run ends where the run did: 100 % for a complete run, although its last update came earlier
    (in-process: every 1000 steps; across the processes: every 0.5 s)."""
    term = _Terminal()
    from ground import progress
    monkeypatch.setattr(progress, "Progress", lambda total, label: Progress(total, label, file=term))
    assert cli.main(["run", "circle", "--in-process", "--duration", "1.5", "--out", str(tmp_path)]) == 0
    last = term.getvalue().replace("\r", "\n").strip().splitlines()[-1]
    assert "100%" in last and "150/150" in last, last
    bar = Progress(1, "diverged", file=term)
    bar.close(4000, 9000)  # a run that stopped early ends where it stopped
    assert "4.00k/9.00k" in term.getvalue().replace("\r", "\n").strip().splitlines()[-1]


@pytest.mark.integration
def test_ctrl_c_in_a_sweep_stops_its_workers_without_a_traceback():
    """Ctrl-C (SIGINT to the foreground process group) while the local workers fly: exit 130, one line."""
    import os
    import signal
    import time

    psutil = pytest.importorskip("psutil")
    p = subprocess.Popen([sys.executable, "-m", "ground.cli", "sweep", "wind", "--seeds", "1-200", "--workers", "2",
                          "--controller", "all", "--no-plots", "--out", os.devnull + "-never"],
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True)
    try:
        end = time.monotonic() + 120
        while time.monotonic() < end and len(psutil.Process(p.pid).children()) < 2:  # the pool's workers
            time.sleep(0.1)
        time.sleep(1.0)  # flying
        os.killpg(p.pid, signal.SIGINT)
        _, err = p.communicate(timeout=60)
    finally:
        if p.poll() is None:
            os.killpg(p.pid, signal.SIGKILL)
    assert p.returncode == 130 and "Traceback" not in err and err.strip() == "l1quad: interrupted", err


def test_mistakes_are_named_where_they_were_typed(tmp_path, capsys, monkeypatch):
    """A typo in a --set is the command line's, not the scenario file's; an --out that is a file is not a folder
    (and not "File exists"). One line each, exit 2, nothing started."""
    from l1quad import procs
    monkeypatch.setattr(procs, "spawn", None)  # nothing may start
    assert cli.main(["run", "wind", "--in-process", "--set", "wind.w20_mp=15", "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert err.startswith("l1quad: error: --set wind.w20_mp=15 (on the command line): unknown key sim.wind.w20_mp")
    assert "wind.toml" not in err and err.strip().count("\n") == 0, err
    f = tmp_path / "results"
    f.write_text("")
    for out, which in ((f, "is a file"), (f / "run1", f"{f} is a file")):
        assert cli.main(["run", "circle", "--in-process", "--out", str(out)]) == 2
        err = capsys.readouterr().err
        assert err.strip() == f"l1quad: error: --out {out}: {which}, not a folder; give a folder (created if missing)"


def test_ctrl_c_in_a_campaign_keeps_the_finished_runs_and_draws_their_figures(tmp_path, capsys, monkeypatch):
    """Interrupted in the second seed's second run: the five finished runs are kept (complete = false) and drawn:
    the first seed's figure set with its four controllers, the position error over the seeds flown."""
    import json
    from ground.campaign import inprocess
    real, calls = inprocess.run, []

    def run(sc, controller, progress=None):
        calls.append((sc.seed, controller))
        if len(calls) == 6:
            raise KeyboardInterrupt
        return real(sc, controller, progress=progress)

    monkeypatch.setattr(inprocess, "run", run)
    argv = ["run", "circle", "--in-process", "--controller", "all", "--seeds", "1-2", "--duration", "1.5",
            "--out", str(tmp_path), "--quiet", "--plots"]
    assert cli.main(argv) == 130
    doc = json.loads((tmp_path / "results.json").read_text())
    assert doc["complete"] is False and doc["status"] == "interrupted" and len(doc["runs"]) == 5
    pngs = sorted(p.name for p in tmp_path.glob("*.png"))
    assert "circle_position.png" in pngs and "circle_trajectory.png" in pngs and "circle_error_seeds.png" in pngs
    assert all((tmp_path / p).stat().st_size > 10_000 for p in pngs)
    out = capsys.readouterr().out
    assert "figures: 8 PNG files of seed 1" in out and "over seeds 1-2" in out
