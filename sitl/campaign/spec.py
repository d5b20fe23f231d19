"""Campaign files and their runs (project issue 12): what to run, before anything runs.

A campaign file (TOML) names a scenario, a full-factorial grid over some of its parameters and,
optionally, Monte Carlo draws per grid cell::

    [campaign]
    name = "seed-envelope"
    scenario = "seed-fig1.toml"        # relative to this file
    duration_s = 450.0                 # optional override
    mode = "inprocess"                 # or "sitl" (the real processes, on the worker's host)
    [grid]                             # full factorial over any of GRID_AXES
    controller = ["baseline", "rd1", "rd2"]
    actuator_tau_s = [1.5, 4.0]
    uncertainty_scale = [0.1, 0.3, 0.5, 1.0]
    gamma_scale = [0.3, 1.0, 3.0]      # a factor on the gain table's Gammas ([adaptation] gamma_scale)
    modification = ["none", "dead-zone"]   # proto.adaptation.MODIFICATIONS
    [monte_carlo]                      # optional: random draws per grid cell
    runs = 20
    seed = 1
    theta_p_relative_std = 0.2         # Theta_p* perturbed elementwise
    sensor_noise_std = [0.0005, 0.0005, 0.01]
    gust_intensity_ft_s = [0.0, 2.0]   # uniform range, 1-cos gusts

Choices where the issue is silent (written down in docs/campaigns.md):

- Draw ``i`` is the same in every cell (common random numbers: seeded by ``[seed, i]`` only), so
  controllers and grid points are compared on the same perturbed aircraft, noise and gust.
- Theta_p* perturbed elementwise: ``Theta_p*_ij (1 + std N(0, 1))``, before the grid's
  ``uncertainty_scale`` multiplies it (seed eq. 8: the plant's matched uncertainty).
- A gust is the scenario's 1 - cos vertical gust (simulator/gust.py) with a uniform amplitude from
  ``gust_intensity_ft_s``, a duration ``gust_duration_s`` (default 5 s) and a start uniform in
  ``gust_start_s`` (default: from the evaluation start to the end of the run minus the duration).
- Sensor noise: ``sensor_noise_std`` replaces the scenario's, and each draw has its own noise seed.

Every run is a fully resolved :class:`proto.scenario.Scenario` (the grid values and the draw are
written into it), so the scenario alone says what a run flies, in-process or through the SITL
processes. A run's key is the sha256 of its resolved scenario, mode, engine, the gain table's
content hash and the code version (:func:`run_key`): the resume rule.
"""

from __future__ import annotations

import hashlib
import json
import re
import tomllib
from dataclasses import asdict, dataclass, replace
from functools import cache
from itertools import product
from pathlib import Path

import numpy as np

from fsw.run_config import DEFAULT_ENGINE, ENGINES
from proto.adaptation import MODIFICATIONS, AdaptationError, merge_overrides
from proto.scenario import (
    ACTUATOR_MODELS,
    CONTROLLERS,
    UNCERTAINTY_SCALE_MAX,
    GustSpec,
    Scenario,
    ScenarioError,
    load_scenario,
)
from proto.toml_fields import TomlTable, compact, number_value, string_value

MODES = ("inprocess", "sitl")
#: The parameters a grid can span (each is a field of the resolved scenario).
GRID_AXES = ("controller", "actuator_tau_s", "uncertainty_scale", "actuator_model", "gamma_scale", "modification")
#: The grid axes written into the scenario's [adaptation] override (proto.adaptation; issue 23).
ADAPTATION_AXES = ("gamma_scale", "modification")
MAX_RUNS = 1_000_000
DEFAULT_GUST_DURATION_S = 5.0
_NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9._-]{0,63}$")
#: The sections of a campaign file and the keys of each, sorted as messages list them.
_KNOWN: dict[str, tuple[str, ...]] = {section: tuple(sorted(keys)) for section, keys in sorted({
    "campaign": {"name", "scenario", "duration_s", "mode", "engine", "description"},
    "grid": set(GRID_AXES),
    "monte_carlo": {"runs", "seed", "theta_p_relative_std", "sensor_noise_std", "gust_intensity_ft_s",
                    "gust_duration_s", "gust_start_s"},
}.items())}
#: The grid axes whose values are names, and the names each takes.
_CHOICE_AXES = {"controller": CONTROLLERS, "actuator_model": ACTUATOR_MODELS, "modification": MODIFICATIONS}


class CampaignError(ValueError):
    """The campaign file is invalid; the message names the field and the value."""


@dataclass(frozen=True)
class MonteCarlo:
    runs: int
    seed: int
    theta_p_relative_std: float = 0.0
    sensor_noise_std: tuple[float, float, float] | None = None      # None: the scenario's
    gust_intensity_ft_s: tuple[float, float] | None = None          # None: no gust drawn
    gust_duration_s: float = DEFAULT_GUST_DURATION_S
    gust_start_s: tuple[float, float] | None = None                 # None: evaluation start .. end - duration


@dataclass(frozen=True)
class Campaign:
    name: str
    path: Path
    scenario: Scenario                      # the base scenario, with the campaign's duration
    scenario_path: Path
    mode: str
    engine: str
    grid: dict[str, tuple]                  # axis -> values, in file order
    monte_carlo: MonteCarlo | None
    description: str = ""

    @property
    def cells(self) -> list[dict]:
        """The grid cells (full factorial, in file order of the axes and values)."""
        axes = list(self.grid)
        return [dict(zip(axes, values, strict=True)) for values in product(*(self.grid[a] for a in axes))]

    @property
    def n_runs(self) -> int:
        return len(self.cells) * (self.monte_carlo.runs if self.monte_carlo else 1)


@dataclass(frozen=True)
class Draw:
    """One Monte Carlo draw: the same for every cell."""

    index: int
    theta_p_factor: tuple[tuple[float, ...], ...]
    noise_seed: int
    gust: GustSpec | None

    @property
    def theta_p_relative_perturbation_rms(self) -> float:
        factor = np.asarray(self.theta_p_factor)
        return float(np.sqrt(np.mean((factor - 1.0) ** 2)))


@dataclass(frozen=True)
class RunSpec:
    """One run of a campaign: a resolved scenario and where it sits in the campaign."""

    index: int
    cell: int
    draw: Draw | None
    parameters: dict                        # the cell's grid values
    scenario: Scenario
    mode: str
    engine: str
    key: str

    def parameter_row(self) -> dict:
        """The run's parameters as result columns (sitl/campaign/runner.py RESULT_SCHEMA)."""
        sc = self.scenario
        return {
            "run_key": self.key, "index": self.index, "cell": self.cell,
            "draw": None if self.draw is None else self.draw.index,
            "mode": self.mode, "engine": self.engine, "controller": sc.controller,
            "actuator_tau_s": sc.actuator_tau_s[0], "uncertainty_scale": sc.uncertainty_scale,
            "actuator_model": sc.actuator_model, "duration_s": sc.duration_s,
            "gamma_scale": dict(sc.adaptation).get("gamma_scale"),
            "modification": dict(sc.adaptation).get("modification"),
            "theta_p_relative_perturbation_rms": (None if self.draw is None
                                                  else self.draw.theta_p_relative_perturbation_rms),
            "sensor_noise_std": list(sc.noise_std), "noise_seed": sc.noise_seed,
            "gust_amplitude_ft_s": None if sc.gust is None else sc.gust.amplitude_ft_s,
            "gust_start_s": None if sc.gust is None else sc.gust.start_s,
            "gust_duration_s": None if sc.gust is None else sc.gust.duration_s,
        }


def _grid_values(grid: TomlTable, axis: str) -> tuple:
    """The values of one grid axis, each checked as the scenario field it sets (proto.toml_fields)."""
    values = grid.array(axis, non_empty=True)
    items = [(value, f"grid.{axis}[{i}]") for i, value in enumerate(values)]
    if axis in _CHOICE_AXES:
        out = tuple(string_value(value, name, CampaignError, choices=_CHOICE_AXES[axis]) for value, name in items)
    elif axis == "gamma_scale":
        out = tuple(number_value(value, name, CampaignError, positive=True, hi=1e4) for value, name in items)
    elif axis == "actuator_tau_s":
        out = tuple(number_value(value, name, CampaignError, positive=True, hi=100.0) for value, name in items)
    else:   # uncertainty_scale
        out = tuple(number_value(value, name, CampaignError, lo=0.0, hi=UNCERTAINTY_SCALE_MAX) for value, name in items)
    if len(set(out)) != len(out):
        raise CampaignError(f"grid.{axis} has repeated values: {compact(values)}")
    return out


def _monte_carlo(table: TomlTable, scenario: Scenario) -> MonteCarlo:
    where = table.where
    for key in ("runs", "seed"):
        if key not in table:
            raise CampaignError(f"{where}.{key} is required")
    runs = table.integer("runs", lo=1, hi=MAX_RUNS)
    seed = table.integer("seed", lo=0, hi=2**63 - 1)
    std = table.number("theta_p_relative_std", 0.0, lo=0.0, hi=10.0)
    noise = table.numbers("sensor_noise_std", 3, None, lo=0.0, hi=1.0)
    gust = duration = start = None
    if "gust_intensity_ft_s" in table:
        gust = table.numbers("gust_intensity_ft_s", 2, lo=-50.0, hi=50.0)
        if gust[0] > gust[1]:
            raise CampaignError(f"{where}.gust_intensity_ft_s must be [low, high] with low <= high, got {list(gust)}")
    elif "gust_duration_s" in table or "gust_start_s" in table:
        raise CampaignError(f"{where}.gust_duration_s and gust_start_s need {where}.gust_intensity_ft_s")
    duration = table.number("gust_duration_s", DEFAULT_GUST_DURATION_S, positive=True)
    if "gust_start_s" in table:
        start = table.numbers("gust_start_s", 2, lo=0.0)
        if start[0] > start[1]:
            raise CampaignError(f"{where}.gust_start_s must be [low, high] with low <= high, got {list(start)}")
    elif gust is not None:
        latest = max(0.0, scenario.duration_s - duration)
        start = (min(scenario.evaluation_start_s, latest), latest)
    return MonteCarlo(runs, seed, std, noise, gust, duration, start)


def load_campaign(path: str | Path) -> Campaign:
    """Read and validate a campaign file; :class:`CampaignError` names the first bad field."""
    path = Path(path)
    try:
        table = tomllib.loads(path.read_text())
    except OSError as error:
        raise CampaignError(f"cannot read the campaign file {path}: {error.strerror or error}") from None
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as error:
        raise CampaignError(f"{path} is not valid TOML: {error}") from None
    return parse_campaign(table, path)


def parse_campaign(table: dict, path: Path) -> Campaign:
    """The campaign of a decoded campaign file at ``path``, its fields read with proto.toml_fields (project
    issue 26, item 8); :class:`CampaignError` names the first bad field and its value."""
    document = TomlTable(table, "", CampaignError)
    document.check_sections(_KNOWN, "key")
    if "campaign" not in document:
        raise CampaignError("the [campaign] section is required")
    head = document.table("campaign")
    for key in ("name", "scenario"):
        if key not in head:
            raise CampaignError(f"campaign.{key} is required")
    name = head.string("name")
    if not _NAME.match(name):
        raise CampaignError(f"campaign.name must be 1-64 characters of letters, digits, '.', '_', '-', got {name!r}")
    scenario_path = (path.parent / head.string("scenario")).resolve()
    try:
        scenario = load_scenario(scenario_path)
    except ScenarioError as error:
        raise CampaignError(f"campaign.scenario = {head.raw('scenario')!r}: {error}") from None
    except OSError as error:
        raise CampaignError(f"campaign.scenario = {head.raw('scenario')!r}: cannot read {scenario_path}: "
                            f"{error.strerror or error}") from None
    if "duration_s" in head:
        duration = head.number("duration_s", positive=True, hi=86_400.0)
        scenario = replace(scenario, duration_s=duration,
                           evaluation_start_s=min(scenario.evaluation_start_s, duration))
    mode = head.string("mode", "inprocess", choices=MODES)
    engine = head.string("engine", DEFAULT_ENGINE, choices=ENGINES)
    description = head.string("description", "")
    grid_table = document.table("grid")
    grid = {axis: _grid_values(grid_table, axis) for axis in grid_table}
    monte_carlo = _monte_carlo(document.table("monte_carlo"), scenario) if "monte_carlo" in document else None
    campaign = Campaign(name, path.resolve(), scenario, scenario_path, mode, engine, grid, monte_carlo, description)
    if campaign.n_runs > MAX_RUNS:
        raise CampaignError(f"the campaign has {campaign.n_runs} runs, more than {MAX_RUNS}")
    return campaign


def draw(monte_carlo: MonteCarlo, index: int) -> Draw:
    """Draw ``index`` of the campaign's Monte Carlo (the same in every cell). The generator always
    draws the same sequence (Theta_p* factors, noise seed, gust amplitude, gust start), whether or
    not an option is set, so turning one option on does not change the others' draws."""
    rng = np.random.default_rng(np.random.SeedSequence([monte_carlo.seed, index]))
    normal = rng.standard_normal((2, 6))
    noise_seed = int(rng.integers(0, 2**31 - 1))
    amplitude_unit, start_unit = rng.random(2)
    factor = tuple(tuple(float(x) for x in row) for row in 1.0 + monte_carlo.theta_p_relative_std * normal)
    gust = None
    if monte_carlo.gust_intensity_ft_s is not None and monte_carlo.gust_start_s is not None:
        lo, hi = monte_carlo.gust_intensity_ft_s
        s0, s1 = monte_carlo.gust_start_s
        gust = GustSpec(float(s0 + (s1 - s0) * start_unit), monte_carlo.gust_duration_s,
                        float(lo + (hi - lo) * amplitude_unit))
    return Draw(index, factor, noise_seed, gust)


def resolve(campaign: Campaign, parameters: dict, the_draw: Draw | None) -> Scenario:
    """The scenario one run flies: the base with the cell's grid values and the draw written in."""
    sc = campaign.scenario
    changes: dict = {}
    if "controller" in parameters:
        changes["controller"] = parameters["controller"]
    if "actuator_tau_s" in parameters:
        changes["actuator_tau_s"] = (parameters["actuator_tau_s"], parameters["actuator_tau_s"])
    if "uncertainty_scale" in parameters:
        changes["uncertainty_scale"] = parameters["uncertainty_scale"]
    if "actuator_model" in parameters:
        changes["actuator_model"] = parameters["actuator_model"]
    adaptation = {axis: parameters[axis] for axis in ADAPTATION_AXES if axis in parameters}
    if adaptation:   # over the scenario's own [adaptation] table (issue 23)
        try:
            changes["adaptation"] = merge_overrides(sc.adaptation, adaptation, "grid")
        except AdaptationError as exc:
            raise CampaignError(str(exc)) from None
    if the_draw is not None:
        mc = campaign.monte_carlo
        assert mc is not None
        changes["uncertainty_theta_p_t"] = tuple(
            tuple(float(t * f) for t, f in zip(row, frow, strict=True))
            for row, frow in zip(sc.uncertainty_theta_p_t, the_draw.theta_p_factor, strict=True))
        changes["noise_seed"] = the_draw.noise_seed
        if mc.sensor_noise_std is not None:
            changes["noise_std"] = mc.sensor_noise_std
        if the_draw.gust is not None:
            changes["gust"] = the_draw.gust
    return replace(sc, **changes)


def scenario_content(scenario: Scenario) -> dict:
    """What a scenario flies, as JSON data: every field but where it was read from."""
    content = asdict(scenario)
    content.pop("source", None)
    return content


@cache
def code_version() -> str:
    """sha256 over the source of the code a run executes: the proto, simulator, fsw and sitl packages,
    without the campaign and regression drivers, the benchmarks and the CLI (which do not change what a run
    computes)."""
    root = Path(__file__).resolve().parents[2]
    digest = hashlib.sha256()
    for package in ("proto", "simulator", "fsw", "sitl"):
        for source in sorted((root / package).rglob("*.py")):
            rel = source.relative_to(root).as_posix()
            if rel.startswith(("sitl/campaign", "sitl/bench", "sitl/regress")) or rel.endswith("/cli.py"):
                continue
            digest.update(rel.encode())
            digest.update(hashlib.sha256(source.read_bytes()).digest())
    return digest.hexdigest()


def run_key(scenario: Scenario, mode: str, engine: str, gain_table_sha256: str, code: str) -> str:
    """The resume key of a run: sha256 of the canonical JSON of its full resolved configuration."""
    payload = {"scenario": scenario_content(scenario), "mode": mode, "engine": engine,
               "gain_table_sha256": gain_table_sha256, "code_version": code}
    text = json.dumps(payload, sort_keys=True, separators=(",", ":"), allow_nan=False)
    return hashlib.sha256(text.encode()).hexdigest()


def expand(campaign: Campaign, gain_table_sha256: str) -> list[RunSpec]:
    """Every run of the campaign, cell-major (all draws of cell 0, then cell 1, ...)."""
    code = code_version()
    draws = ([draw(campaign.monte_carlo, i) for i in range(campaign.monte_carlo.runs)]
             if campaign.monte_carlo is not None else [None])
    runs: list[RunSpec] = []
    seen: dict[str, int] = {}
    for cell_index, parameters in enumerate(campaign.cells):
        for the_draw in draws:
            scenario = resolve(campaign, parameters, the_draw)
            key = run_key(scenario, campaign.mode, campaign.engine, gain_table_sha256, code)
            if key in seen:
                raise CampaignError(f"runs {seen[key]} and {len(runs)} of the campaign fly the same configuration "
                                    f"(cell {parameters}): a grid value or a draw repeats")
            seen[key] = len(runs)
            runs.append(RunSpec(len(runs), cell_index, the_draw, parameters, scenario, campaign.mode,
                                campaign.engine, key))
    return runs
