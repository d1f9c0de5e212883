"""`l1quad`: the product's front door. `l1quad run SCENARIO` flies and scores a scenario across the processes;
`l1quad sitl` runs the vehicle for ground stations; `l1quad sweep` flies Monte Carlo campaigns; `l1quad report`
writes the reproduction report."""
from __future__ import annotations

import argparse
import sys
from pathlib import Path


from l1quad import procs as _deps
_deps.require("l1quad")  # before the imports below need them: a clear error, not a traceback
# Light imports only (no numpy, numba, scipy, matplotlib): --help and a mistake answer at once; what flies, scores
# and draws is imported by the command that needs it (tests/test_cli_startup.py)
from autopilot.laws.catalog import CONTROLLERS  # noqa: E402
from l1quad.config import ConfigError  # noqa: E402
from ground import sitl_cmd  # noqa: E402

CONTROLLER_HELP = "control law: stc, nftstc, l1-stc, l1-nftstc (the paper's), or all four (default l1-nftstc)"
# options that only the processes have: (attribute, flag, what it is about)
PROCESS_ONLY = (("speed", "--speed", "real time"), ("zenoh_connect", "--zenoh-connect", "telemetry over Zenoh"),
                ("zenoh_port", "--zenoh-port", "telemetry over Zenoh"), ("watchdog", "--watchdog", "the link"))


def check_run_args(args) -> None:
    """ConfigError for a command line that cannot do what it says (before anything flies)."""
    if args.seed is not None and args.seeds:
        raise ConfigError(f"--seed {args.seed} and --seeds {args.seeds}: give one of them (--seeds {args.seed} "
                          "flies that seed alone)")
    if args.duration is not None and not args.duration > 0:
        raise ConfigError(f"--duration {args.duration:g}: must be > 0 s (leave it out for the scenario's own)")
    if args.speed is not None and not args.speed > 0:
        raise ConfigError(f"--speed {args.speed:g}: must be > 0 (1 = real time, 2 = twice as fast); leave it out "
                          "for lockstep as fast as the processes go")
    if args.watchdog is not None and not args.watchdog > 0:
        raise ConfigError(f"--watchdog {args.watchdog:g}: must be > 0 s")
    if args.in_process:
        for attr, flag, what in PROCESS_ONLY:
            if getattr(args, attr) is not None:
                raise ConfigError(f"{flag} is about {what} between the processes; --in-process composes the pure "
                                  "parts in one process as fast as it can: leave out one of the two")


def writable_dir(path: Path, what: str) -> None:
    """Create folder `path` if needed and check a file can be written there; ConfigError naming `what` if not."""
    existing = next((p for p in (path, *path.parents) if p.exists()), path)  # the folder, or where it would go
    if existing.exists() and not existing.is_dir():
        which = "is" if existing == path else f"{existing} is"
        raise ConfigError(f"{what} {path}: {which} a file, not a folder; give a folder (created if missing)")
    try:
        path.mkdir(parents=True, exist_ok=True)
        probe = path / ".l1quad-write-test"
        probe.write_bytes(b"")
        probe.unlink()
    except OSError as exc:
        raise ConfigError(f"{what} {path}: cannot write there ({exc.strerror or exc}); give a folder you can "
                          "write to") from None


def _prepare(args) -> tuple:
    """(scenarios, controllers, seeds, out) of `l1quad run`, checked before anything flies; in-process, numba's
    kernels loaded from its cache too (a two-step flight), with the cyclic GC off for the start-up as the processes
    have it (`l1quad.procs.startup_done`: the imports and cache loads allocate ~10^5 objects and no garbage)."""
    check_run_args(args)
    with _deps.startup():
        from ground import scenario as scen
        controllers = list(CONTROLLERS) if args.controller == "all" else [args.controller]
        seeds = scen.parse_seeds(args.seeds) if args.seeds else [args.seed]
        scenarios = [scen.load(args.scenario, args.set, seed=seed, duration_s=args.duration) for seed in seeds]
        if not scenarios[0].duration_s > 0:
            raise ConfigError(f"{scenarios[0].path}: duration_s = {scenarios[0].duration_s:g}: l1quad run needs an "
                              "end (--duration S); l1quad sitl flies until Ctrl-C")
        if args.in_process:
            from ground.campaign.batch import require_vehicle_time_faults
            require_vehicle_time_faults(scenarios[0], "--in-process")
        out = Path(args.out or f"out/{scenarios[0].name}")
        writable_dir(out, "--out")  # before any flight: a one-line error, not a traceback after the first run
        if args.in_process:
            from ground.campaign.executors import warm_up
            warm_up(scenarios[0], controllers[0])
    return scenarios, controllers, seeds, out


def cmd_run(args) -> int:
    scenarios, controllers, seeds, out = _prepare(args)
    from l1quad import telemetry
    from ground.run import RunError
    rows, telemetry_runs = [], {}
    planned = len(scenarios) * len(controllers)
    if args.zenoh_port and not args.quiet:
        print(f"l1quad: telemetry on a Zenoh router at {telemetry.endpoint(args.zenoh_port)} during each run "
              f"(keys l1quad/{telemetry.DEFAULT_VEHICLE}/**)", file=sys.stderr)
    campaign = None
    try:
        try:
            campaign = _fly_all(args, scenarios, controllers, out, rows, telemetry_runs, planned)
        except (KeyboardInterrupt, RunError) as exc:
            return _fly_failed(args, exc, scenarios, out, rows, telemetry_runs, planned)
        return _results_of(args, seeds, scenarios, out, rows, telemetry_runs, planned)
    finally:
        if campaign is not None:  # its processes were asked to stop after the last run and have been unwinding since
            campaign.close()


def _fly_failed(args, exc, scenarios, out, rows, telemetry_runs, planned) -> int:
    """The runs kept when the campaign was interrupted (130) or a run failed (`RunError`: 1)."""
    from ground.run import write_results
    if isinstance(exc, KeyboardInterrupt):
        extra = {"complete": False, "status": "interrupted", "planned_runs": planned}
        partial = ""
        if getattr(exc, "run_dir", None) is not None:
            extra["interrupted_run"] = {"dir": str(exc.run_dir), "samples": exc.samples, "vehicle_time_s": exc.time_s}
            partial = (f"; the interrupted run's logs and its {exc.samples} samples up to t = {exc.time_s:.2f} s "
                       f"are in {exc.run_dir}/")
        path = write_results(out, rows, extra)
        print(f"\nl1quad: interrupted; {len(rows)}/{planned} runs kept in {path}{partial}", file=sys.stderr)
        if telemetry_runs and args.plots:  # the finished runs' figures, as a complete campaign draws them
            flown = {seed for seed, _ in telemetry_runs}
            _figures([sc for sc in scenarios if sc.seed in flown], telemetry_runs, out, args.seeds)
        return 130
    why = str(exc).splitlines()[0]
    path = write_results(out, rows, {"complete": False, "status": f"failed: {why}", "planned_runs": planned})
    print(f"\nl1quad: run failed: {exc}\nl1quad: {len(rows)}/{planned} runs kept in {path}", file=sys.stderr)
    return 1


def _results_of(args, seeds, scenarios, out, rows, telemetry_runs, planned) -> int:
    """A complete `l1quad run`'s results: results.json, the table, the summary over seeds, the figures."""
    from ground.processes import client_error_lines
    from ground.run import print_table, write_results
    if len(seeds) > 1:
        from ground.campaign.stats import (print_summary,  # scipy.stats: only a campaign over seeds has a summary
            summarize)
    summary = summarize(rows) if len(seeds) > 1 else {}
    extra = {"complete": True, "status": "done", "planned_runs": planned}
    if summary:
        extra["summary"] = summary
    path = write_results(out, rows, extra)  # before the figures: the results stand whatever the plotting does
    print_table(rows)
    for line in client_error_lines(rows):
        print(line, file=sys.stderr)
    if summary:
        print(f"\nover seeds {args.seeds}:")
        print_summary(summary)
    if args.plots:
        _figures(scenarios, telemetry_runs, out, args.seeds)
    print(f"\nresults: {path}")
    return 0


def _fly_one(args, sc, c, run_dir, campaign=None, label="", next_run=None):
    """(row, truth, control) of one run, in-process or across the processes (over `campaign`'s process pair,
    `ground.campaign.pair`; `next_run`: the campaign's next (scenario, controller, run folder)), with its progress
    bar (`label`: which run of how many)."""
    from ground.progress import Progress
    from ground.run import score_run
    bar = None if args.quiet else Progress(1, f"{label}{sc.name} {c} seed {sc.seed}")
    progress = bar.update_to if bar is not None else None
    truth = None
    try:
        if args.in_process:
            from ground.campaign import inprocess
            truth, control, summ = inprocess.run(sc, c, progress=progress)
            row = score_run(sc, c, truth, control, summ["status"])
            row.update(wall_time_s=summ["wall_time_s"], mode="in-process",
                       real_time_factor=row["sim_time_s"] / summ["wall_time_s"])
        else:
            row, truth, control = campaign.run(sc, c, run_dir, progress=progress, next_run=next_run)
    finally:
        if bar is not None:
            bar.close(len(truth) if truth is not None else None, sc.sim.steps)
    row["parameters"] = sc.resolved(c)
    return row, truth, control


def _fly_all(args, scenarios, controllers, out, rows, telemetry_runs, planned):
    """Fly every (scenario, controller); rows are appended as runs finish, results.json rewritten each time.
    `telemetry_runs[(seed, controller)]`: with --plots, the first seed's telemetry and every run's position error.
    Returns the campaign across the processes (None in process), its pair asked to stop: the caller closes it."""
    campaign = None
    if not args.in_process:  # one simulator and one autopilot process for the runs (reset between runs)
        from ground.campaign.pair import Campaign
        campaign = Campaign(speed=args.speed or 0.0, zenoh_connect=args.zenoh_connect, pin=not args.no_pin,
                            zenoh_port=args.zenoh_port, watchdog_s=args.watchdog,
                            watchdog_action=args.watchdog_action)
    try:
        _fly_each(args, scenarios, controllers, out, rows, telemetry_runs, planned, campaign)
    except BaseException:
        if campaign is not None:
            campaign.close()
        raise
    if campaign is not None:
        campaign.stop()  # they unwind while the results are written; the caller closes it
    return campaign


def _fly_each(args, scenarios, controllers, out, rows, telemetry_runs, planned, campaign) -> None:
    """`_fly_all`'s loop over the runs."""
    from ground.run import write_results
    runs = [(sc, c, out / f"{sc.name}-{c}-s{sc.seed}") for sc in scenarios for c in controllers]
    for k, (sc, c, run_dir) in enumerate(runs):
        label = f"[{len(rows) + 1}/{planned}] " if planned > 1 else ""
        next_run = runs[k + 1] if k + 1 < len(runs) else None
        row, truth, control = _fly_one(args, sc, c, run_dir, campaign, label, next_run)
        rows.append(row)
        if args.plots:
            from ground import plots
            keep = (truth, control) if sc is scenarios[0] else None
            telemetry_runs[(sc.seed, c)] = (keep, plots.position_error(truth, control))
        write_results(out, rows, {"complete": False, "status": "running", "planned_runs": planned})


def _figures(scenarios, telemetry_runs, out, seeds_label) -> None:
    """The figure set of the first seed, and with several seeds the spread of the position error over them."""
    from ground import plots
    first = scenarios[0]
    runs = {c: v[0] for (seed, c), v in telemetry_runs.items() if seed == first.seed}
    files = plots.scenario_figures(first, runs, out)
    what = f"{len(files)} PNG files of seed {first.seed}"
    if len(scenarios) > 1:
        curves = {}
        for (_, c), (_, err) in telemetry_runs.items():
            curves.setdefault(c, []).append(err)
        files.append(plots.error_spread(curves, out, first.name, seeds_label))
        what += f" and the position error over seeds {seeds_label} ({files[-1].name})"
    print(f"figures: {what} in {out}/")


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="l1quad", description=__doc__)
    sub = p.add_subparsers(dest="command", required=True)
    r = sub.add_parser("run", help="fly a scenario across the processes and score it",
                       description="Fly a scenario with one or all controllers across the processes (simulator and "
                       "autopilot over MAVLink, lockstep unless --speed), score every run from the Zenoh telemetry, "
                       "print a table and write OUT/results.json and each run's logs, telemetry.npz and sim.tlog; "
                       "with --plots the figures too.")
    r.add_argument("scenario", help="a name from scenarios/ (circle, wind, avoidance, damage) or a .toml path")
    r.add_argument("--controller", default="l1-nftstc", choices=list(CONTROLLERS) + ["all"], help=CONTROLLER_HELP)
    r.add_argument("--duration", type=float, metavar="S", help="override the scenario's duration (s, > 0)")
    r.add_argument("--seed", type=int, help="override the scenario's seed")
    r.add_argument("--seeds", help="several seeds: A-B or a comma list; reports mean and std (not with --seed)")
    r.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="override a scenario value, e.g. --set wind.w20_mps=15.4 (repeatable)")
    r.add_argument("--out", help="output folder (default out/SCENARIO)")
    r.add_argument("--speed", type=float, metavar="X",
                   help="real time at X times the wall clock (> 0) instead of lockstep as fast as possible")
    r.add_argument("--in-process", action="store_true", help="compose the pure parts in this process (fast path)")
    r.add_argument("--no-pin", action="store_true",
                   help="leave the CPU placement of the simulator and the autopilot to the OS (default: one CPU each)")
    r.add_argument("--zenoh-port", type=int, metavar="PORT",
                   help="our Zenoh router listens on tcp/127.0.0.1:PORT during each run, so you can subscribe "
                        "(default: a free port)")
    r.add_argument("--zenoh-connect", action="append", metavar="ENDPOINT",
                   help="use your Zenoh router instead of ours, e.g. tcp/127.0.0.1:7447")
    r.add_argument("--watchdog", type=float, metavar="S",
                   help="the simulator's watchdog: seconds without the autopilot's answer (default 10)")
    r.add_argument("--watchdog-action", choices=("stop", "hold", "fall"), default="stop",
                   help="when it fires: stop the run with an error (default), hold the last command, cut the rotors")
    r.add_argument("--quiet", action="store_true", help="no progress output")
    r.add_argument("--plots", action=argparse.BooleanOptionalAction, default=False,
                   help="draw the figures (OUT/SCENARIO_*.png) after the runs; default --no-plots: the table, "
                        "results.json and each run's logs and telemetry only, as fast as the flights")
    r.set_defaults(func=cmd_run)
    sitl_cmd.add_parser(sub)
    try:
        from ground.campaign import sweep as sweep_cmd
    except ImportError:  # pragma: no cover - the sweep's optional pieces are missing
        sweep_cmd = None
    if sweep_cmd is not None and hasattr(sweep_cmd, "add_parser"):
        sweep_cmd.add_parser(sub)
        from ground.research import calibrate as calibrate_cmd
        calibrate_cmd.add_parser(sub)
    rp = sub.add_parser("report", help="fly the paper's scenarios and write the reproduction report",
                        description="Fly the paper's three scenarios with the four controllers (scenario 1 across "
                        "the processes and over seeds, the calibration of its wind, scenario 2 under both readings "
                        "of the guidance, scenario 3) and the robustness study, and write OUT/reproduction.md with "
                        "our Table 3 beside the paper's and the figures in OUT/figures/. Takes several minutes.")
    rp.add_argument("--out", default="docs", help="folder of reproduction.md and its figures (default docs)")
    rp.add_argument("--seeds", type=int, default=10, help="seeds for the scenario-1 statistics (default 10)")
    rp.add_argument("--in-process", action="store_true", help="fly scenario 1's default seed in-process too")
    rp.add_argument("--only", choices=("robustness",),
                    help="regenerate one section in the existing report: robustness = Robustness beyond the paper "
                         "(delay margins, noise tolerance, fault cases, ablation)")
    rp.add_argument("--robustness-seeds", type=int, default=100, metavar="N",
                    help="seeds of the robustness study (default 100; its flights dominate the report's time)")
    rp.set_defaults(func=lambda a: __import__("ground.research.report", fromlist=["main_report"]).main_report(a))
    return p


def _is_run_error(exc: BaseException) -> bool:
    """`exc` is a ground.run.RunError (only once ground.run is imported can a command have raised one: the test
    keeps ground.run, pymavlink and numpy out of --help and argument errors)."""
    run = sys.modules.get("ground.run")
    return run is not None and isinstance(exc, run.RunError)


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    _deps.skip_exit_collection()
    old = _deps.install_signal_handlers()  # Ctrl-C and SIGTERM once: a clean stop, exit 130, no traceback
    try:
        return args.func(args)
    except ConfigError as exc:
        print(f"l1quad: error: {exc}", file=sys.stderr)
        return 2
    except Exception as exc:
        if not _is_run_error(exc):
            raise
        print(f"\nl1quad: run failed: {exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print("\nl1quad: interrupted", file=sys.stderr)
        return 130
    finally:
        _deps.restore_signal_handlers(old)


if __name__ == "__main__":
    sys.exit(main())
