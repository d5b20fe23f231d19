"""Campaign files, their runs and keys, the journal and the result file (sitl/campaign/spec.py,
sitl/campaign/runner.py; project issue 12). No Dask here: tests/test_sitl_campaign_dask.py runs real clusters."""

from __future__ import annotations

import json
import math
import re
from dataclasses import replace
from pathlib import Path

import pytest

from sitl.campaign.runner import Journal, execute_run, read_results, write_results
from sitl.campaign.spec import CampaignError, draw, expand, load_campaign, parse_campaign

REPO = Path(__file__).resolve().parents[1]
TINY = REPO / "tests" / "data" / "campaign-tiny.toml"
SHIPPED = REPO / "scenarios" / "campaign-seed-envelope.toml"


def _table(**sections) -> dict:
    base = {"campaign": {"name": "t", "scenario": "campaign-tiny-scenario.toml"},
            "grid": {"controller": ["baseline", "rd2"]}}
    for name, value in sections.items():
        if value is None:
            base.pop(name, None)
        else:
            base[name] = value
    return base


def _parse(**sections):
    return parse_campaign(_table(**sections), TINY)


def test_shipped_and_tiny_campaigns_load() -> None:
    shipped = load_campaign(SHIPPED)
    assert shipped.grid["controller"] == ("baseline", "rd1", "rd2")
    assert shipped.n_runs == 3 * 2 * 6 * 4
    assert shipped.scenario.name == "seed-fig1"
    sweep = load_campaign(REPO / "scenarios" / "campaign-adaptation-sweep.toml")
    assert sweep.n_runs == 2 * 5 * 3 * 3 * 2 and sweep.grid["gamma_scale"][2] == 1.0
    trade = load_campaign(REPO / "scenarios" / "campaign-modification-trade.toml")
    assert trade.n_runs == 3 * 2 * 2 * 4
    tiny = load_campaign(TINY)
    assert tiny.n_runs == 8 and tiny.scenario.duration_s == 12.0


@pytest.mark.parametrize(("sections", "message"), [
    ({"campaign": {"name": "t", "scenario": "campaign-tiny-scenario.toml", "speed": 1}}, "campaign.speed"),
    ({"campaign": {"scenario": "campaign-tiny-scenario.toml"}}, "campaign.name is required"),
    ({"campaign": {"name": "a b", "scenario": "campaign-tiny-scenario.toml"}}, "campaign.name"),
    ({"campaign": {"name": "t", "scenario": "missing.toml"}}, "campaign.scenario = 'missing.toml'"),
    ({"campaign": {"name": "t", "scenario": "campaign-tiny-scenario.toml", "mode": "hil"}}, "campaign.mode"),
    ({"campaign": {"name": "t", "scenario": "campaign-tiny-scenario.toml", "duration_s": -1}},
     "campaign.duration_s must be > 0"),
    ({"grid": {"controller": ["pid"]}}, "grid.controller[0]"),
    ({"grid": {"actuator_tau_s": [1.5, 0.0]}}, "grid.actuator_tau_s[1] must be > 0"),
    ({"grid": {"uncertainty_scale": [0.1, 0.1]}}, "grid.uncertainty_scale has repeated values"),
    ({"grid": {"uncertainty_scale": []}}, "grid.uncertainty_scale must be a non-empty array"),
    ({"grid": {"wind": [1.0]}}, "grid.wind"),
    ({"grid": {"gamma_scale": [1.0, -2.0]}}, "grid.gamma_scale[1] must be > 0"),
    ({"grid": {"modification": ["leaky"]}}, "grid.modification[0] must be one of"),
    ({"monte_carlo": {"seed": 1}}, "monte_carlo.runs is required"),
    ({"monte_carlo": {"runs": 0, "seed": 1}}, "monte_carlo.runs must be an integer"),
    ({"monte_carlo": {"runs": 2, "seed": 1, "theta_p_relative_std": -0.1}}, "monte_carlo.theta_p_relative_std"),
    ({"monte_carlo": {"runs": 2, "seed": 1, "sensor_noise_std": [0.1, 0.1]}}, "monte_carlo.sensor_noise_std"),
    ({"monte_carlo": {"runs": 2, "seed": 1, "gust_intensity_ft_s": [2.0, 0.0]}}, "low <= high"),
    ({"monte_carlo": {"runs": 2, "seed": 1, "gust_start_s": [1.0, 2.0]}}, "need monte_carlo.gust_intensity_ft_s"),
    ({"extra": {}}, "unknown section [extra]"),
])
def test_bad_campaign_files_name_the_field(sections: dict, message: str) -> None:
    with pytest.raises(CampaignError, match=re.escape(message)):
        _parse(**sections)


def test_unreadable_campaign_file_is_a_campaign_error(tmp_path: Path) -> None:
    with pytest.raises(CampaignError, match="cannot read"):
        load_campaign(tmp_path / "none.toml")
    bad = tmp_path / "bad.toml"
    bad.write_text("[campaign\n")
    with pytest.raises(CampaignError, match="not valid TOML"):
        load_campaign(bad)


def test_runs_resolve_the_grid_and_the_draw_into_the_scenario() -> None:
    campaign = load_campaign(TINY)
    runs = expand(campaign, "a" * 64)
    assert len(runs) == 8 and [r.index for r in runs] == list(range(8))
    base = campaign.scenario
    for run in runs:
        sc = run.scenario
        assert sc.controller == run.parameters["controller"]
        assert sc.uncertainty_scale == run.parameters["uncertainty_scale"]
        assert sc.noise_std == (0.0005, 0.0005, 0.01)
        assert sc.noise_seed == run.draw.noise_seed
        assert sc.gust is not None and 0.0 <= sc.gust.amplitude_ft_s <= 2.0 and sc.gust.duration_s == 2.0
        assert base.evaluation_start_s <= sc.gust.start_s <= base.duration_s - 2.0
        for row, base_row, factor_row in zip(sc.uncertainty_theta_p_t, base.uncertainty_theta_p_t,
                                             run.draw.theta_p_factor, strict=True):
            for value, base_value, factor in zip(row, base_row, factor_row, strict=True):
                assert value == base_value * factor
    # common random numbers: draw i is the same in every cell, and differs between draws
    by_draw = {}
    for run in runs:
        by_draw.setdefault(run.draw.index, set()).add((run.scenario.noise_seed, run.scenario.gust))
    assert all(len(v) == 1 for v in by_draw.values()) and len(by_draw) == 2
    assert len({run.key for run in runs}) == 8


def test_adaptation_axes_resolve_into_the_scenario_adaptation_table() -> None:
    """Issue 23: gamma_scale and modification are grid axes written into [adaptation], over the scenario's."""
    table = _table(grid={"controller": ["rd2"], "gamma_scale": [0.5, 2.0], "modification": ["none", "dead-zone"]})
    campaign = parse_campaign(table, TINY)
    own = (("dead_zone", 0.002), ("gamma_scale", 9.0))   # the scenario's own [adaptation]
    base = replace(campaign, scenario=replace(campaign.scenario, adaptation=own))
    runs = expand(base, "a" * 64)
    assert len(runs) == 4 and len({r.key for r in runs}) == 4
    for run in runs:
        override = dict(run.scenario.adaptation)
        assert override == {"dead_zone": 0.002, "gamma_scale": run.parameters["gamma_scale"],
                            "modification": run.parameters["modification"]}
        row = run.parameter_row()
        assert (row["gamma_scale"], row["modification"]) == (run.parameters["gamma_scale"],
                                                             run.parameters["modification"])


def test_run_keys_are_stable_and_follow_the_configuration() -> None:
    campaign = load_campaign(TINY)
    keys = [r.key for r in expand(campaign, "a" * 64)]
    assert keys == [r.key for r in expand(load_campaign(TINY), "a" * 64)]
    assert set(keys).isdisjoint(r.key for r in expand(campaign, "b" * 64))            # another gain table
    longer = replace(campaign, scenario=replace(campaign.scenario, duration_s=13.0))
    assert set(keys).isdisjoint(r.key for r in expand(longer, "a" * 64))               # another scenario
    assert set(keys).isdisjoint(r.key for r in expand(replace(campaign, mode="sitl"), "a" * 64))
    # where the scenario was read from is not part of the key
    moved = replace(campaign, scenario=replace(campaign.scenario, source="/elsewhere/x.toml"))
    assert keys == [r.key for r in expand(moved, "a" * 64)]


def test_draws_do_not_depend_on_which_options_are_set() -> None:
    campaign = load_campaign(TINY)
    mc = campaign.monte_carlo
    without_gust = replace(mc, gust_intensity_ft_s=None, gust_start_s=None)
    assert draw(mc, 1).noise_seed == draw(without_gust, 1).noise_seed
    assert draw(mc, 1).theta_p_factor == draw(without_gust, 1).theta_p_factor
    assert draw(without_gust, 1).gust is None
    assert draw(replace(mc, theta_p_relative_std=0.0), 0).theta_p_factor == ((1.0,) * 6,) * 2


def test_the_journal_survives_a_torn_line_and_keeps_the_last_row_per_key(tmp_path: Path) -> None:
    journal = Journal(tmp_path / "runs.jsonl")
    journal.append({"run_key": "k1", "status": "error", "message": "x"})
    journal.append({"run_key": "k1", "status": "ok", "az_rms_error": float("nan")})
    with journal.path.open("ab") as handle:
        handle.write(b'{"run_key": "k2", "sta')            # a kill mid-write
    journal.append({"run_key": "k3", "status": "diverged"})
    fresh = Journal(journal.path)
    rows = fresh.read()
    assert set(rows) == {"k1", "k3"} and rows["k1"]["status"] == "ok" and rows["k1"]["az_rms_error"] is None
    assert fresh.unreadable_lines == 1


def test_results_round_trip_through_parquet_with_missing_values(tmp_path: Path) -> None:
    rows = [{"run_key": "k1", "index": 0, "cell": 0, "draw": None, "controller": "rd2", "status": "ok",
             "sensor_noise_std": [0.0, 0.0, 0.0], "az_rms_error": 0.21, "diverged": False},
            {"run_key": "k2", "index": 1, "cell": 0, "draw": None, "controller": "rd2", "status": "error",
             "message": "boom"}]
    path = tmp_path / "results.parquet"
    write_results(path, rows)
    back = read_results(path)
    assert [r["run_key"] for r in back] == ["k1", "k2"]
    assert back[0]["az_rms_error"] == 0.21 and back[1]["az_rms_error"] is None and back[1]["message"] == "boom"
    assert not list(tmp_path.glob(".*tmp"))


@pytest.mark.slow   # a campaign run flies the compiled kernels: a minute to compile on a cold numba cache
def test_a_run_that_raises_is_an_error_row_naming_the_cause(small_gain_table_path: Path) -> None:
    run = expand(load_campaign(TINY), "a" * 64)[0]
    row = execute_run(run, "{not json", "tiny")
    assert row["status"] == "error" and "JSONDecodeError" in row["message"]
    assert row.get("az_rms_error") is None
    short = replace(run, scenario=replace(run.scenario, duration_s=4.5))
    row = execute_run(short, small_gain_table_path.read_text(), "tiny")
    assert row["status"] == "ok", row.get("message")
    assert math.isfinite(row["az_rms_error"]) and row["worker"].startswith("local:")
    json.dumps(row)


def test_the_projection_is_compute_or_scheduler_bound() -> None:
    from sitl.bench.campaign import project

    p = project(run_s=1.0, per_task_s=0.001, startup_s=2.0, runs=10_000, cores=64)
    assert p["compute_s"] == 157.0 and p["scheduler_s"] == 10.0 and p["wall_s"] == 159.0 and p["limit"] == "compute"
    p = project(run_s=1.0, per_task_s=0.1, startup_s=0.0, runs=1000, cores=1000)
    assert p["limit"] == "scheduler" and p["wall_s"] == 100.0
