"""Regression suite files and their runs (project issue 27, item 1; docs/regression.md, "Writing a suite").

A suite (TOML) names what to fly and what must hold::

    [suite]
    name = "shipped"
    mode = "sitl"                  # the real processes in lockstep (default), or "inprocess"
    engine = "compiled"            # in-process only: proto.engines
    duration_s = 120.0             # optional: every run ends here (the commands after it are dropped)

    [[runs]]                       # one or more groups
    scenarios = ["../seed-fig1.toml", "../fault-*.toml"]   # files or globs, relative to the suite file
    controllers = ["baseline", "rd2"]                     # default: each scenario's own
    actuator_tau_s = [1.5, 4.0]                           # default: each scenario's own
    duration_s = 100.0                                    # optional, this group only

    [tolerance]                    # against the baseline, for every metric without its own (the defaults)
    relative = 1e-9
    absolute = 1e-12

    [[checks]]                     # a metric: an absolute bound and/or a tolerance against the baseline
    metric = "az_rms_error"        # METRICS, "diverged", "diverged_at_s", "final_lambda_norm", "sim_time_s"
    max = 0.3                      # and/or min = ...; equals = false for "diverged"
    relative = 0.05                # against the baseline (default: [tolerance]); baseline = false: no comparison
    absolute = 0.01
    runs = ["seed-fig1/rd2/*"]     # globs on run ids (default: every run)

    [[trajectories]]               # a signal against the baseline's trajectory, resampled on simulation time
    signal = "az"                  # TRAJECTORY_SIGNALS
    max_deviation = 0.05           # in the signal's unit (TRAJECTORY_UNITS)
    window_s = [50.0, 450.0]       # default: the whole run
    runs = ["*"]

A run's id is ``<scenario file stem>/<controller>/tau<tau>``; a run flies the scenario with that controller
and true actuator time constant (both actuators). Every metric of every run is compared with the baseline
at ``[tolerance]`` unless a check of its own says otherwise, and every signal's trajectory at the platform
tolerance (``sitl.regress.compare.PLATFORM_RELATIVE``) unless a ``[[trajectories]]`` entry says otherwise:
a suite with no checks at all still says whether anything moved. Errors name the field and the value
(:class:`SuiteError`, exit 2).
"""

from __future__ import annotations

import fnmatch
import glob
import hashlib
import json
import tomllib
from dataclasses import dataclass, replace
from pathlib import Path

from proto.engines import DEFAULT_ENGINE, ENGINES
from proto.scenario import CONTROLLERS, Scenario, ScenarioError, load_scenario
from proto.toml_fields import TomlTable, boolean_value, number_value, string_value
from sitl.analysis.metrics import METRICS
from sitl.campaign.spec import code_version, run_key, scenario_content

MODES = ("sitl", "inprocess")
DEFAULT_MODE = "sitl"
#: The metrics a check can name: the tracking metrics, then the run's outcome.
CHECK_METRICS: tuple[str, ...] = (*METRICS, "diverged", "diverged_at_s", "final_lambda_norm", "sim_time_s")
BOOLEAN_METRICS = ("diverged",)
#: The signals of a run's trajectory (sitl.regress.runner), their units.
TRAJECTORY_UNITS: dict[str, str] = {"az": "ft/s^2", "az_cmd": "ft/s^2", "eta": "rad", "eta_cmd": "rad",
                                    "u_ao": "rad", "u_ec": "rad"}
TRAJECTORY_SIGNALS: tuple[str, ...] = tuple(TRAJECTORY_UNITS)
DEFAULT_RELATIVE = 1e-9       # the platform tolerance of compare.PLATFORM_RELATIVE, for metrics
DEFAULT_ABSOLUTE = 1e-12
_KNOWN = {
    "suite": ("name", "description", "mode", "engine", "duration_s"),
    "runs": ("scenarios", "controllers", "actuator_tau_s", "duration_s"),
    "tolerance": ("relative", "absolute"),
    "checks": ("metric", "max", "min", "equals", "relative", "absolute", "baseline", "runs"),
    "trajectories": ("signal", "max_deviation", "window_s", "runs"),
}


class SuiteError(ValueError):
    """The suite file is invalid; the message names the field and the value."""


@dataclass(frozen=True)
class MetricCheck:
    metric: str
    maximum: float | None = None
    minimum: float | None = None
    equals: bool | None = None
    relative: float | None = None        # None: the suite's [tolerance]
    absolute: float | None = None
    baseline: bool = True                # compare with the baseline
    runs: tuple[str, ...] = ("*",)
    source: str = ""                     # checks[i], for messages

    def applies_to(self, run_id: str) -> bool:
        return any(fnmatch.fnmatchcase(run_id, pattern) for pattern in self.runs)

    def describe(self) -> str:
        parts = []
        if self.maximum is not None:
            parts.append(f"<= {self.maximum:g}")
        if self.minimum is not None:
            parts.append(f">= {self.minimum:g}")
        if self.equals is not None:
            parts.append(f"== {str(self.equals).lower()}")
        return f"{self.metric} {' and '.join(parts)}".strip()


@dataclass(frozen=True)
class TrajectoryCheck:
    signal: str
    max_deviation: float | None          # None: the platform tolerance (relative to the baseline's peak)
    window_s: tuple[float, float] | None = None
    runs: tuple[str, ...] = ("*",)
    source: str = ""

    def applies_to(self, run_id: str) -> bool:
        return any(fnmatch.fnmatchcase(run_id, pattern) for pattern in self.runs)


@dataclass(frozen=True)
class SuiteRun:
    """One run of a suite: a resolved scenario, its id and its resume key."""

    run_id: str
    scenario_file: str                   # relative to the suite file, as found
    scenario: Scenario
    mode: str
    engine: str
    key: str
    scenario_sha256: str                 # of the resolved scenario's content

    @property
    def directory_name(self) -> str:
        return self.run_id.replace("/", "__")


@dataclass(frozen=True)
class Suite:
    name: str
    path: Path
    description: str
    mode: str
    engine: str
    runs: tuple[SuiteRun, ...]
    relative: float
    absolute: float
    checks: tuple[MetricCheck, ...]
    trajectories: tuple[TrajectoryCheck, ...]
    sha256: str                          # of the suite file's bytes

    def run(self, run_id: str) -> SuiteRun:
        for run in self.runs:
            if run.run_id == run_id:
                return run
        raise KeyError(run_id)


def _patterns(table: TomlTable, key: str) -> tuple[str, ...]:
    values = table.array(key, ["*"], non_empty=True)
    return tuple(string_value(v, f"{table.name(key)}[{i}]", SuiteError, non_empty=True) for i, v in enumerate(values))


def _shortened(scenario: Scenario, duration_s: float, where: str) -> Scenario:
    """The scenario ending at ``duration_s``: the commands and faults after it dropped, its gust kept only
    if it starts before."""
    if duration_s > scenario.duration_s + 1e-9:
        raise SuiteError(f"{where}: {duration_s:g} s is longer than the scenario {scenario.name!r} "
                         f"({scenario.duration_s:g} s)")
    if duration_s <= scenario.evaluation_start_s:
        raise SuiteError(f"{where}: {duration_s:g} s ends before the scenario's evaluation starts "
                         f"({scenario.evaluation_start_s:g} s)")
    commands = tuple(c for c in scenario.commands if c.time_s < duration_s)
    faults = tuple(f for f in scenario.faults if f.time_s < duration_s)
    gust = scenario.gust if scenario.gust is None or scenario.gust.start_s < duration_s else None
    return replace(scenario, duration_s=duration_s, commands=commands, faults=faults, gust=gust)


def load_suite(path: str | Path) -> Suite:
    """Read and check a suite file and expand its runs; :class:`SuiteError` names what is wrong."""
    path = Path(path)
    try:
        data = path.read_bytes()
    except OSError as error:
        raise SuiteError(f"{path}: cannot read the suite: {error.strerror or error}") from None
    try:
        document = tomllib.loads(data.decode("utf-8"))
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as error:
        raise SuiteError(f"{path}: not a TOML file: {error}") from None
    try:
        return _parse(document, path, hashlib.sha256(data).hexdigest())
    except SuiteError as error:
        raise SuiteError(f"{path}: {error}") from None


def _parse(document: dict, path: Path, sha256: str) -> Suite:
    top = TomlTable(document, "", SuiteError)
    top.check_sections(_KNOWN, arrays=("runs", "checks", "trajectories"))
    head = top.table("suite", required=True)
    name = head.string("name", non_empty=True)
    mode = head.string("mode", DEFAULT_MODE, choices=MODES)
    engine = head.string("engine", DEFAULT_ENGINE, choices=ENGINES)
    if mode == "sitl" and "engine" in head:
        raise SuiteError("suite.engine: the SITL processes fly the compiled engines; engine is for mode = "
                         "\"inprocess\"")
    suite_duration = head.number("duration_s", None, positive=True)
    tolerance = top.table("tolerance")
    tolerance.check_known(_KNOWN["tolerance"])
    relative = tolerance.number("relative", DEFAULT_RELATIVE, lo=0.0)
    absolute = tolerance.number("absolute", DEFAULT_ABSOLUTE, lo=0.0)
    runs: list[SuiteRun] = []
    code = code_version()
    groups = list(top.tables("runs"))
    if not groups:
        raise SuiteError("[[runs]] is required: at least one group of scenarios to fly")
    for group in groups:
        group.check_known(_KNOWN["runs"])
        files: list[tuple[str, Path]] = []
        for i, entry in enumerate(group.array("scenarios", non_empty=True)):
            where = f"{group.name('scenarios')}[{i}]"
            pattern = string_value(entry, where, SuiteError, non_empty=True)
            matches = sorted(glob.glob(str(path.parent / pattern)))
            if not matches:
                raise SuiteError(f"{where}: {pattern!r} matches no file (relative to {path.parent})")
            files += [(str(Path(m).relative_to(path.parent)) if Path(m).is_relative_to(path.parent) else m, Path(m))
                      for m in matches]
        controllers = group.array("controllers", None, non_empty=True)
        if controllers is not None:
            controllers = [string_value(c, f"{group.name('controllers')}[{i}]", SuiteError, choices=CONTROLLERS)
                           for i, c in enumerate(controllers)]
        taus = group.array("actuator_tau_s", None, non_empty=True)
        if taus is not None:
            taus = [number_value(t, f"{group.name('actuator_tau_s')}[{i}]", SuiteError, positive=True)
                    for i, t in enumerate(taus)]
        duration = group.number("duration_s", suite_duration, positive=True)
        for shown, file in files:
            try:
                base = load_scenario(file)
            except (ScenarioError, OSError) as error:
                raise SuiteError(f"{group.name('scenarios')}: {shown}: {error}") from None
            if duration is not None:
                base = _shortened(base, duration, f"{group.name('duration_s')} ({shown})")
            for controller in controllers or [base.controller]:
                for tau in taus or [base.actuator_tau_s[0]]:
                    scenario = replace(base, controller=controller, actuator_tau_s=(tau, tau))
                    run_id = f"{file.stem}/{controller}/tau{tau:g}"
                    content = json.dumps(scenario_content(scenario), sort_keys=True, separators=(",", ":"),
                                         allow_nan=False)
                    runs.append(SuiteRun(run_id, shown, scenario, mode, engine,
                                         run_key(scenario, mode, engine, "", code),
                                         hashlib.sha256(content.encode()).hexdigest()))
    seen: dict[str, str] = {}
    for run in runs:
        if run.run_id in seen:
            raise SuiteError(f"run {run.run_id} is listed twice ({seen[run.run_id]} and {run.scenario_file}): "
                             "a scenario, controller and tau may appear once")
        seen[run.run_id] = run.scenario_file
    checks = tuple(_metric_check(table) for table in top.tables("checks"))
    trajectories = tuple(_trajectory_check(table) for table in top.tables("trajectories"))
    ids = [run.run_id for run in runs]
    for check in (*checks, *trajectories):
        for pattern in check.runs:
            if not any(fnmatch.fnmatchcase(run_id, pattern) for run_id in ids):
                raise SuiteError(f"{check.source}.runs: {pattern!r} matches no run (runs: {', '.join(ids)})")
    return Suite(name, path, head.string("description", ""), mode, engine, tuple(runs), relative, absolute,
                 checks, trajectories, sha256)


def _metric_check(table: TomlTable) -> MetricCheck:
    table.check_known(_KNOWN["checks"])
    metric = table.string("metric", choices=CHECK_METRICS)
    boolean = metric in BOOLEAN_METRICS
    equals = table.raw("equals", None)
    if equals is not None:
        if not boolean:
            raise SuiteError(f"{table.name('equals')}: only for {', '.join(BOOLEAN_METRICS)}; use max/min for "
                             f"{metric}")
        equals = boolean_value(equals, table.name("equals"), SuiteError)
    for bound in ("max", "min", "relative", "absolute"):
        if boolean and bound in table:
            raise SuiteError(f"{table.name(bound)}: {metric} is true or false; use equals (and baseline)")
    maximum = table.number("max", None)
    minimum = table.number("min", None)
    if maximum is not None and minimum is not None and minimum > maximum:
        raise SuiteError(f"{table.name('min')}: {minimum:g} is above max {maximum:g}")
    check = MetricCheck(metric, maximum, minimum, equals, table.number("relative", None, lo=0.0),
                        table.number("absolute", None, lo=0.0), table.boolean("baseline", True),
                        _patterns(table, "runs"), table.where)
    if check.maximum is None and check.minimum is None and check.equals is None and not check.baseline:
        raise SuiteError(f"{table.where}: checks nothing (no max, min or equals, and baseline = false)")
    return check


def _trajectory_check(table: TomlTable) -> TrajectoryCheck:
    table.check_known(_KNOWN["trajectories"])
    signal = table.string("signal", choices=TRAJECTORY_SIGNALS)
    window = table.numbers("window_s", 2, None, lo=0.0)
    if window is not None and not window[0] < window[1]:
        raise SuiteError(f"{table.name('window_s')}: start {window[0]:g} s is not before end {window[1]:g} s")
    return TrajectoryCheck(signal, table.number("max_deviation", None, lo=0.0), window, _patterns(table, "runs"),
                           table.where)
