"""Gain-table build: the design over a dihedral grid (control-design.md "Gain scheduling").

At each eta on the grid, trim and linearize the simulator model, assemble the design model, run
the relative-degree-two design (`rd2`) and the relative-degree-one design (`rd1`), choose epsilon by
the policy of `DesignParams`, certify every point (Lemma 1; a failure stops the build) and compute
the baseline margins. The result is a `fsw.gain_table.GainTable`: the file format, its content
hash, the validating loader and the point classes are the runtime contract of `fsw.gain_table`.
"""

from __future__ import annotations

import datetime as _dt
import platform
import time
from collections.abc import Callable
from dataclasses import replace
from typing import Any

import numpy as np

from fsw.control.laws import Rd1Gains, Rd2Gains
from fsw.design.adaptation_rates import design_adaptation
from fsw.design.design_model import (
    DESIGN_STATE_NAMES,
    MEASURED_OUTPUT_NAMES,
    TRACKED_OUTPUT_NAMES,
    vfa_design_model,
)
from fsw.design.errors import DesignCheckError
from fsw.design.margins import baseline_margins
from fsw.design.parameters import DesignParams
from fsw.design.rd1 import Rd1Design, finalize_rd1, prepare_rd1
from fsw.design.rd2 import Rd2Design, finalize_rd2, prepare_rd2
from fsw.design.transient import choose_min_transient_epsilon
from fsw.design.uncertainty import seed_lemma_one_cases
from fsw.gain_table import FORMAT_VERSION, GainPoint, GainTable, frozen_array, table_to_document


def _rd1_gains(design: Rd1Design) -> Rd1Gains:
    st = design.structure
    return Rd1Gains(
        A=frozen_array(st.model.a), B=frozen_array(st.model.b), Bz=frozen_array(st.model.bz),
        C=frozen_array(st.model.c), K=frozen_array(st.baseline.k), L=frozen_array(design.l_gain),
        S_m=frozen_array(design.s_m),
        Bs=frozen_array(st.squaring.b_s), Bbar=frozen_array(st.bbar), Cz=frozen_array(st.model.cz),
        Dz=frozen_array(st.model.dz), S=frozen_array(st.s), Rinv=frozen_array(design.rinv),
        P_kyp=frozen_array(design.certificate.p_matrix), zeros=frozen_array(st.squaring.zeros),
        crm_poles=frozen_array(np.sort_complex(design.certificate.crm_poles)), epsilon=design.epsilon,
        epsilon_min=st.epsilon_min, spr_margin=design.certificate.spr_margin,
    )


def _rd2_gains(design: Rd2Design) -> Rd2Gains:
    st = design.structure
    mdl = st.model
    return Rd2Gains(
        A=frozen_array(mdl.a), B2=frozen_array(mdl.b2), Bz=frozen_array(mdl.bz), C=frozen_array(mdl.c),
        K=frozen_array(st.baseline.k), L=frozen_array(design.l_gain), S=frozen_array(st.s),
        S2=frozen_array(design.s2), Rinv=frozen_array(design.rinv), a1_1=st.params.a1_1, a1_0=st.params.a1_0,
        B1=frozen_array(mdl.b1), Cz=frozen_array(mdl.cz), Dz=frozen_array(mdl.dz), Bs1=frozen_array(st.squaring.b_s),
        Bbar=frozen_array(st.bbar), P_kyp=frozen_array(design.certificate.p_matrix),
        zeros=frozen_array(st.squaring.zeros), zeros_Bbar=frozen_array(st.zeros_bbar),
        crm_poles=frozen_array(np.sort_complex(design.certificate.crm_poles)), epsilon=design.epsilon,
        epsilon_min=st.epsilon_min, epsilon_min_nominal=st.epsilon_min_nominal,
        epsilon_min_seed_uncertainty=float(st.epsilon_min_uncertain), spr_margin=design.certificate.spr_margin,
        tau_nominal_s=mdl.tau_nominal,
    )


def _gain_point(eta_deg: float, trim_state: np.ndarray, trim_input: np.ndarray, rd2: Rd2Design,
                rd1: Rd1Design) -> GainPoint:
    rd2_gains = _rd2_gains(rd2)
    return GainPoint(
        eta_deg=float(eta_deg), trim_state=frozen_array(trim_state), trim_input=frozen_array(trim_input),
        y_scale=frozen_array(rd2.structure.model.y_scale), rd2=rd2_gains, rd1=_rd1_gains(rd1),
        baseline_margins=baseline_margins(rd2_gains).summary(), lemma1_seed_uncertainty=rd2.lemma_one_results,
    )


def choose_epsilons(epsilon_mins: list[float], params: DesignParams) -> list[float]:
    """Epsilon per point by the policy of `DesignParams` (see `spr` and docs/design.md)."""
    if params.epsilon_policy == "fixed":
        return [float(params.epsilon_fixed)] * len(epsilon_mins)  # type: ignore[arg-type]
    if params.epsilon_policy == "per_point":
        return [params.epsilon_margin * e for e in epsilon_mins]
    uniform = params.epsilon_margin * max(epsilon_mins)
    return [uniform] * len(epsilon_mins)


def default_airframe() -> Any:
    """The airframe `build_gain_table` designs for when it is given none (the simulator's default)."""
    from simulator.params import load_params

    return load_params()


def build_gain_table(params: DesignParams | None = None, airframe: Any | None = None,
                     progress: Callable[[str], None] | None = None) -> GainTable:
    """Design every grid point; any failed check raises `DesignCheckError` naming the point."""
    from simulator.trim import linearize, trim

    params = params or DesignParams()
    airframe = airframe or default_airframe()
    started = time.perf_counter()
    prepared = []
    for eta in params.eta_grid_deg():
        try:
            trim_point = trim(eta, speed_ft_s=params.speed_ft_s, altitude_ft=params.altitude_ft,
                              alpha_deg=params.alpha_deg, params=airframe)
            lin = linearize(trim_point)
            model = vfa_design_model(lin.A, lin.B, lin.C_az, lin.D_az, trim_point.speed_ft_s,
                                     params.tau_nominal_s, params.scale_az_by_speed)
            cases = seed_lemma_one_cases(model.n_p, model.m, model.cz.shape[0], params.lemma1_tau_cases_s,
                                         params.lemma1_theta_scale, params.tau_nominal_s)
            rd2 = prepare_rd2(model, params, cases, name=f"eta = {eta:g} deg rd2")
            rd1 = prepare_rd1(model, params, name=f"eta = {eta:g} deg rd1")
        except (DesignCheckError, ValueError) as exc:
            raise DesignCheckError(f"gain table point eta = {eta:g} deg: {exc}") from exc
        prepared.append((eta, trim_point, rd2, rd1))
        if progress:
            progress(f"eta = {eta:5.2f} deg: rd2 epsilon_min = {rd2.epsilon_min:.4g}, "
                     f"rd1 epsilon_min = {rd1.epsilon_min:.4g}")
    selection = None
    if params.epsilon_policy == "min_transient":
        def finalize(structure, epsilon: float, index: int) -> Rd2Design:
            eta = prepared[index][0]
            try:
                return finalize_rd2(structure, epsilon, name=f"eta = {eta:g} deg rd2")
            except DesignCheckError as exc:
                raise DesignCheckError(f"gain table point eta = {eta:g} deg: {exc}") from exc

        selection = choose_min_transient_epsilon([p[2] for p in prepared], params, finalize)
        eps_rd2 = [selection.epsilon] * len(prepared)
        rd2_designs = list(selection.designs)
        # the rd1 comparison design has no such measure here: it keeps the "uniform" rule
        eps_rd1 = choose_epsilons([p[3].epsilon_min for p in prepared], replace(params, epsilon_policy="uniform"))
    else:
        eps_rd2 = choose_epsilons([p[2].epsilon_min for p in prepared], params)
        eps_rd1 = choose_epsilons([p[3].epsilon_min for p in prepared], params)
        rd2_designs = [None] * len(prepared)
    points = []
    for (eta, trim_point, rd2_structure, rd1_structure), e2, e1, rd2_design in zip(
            prepared, eps_rd2, eps_rd1, rd2_designs, strict=True):
        try:
            rd2 = rd2_design or finalize_rd2(rd2_structure, e2, name=f"eta = {eta:g} deg rd2")
            rd1 = finalize_rd1(rd1_structure, e1, name=f"eta = {eta:g} deg rd1")
            points.append(_gain_point(eta, trim_point.state, trim_point.input, rd2, rd1))
        except DesignCheckError as exc:
            raise DesignCheckError(f"gain table point eta = {eta:g} deg: {exc}") from exc
    adaptation, adaptation_rule = design_adaptation(points, params)   # project issue 23
    points = [replace(point, adaptation=adaptation) for point in points]
    elapsed = time.perf_counter() - started
    uniform = params.epsilon_policy != "per_point"
    table_params = {
        "a1_1": params.a1_1, "a1_0": params.a1_0, "tau_nominal_s": params.tau_nominal_s,
        "epsilon": eps_rd2[0] if uniform else None, "epsilon_rd1": eps_rd1[0] if uniform else None,
        "epsilon_policy": params.epsilon_policy, "epsilon_margin": params.epsilon_margin,
        "epsilon_basis": params.epsilon_basis,
        "s_choice": params.s_choice, "bs1_variant": params.bs1_variant,
        "lemma1_theta_scale": params.lemma1_theta_scale, "lemma1_tau_cases_s": list(params.lemma1_tau_cases_s),
        "epsilon_selection": None if selection is None else {
            **selection.summary(),
            "per_point": [{"eta_deg": eta, **measure.summary()}
                          for (eta, *_), measure in zip(prepared, selection.per_point, strict=True)],
        },
        "zero_margin": params.zero_margin, "lambda_max": params.lambda_max, "psi_max": params.psi_max,
        "design_state_names": list(DESIGN_STATE_NAMES), "measured_output_names": list(MEASURED_OUTPUT_NAMES),
        "tracked_output_names": list(TRACKED_OUTPUT_NAMES),
        "y_scaling": "y = y_scale * [q, w_eta, w_Az]; y_scale = [1, 1, 1/V0]" if params.scale_az_by_speed
        else "y = [q, w_eta, w_Az] (unscaled)",
        "eta_grid_deg": params.eta_grid_deg(),
        "adaptation": adaptation.to_dict(),
        "adaptation_rule": adaptation_rule,
    }
    import scipy

    provenance = {
        "design_params": params.to_dict(),
        "model_params": airframe.to_dict(),
        "flight_condition": {"speed_ft_s": params.speed_ft_s, "altitude_ft": params.altitude_ft,
                             "alpha_deg": params.alpha_deg},
        "generator": "fsw.design.gain_table.build_gain_table",
        "software": {"python": platform.python_version(), "numpy": np.__version__, "scipy": scipy.__version__},
    }
    build_info = {"created_utc": _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds"),
                  "build_seconds": round(elapsed, 3)}
    table = GainTable(format_version=FORMAT_VERSION, params=table_params, provenance=provenance,
                      build_info=build_info, points=tuple(points))
    document = table_to_document(table)
    return GainTable(format_version=FORMAT_VERSION, params=table_params, provenance=document["provenance"],
                     build_info=build_info, points=tuple(points))
