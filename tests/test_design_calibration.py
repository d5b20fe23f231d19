"""Calibration of the seed's Theta_p* scale by the t = 0 snapshot margins (fsw/design/calibration.py)."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from fsw import cli
from fsw.design.calibration import (
    MarginTargets,
    ScaleMargins,
    _non_monotonic,
    calibrate_point,
    calibrate_uncertainty_scale,
    nearest_point,
)
from fsw.design.errors import DesignCheckError
from fsw.design.margins import nominal_adaptive_parameters, snapshot_margins, uncertain_plant
from fsw.gain_table import load_gain_table
from proto.scenario import SEED_LAMBDA, SEED_THETA_P_T

SEED_TARGETS = MarginTargets(-4.0, 4.6, 23.8)


@pytest.fixture(scope="module")
def table(small_gain_table_path):
    return load_gain_table(small_gain_table_path)


@pytest.fixture(scope="module")
def point(table):
    return nearest_point(table, 10.0)


@pytest.fixture(scope="module")
def seed_result(table):
    return calibrate_uncertainty_scale(table, 10.0, tau_true_s=1.5, actuator_model="seed", targets=SEED_TARGETS)


def test_seed_actuator_form_differs_from_unity_dc_in_the_input_block(point) -> None:
    theta, lam, tau = 0.3 * np.array(SEED_THETA_P_T), np.array(SEED_LAMBDA), np.array([1.5, 4.0])
    seed = uncertain_plant(point.rd2, theta, lam, tau, actuator_model="seed")
    unity = uncertain_plant(point.rd2, theta, lam, tau, actuator_model="unity-dc")
    np.testing.assert_array_equal(seed.a, unity.a)             # same pole -1/tau in both forms
    np.testing.assert_allclose(np.diag(seed.a[6:8, 6:8]), [-1 / 1.5, -1 / 4.0])
    np.testing.assert_allclose(seed.b[6:8], np.eye(2) / point.rd2.tau_nominal_s)   # input coefficient stays c
    np.testing.assert_allclose(unity.b[6:8], np.diag([1 / 1.5, 1 / 4.0]))
    np.testing.assert_array_equal(seed.b[:6], 0.0)
    np.testing.assert_array_equal(seed.b[8:], 0.0)
    # default is the seed's form, and the positional 6-argument call (sitl/analysis/study.py) still works
    np.testing.assert_array_equal(uncertain_plant(point.rd2, theta, lam, tau).b, seed.b)
    psi_lambda, psi_m = nominal_adaptive_parameters(10, 2, 3)
    positional = snapshot_margins(point.rd2, theta, lam, tau, psi_lambda, psi_m)
    keyword = snapshot_margins(point.rd2, theta, lam, tau, psi_lambda, psi_m, actuator_model="seed")
    assert positional.alpha == keyword.alpha and positional.beta == keyword.beta
    with pytest.raises(DesignCheckError, match="actuator_model .*'bogus'"):
        uncertain_plant(point.rd2, theta, lam, tau, actuator_model="bogus")
    with pytest.raises(DesignCheckError, match="actuator_model"):
        snapshot_margins(point.rd2, theta, lam, tau, psi_lambda, psi_m, actuator_model="unity")


def test_calibrated_scale_reproduces_the_targeted_phase_margin(point, seed_result) -> None:
    r = seed_result
    assert r.matched and not r.unreachable and r.monotonic
    assert r.eta_deg == pytest.approx(10.0)
    match = r.phase_match
    assert match is not None and match.closed_loop_stable and match.scale > 0
    assert match.phase_margin_deg == pytest.approx(23.8, abs=0.05)
    # an independent evaluation at the reported scale gives the same margins
    psi_lambda, psi_m = nominal_adaptive_parameters(10, 2, 3)
    again = snapshot_margins(point.rd2, match.scale * np.array(SEED_THETA_P_T), np.array(SEED_LAMBDA),
                             np.full(2, 1.5), psi_lambda, psi_m, actuator_model="seed")
    assert again.closed_loop_stable
    assert again.formulas.phase_margin_deg == pytest.approx(match.phase_margin_deg, abs=1e-9)
    # the scale is a crossing: wider margins just below, narrower just above
    assert r.at_zero.phase_margin_deg > 23.8
    below = [s for s in r.scan if s.scale < match.scale]
    above = [s for s in r.scan if s.scale > match.scale]
    assert all(s.effective_phase_margin_deg > 23.8 for s in below)
    assert above and above[0].effective_phase_margin_deg <= 23.8


def test_margins_at_the_found_scales_meet_their_criteria(seed_result) -> None:
    r = seed_result
    least = r.least_mismatch
    assert least is not None and least.closed_loop_stable
    assert least.mismatch <= min(s.mismatch for s in r.scan) + 1e-12
    assert least.mismatch <= r.phase_match.mismatch + 1e-12
    # both criteria land near each other and near all three targets (a few tenths of a dB / deg)
    for s in (r.phase_match, least):
        assert s.gain_margin_db[0] == pytest.approx(-4.0, abs=0.6)
        assert s.gain_margin_db[1] == pytest.approx(4.6, abs=0.6)
        assert s.phase_margin_deg == pytest.approx(23.8, abs=1.0)
    assert abs(least.scale - r.phase_match.scale) < 0.25 * r.phase_match.scale
    expected = math.sqrt(sum(((v - t) / t) ** 2 for v, t in
                             zip((*least.gain_margin_db, least.phase_margin_deg), SEED_TARGETS.values(),
                                 strict=True)) / 3)
    assert least.mismatch == pytest.approx(expected)


def test_a_target_wider_than_scale_zero_is_reported_as_unmatched(point) -> None:
    probe = calibrate_point(point, tau_true_s=1.5, scale_max=0.05, scan_points=3)
    zero = probe.at_zero
    wide = MarginTargets(zero.gain_margin_db[0] - 1.0, zero.gain_margin_db[1] + 1.0, zero.phase_margin_deg + 1.0)
    r = calibrate_point(point, tau_true_s=1.5, targets=wide, scan_points=11)
    assert not r.matched and r.phase_match is None and r.least_mismatch is None
    assert set(r.unreachable) == {"gain_margin_low_db", "gain_margin_high_db", "phase_margin_deg"}
    assert any("no scale matches" in note for note in r.notes)
    document = r.to_json()
    assert document["matched"] is False and document["phase_match"] is None
    # only the phase margin out of reach: no phase match, the least-mismatch scale is still reported
    pm_only = MarginTargets(-4.0, 4.6, zero.phase_margin_deg + 1.0)
    r = calibrate_point(point, tau_true_s=1.5, targets=pm_only, scan_points=11)
    assert r.unreachable == ("phase_margin_deg",) and r.phase_match is None and not r.matched
    assert r.least_mismatch is not None


def test_non_monotonic_scan_is_flagged() -> None:
    def sm(scale: float, pm: float, stable: bool = True) -> ScaleMargins:
        return ScaleMargins(scale=scale, gain_margin_db=(-5.0, 5.0), phase_margin_deg=pm, alpha=0.4, beta=0.4,
                            closed_loop_stable=stable, closed_loop_max_real=-1.0 if stable else 1.0, mismatch=0.0)

    assert _non_monotonic([sm(0.0, 30.0), sm(0.1, 25.0), sm(0.2, 20.0)]) == ()
    flagged = _non_monotonic([sm(0.0, 30.0), sm(0.1, 25.0), sm(0.2, 27.0)])
    assert len(flagged) == 1 and flagged[0].startswith("phase_margin_deg increases")
    regained = _non_monotonic([sm(0.0, 30.0), sm(0.1, 25.0, False), sm(0.2, 20.0)])
    assert any("stable again" in issue for issue in regained)


def test_bad_calibration_arguments_are_refused(point) -> None:
    with pytest.raises(DesignCheckError, match="tau_true_s must be > 0"):
        calibrate_point(point, tau_true_s=0.0)
    with pytest.raises(DesignCheckError, match="actuator_model"):
        calibrate_point(point, actuator_model="first-order")
    with pytest.raises(DesignCheckError, match="gain_margin_low_db"):
        calibrate_point(point, targets=MarginTargets(4.0, 4.6, 23.8))


@pytest.mark.slow
def test_cli_json(small_gain_table_path, capsys: pytest.CaptureFixture[str]) -> None:
    argv = ["calibrate-uncertainty", "--gain-margin-db", "-4.0", "4.6", "--phase-margin-deg", "23.8", "--tau", "1.5",
            "--actuator-model", "seed", "--eta", "10", "--table", str(small_gain_table_path), "--json"]
    assert cli.main(argv) == 0
    result = json.loads(capsys.readouterr().out)
    assert result["matched"] is True and result["actuator_model"] == "seed" and result["tau_true_s"] == 1.5
    assert result["eta_deg"] == pytest.approx(10.0)
    assert result["targets"] == {"gain_margin_db": [-4.0, 4.6], "phase_margin_deg": 23.8}
    assert result["phase_match"]["phase_margin_deg"] == pytest.approx(23.8, abs=0.05)
    assert result["phase_match"]["closed_loop_stable"] is True
    assert {"at_zero", "least_mismatch", "unreachable", "monotonic", "scan", "notes"} <= set(result)
    # human output, nearest point to a dihedral between grid values
    assert cli.main(["calibrate-uncertainty", "--eta", "10.1", "--table", str(small_gain_table_path),
                     "--actuator-model", "unity-dc"]) == 0
    out = capsys.readouterr().out
    assert "eta = 10 deg" in out and "phase match:" in out and "matched:" in out


@pytest.mark.parametrize(("extra", "message"), [
    (["--tau", "-1"], "--tau must be > 0, got -1"),
    (["--gain-margin-db", "4.6", "-4.0"], "--gain-margin-db needs LOW < 0 < HIGH, got 4.6 -4"),
    (["--phase-margin-deg", "0"], "--phase-margin-deg must be in (0, 180), got 0"),
    (["--actuator-model", "bogus"], "--actuator-model"),
])
def test_cli_bad_arguments(small_gain_table_path, capsys: pytest.CaptureFixture[str], extra: list[str],
                           message: str) -> None:
    assert cli.main(["calibrate-uncertainty", "--table", str(small_gain_table_path), *extra]) == 2
    err = capsys.readouterr().err
    assert message in err
