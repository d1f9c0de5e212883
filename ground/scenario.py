"""Scenario files: one validated schema for the vehicle, plant, disturbances, faults, controller, reference,
obstacles, duration and seed; `--set KEY=VALUE` overrides; resolution into what each process reads.

A scenario is a TOML file (scenarios/*.toml, docs/scenarios.md):

    name = "wind"            description = "..."
    duration_s = 90.0        seed = 1
    [sim]        sitl.config.SimConfig keys (model, substeps, initial, wind, periodic, damage, ...)
    [vehicle]    sitl.plant.vehicle.VehicleConfig overrides of the paper's Table 1
    [autopilot]  autopilot.laws.params.ControllerParams overrides (gains, options)
    [reference]  type = "circle" (radius_m, period_s, altitude_m) or "guided" (the potential-field guidance)
    [[obstacles]] center_m = [x, y, z] (paper frame, Z up), radius_m
    [scoring]    ground.scoring.ScoringConfig keys
    [faults]     l1quad.faults.FaultsConfig: sim_link, gcs_link (loss, latency_ms, jitter_ms, outage_s), noise,
                 bias (per-axis sigma / offset per message field), gps_loss_s = [t0, t1]

Every key is checked: an unknown key, a wrong type or a value out of range is a ConfigError naming the key and the
file, raised before anything starts. Positions in scenarios are in the paper's frame (X north, Y west, Z up).
"""
from __future__ import annotations

import copy
import dataclasses
import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

from l1quad.config import ConfigError, build, load_toml, param, tomllib
from l1quad.faults import FaultsConfig
from autopilot.navigator.guidance import GuidanceConfig

if TYPE_CHECKING:  # imported where a scenario is resolved (`from_mapping`): sitl.sim and the vehicle load numba
    from autopilot.laws.params import ControllerParams
    from ground.scoring import ScoringConfig
    from sitl.plant.vehicle import VehicleConfig
    from sitl.config import SimConfig


TOP_KEYS = ("name", "description", "duration_s", "seed", "sim", "vehicle", "autopilot", "reference", "obstacles",
            "scoring", "guidance", "faults")


@dataclass(frozen=True)
class ReferenceConfig:
    """The reference the vehicle tracks (paper frame)."""
    type: str = field(default="circle", metadata={"choices": ("circle",), "doc": "reference kind"})
    radius_m: float = param(5.0, 0.1, 1000.0, "m")
    period_s: float = param(30.0, 1.0, 1e4, "s", "time of one lap")
    altitude_m: float = param(5.0, 0.0, 1000.0, "m")


@dataclass(frozen=True)
class Obstacle:
    """A sphere (paper frame) the vehicle must keep out of; flown as a fence exclusion circle."""
    center_m: tuple = param((0.0, 0.0, 0.0), -1e4, 1e4, "m")
    radius_m: float = param(1.0, 0.01, 1000.0, "m")


@dataclass(frozen=True)
class Scenario:
    """A fully resolved, validated scenario."""
    name: str
    description: str
    path: str
    duration_s: float
    seed: int
    sim: SimConfig
    vehicle: VehicleConfig
    autopilot: ControllerParams
    reference: ReferenceConfig
    obstacles: tuple
    scoring: ScoringConfig
    raw: dict
    faults: FaultsConfig = FaultsConfig()

    def process_config(self, controller: str | None = None) -> dict:
        """The JSON document the simulator and autopilot processes read (--config); `faults` holds the whole
        [faults] table: the simulator applies its sim_link, noise, bias and gps_loss_s, the autopilot its
        gcs_link."""
        ap = self.autopilot if controller is None else dataclasses.replace(self.autopilot, controller=controller)
        return {"scenario": self.name, "sim": dataclasses.asdict(self.sim),
                "vehicle": dataclasses.asdict(self.vehicle), "autopilot": dataclasses.asdict(ap),
                "reference": dataclasses.asdict(self.reference),
                "obstacles": [dataclasses.asdict(o) for o in self.obstacles],
                "faults": dataclasses.asdict(self.faults)}

    def resolved(self, controller: str | None = None) -> dict:
        """Every parameter of the scenario after defaults and overrides (results.json's `parameters` of a run):
        with `controller`, the autopilot table of that controller's run (its scenario.json's)."""
        d = self.process_config(controller)
        d.update(name=self.name, duration_s=self.duration_s, seed=self.seed,
                 scoring=dataclasses.asdict(self.scoring))
        return d


def scenario_dirs() -> list[Path]:
    """Where scenario names are looked up: ./scenarios, then the repository's scenarios/."""
    here = Path(__file__).resolve().parents[1] / "scenarios"
    return [Path.cwd() / "scenarios", here]


def find(name_or_path: str) -> Path:
    """Path of a scenario given by name (scenarios/NAME.toml) or by path."""
    p = Path(name_or_path)
    if p.suffix == ".toml" and p.exists():
        return p
    for d in scenario_dirs():
        c = d / f"{name_or_path}.toml"
        if c.exists():
            return c
    known = sorted({c.stem for d in scenario_dirs() if d.exists() for c in d.glob("*.toml")})
    raise ConfigError(f"no scenario {name_or_path!r}; known scenarios: {', '.join(known) or 'none'} "
                      "(or give a path to a .toml file)")


def parse_set(item: str):
    """'a.b.c=VALUE' -> (['a','b','c'], value); VALUE is read as a TOML value, else kept as a string."""
    if "=" not in item:
        raise ConfigError(f"--set {item!r}: expected KEY=VALUE, e.g. --set wind.w20_mps=15.4")
    key, text = item.split("=", 1)
    key = key.strip()
    if not key:
        raise ConfigError(f"--set {item!r}: empty key")
    try:
        value = tomllib.loads(f"v = {text}")["v"]
    except tomllib.TOMLDecodeError:
        value = text
    parts = key.split(".")
    # convenience: wind.*, periodic.*, damage.*, initial.*, model belong to [sim]
    if parts[0] in ("wind", "periodic", "damage", "initial", "model", "substeps", "home"):
        parts = ["sim"] + parts
    return parts, value


def apply_sets(raw: dict, sets: list[str]) -> dict:
    """A copy of raw with --set overrides applied."""
    out = copy.deepcopy(raw)
    for item in sets or []:
        parts, value = parse_set(item)
        node = out
        for p in parts[:-1]:
            nxt = node.setdefault(p, {})
            if not isinstance(nxt, dict):
                raise ConfigError(f"--set {item!r}: {p} is not a table")
            node = nxt
        node[parts[-1]] = value
    return out


def check_keys(raw: dict, source: str) -> None:
    """ConfigError naming the first key of a scenario mapping that is not a scenario's (`TOP_KEYS`)."""
    unknown = sorted(set(raw) - set(TOP_KEYS))
    if unknown:
        raise ConfigError(f"{source}: unknown key {unknown[0]}; valid top-level keys: {', '.join(TOP_KEYS)}")


@dataclass(frozen=True)
class Plans:
    """What a scenario's MAVLink plans are made of (`load_plans`): its reference, obstacles and duration."""
    name: str
    path: str
    duration_s: float
    reference: ReferenceConfig
    obstacles: tuple


def plan_tables(raw: dict, source: str) -> Plans:
    """The keys of a scenario mapping and the tables its plans are made of, checked: the top-level keys,
    duration_s, [reference], [[obstacles]], [guidance]."""
    check_keys(raw, source)
    duration = raw.get("duration_s", 90.0)
    if isinstance(duration, bool) or not isinstance(duration, (int, float)) or not 0.0 <= duration < math.inf:
        raise ConfigError(f"{source}: duration_s = {duration!r}: must be a number of seconds >= 0")
    reference = build(ReferenceConfig, raw.get("reference", {}), source, prefix="reference.")
    obstacles = []
    for i, o in enumerate(raw.get("obstacles", [])):
        if not isinstance(o, dict):
            raise ConfigError(f"{source}: obstacles[{i}] must be a table with center_m and radius_m")
        obstacles.append(build(Obstacle, o, source, prefix=f"obstacles[{i}]."))
    if raw.get("guidance") is not None and not isinstance(raw["guidance"], dict):
        raise ConfigError(f"{source}: guidance must be a table")
    build(GuidanceConfig, raw.get("guidance") or {}, source, prefix="guidance.")  # checked now, used by the plans
    return Plans(name=str(raw.get("name", Path(source).stem)), path=source, duration_s=float(duration),
                 reference=reference, obstacles=tuple(obstacles))


def from_mapping(raw: dict, source: str) -> Scenario:
    """Validate and resolve a scenario mapping."""
    from autopilot.laws.params import ControllerParams
    from ground.scoring import ScoringConfig
    from sitl.plant.vehicle import VehicleConfig
    from sitl.config import SimConfig

    check_keys(raw, source)
    duration = raw.get("duration_s", 90.0)
    seed = raw.get("seed", 1)
    sim_map = dict(raw.get("sim", {}))
    for k in ("duration_s", "seed"):
        if k in sim_map:
            raise ConfigError(f"{source}: sim.{k} is set at the top level of a scenario ({k} = ...)")
    sim_map.update(duration_s=duration, seed=seed)
    sim = build(SimConfig, sim_map, source, prefix="sim.")  # first: its message names a bad duration_s or seed
    vehicle = build(VehicleConfig, raw.get("vehicle", {}), source, prefix="vehicle.")
    autopilot = build(ControllerParams, raw.get("autopilot", {}), source, prefix="autopilot.")
    plans = plan_tables(raw, source)
    scoring = build(ScoringConfig, raw.get("scoring", {}), source, prefix="scoring.")
    faults = raw.get("faults", {})
    if not isinstance(faults, dict):
        raise ConfigError(f"{source}: faults must be a table (faults.sim_link, faults.noise, ...)")
    faults = build(FaultsConfig, faults, source, prefix="faults.")
    return Scenario(name=plans.name, description=str(raw.get("description", "")), path=source,
                    duration_s=plans.duration_s, seed=int(seed), sim=sim, vehicle=vehicle, autopilot=autopilot,
                    reference=plans.reference, obstacles=plans.obstacles, scoring=scoring, raw=raw, faults=faults)


def load(name_or_path: str, sets: list[str] | None = None, seed: int | None = None,
         duration_s: float | None = None) -> Scenario:
    """Find, read, override and validate a scenario. A mistake is named where it was typed: in the file, or in
    the first of the command line's `--set`s that makes the scenario invalid (`set_source`)."""
    path = find(name_or_path)
    base = load_toml(str(path))

    def resolve(items, source):
        raw = apply_sets(base, items)
        if seed is not None:
            raw["seed"] = seed
        if duration_s is not None:
            raw["duration_s"] = duration_s
        return from_mapping(raw, source)

    try:
        return resolve(sets or [], str(path))
    except ConfigError:
        if not sets:
            raise
        resolve([], str(path))  # the file alone: a mistake of its own is the file's
        for k, item in enumerate(sets, 1):  # else the first --set that makes it invalid is to blame
            try:
                resolve(sets[:k], str(path))
            except ConfigError:
                resolve(sets[:k], set_source(item))  # raises, naming that --set
        raise


def load_plans(name_or_path: str) -> Plans:
    """A scenario file's plan tables, checked (`plan_tables`): what `l1quad-ground mission upload` reads of a
    scenario, without resolving the tables that fly ([sim], [vehicle], [autopilot], [faults], [scoring]: checked by
    the commands that fly them), so that the ground station loads no numba."""
    path = find(name_or_path)
    return plan_tables(load_toml(str(path)), str(path))


def set_source(item: str) -> str:
    """How an error names the command line's `--set ITEM` (in place of the scenario file's name)."""
    return f"--set {item} (on the command line)"


def write_json(path: Path, doc: dict, one_per_line: tuple = ()) -> None:
    """Write JSON atomically (temporary file, then rename): readers never see half a file. Indented, except the
    lists of the keys `one_per_line`, whose items are one line each (results.json's runs: a sweep's 400 rows
    indented took 0.14 s, Python's JSON encoder; one line each is its C encoder's, a tenth of that)."""
    path = Path(path)
    tmp = path.with_suffix(path.suffix + ".tmp")
    tmp.write_text(_dumps(doc, one_per_line))
    tmp.replace(path)


def _dumps(doc: dict, one_per_line: tuple) -> str:
    """`json.dumps(doc, indent=2)`'s text, the items of `one_per_line`'s lists a line each."""
    if not doc:
        return "{}"
    parts = []
    for key, value in doc.items():
        if key in one_per_line and isinstance(value, list) and value:
            body = "[\n" + ",\n".join("    " + json.dumps(v, default=float) for v in value) + "\n  ]"
        else:
            body = json.dumps(value, indent=2, default=float).replace("\n", "\n  ")
        parts.append(f"  {json.dumps(key)}: {body}")
    return "{\n" + ",\n".join(parts) + "\n}"


SEED_MAX = 2 ** 32 - 1


def parse_seeds(text: str) -> list[int]:
    """'3', 'A-B' or a comma list of those -> the seeds, each in 0..2^32-1 and given once; ConfigError otherwise."""
    seeds: list[int] = []
    try:
        for part in str(text).split(","):
            a, dash, b = part.strip().partition("-")
            seeds.extend(range(int(a), int(b) + 1) if dash else [int(a)])
    except ValueError:
        raise ConfigError(f"--seeds {text!r}: expected N, A-B or a comma list, e.g. --seeds 1-10") from None
    if not seeds:
        raise ConfigError(f"--seeds {text!r}: no seed (A-B needs A <= B)")
    seen = set()
    for s in seeds:
        if not 0 <= s <= SEED_MAX:
            raise ConfigError(f"--seeds {text!r}: seed {s} is outside 0..{SEED_MAX}")
        if s in seen:
            raise ConfigError(f"--seeds {text!r}: seed {s} is given twice")
        seen.add(s)
    return seeds


def with_seed(sc: Scenario, seed: int) -> Scenario:
    """`sc` flown on `seed`: what `load(..., seed=seed)` resolves to (the seed of every random source)."""
    raw = dict(sc.raw)
    raw["seed"] = int(seed)
    return dataclasses.replace(sc, seed=int(seed), sim=dataclasses.replace(sc.sim, seed=int(seed)), raw=raw)
