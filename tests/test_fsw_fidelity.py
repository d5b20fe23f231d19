"""Issue 8, fidelity: the adaptive law over a period, the seed's actuator form, the linear truth plant,
the robustness modification, the scenario format and the per-scenario assumption check."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from fsw.control.adaptive_period import propagate, rd2_period_update, trapezoid_weights
from fsw.control.discrete import zoh
from fsw.control.flight_controller import ControllerConfig, FlightController, law_substep_counts
from fsw.control.laws import AdaptationConfig, Rd2Stacked, Rd2State, rd2_gamma_rows, rd2_linear_part, rd2_rates
from proto.scenario import ScenarioError, parse_scenario
from simulator.plant import ActuatorConfig, LinearPlant, Plant, PlantConfig, PlantConfigError, UncertaintyConfig
from simulator.trim import trim
from sitl.analysis.assumptions import check_assumptions

H = 0.01


def _busy_state(point, rng):
    """An rd2 state in the middle of a transient: CRM and filters off zero, estimates off nominal."""
    g = point.rd2
    n, m = g.B2.shape
    p = g.C.shape[0]
    st = Rd2State.nominal(n, m, p)
    st.xi[:] = 1e-2 * rng.standard_normal(st.xi.size)
    st.psi_lambda[m:] = 1e-3 * rng.standard_normal((2 * n, m))
    st.psi_m[:] = 1e-3 * rng.standard_normal((p, m))
    y = g.C @ st.xi[:n] + 5e-2 * rng.standard_normal(p)      # a measurement far from the CRM's output
    return st, y, np.array([0.0, -0.5 / 68.0])


def _continuous_period(g, st, y, z, cfg, gamma_rows):
    """The continuous law over one period with y, z_cmd held (tight Radau): xi, Psi_Lambda, Psi_m."""
    n, m = st.n, st.m
    p = y.size
    sizes = (st.xi.size, st.psi_lambda.size, st.psi_m.size)

    def rhs(_t, x):
        s = Rd2State(x[:sizes[0]], x[sizes[0]:sizes[0] + sizes[1]].reshape(m + 2 * n, m),
                     x[sizes[0] + sizes[1]:].reshape(p, m), n, m)
        r = rd2_rates(g, s, y, z, True, cfg, gamma_rows)
        return np.concatenate((r.xi_rate, r.psi_lambda_rate.ravel(), r.psi_m_rate.ravel()))

    x0 = np.concatenate((st.xi, st.psi_lambda.ravel(), st.psi_m.ravel()))
    sol = solve_ivp(rhs, (0.0, H), x0, method="Radau", rtol=1e-10, atol=1e-14)
    x = sol.y[:, -1]
    return x[sizes[0]:sizes[0] + sizes[1]].reshape(m + 2 * n, m), x[sizes[0] + sizes[1]:].reshape(p, m)


def test_period_update_is_the_continuous_integral_and_one_explicit_step_is_not(small_points):
    """control-design.md 'Discretizing the adaptive law': with the measurement held, the update over a
    period equals the continuous law's integral; one explicit step of (35) overstates it by ~h|lambda|."""
    rng = np.random.default_rng(3)
    point = small_points[2]
    g = Rd2Stacked.from_gains(point.rd2)
    cfg = AdaptationConfig(modification="none")
    n, m = point.rd2.B2.shape
    p = point.rd2.C.shape[0]
    gamma_rows = rd2_gamma_rows(cfg, n, m)
    st, y, z = _busy_state(point, rng)
    ref_lambda, ref_m = _continuous_period(g, st, y, z, cfg, gamma_rows)
    ref_step = ref_lambda - st.psi_lambda

    n_sub = law_substep_counts(small_points, ControllerConfig(engine="python"))[0]
    f, gi = rd2_linear_part(point.rd2)
    phi, gam = zoh(f, gi, H / n_sub)
    r = rd2_rates(g, st, y, z, True, cfg, gamma_rows)
    points = np.empty((n_sub + 1, st.xi.size))
    propagate(phi, gam @ np.concatenate((y, z, r.psi_term)), st.xi, points)
    new_lambda, _, _ = rd2_period_update(points, y, g.out_map[:p], g.error_map[p:], trapezoid_weights(n_sub, H),
                                         gamma_rows, n, m, st.psi_lambda, st.psi_m, cfg)
    sub_error = np.linalg.norm(new_lambda - ref_lambda) / np.linalg.norm(ref_step)
    explicit_error = np.linalg.norm(H * r.psi_lambda_rate - ref_step) / np.linalg.norm(ref_step)
    assert sub_error < 0.02, sub_error
    assert explicit_error > 0.5, explicit_error          # the old scheme: wrong by O(1)
    assert n_sub > 1                                     # the CRM is far faster than 100 Hz


@pytest.mark.slow
def test_substep_count_is_repeatable(seed_scenario, small_points):
    """Doubling the sub-steps barely moves a run at the calibrated scale (the quadrature has converged).
    Two 120 s runs on the compiled engine (slow: it needs the compiled kernels)."""
    from sitl.run.inprocess import run_inprocess

    sc = dataclasses.replace(seed_scenario, duration_s=120.0, evaluation_start_s=60.0)
    auto = run_inprocess(sc, small_points, controller="rd2", actuator_tau_s=1.5, engine="compiled")
    n_auto = auto.controller.substeps[0]
    double = run_inprocess(sc, small_points, controller="rd2", actuator_tau_s=1.5,
                           controller_config=ControllerConfig(law_substeps=2 * n_auto), engine="compiled")
    assert auto.summary["engine"] == double.summary["engine"] == "compiled", auto.summary.get("engine_fallback")
    assert not auto.summary["diverged"] and not double.summary["diverged"]
    assert abs(auto.summary["az_rms_error"] - double.summary["az_rms_error"]) < 0.01 * auto.summary["az_rms_error"]


@pytest.mark.slow
@pytest.mark.parametrize("tau", [1.5, 4.0])
def test_linear_plant_at_the_literal_seed_uncertainty_matches_the_continuous_loop(seed_scenario, small_points, tau):
    """Issue 8 item 1: on the LINEARIZED plant at the seed's Theta_p* (scale 1.0) the fixed-step loop
    flies as the continuous loop does, and what is left of the difference is the sample-and-hold of
    y and u: it shrinks about linearly with the control period (100 -> 200 Hz: 2.2x closer at both tau on
    the small table, 2026-12-21; 4.9x at 400 Hz; asserted > 1.6x, where a converged law's error would
    not shrink at all). No surface limit (the reference has none). The linear plant has no compiled
    engine, so both runs are the Python reference (at 400 Hz one run took 20 s here, at 100 Hz 5.4 s)."""
    from sitl.analysis.continuous import run_continuous
    from sitl.run.inprocess import run_inprocess

    cfg = ControllerConfig(surface_limit_rad=None)
    differences = []
    ref = None
    for rate in (100.0, 200.0):
        sc = dataclasses.replace(seed_scenario, uncertainty_scale=1.0, duration_s=200.0, evaluation_start_s=150.0,
                                 control_rate_hz=rate, internal_step_s=min(0.01, 1.0 / rate))
        discrete = run_inprocess(sc, small_points, controller="rd2", actuator_tau_s=tau, controller_config=cfg,
                                 linear_plant=True)
        assert not discrete.summary["diverged"]
        if ref is None:
            ref = run_continuous(sc, discrete.controller, "rd2", tau, rtol=1e-7, atol=1e-9, linear_plant=True)
        az = discrete.trace["az"][::int(round(rate / 100.0))]
        n = min(ref["az"].size, az.size)
        differences.append(float(np.sqrt(np.mean((ref["az"][:n] - az[:n]) ** 2))))
    late = ref["time_s"] >= 150.0
    assert float(np.sqrt(np.mean((ref["az"] - ref["az_cmd"])[late] ** 2))) < 0.3   # the reference tracks
    assert differences[0] < 0.3 and differences[1] < differences[0] / 1.6, differences


def _trim10():
    return trim(10.0)


def test_seed_actuator_form_keeps_the_input_coefficient_nominal():
    """vfa-model.md / seed eq. (9): du_p/dt = -(1/tau) u_p + c u, DC gain tau c; unity DC: tau du_p/dt = u - u_p."""
    tp = _trim10()
    command = list(tp.input)
    command[1] += 0.01
    gains = {}
    for model in ("seed", "unity-dc"):
        plant = Plant(tp, PlantConfig(actuator=ActuatorConfig(time_constant_s=(4.0, 4.0), model=model)))
        plant.set_command(command)
        gains[model] = plant._rates(plant.state, 0.0)[7] / 0.01       # initial slope per unit command
    assert gains["seed"] == pytest.approx(1.0)          # c = 1 / tau_nominal = 1
    assert gains["unity-dc"] == pytest.approx(0.25)     # 1 / tau
    with pytest.raises(PlantConfigError, match="actuator.model"):
        Plant(tp, PlantConfig(actuator=ActuatorConfig(model="linear")))


def test_seed_actuator_form_holds_its_position_limit():
    """Seed form: the DC gain is tau c, so clipping the command alone would let the surface pass its
    stop; the state is held at the limit (simulator/plant.py)."""
    tp = _trim10()
    limit = math.radians(5.0)
    plant = Plant(tp, PlantConfig(actuator=ActuatorConfig(time_constant_s=(4.0, 4.0), model="seed",
                                                          position_limit_rad=limit)))
    command = list(tp.input)
    command[1] = limit - 1e-3                      # inside the limit, but tau c = 4 times it at DC
    plant.advance(command, 30.0)
    surface = tp.input[1] + plant.actuator_state[0]
    assert limit - 1e-3 < surface <= limit + 1e-4, math.degrees(surface)


def test_linear_plant_agrees_with_the_nonlinear_plant_near_trim():
    tp = _trim10()
    cfg = PlantConfig(uncertainty=UncertaintyConfig.seed(0.25))
    nonlinear, linear = Plant(tp, cfg), LinearPlant(tp, cfg)
    command = list(tp.input)
    command[2] += 1e-4
    for plant in (nonlinear, linear):
        plant.advance(command, 2.0)
    assert linear.vertical_acceleration() == pytest.approx(nonlinear.vertical_acceleration(), rel=2e-3, abs=1e-7)
    np.testing.assert_allclose(linear.state, nonlinear.state, rtol=1e-6, atol=1e-8)


def test_e_modification_leaks_towards_nominal_and_the_dead_zone_stops_adaptation(small_points):
    rng = np.random.default_rng(5)
    point = small_points[2]
    g = Rd2Stacked.from_gains(point.rd2)
    n, m = point.rd2.B2.shape
    p = point.rd2.C.shape[0]
    st, y, z = _busy_state(point, rng)
    weights = trapezoid_weights(4, H)
    points = np.repeat(st.xi[None, :], 5, axis=0)
    base = AdaptationConfig(modification="none")
    rows = rd2_gamma_rows(base, n, m)
    args = (points, y, g.out_map[:p], g.error_map[p:], weights, rows, n, m, st.psi_lambda, st.psi_m)
    plain, _, _ = rd2_period_update(*args, base)
    leaky, _, _ = rd2_period_update(*args, dataclasses.replace(base, modification="e-modification", sigma=0.5))
    nominal = Rd2State.nominal(n, m, p).psi_lambda
    assert np.linalg.norm(leaky - nominal) < np.linalg.norm(plain - nominal)
    dead, _, _ = rd2_period_update(*args, dataclasses.replace(base, modification="dead-zone", dead_zone=1e3))
    np.testing.assert_array_equal(dead, st.psi_lambda)
    with pytest.raises(ValueError, match="adaptation.modification"):
        AdaptationConfig(modification="leaky").validate()


def _scenario(extra: str) -> dict:
    import tomllib

    return tomllib.loads('[scenario]\nduration_s = 10.0\n[trim]\neta_deg = 10.0\n' + extra)


def test_scenario_format_matrices_and_actuator_model():
    sc = parse_scenario(_scenario('[actuator]\nmodel = "unity-dc"\n[uncertainty]\n'
                                  'theta_p = [[0, 1, 0, 0, 0, 0], [0, 0, 0, 0, 2, 0]]\n'
                                  'lambda = [[0.5, 0], [0, 0.5]]\n'))
    assert sc.actuator_model == "unity-dc"
    assert sc.uncertainty_theta_p_t[1][4] == 2.0 and sc.uncertainty_lambda == ((0.5, 0.0), (0.0, 0.5))
    assert parse_scenario(_scenario("")).actuator_model == "seed"
    with pytest.raises(ScenarioError, match="actuator.model"):
        parse_scenario(_scenario('[actuator]\nmodel = "fast"\n'))
    with pytest.raises(ScenarioError, match=r"uncertainty.theta_p must be a 2x6"):
        parse_scenario(_scenario("[uncertainty]\ntheta_p = [[0, 1], [0, 0]]\n"))
    with pytest.raises(ScenarioError, match=r"uncertainty.lambda\[1\]\[0\] must be a finite number"):
        parse_scenario(_scenario('[uncertainty]\nlambda = [[1, 0], ["x", 1]]\n'))
    with pytest.raises(ScenarioError, match="give one"):
        parse_scenario(_scenario("[uncertainty]\nlambda = [[1, 0], [0, 1]]\nlambda_star = [[1, 0], [0, 1]]\n"))


def test_assumption_six_is_checked_per_scenario(seed_scenario):
    cfg = AdaptationConfig()
    seed = check_assumptions(seed_scenario, 4.0, cfg)
    assert seed["holds"], seed                               # seed form: Lambda_eff = Lambda*, ||.|| = 1.38
    assert seed["lambda_eff_norm"] < 2.0 < seed["ideal_lambda_estimate_norm_fro"] < cfg.lambda_max
    unity = check_assumptions(dataclasses.replace(seed_scenario, actuator_model="unity-dc"), 4.0, cfg)
    assert unity["ideal_lambda_estimate_norm_fro"] == pytest.approx(4.0 * seed["ideal_lambda_estimate_norm_fro"])
    lost = dataclasses.replace(seed_scenario, actuator_model="unity-dc", uncertainty_lambda=((0.05, 0.0), (0.0, 0.05)))
    result = check_assumptions(lost, 4.0, cfg)                # ideal estimate 80 I: outside the ball
    assert not result["holds"] and not result["checks"]["ideal_lambda_estimate_inside_ball"]
    flipped = dataclasses.replace(seed_scenario, uncertainty_lambda=((0.0, 1.0), (1.0, 0.0)))
    assert not check_assumptions(flipped, 1.5, cfg)["checks"]["lambda_eff_positive_definite"]


def test_substep_count_is_the_smallest_with_h_sub_lambda_at_most_one(small_points):
    """control-design.md: h_sub |lambda_max| <= 1, lambda_max the fastest eigenvalue of each law's
    linear part over the table; an explicit count overrides it; a bad count is refused."""
    from fsw.control.laws import rd1_linear_part

    fc = FlightController(small_points, ControllerConfig(engine="python"))
    for n_sub, linear_part, gains in ((fc.substeps[0], rd2_linear_part, "rd2"), (fc.substeps[1], rd1_linear_part,
                                                                                  "rd1")):
        lam = max(np.max(np.abs(np.linalg.eigvals(linear_part(getattr(pt, gains))[0]))) for pt in small_points)
        assert (H / n_sub) * lam <= 1.0 < (H / (n_sub - 1)) * lam, (gains, n_sub, lam)
    assert FlightController(small_points, ControllerConfig(engine="python", law_substeps=3)).substeps == (3, 3)
    with pytest.raises(ValueError, match="law_substeps"):
        FlightController(small_points, ControllerConfig(engine="python", law_substeps=0))


def test_a_non_adapting_period_is_one_exact_step(small_points):
    """Frozen adaptation: the sub-step ZOH composed over the period equals the full-step ZOH."""
    from fsw.control.laws import rd1_linear_part

    fc = FlightController(small_points, ControllerConfig(engine="python"))
    for linear_part, gains, n_sub in ((rd2_linear_part, "rd2", fc.substeps[0]), (rd1_linear_part, "rd1",
                                                                                  fc.substeps[1])):
        f, g = linear_part(getattr(small_points[1], gains))
        phi, gam = zoh(f, g, H)
        phi_sub, gam_sub = zoh(f, g, H / n_sub)
        rng = np.random.default_rng(2)
        x0, v = rng.standard_normal(f.shape[0]), rng.standard_normal(g.shape[1])
        points = np.empty((n_sub + 1, f.shape[0]))
        propagate(phi_sub, gam_sub @ v, x0, points)
        np.testing.assert_allclose(points[-1], phi @ x0 + gam @ v, rtol=1e-9, atol=1e-12)
