"""Issue 2: the nonlinear VFA model, trim and linearization (spec vfa-model.md)."""

from __future__ import annotations

import json
import math
import subprocess
import sys

import numpy as np
import pytest

from proto.aircraft_state import INPUT_D_EC, STATE_ETA, STATE_Q
from simulator.model import ModelConstants, derivatives
from simulator.params import ParameterError, load_params, params_from_mapping
from simulator.sweep import dihedral_sweep, phugoid_real_part
from simulator.trim import TrimError, linearize, linearize_richardson, trim
from tests.reference_model import reference_derivatives

K = ModelConstants.from_params(load_params())


def test_density_at_40000_ft_matches_spec():
    from simulator.atmosphere import density_slug_ft3

    assert density_slug_ft3(40_000.0) == pytest.approx(5.8727e-4, rel=1e-4)
    assert density_slug_ft3(0.0) == pytest.approx(0.0023769, rel=1e-4)


def test_hand_computed_derivatives_straight_wing():
    """eta = 0, alpha = theta = 0, q = eta_dot = 0, surfaces 0: every panel sees alpha_i = 0, so
    CL_i = 0, L_i = Lt_i = 0, D_i = CD_0 qbar S_w. By hand:
    V_dot = (T - 3 CD_0 qbar S_w)/m, alpha_dot = g/V, q_dot = (3 qbar c S_w CM_0 + s D)/c1 (the
    outer drags act at arm s/2 behind... both outer arms), eta_ddot = 0 (hinge weight moment
    -(s/2) m* g is balanced by d1 = (s/2) m* V alpha_dot)."""
    V, T = 68.0, 30.0
    X = (V, 0.0, 40_000.0, 0.0, 0.0, 0.0, 0.0)
    U = (0.0, 0.0, 0.0, 0.0, T)
    rho = 5.872675992382671e-4
    g, mstar = 32.2, 300.0 / 32.2
    m, s, Sw, c = 3 * mstar, 80.0, 640.0, 8.0
    qbar = 0.5 * rho * V * V
    D = 0.007 * qbar * Sw
    c1 = 3 * 2 * mstar
    expected = [(T - 3 * D) / m, g / V, 0.0, 0.0, (3 * qbar * c * Sw * 0.025 + s * D) / c1, 0.0, 0.0]
    got = derivatives(K, X, U)
    np.testing.assert_allclose(got, expected, rtol=1e-12, atol=1e-14)


@pytest.mark.parametrize("seed", range(6))
def test_scalar_model_matches_literal_matrix_model(seed):
    rng = np.random.default_rng(seed)
    spread = [5, 0.05, 500, 0.05, 0.1, 0.1, 0.1]
    X = np.array([68.0, 0.05, 40_000.0, 0.04, 0.0, 0.17, 0.0]) + rng.normal(size=7) * spread
    U = np.array([0.0, 0.03, -0.02, -0.05, 40.0]) + rng.normal(size=5) * [0.05, 0.05, 0.05, 0.05, 5]
    wind = tuple(rng.normal(size=4) * 2.0) if seed % 2 else (0.0, 0.0, 0.0, 0.0)
    np.testing.assert_allclose(derivatives(K, tuple(X), tuple(U), wind), reference_derivatives(X, U, wind),
                               rtol=1e-10, atol=1e-12)


@pytest.mark.parametrize("eta_deg", [0.0, 5.0, 9.0, 10.0, 11.0, 13.0, 20.0])
def test_trim_residual_below_1e_10(eta_deg):
    tp = trim(eta_deg)
    assert tp.residual < 1e-10
    assert np.max(np.abs(reference_derivatives(tp.state, tp.input))) < 1e-9
    assert tp.input[0] == 0.0  # center aileron held at zero (spec)


def test_trim_at_other_speed_altitude_alpha():
    tp = trim(10.0, speed_ft_s=60.0, altitude_ft=38_000.0, alpha_deg=3.5)
    assert tp.residual < 1e-10
    assert tp.state[0] == 60.0 and tp.state[1] == pytest.approx(math.radians(3.5))


@pytest.mark.parametrize("eta_deg", [9.0, 11.0, 13.0])
def test_linearization_complex_step_matches_richardson(eta_deg):
    tp = trim(eta_deg)
    exact, check = linearize(tp), linearize_richardson(tp)
    for name in ("A", "B", "C_az", "D_az"):
        a, b = getattr(exact, name), getattr(check, name)
        # Relative to each column's size: entries below 1e-6 of it are rounding.
        col = np.maximum(np.max(np.abs(a), axis=0), 1e-12)
        np.testing.assert_array_less(np.abs(a - b) / col, 1e-6, err_msg=name)


def test_phugoid_crosses_into_right_half_plane_between_11_and_12_deg():
    rows = {r["eta_deg"]: r for r in dihedral_sweep(10.0, 13.0, 0.5)}
    assert phugoid_real_part(rows[11.0]) < 0.0
    assert phugoid_real_part(rows[12.0]) > 0.0
    assert phugoid_real_part(rows[10.0]) < phugoid_real_part(rows[11.0]) < phugoid_real_part(rows[11.5])


@pytest.mark.parametrize("eta_deg", [9.0, 10.0, 11.0])
def test_az_linearization_is_v0_times_alpha_dot_row(eta_deg):
    """vfa-model.md: A_z = V0 (a_aa d_alpha + b_ad d_delta)."""
    lin = linearize(trim(eta_deg))
    v0 = lin.trim.speed_ft_s
    assert lin.C_az[0, 1] == pytest.approx(v0 * lin.A[1, 1], rel=1e-9)
    np.testing.assert_allclose(lin.D_az[0, :4], v0 * lin.B[1, :4], rtol=1e-9)
    # No dependence on V, q, eta_dot (frozen speed, q = 0, eta_dot = 0) nor on thrust.
    assert lin.C_az[0, 0] == 0.0 and lin.C_az[0, 4] == 0.0 and lin.C_az[0, 6] == 0.0
    assert lin.D_az[0, 4] == 0.0


def _design_model(lin, az_row):
    xp = [0, 1, 3, 4, 5, 6]
    A_p = lin.A[np.ix_(xp, xp)]
    B_p = lin.B[np.ix_(xp, [1, 2])]
    C_pz = np.vstack([np.eye(7)[5][xp], az_row[xp]])
    D_z = np.vstack([np.zeros(2), lin.D_az[0, [1, 2]]])
    return A_p, B_p, C_pz, D_z


def _pbh_margins(A_p, B_p, C_pz, D_z) -> dict[complex, float]:
    """PBH test of the integral-augmented model: sigma_min([A - lambda I, B]) / sigma_max at each
    eigenvalue lambda of A (a Krylov-matrix rank is hopeless with these scalings)."""
    A = np.block([[A_p, np.zeros((6, 2))], [C_pz, np.zeros((2, 2))]])
    B = np.vstack([B_p, D_z])
    margins = {}
    for lam in np.linalg.eigvals(A):
        sv = np.linalg.svd(np.hstack([A - lam * np.eye(8), B]), compute_uv=False)
        margins[complex(lam)] = float(sv[-1] / sv[0])
    return margins


@pytest.mark.parametrize("eta_deg", [8.0, 10.0, 12.0, 14.0])
def test_integral_augmented_design_model_is_controllable(eta_deg):
    lin = linearize(trim(eta_deg))
    margins = _pbh_margins(*_design_model(lin, lin.C_az[0]))
    assert min(margins.values()) > 1e-6, margins


def test_full_normal_acceleration_output_would_lose_controllability():
    """Why the spec defines A_z at frozen speed: V (alpha_dot - q) vanishes at every equilibrium,
    its transfer function has a zero at s = 0, and the integral-augmented model loses rank at 0."""
    lin = linearize(trim(10.0))
    v0 = lin.trim.speed_ft_s
    full_row = -v0 * (lin.A[1] - np.eye(7)[4])   # -V (alpha_dot - q), same sign convention as A_z
    A_p, B_p, C_pz, D_z = _design_model(lin, full_row)
    D_z = np.vstack([np.zeros(2), -v0 * lin.B[1, [1, 2]]])
    margins = _pbh_margins(A_p, B_p, C_pz, D_z)
    at_zero = min(v for lam, v in margins.items() if abs(lam) < 1e-9)
    assert at_zero < 1e-12


@pytest.mark.parametrize(
    "args, message",
    [
        (["trim", "--eta", "25"], "outside the trimmable range"),
        (["trim", "--eta", "-1"], "outside the trimmable range"),
        (["trim", "--eta", "nan"], "eta (deg) must be a finite number"),
        (["trim", "--eta", "10", "--speed", "-5"], "speed must be > 0"),
        (["linearize", "--eta", "10", "--altitude", "90000"], "outside the atmosphere model"),
    ],
)
@pytest.mark.sitl   # starts a process
def test_cli_rejects_bad_flight_conditions(args, message):
    proc = subprocess.run([sys.executable, "-m", "simulator.cli", *args], capture_output=True, text=True)
    assert proc.returncode != 0
    assert message in proc.stderr


@pytest.mark.sitl   # starts a process
def test_cli_rejects_unknown_parameter(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text("[aero]\ncl_alfa = 6.0\n")
    proc = subprocess.run([sys.executable, "-m", "simulator.cli", "trim", "--eta", "10", "--params", str(bad)],
                          capture_output=True, text=True)
    assert proc.returncode != 0
    assert "unknown parameter aero.cl_alfa" in proc.stderr


def test_parameter_validation_names_field():
    with pytest.raises(ParameterError, match="panel_span_ft must be > 0"):
        params_from_mapping({"airframe": {"panel_span_ft": -80.0}})
    with pytest.raises(ParameterError, match="cd_0 must be finite"):
        params_from_mapping({"aero": {"cd_0": float("nan")}})
    with pytest.raises(ParameterError, match="unknown section"):
        params_from_mapping({"wing": {"x": 1.0}})
    with pytest.raises(TrimError):
        trim(10.0, speed_ft_s=float("inf"))


@pytest.mark.sitl   # starts a process
def test_cli_trim_and_linearize_json_shape():
    out = json.loads(subprocess.run([sys.executable, "-m", "simulator.cli", "trim", "--eta", "11", "--json"],
                                    capture_output=True, text=True, check=True).stdout)
    assert set(out["state"]) == {"V", "alpha", "h", "theta", "q", "eta", "eta_dot"}
    assert set(out["input"]) == {"aileron_center", "aileron_outer", "elevator_center", "elevator_outer", "thrust"}
    assert out["residual"] < 1e-10
    lin = json.loads(subprocess.run([sys.executable, "-m", "simulator.cli", "linearize", "--eta", "11", "--json"],
                                    capture_output=True, text=True, check=True).stdout)
    assert np.array(lin["A"]).shape == (7, 7) and np.array(lin["B"]).shape == (7, 5)
    assert np.array(lin["C_az"]).shape == (1, 7) and np.array(lin["D_az"]).shape == (1, 5)
    assert lin["state_names"] == ["V", "alpha", "h", "theta", "q", "eta", "eta_dot"]


def test_ideal_sensors_report_the_true_outputs_in_their_order_and_sign(seed_scenario):
    """The measurement the flight software gets is (q, eta, A_z) of the plant, A_z positive down
    (vfa-model.md): with ideal sensors exactly the truth, on a state off trim (a d_ec step held 2 s).
    The mutation check's A_z-sensor-sign mutant (issue 24) was caught only by the engine-equality
    tests before this one."""
    from simulator.scenario_plant import build_plant

    plant = build_plant(seed_scenario)
    assert plant.ideal_sensors
    command = list(plant.trim.input)
    command[INPUT_D_EC] += math.radians(2.0)
    for _ in range(200):
        plant.advance(command, 0.01)
    q, eta, az = plant.sensors()
    assert (q, eta, az) == (plant.state[STATE_Q], plant.state[STATE_ETA], plant.vertical_acceleration())
    assert abs(az) > 0.05 and abs(q) > 0.0   # off trim: a sign error would show
