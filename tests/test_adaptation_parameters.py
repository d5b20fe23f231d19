"""Issue 23: the adaptation parameters are first-class (proto/adaptation.py) and sized for this design
(fsw/design/adaptation_rates.py). Unit tests: the contract, the gain table carrying the values, the
scenario's [adaptation] table, the ``--adaptation`` option, the rate rule and the Fig. 1 scale criterion.

The regression guards: a gain table built with the default design flies modification "none" and the
"gradient-match" rates, at least five times the reference's unscaled Gammas; they fail if the rates
revert to the reference's (2000 / 0.2 / 400) or the e-modification becomes the default again.
"""

from __future__ import annotations

import dataclasses
import json
import subprocess
import sys

import numpy as np
import pytest

from fsw.control.flight_controller import ControllerConfig, FlightController, resolve_adaptation
from fsw.control.laws import REFERENCE_GAMMAS, AdaptationConfig
from fsw.design.adaptation_rates import gradient_ratio, s_matrix
from fsw.gain_table import GainTableError, load_gain_table, table_to_document, validate_document
from proto.adaptation import (
    GAMMA_FIELDS,
    AdaptationError,
    merge_overrides,
    override_to_args,
    parse_override_arg,
    parse_overrides,
)
from proto.scenario import ScenarioError, load_scenario, parse_scenario, scenario_to_toml
from tests.conftest import REPO

# ---------------------------------------------------------------------------------------------- the contract

def test_an_override_is_validated_sorted_and_names_a_bad_field():
    assert parse_overrides({"gamma_scale": 3, "modification": "none"}) == (("gamma_scale", 3.0),
                                                                           ("modification", "none"))
    for table, words in (({"gamma_lambda": -1.0}, "adaptation.gamma_lambda"),
                         ({"gamma_psi": float("nan")}, "adaptation.gamma_psi"),
                         ({"gamma_m": True}, "adaptation.gamma_m: must be a number"),
                         ({"modification": "leaky"}, "adaptation.modification: must be one of"),
                         ({"gamma": 1.0}, "unknown field 'gamma'"),
                         ({"sigma": 1e12}, "adaptation.sigma")):
        with pytest.raises(AdaptationError, match=words):
            parse_overrides(table)
    assert parse_overrides({"sigma_lambda": 0.0}) == (("sigma_lambda", 0.0),)


def test_with_overrides_replaces_fields_then_scales_every_gamma():
    base = AdaptationConfig(gamma_lambda=100.0, gamma_psi=0.5, gamma_m=20.0, rd1_gamma_lambda=10.0,
                            rd1_gamma_psi=1.0)
    out = base.with_overrides(parse_overrides({"gamma_scale": 2.0, "gamma_psi": 4.0, "modification": "dead-zone"}))
    assert (out.gamma_lambda, out.gamma_psi, out.gamma_m, out.rd1_gamma_lambda, out.rd1_gamma_psi) == (
        200.0, 8.0, 40.0, 20.0, 2.0)
    assert out.modification == "dead-zone" and base.modification == "none"
    assert AdaptationConfig.from_dict(out.to_dict()) == out


def test_override_arguments_round_trip_bit_for_bit():
    override = parse_overrides({"gamma_scale": 0.1 + 0.2, "modification": "sigma", "dead_zone": 1e-3 / 3})
    args = override_to_args(override)
    texts = args[1::2]
    assert args[::2] == ["--adaptation"] * 3
    assert parse_overrides([parse_override_arg(t) for t in texts]) == override
    for bad, words in (("gamma_scale", "expected KEY=VALUE"), ("gamma_scale=fast", "expected a number"),
                       ("=3", "expected KEY=VALUE"), ("modification=leaky", "must be one of")):
        with pytest.raises(AdaptationError, match=words):
            parse_override_arg(bad)
    assert merge_overrides(override, {"gamma_scale": 5.0})[1] == ("gamma_scale", 5.0)


def test_a_scenario_adaptation_table_parses_round_trips_and_refuses_bad_values(tmp_path):
    text = (REPO / "scenarios" / "seed-fig1.toml").read_text() + \
        '\n[adaptation]\ngamma_scale = 3.0\nmodification = "dead-zone"\ndead_zone = 0.002\n'
    path = tmp_path / "s.toml"
    path.write_text(text)
    sc = load_scenario(path)
    assert sc.adaptation == (("dead_zone", 0.002), ("gamma_scale", 3.0), ("modification", "dead-zone"))
    again = tmp_path / "again.toml"
    again.write_text(scenario_to_toml(sc))
    assert load_scenario(again).adaptation == sc.adaptation
    import tomllib

    table = tomllib.loads(text)
    table["adaptation"]["gamma_m"] = 0.0
    with pytest.raises(ScenarioError, match="adaptation.gamma_m"):
        parse_scenario(table)


# --------------------------------------------------------------------------- the gain table carries the values

def test_the_gain_table_carries_validated_adaptation_parameters(small_gain_table_path, small_points):
    table = load_gain_table(small_gain_table_path)
    assert all(p.adaptation == table.adaptation for p in small_points)
    fc = FlightController(small_points, ControllerConfig(engine="python"))
    assert fc.config.adaptation == table.adaptation   # no code default: the table's values
    document = json.loads(small_gain_table_path.read_text())
    bad = json.loads(json.dumps(document))
    bad["params"]["adaptation"]["gamma_lambda"] = -5.0
    rewritten = table_to_document(validate_document(document, verify_certificates=False))
    assert rewritten["params"]["adaptation"] == document["params"]["adaptation"]
    from fsw.gain_table import content_hash

    bad["provenance"]["content_sha256"] = content_hash(bad)
    with pytest.raises(GainTableError, match="params.adaptation.gamma_lambda"):
        validate_document(bad, verify_certificates=False)
    # found by tests/test_fsw_fuzz_parsers.py: every loader message is "<source>.<field>: why"
    bad["params"]["adaptation"]["gamma_lambda"] = [28000.0]
    bad["provenance"]["content_sha256"] = content_hash(bad)
    with pytest.raises(GainTableError, match=r"^gain table\.params\.adaptation\.gamma_lambda: must be a number"):
        validate_document(bad, verify_certificates=False)
    del bad["params"]["adaptation"]
    bad["provenance"]["content_sha256"] = content_hash(bad)
    with pytest.raises(GainTableError, match="params.adaptation: missing field"):
        validate_document(bad, verify_certificates=False)


def test_points_without_adaptation_parameters_are_refused(small_points):
    bare = [dataclasses.replace(p, adaptation=None) for p in small_points]
    with pytest.raises(ValueError, match="no adaptation parameters"):
        FlightController(bare, ControllerConfig(engine="python"))
    assert resolve_adaptation(bare, AdaptationConfig(gamma_m=7.0)).gamma_m == 7.0


def test_the_default_design_flies_the_gradient_match_rates_without_leakage(small_gain_table_path):
    """Regression guard: fails if the rates revert to the reference's or the e-modification returns."""
    table = load_gain_table(small_gain_table_path)
    adaptation, rule = table.adaptation, table.params["adaptation_rule"]
    assert adaptation.modification == "none"
    assert rule["rule"] == "gradient-match"
    for name in GAMMA_FIELDS:
        assert getattr(adaptation, name) >= 5.0 * REFERENCE_GAMMAS[name], (name, adaptation)
    factor2, factor1 = rule["factor_rd2"], rule["factor_rd1"]
    assert adaptation.gamma_lambda == pytest.approx(REFERENCE_GAMMAS["gamma_lambda"] * factor2)
    assert adaptation.rd1_gamma_lambda == pytest.approx(REFERENCE_GAMMAS["rd1_gamma_lambda"] * factor1)
    assert float(f"{factor2:.1e}") == factor2     # rounded to two significant figures
    ks = [row["rd2"] for row in rule["per_point"]]
    assert min(ks) <= rule["factor_rd2_unrounded"] <= max(ks)
    assert AdaptationConfig().modification == "none"


def test_the_gradient_ratio_is_one_without_output_scaling_and_1_over_v0_in_the_az_channel():
    rng = np.random.default_rng(3)
    c, bbar = rng.standard_normal((3, 6)), rng.standard_normal((6, 3))
    e_y = rng.standard_normal((3, 50))
    s = s_matrix(c, bbar, "polar")[:2]
    assert gradient_ratio(s, s, np.ones(3), e_y) == pytest.approx(1.0, rel=1e-12)
    # A pure A_z-channel error scaled by 1/68, with S acting on that channel only: the ratio is 68.
    y_scale = np.array([1.0, 1.0, 1.0 / 68.0])
    s_az = np.array([[0.0, 0.0, 1.0]])
    e_az = np.zeros((3, 10))
    e_az[2] = y_scale[2] * np.linspace(1.0, 2.0, 10)
    assert gradient_ratio(s_az, s_az, y_scale, e_az) == pytest.approx(68.0, rel=1e-12)


def test_the_reference_rule_keeps_the_reference_gammas(small_points):
    from fsw.design.adaptation_rates import design_adaptation
    from fsw.design.parameters import DesignParams

    config, record = design_adaptation(small_points, DesignParams(adaptation_rate_rule="reference"))
    assert record["factor_rd2"] == record["factor_rd1"] == 1.0
    assert {name: getattr(config, name) for name in GAMMA_FIELDS} == REFERENCE_GAMMAS


# ------------------------------------------------------------------------------------- the Fig. 1 scale criterion

def test_the_fig1_scale_is_beyond_the_t0_stability_boundary_at_every_tau(small_points):
    from fsw.design.fig1_scale import fig1_scale, max_real

    result = fig1_scale(small_points)
    b15, b4 = result.boundaries
    assert 0.5 < b15 < b4 < 1.0, result      # slower actuators tolerate more Theta_p* at t = 0 here
    assert result.scale == pytest.approx(round(1.1 * b4 / 0.05) * 0.05)
    point = min(small_points, key=lambda p: abs(p.eta_deg - 10.0))
    for tau, bound in zip(result.taus_s, result.boundaries, strict=True):
        assert max_real(point, 0.99 * bound, tau) < 0.0 < max_real(point, 1.01 * bound, tau)
    assert all(r > 0.0 for r in result.max_real_at_scale)
    shipped = load_scenario(REPO / "scenarios" / "seed-fig1.toml")
    assert shipped.uncertainty_scale == result.scale, "scenarios/seed-fig1.toml flies the criterion's scale"


@pytest.mark.sitl   # starts a process
def test_fsw_cli_refuses_a_bad_adaptation_override(small_gain_table_path, tmp_path):
    done = subprocess.run([sys.executable, "-m", "fsw.cli", "run", "--gains", str(small_gain_table_path),
                           "--link", "udp:127.0.0.1:9", "--insecure", "--adaptation", "gamma_psi=-1"],
                          capture_output=True, text=True, timeout=60)
    assert done.returncode == 2, done
    assert "--adaptation.gamma_psi: must be a finite number" in done.stderr
    assert "Traceback" not in done.stderr


def test_the_sweep_report_finds_the_band_and_the_best_rate(tmp_path):
    from sitl.analysis.sweep_report import write_sweep_report
    from sitl.campaign.runner import write_results

    rows = []
    for g, az in ((0.1, 0.5), (1.0, 0.2), (3.0, 0.25)):
        for scale in (0.5, 0.95):
            diverged = g == 0.1 and scale == 0.95
            rows.append({"run_key": f"{g}-{scale}", "index": len(rows), "cell": len(rows), "controller": "rd2",
                         "actuator_tau_s": 4.0, "uncertainty_scale": scale, "gamma_scale": g, "modification": "none",
                         "status": "diverged" if diverged else "ok", "diverged": diverged,
                         "diverged_at_s": 90.0 if diverged else None, "az_rms_error": None if diverged else az,
                         "eta_max_error_deg": None if diverged else 0.4, "az_peak_error": 3.0})
    write_results(tmp_path / "results.parquet", rows)
    summary = write_sweep_report(tmp_path)["rd2/none"]
    assert summary["band"] == [1.0, 3.0] and summary["best_gamma_scale"] == 1.0
    text = (tmp_path / "sweep.md").read_text()
    assert "DIV 90" in text and "**0.200**" in text and "| 0.500 |" in text
    assert (tmp_path / "sweep.png").stat().st_size > 1000
