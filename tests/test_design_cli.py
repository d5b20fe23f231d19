"""`vfa-fsw design | margins | uncertainty` through `fsw.cli.main(argv)`."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from fsw import cli
from fsw.gain_table import load_gain_table

RD2_KEYS = {"eta_deg", "A", "B2", "B1", "Bz", "C", "Cz", "Bs1", "Bbar", "S", "Rinv", "L", "K", "trim_state",
            "trim_input", "zeros", "epsilon", "rd1", "Dz", "S2", "a1_1", "a1_0", "y_scale"}


def test_design_json(capsys: pytest.CaptureFixture[str]) -> None:
    assert cli.main(["design", "--json", "--eta-min", "9", "--eta-max", "9"]) == 0
    out, err = capsys.readouterr()
    document = json.loads(out)
    assert {"a1_1", "a1_0", "epsilon"} <= set(document["params"])
    point = document["points"][0]
    assert RD2_KEYS <= set(point)
    assert len(point["K"]) == 2 and len(point["K"][0]) == 10      # K is m x n, u_bl = -K x_m
    assert len(point["Bbar"]) == 10 and len(point["Bbar"][0]) == 3
    assert {"A", "B", "C", "L", "S", "S_m", "K", "Rinv"} <= set(point["rd1"])
    assert "built in" in err


def test_design_out_then_margins_from_table(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    path = tmp_path / "gains.json"
    assert cli.main(["design", "--out", str(path), "--eta-min", "9", "--eta-max", "10", "--eta-step", "1"]) == 0
    assert load_gain_table(path).eta_grid_deg.tolist() == [9.0, 10.0]
    capsys.readouterr()
    plot = tmp_path / "m.png"
    assert cli.main(["margins", "--eta", "10", "--table", str(path), "--json", "--plot", str(plot)]) == 0
    result = json.loads(capsys.readouterr().out)
    baseline = result["loops"]["baseline"]
    assert baseline["closed_loop_stable"] and baseline["alpha"] > 0.5
    assert plot.stat().st_size > 0


def test_uncertainty_json(capsys: pytest.CaptureFixture[str]) -> None:
    assert cli.main(["uncertainty", "--eta", "9", "--eta-dot", "0.2", "--json"]) == 0
    fit = json.loads(capsys.readouterr().out)
    assert len(fit["Theta_T"]) == 2 and len(fit["Theta_T"][0]) == 6
    assert fit["residual_A_relative"] < fit["change_A_relative"]


def test_failures_return_nonzero(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert cli.main([]) == 2
    assert cli.main(["design"]) == 2                      # needs --out or --json
    assert cli.main(["design", "--json", "--eta-min", "9", "--eta-max", "9", "--epsilon", "5"]) == 1
    assert "eta = 9 deg rd2 (epsilon 5): A - L C is not Hurwitz" in capsys.readouterr().err
    bad = tmp_path / "bad.json"
    bad.write_text("{}")
    assert cli.main(["margins", "--eta", "9", "--table", str(bad)]) == 1
    assert "format_version: missing field" in capsys.readouterr().err


def test_subcommand_table_is_extensible() -> None:
    called = []
    extra = cli.Subcommand("example", "test entry", lambda p: p.add_argument("--x"), lambda a: called.append(a.x) or 0)
    parser = cli.build_parser([*cli.SUBCOMMANDS, extra])
    args = parser.parse_args(["example", "--x", "7"])
    assert args.handler(args) == 0 and called == ["7"]


def test_every_epsilon_policy_is_selectable_from_the_cli() -> None:
    from fsw.design.parameters import EPSILON_POLICIES

    parser = cli.build_parser()
    for policy in EPSILON_POLICIES:
        assert parser.parse_args(["design", "--epsilon-policy", policy]).epsilon_policy == policy
