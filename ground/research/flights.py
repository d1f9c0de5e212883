"""The report's flight plan: every flight its tables need, named once and flown together.

A table asks for flights (`Plan.need`: a scenario with `--set` values, a law, seeds) and reads their score rows
after `Plan.fly` (`Plan.rows`). Two tables that ask for the same flight share it: a flight is the resolved scenario
(every parameter after defaults and overrides, `Scenario.resolved`), the law and the seed, so that seeds 1-10 of a
case already asked on seeds 1-100 cost nothing, and a `--set` that restates the shipped value is the shipped
flight. `fly` flies everything asked since the last call in one campaign: the batch engine (`ground.campaign.batch`)
flies vehicles of one configuration per batch, so each configuration's seeds are cut into as few batches as the load
balance allows, largest first, on the local workers (`ground.campaign.executors`). A vehicle's row does not depend on
the other vehicles of its batch (one seed per vehicle, nothing shared), so the rows are those of the sweeps a table
would have flown alone.

`RunnerPlan` asks a robustness runner (`ground.research.robustness.RUNNERS`, e.g. across the processes) instead, one
configuration after the other.
"""
from __future__ import annotations

import json
import math
import os
import time

from ground.campaign import executors
from ground import scenario as scen
from ground.campaign.batch import REC_BYTES_PER_STEP, require_vehicle_time_faults

BATCHES_PER_WORKER = 4     # a campaign's batches per worker at least (the tail: batches end at different times)


def drive(search, answer):
    """Run a search generator to its end: each value it yields is a question, `answer(question)` is sent back;
    returns what the generator returns."""
    try:
        question = next(search)
        while True:
            question = search.send(answer(question))
    except StopIteration as stop:
        return stop.value


class Plan:
    """Flights of the batched in-process sweep, deduplicated (module docstring)."""

    def __init__(self, workers: int | None = None, log=None):
        self.workers = workers or os.cpu_count() or 1
        self.log = log
        self._flight: dict = {}     # key -> its scenario
        self._rows: dict = {}       # (key, seed) -> score row
        self._pending: dict = {}    # key -> seeds asked and not flown yet
        self.asked = 0              # (flight, seed) asked, over every table
        self.flown = 0              # of which flown (the rest shared)
        self.campaigns: list = []   # (flights, batches, vehicle-s, wall s) per `fly`

    def _resolve(self, name: str, sets, controller: str) -> tuple:
        """(the flight's key, what `fly` needs of it)."""
        sc = scen.load(name, list(sets))
        require_vehicle_time_faults(sc, "the report's in-process flights")
        return (json.dumps(dict(sc.resolved(), seed=None), sort_keys=True, default=float), controller), sc

    def need(self, name: str, sets, controller: str, seeds) -> tuple:
        """Ask for `controller` on scenario `name` with `sets` on `seeds`; returns the handle `rows` reads."""
        key, flight = self._resolve(name, sets, controller)
        self._flight.setdefault(key, flight)
        seeds = [int(s) for s in seeds]
        self.asked += len(seeds)
        pend = self._pending.setdefault(key, [])
        pend += [s for s in seeds if (key, s) not in self._rows and s not in pend]
        if not pend:
            del self._pending[key]
        return key, tuple(seeds)

    def rows(self, handle) -> list[dict]:
        """The score rows of a `need`, by seed in the order asked (after `fly`)."""
        key, seeds = handle
        return [self._rows[(key, s)] for s in seeds]

    def flies(self, handle) -> bool:
        """No seed of a `need` diverged."""
        return not any(r["diverged"] for r in self.rows(handle))

    def tasks(self) -> list[tuple]:
        """The pending flights as (scenario, controller, seeds) batches of one configuration each: every
        configuration's seeds in equal parts, at least BATCHES_PER_WORKER batches per worker over the campaign (at
        most `executors.MAX_BATCH` vehicles and its recording budget a batch), the largest first."""
        total = sum(len(s) for s in self._pending.values())
        size = max(1, math.ceil(total / (BATCHES_PER_WORKER * self.workers)))
        tasks = []
        for key, seeds in self._pending.items():
            sc, controller = self._flight[key], key[1]
            cap = max(1, min(executors.MAX_BATCH, executors.REC_BUDGET // (sc.sim.steps * REC_BYTES_PER_STEP)))
            parts = math.ceil(len(seeds) / min(size, cap))
            cut = [round(i * len(seeds) / parts) for i in range(parts + 1)]
            tasks += [(sc, controller, sorted(seeds)[a:b]) for a, b in zip(cut, cut[1:])]
        return sorted(tasks, key=lambda t: -len(t[2]) * t[0].sim.steps)

    def fly(self) -> None:
        """Fly every flight asked and not flown yet, in one campaign over the workers."""
        if not self._pending:
            return
        tasks = self.tasks()
        t0 = time.perf_counter()
        if self.workers > 1 and len(tasks) > 1:
            for profile in {t[0].autopilot.profile for t in tasks}:  # forked workers inherit the loaded kernels
                executors.warm_up(*next(t for t in tasks if t[0].autopilot.profile == profile)[:2])
        results = executors.run_local(tasks, self.workers, None)
        index = {id(sc): key for key, sc in self._flight.items()}
        vs = 0.0
        for (sc, _, seeds), rows in zip(tasks, results):
            for s, r in zip(seeds, rows):
                r.pop("parameters", None)  # the resolved scenario: the plan holds it once
                self._rows[(index[id(sc)], s)] = r
                vs += r["sim_time_s"]
        self.flown += sum(len(t[2]) for t in tasks)
        wall = time.perf_counter() - t0
        self.campaigns.append((len(self._pending), len(tasks), vs, wall))
        if self.log is not None:
            self.log(f"  flight plan: {len(self._pending)} configurations, {len(tasks)} batches, {vs:.0f} "
                     f"vehicle-s in {wall:.0f} s ({vs / wall if wall > 0 else 0:.0f} vehicle-s/s)")
        self._pending = {}

    def summary(self) -> str:
        """What the plan flew and shared, in one line."""
        wall = sum(c[3] for c in self.campaigns)
        return (f"{self.flown} flights of {self.asked} asked ({self.asked - self.flown} shared) in "
                f"{len(self.campaigns)} campaigns, {sum(c[1] for c in self.campaigns)} batches, {wall:.0f} s")


class RunnerPlan(Plan):
    """The same plan flown by a robustness runner (`runner(name, sets, controller, seeds) -> rows`), one
    configuration after the other; flights are shared when their name, sets and law are the same."""

    def __init__(self, runner, log=None):
        super().__init__(1, log)
        self.runner = runner

    def _resolve(self, name: str, sets, controller: str) -> tuple:
        return (name, tuple(sets), controller), None

    def fly(self) -> None:
        if not self._pending:
            return
        t0 = time.perf_counter()
        for key, seeds in self._pending.items():
            name, sets, controller = key
            for s, r in zip(seeds, self.runner(name, list(sets), controller, seeds)):
                self._rows[(key, s)] = r
            self.flown += len(seeds)
        self.campaigns.append((len(self._pending), len(self._pending), 0.0, time.perf_counter() - t0))
        self._pending = {}
