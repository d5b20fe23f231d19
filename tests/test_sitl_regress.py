"""`vfa-sitl regress` (project issue 27, item 1): the suite format's errors, the comparison arithmetic, the
baseline files, JUnit validity against the JUnit XML schema, and the whole command end to end (bless, hold,
a deliberate change caught and named, revert, re-bless with a reason, resume)."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import xmlschema

from sitl.regress import compare
from sitl.regress.baseline import Baseline, decimate, read_trajectory, write_baseline
from sitl.regress.compare import (
    CHANGED,
    IDENTICAL,
    PLATFORM,
    difference_kind,
    metric_verdicts,
    trajectory_deviation,
    trajectory_verdicts,
    within,
)
from sitl.regress.report import write_junit
from sitl.regress.suite import TRAJECTORY_SIGNALS, SuiteError, load_suite
from tests.conftest import REPO

JUNIT_XSD = REPO / "tests" / "data" / "junit-10.xsd"
SEED = REPO / "scenarios" / "seed-fig1.toml"


def _scenario(tmp_path: Path, name: str = "short") -> Path:
    """The seed study with its evaluation from 20 s, so that a 40-60 s run has a window."""
    text = SEED.read_text().replace('name = "seed-fig1"', f'name = "{name}"').replace(
        "evaluation_start_s = 150.0", "evaluation_start_s = 20.0")
    path = tmp_path / f"{name}.toml"
    path.write_text(text)
    return path


def _suite(tmp_path: Path, body: str = "", head: str = 'mode = "inprocess"\nduration_s = 60.0',
           runs: str = 'scenarios = ["short.toml"]\ncontrollers = ["rd2", "baseline"]') -> Path:
    _scenario(tmp_path)
    path = tmp_path / "suite.toml"
    path.write_text(f'[suite]\nname = "t"\n{head}\n\n[[runs]]\n{runs}\n\n{body}\n')
    return path


# -- the suite format ---------------------------------------------------------------------------------

def test_a_suite_expands_to_one_run_per_scenario_controller_and_tau(tmp_path):
    path = _suite(tmp_path, runs='scenarios = ["short.toml"]\ncontrollers = ["rd2", "baseline"]\n'
                                 'actuator_tau_s = [1.5, 4.0]')
    suite = load_suite(path)
    assert [r.run_id for r in suite.runs] == ["short/rd2/tau1.5", "short/rd2/tau4", "short/baseline/tau1.5",
                                              "short/baseline/tau4"]
    run = suite.run("short/baseline/tau1.5")
    assert run.scenario.controller == "baseline" and run.scenario.actuator_tau_s == (1.5, 1.5)
    assert run.scenario.duration_s == 60.0 and all(c.time_s < 60.0 for c in run.scenario.commands)
    assert len({r.key for r in suite.runs}) == 4 and len({r.scenario_sha256 for r in suite.runs}) == 4


@pytest.mark.parametrize(("body", "head", "runs", "message"), [
    ("[extra]\na = 1", None, None, r"unknown section \[extra\]"),
    ("", 'mode = "hil"', None, r"suite\.mode"),
    ("", 'mode = "sitl"\nengine = "python"', None, r"suite\.engine: the SITL processes fly the compiled"),
    ("", None, 'scenarios = ["nothing-*.toml"]', r"runs\[0\]\.scenarios\[0\]: 'nothing-\*\.toml' matches no file"),
    ("", None, 'scenarios = ["short.toml"]\ncontrollers = ["rd3"]', r"runs\[0\]\.controllers\[0\]"),
    ("", None, 'scenarios = ["short.toml"]\nactuator_tau_s = [-1.0]', r"runs\[0\]\.actuator_tau_s\[0\]"),
    ("", None, 'scenarios = ["short.toml", "short.toml"]', r"run short/rd2/tau4 is listed twice"),
    ("", 'mode = "inprocess"\nduration_s = 900.0', None, r"900 s is longer than the scenario"),
    ("", 'mode = "inprocess"\nduration_s = 10.0', None, r"ends before the scenario's evaluation starts"),
    ('[[checks]]\nmetric = "az_rms"', None, None, r"checks\[0\]\.metric"),
    ('[[checks]]\nmetric = "az_rms_error"\nequals = true', None, None, r"checks\[0\]\.equals: only for diverged"),
    ('[[checks]]\nmetric = "diverged"\nmax = 1', None, None, r"checks\[0\]\.max: diverged is true or false"),
    ('[[checks]]\nmetric = "az_rms_error"\nmax = 0.1\nmin = 0.2', None, None, r"checks\[0\]\.min: 0\.2 is above"),
    ('[[checks]]\nmetric = "az_rms_error"\nbaseline = false', None, None, r"checks\[0\]: checks nothing"),
    ('[[checks]]\nmetric = "az_rms_error"\nmax = 1\nruns = ["other/*"]', None, None,
     r"checks\[0\]\.runs: 'other/\*' matches no run"),
    ('[[checks]]\nmetric = "az_rms_error"\nmax = 1\nrelative = -1', None, None, r"checks\[0\]\.relative"),
    ('[[trajectories]]\nsignal = "alpha"', None, None, r"trajectories\[0\]\.signal"),
    ('[[trajectories]]\nsignal = "az"\nwindow_s = [5.0, 1.0]', None, None,
     r"trajectories\[0\]\.window_s: start 5 s is not before end 1 s"),
    ("[tolerance]\nrelative = 1e-9\nratio = 2", None, None, r"unknown field tolerance\.ratio"),
])
def test_a_bad_suite_is_refused_naming_the_field(tmp_path, body, head, runs, message):
    kwargs = {"body": body}
    if head is not None:
        kwargs["head"] = head
    if runs is not None:
        kwargs["runs"] = runs
    with pytest.raises(SuiteError, match=message):
        load_suite(_suite(tmp_path, **kwargs))


def test_a_suite_without_runs_or_not_toml_is_refused(tmp_path):
    path = tmp_path / "suite.toml"
    path.write_text('[suite]\nname = "t"\n')
    with pytest.raises(SuiteError, match=r"\[\[runs\]\] is required"):
        load_suite(path)
    path.write_text("[suite\n")
    with pytest.raises(SuiteError, match="not a TOML file"):
        load_suite(path)
    with pytest.raises(SuiteError, match="cannot read the suite"):
        load_suite(tmp_path / "absent.toml")


# -- the arithmetic ---------------------------------------------------------------------------------------

def test_within_and_the_kind_of_a_difference():
    assert within(1.0, 1.0 + 1e-10, 1e-9, 0.0) and not within(1.0, 1.0 + 1e-8, 1e-9, 0.0)
    assert within(0.0, 5e-13, 0.0, 1e-12) and not within(0.0, 2e-12, 0.0, 1e-12)
    assert within(math.nan, math.nan, 0.0, 0.0) and not within(math.nan, 1.0, 1.0, 1.0)
    assert not within(1.0, math.nan, 1.0, 1.0) and not within(math.inf, 1.0, 1.0, 1.0)
    assert difference_kind(0.2106, 0.2106) == IDENTICAL and difference_kind(math.nan, math.nan) == IDENTICAL
    assert difference_kind(0.2106, 0.2106 * (1 + 4e-14)) == PLATFORM   # the measured cross-platform size
    assert difference_kind(0.2106, 0.2106 * (1 + 1e-7)) == CHANGED
    assert difference_kind(0.2106, math.nan) == CHANGED


def test_a_trajectory_is_resampled_on_the_baseline_times_over_the_window():
    base_t = np.arange(0.0, 10.01, 0.1)
    base = np.sin(base_t)
    now_t = np.arange(0.0, 10.001, 0.05)        # another rate: resampled by linear interpolation
    now = np.sin(now_t) + np.where(now_t > 6.0, 0.01, 0.0)
    deviation, at, peak = trajectory_deviation(base_t, base, now_t, now, (0.0, 5.0))
    assert deviation < 2e-3 and peak == pytest.approx(np.max(np.abs(base[base_t <= 5.0])))
    deviation, at, _ = trajectory_deviation(base_t, base, now_t, now, (0.0, 10.0))
    assert deviation == pytest.approx(0.01, abs=2e-3) and at > 6.0
    assert math.isnan(trajectory_deviation(base_t, base, now_t, now, (20.0, 30.0))[0])


def _trajectory(t: np.ndarray, offset: float = 0.0) -> dict[str, np.ndarray]:
    return {"time_s": t, **{s: np.sin(t + i) + offset for i, s in enumerate(TRAJECTORY_SIGNALS)}}


def test_checks_against_the_baseline_use_the_suite_tolerance_unless_a_check_says_otherwise(tmp_path):
    suite = load_suite(_suite(tmp_path, body='[[checks]]\nmetric = "az_rms_error"\nmax = 0.3\nrelative = 0.1\n'
                                              '[[checks]]\nmetric = "diverged"\nequals = false\n'
                                              'runs = ["short/rd2/*"]'))
    base = {"az_rms_error": 0.2, "eta_max_error_deg": 0.5, "diverged": False, "sim_time_s": 60.0}
    now = {**base, "az_rms_error": 0.21, "eta_max_error_deg": 0.5 + 1e-6}
    verdicts = {v.check: v for v in metric_verdicts(suite, "short/rd2/tau4", now, base)}
    assert verdicts["az_rms_error <= 0.3"].passed
    assert verdicts["az_rms_error vs baseline"].passed and verdicts["az_rms_error vs baseline"].kind == CHANGED
    assert not verdicts["eta_max_error_deg vs baseline"].passed          # the suite's 1e-9
    assert verdicts["diverged == false"].passed and verdicts["diverged vs baseline"].kind == IDENTICAL
    assert "diverged == false" not in {v.check for v in metric_verdicts(suite, "short/baseline/tau4", now, base)}
    worse = {**now, "az_rms_error": 0.35, "diverged": True}
    failed = {v.check for v in metric_verdicts(suite, "short/rd2/tau4", worse, base) if not v.passed}
    assert {"az_rms_error <= 0.3", "diverged == false", "diverged vs baseline", "az_rms_error vs baseline"} <= failed


def test_a_trajectory_within_the_platform_tolerance_passes_and_a_larger_one_fails(tmp_path):
    suite = load_suite(_suite(tmp_path, body='[[trajectories]]\nsignal = "az"\nmax_deviation = 0.05\n'
                                              'window_s = [2.0, 8.0]'))
    t = np.arange(0.0, 10.01, 0.1)
    base = _trajectory(t)
    same = trajectory_verdicts(suite, "short/rd2/tau4", base, None, base, None)
    assert all(v.passed and v.kind == IDENTICAL for v in same) and len(same) == len(TRAJECTORY_SIGNALS)
    last_bits = {k: (v if k == "time_s" else v * (1 + 1e-13)) for k, v in base.items()}
    assert all(v.passed and v.kind in (IDENTICAL, PLATFORM)
               for v in trajectory_verdicts(suite, "short/rd2/tau4", last_bits, None, base, None))
    moved = _trajectory(t, offset=0.01)
    verdicts = {v.check: v for v in trajectory_verdicts(suite, "short/rd2/tau4", moved, None, base, None)}
    assert verdicts["trajectory az 2-8 s"].passed                    # its own bound, 0.05 ft/s^2
    assert not verdicts["trajectory eta"].passed and verdicts["trajectory eta"].kind == CHANGED
    assert "rad" in verdicts["trajectory eta"].detail


def test_two_diverged_runs_are_compared_up_to_a_margin_before_the_earlier_divergence(tmp_path):
    suite = load_suite(_suite(tmp_path))
    t = np.arange(0.0, 60.01, 0.1)
    base = _trajectory(t)
    now = {k: (v if k == "time_s" else v + np.where(t > 45.0, 1.0, 0.0)) for k, v in base.items()}
    assert all(v.passed for v in trajectory_verdicts(suite, "short/rd2/tau4", now, 55.0, base, 58.0))
    assert not all(v.passed for v in trajectory_verdicts(suite, "short/rd2/tau4", now, None, base, None))
    assert compare.DIVERGENCE_MARGIN_S == 10.0


# -- baselines and JUnit -----------------------------------------------------------------------------------

def test_a_baseline_round_trips_and_keeps_its_history(tmp_path):
    suite = load_suite(_suite(tmp_path))
    t = np.arange(6001) * 0.01           # 0 .. 60 s at 100 Hz, as a run's trace
    results = {run.run_id: {"metrics": {"az_rms_error": 0.2, "diverged": False}, "trajectory": decimate(_trajectory(t))}
               for run in suite.runs}
    directory = tmp_path / "baseline"
    first = write_baseline(directory, suite, results, "a" * 64, "c" * 64, "first", None)
    assert first["reason"] == "first" and len(first["history"]) == 1 and first["platform"]["numerics_digest"]
    baseline = Baseline(directory)
    trajectory = baseline.trajectory("short/rd2/tau4")
    assert np.allclose(trajectory["time_s"], np.arange(601) * 0.1, rtol=0.0, atol=1e-9)   # the nearest samples
    assert baseline.metrics("short/rd2/tau4") == {"az_rms_error": 0.2, "diverged": False}
    second = write_baseline(directory, suite, results, "b" * 64, "c" * 64, "retuned", baseline)
    assert [h["reason"] for h in second["history"]] == ["first", "retuned"]
    assert Baseline(directory).manifest["gain_table_sha256"] == "b" * 64
    assert not any(p.name.startswith(".baseline") for p in tmp_path.iterdir())   # no staging left behind
    assert read_trajectory(directory / "flights" / "short__rd2__tau4" / "trajectory.parquet")["az"].size == 601


def test_the_junit_xml_is_valid_against_the_junit_schema_with_failures_and_errors(tmp_path):
    suite = load_suite(_suite(tmp_path, body='[[checks]]\nmetric = "az_rms_error"\nmax = 0.1'))
    base = {"az_rms_error": 0.2, "diverged": False}
    verdicts = metric_verdicts(suite, "short/rd2/tau4", {**base, "az_rms_error": 0.25}, base)
    path = tmp_path / "junit.xml"
    write_junit(path, suite, verdicts, {"short/baseline/tau4": "LaunchError: the flight software exited 2"},
                {"short/rd2/tau4": 3.0})
    xmlschema.XMLSchema(JUNIT_XSD).validate(path)
    text = path.read_text()
    assert 'classname="short/rd2/tau4" name="az_rms_error &lt;= 0.1"' in text and "<failure" in text
    assert "<error" in text and 'errors="1"' in text


def test_the_schema_refuses_what_it_should():
    """The schema bites: a testcase without its required name is refused."""
    with pytest.raises(xmlschema.XMLSchemaValidationError):
        xmlschema.XMLSchema(JUNIT_XSD).validate(
            '<testsuites><testsuite name="s" tests="1" failures="0" errors="0"><testcase classname="c"/>'
            "</testsuite></testsuites>")


# -- the command, end to end ------------------------------------------------------------------------------

def _regress(*args: str) -> tuple[int, dict | None, str]:
    proc = subprocess.run([sys.executable, "-m", "sitl.cli", "regress", *args], cwd=REPO, capture_output=True,
                          text=True, timeout=600)
    try:
        summary = json.loads(proc.stdout) if proc.stdout.strip() else None
    except json.JSONDecodeError:
        summary = None
    return proc.returncode, summary, proc.stderr


@pytest.mark.sitl   # Dask workers, the CLI
def test_bad_input_exits_2_naming_it(tmp_path, small_gain_table_path):
    suite = _suite(tmp_path)
    code, _, err = _regress(str(suite), "--baseline", str(tmp_path / "none"), "--gains", str(small_gain_table_path))
    assert code == 2 and "no baseline in" in err and "--update --reason" in err
    code, _, err = _regress(str(suite), "--update", "--gains", str(small_gain_table_path))
    assert code == 2 and "--update needs --reason" in err
    (tmp_path / "bad.toml").write_text('[suite]\nname = "t"\nmode = "hil"\n')
    code, _, err = _regress(str(tmp_path / "bad.toml"))
    assert code == 2 and "suite.mode" in err


@pytest.mark.sitl
@pytest.mark.slow
def test_bless_hold_catch_a_deliberate_change_revert_and_rebless(tmp_path, small_gain_table_path):
    from fsw.gain_table import content_hash

    suite = _suite(tmp_path)
    baseline = tmp_path / "baseline"
    common = ("--baseline", str(baseline), "--workers", "1", "--json")
    gains = str(small_gain_table_path)
    code, blessed, err = _regress(str(suite), *common, "--gains", gains, "--out", str(tmp_path / "o1"), "--update",
                                  "--reason", "first blessing")
    assert code == 0, err
    assert blessed["blessed"]["runs"] == 2 and Baseline(baseline).manifest["reason"] == "first blessing"
    # unchanged: every comparison bit for bit
    code, held, err = _regress(str(suite), *common, "--gains", gains, "--out", str(tmp_path / "o2"),
                               "--junit", str(tmp_path / "o2" / "junit.xml"))
    assert code == 0, err
    assert held["checks_failed"] == 0 and held["comparisons"]["changed"] == 0 and held["comparisons"]["identical"] > 0
    assert held["configuration_changes"] == []
    xmlschema.XMLSchema(JUNIT_XSD).validate(tmp_path / "o2" / "junit.xml")
    # a deliberate change: the rd2 law's Gamma_m doubled in the gain table
    document = json.loads(Path(gains).read_text())
    document["params"]["adaptation"]["gamma_m"] *= 2.0
    document["provenance"]["content_sha256"] = content_hash(document)
    changed = tmp_path / "gamma-m-x2.json"
    changed.write_text(json.dumps(document))
    code, caught, err = _regress(str(suite), *common, "--gains", str(changed), "--out", str(tmp_path / "o3"),
                                 "--junit", str(tmp_path / "o3" / "junit.xml"))
    assert code == 1, err
    failed_runs = {f["run"] for f in caught["failed"]}
    assert failed_runs == {"short/rd2/tau4"}                  # the baseline does not adapt: it did not move
    assert {"az_rms_error vs baseline", "trajectory az"} <= {f["check"] for f in caught["failed"]}
    assert [c["what"] for c in caught["configuration_changes"]] == ["gain table (sha256)"]
    assert Path(caught["plots"]["short/rd2/tau4"]).is_file()
    report = (tmp_path / "o3" / "report.md").read_text()
    assert "gain table (sha256)" in report and "**FAIL**" in report and "short__rd2__tau4.png" in report
    xmlschema.XMLSchema(JUNIT_XSD).validate(tmp_path / "o3" / "junit.xml")
    assert "<failure" in (tmp_path / "o3" / "junit.xml").read_text()
    # reverted (the original table), resumed from o2: nothing flies again, exit 0
    code, reverted, err = _regress(str(suite), *common, "--gains", gains, "--out", str(tmp_path / "o2"))
    assert code == 0 and reverted["runs_resumed"] == 2, err
    # a resumption of a partial run: one run's files gone, only that one flies
    (tmp_path / "o2" / "runs" / "short__baseline__tau4" / "trajectory.parquet").unlink()
    code, partial, err = _regress(str(suite), *common, "--gains", gains, "--out", str(tmp_path / "o2"))
    assert code == 0 and partial["runs_resumed"] == 1, err
    # re-blessed with the change, with its reason; then the change holds
    code, _, err = _regress(str(suite), *common, "--gains", str(changed), "--out", str(tmp_path / "o3"), "--update",
                            "--reason", "Gamma_m x2 (faster Psi_m adaptation)")
    assert code == 0, err
    manifest = Baseline(baseline).manifest
    assert manifest["reason"] == "Gamma_m x2 (faster Psi_m adaptation)"
    assert [h["reason"] for h in manifest["history"]] == ["first blessing", "Gamma_m x2 (faster Psi_m adaptation)"]
    code, _, err = _regress(str(suite), *common, "--gains", str(changed), "--out", str(tmp_path / "o3"))
    assert code == 0, err
