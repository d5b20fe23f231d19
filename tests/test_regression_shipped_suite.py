"""The shipped regression suite against its committed baseline (project issue 27, item 3): the project's own
CI runs `vfa-sitl regress` on scenarios/regression/suite.toml in the slow lane, through the real processes.
Also: the example CI files of docs/regression.md parse, and their regress command is one this CLI takes."""

from __future__ import annotations

import json
import shlex
import subprocess
import sys

import pytest
import xmlschema
import yaml

from sitl.regress.baseline import Baseline
from sitl.regress.suite import load_suite
from tests.conftest import REPO

SUITE = REPO / "scenarios" / "regression" / "suite.toml"
BASELINE = REPO / "scenarios" / "regression" / "baseline"
EXAMPLES = REPO / "docs" / "ci-examples"


def test_the_committed_baseline_has_every_run_of_the_shipped_suite_and_says_why():
    suite = load_suite(SUITE)
    baseline = Baseline(BASELINE)
    assert baseline.exists
    assert {run.run_id for run in suite.runs} == set(baseline.manifest["runs"])
    assert baseline.manifest["reason"] and baseline.manifest["history"]
    for run in suite.runs:
        assert baseline.manifest["runs"][run.run_id]["scenario_sha256"] == run.scenario_sha256, run.run_id
        metrics = baseline.metrics(run.run_id)
        end = baseline.trajectory(run.run_id)["time_s"][-1]
        assert end == pytest.approx(metrics["sim_time_s"], abs=0.1), run.run_id   # a diverged run ends early
        assert metrics["diverged"] or end == pytest.approx(200.0), run.run_id


def test_the_ci_examples_parse_and_run_a_command_this_cli_takes():
    from sitl.cli import build_parser

    def strings(node):   # every string of a YAML document
        if isinstance(node, str):
            yield node
        elif isinstance(node, dict):
            for value in node.values():
                yield from strings(value)
        elif isinstance(node, list):
            for value in node:
                yield from strings(value)

    commands = [text for name in ("github-actions.yml", "gitlab-ci.yml")
                for text in strings(yaml.safe_load((EXAMPLES / name).read_text())) if "vfa-sitl regress" in text]
    assert len(commands) == 2
    for command in commands:
        argv = shlex.split(command)
        argv = argv[argv.index("regress"):]
        args = build_parser().parse_args(argv)
        assert args.suite == "scenarios/regression/suite.toml" and args.junit == "runs/regress/junit.xml"


@pytest.mark.sitl
@pytest.mark.slow
@pytest.mark.regression   # a lane of its own (tests/lanes.py), after the rest
def test_the_shipped_suite_holds_against_its_baseline(tmp_path):
    junit = tmp_path / "junit.xml"
    proc = subprocess.run([sys.executable, "-m", "sitl.cli", "regress", str(SUITE), "--out", str(tmp_path / "out"),
                           "--workers", "2", "--junit", str(junit), "--json"], cwd=REPO, capture_output=True,
                          text=True, timeout=1200)
    assert proc.returncode == 0, proc.stderr[-4000:]
    summary = json.loads(proc.stdout)
    assert summary["runs"] == 11 and summary["checks_failed"] == 0 and not summary["runs_failed_to_fly"]
    assert summary["comparisons"]["changed"] == 0
    # on the machine the baseline was blessed on, with the same table and code: bit for bit; elsewhere the
    # report says 'within the platform tolerance' and names what differs (docs/regression.md)
    if not summary["configuration_changes"]:
        assert summary["comparisons"]["platform"] == 0
    xmlschema.XMLSchema(REPO / "tests" / "data" / "junit-10.xsd").validate(junit)
    print("shipped suite:", json.dumps({k: summary[k] for k in ("comparisons", "configuration_changes",
                                                                 "wall_time_s")}))
