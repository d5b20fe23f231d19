"""The seed's simulation study (Sec. V, Figs. 1-3): three controllers x two true actuator time
constants on the nonlinear VFA at the paper's Fig. 1 uncertainty (scenarios/seed-fig1.toml, issue 23), a
table, Fig. 1/2-style plots, the snapshot margins (Fig. 3) at t = 0 and at the end of each rd2 run, and
the targets evaluated; the same at the margin-calibrated scale (seed-fig1-calibrated.toml); rd1 at its
best rates of the adaptation sweep (the fair comparison); then the three controllers on the
effectiveness-loss and multi-trim scenarios. One command
regenerates everything:

    vfa-sitl study --out docs/study
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np

from fsw.design.margins import LoopMargins, plot_margins, snapshot_margins
from fsw.gain_table import GainTable
from ground.plots import plot_adaptation, plot_tracking
from proto.adaptation import merge_overrides
from proto.channels import CONTROLLER_MODES
from proto.engines import DEFAULT_ENGINE
from proto.scenario import Scenario
from sitl.analysis.metrics import json_safe, tracks
from sitl.run.inprocess import run_inprocess

CONTROLLERS = CONTROLLER_MODES   # the study flies every controller mode, in their order
TAUS_S = (1.5, 4.0)


def _margins_json(m: LoopMargins) -> dict:
    return {"stable": bool(m.closed_loop_stable), "max_real": float(m.closed_loop_max_real),
            "alpha": float(m.alpha), "beta": float(m.beta),
            "gain_margin_db": [float(x) for x in m.formulas.gain_margin_db],
            "phase_margin_deg": float(m.formulas.phase_margin_deg)}


def snapshot(table: GainTable, scenario: Scenario, tau_s: float, psi_lambda: np.ndarray,
             psi_m: np.ndarray) -> tuple[dict, LoopMargins]:
    """Seed Fig. 3: the uncertain LTI plant at the scenario's trim with frozen adaptive parameters."""
    point = min(table.points, key=lambda p: abs(p.eta_deg - scenario.eta0_deg))
    theta = scenario.uncertainty_scale * np.asarray(scenario.uncertainty_theta_p_t)
    m = snapshot_margins(point.rd2, theta, np.asarray(scenario.uncertainty_lambda), np.array([tau_s, tau_s]),
                         psi_lambda, psi_m, actuator_model=scenario.actuator_model)
    return {"eta_deg": point.eta_deg, **_margins_json(m)}, m


def _progress(label: str, summary: dict) -> None:
    state = (f"DIVERGED at {summary['diverged_at_s']:.1f} s" if summary["diverged"] else
             f"az_rms={summary['az_rms_error']:.3f} eta_max={summary['eta_max_error_deg']:.3f} deg "
             f"az_peak={summary['az_peak_error']:.3f}")
    print(f"study: {label}: {state} ({summary['wall_time_s']:.1f} s)", file=sys.stderr, flush=True)


def run_controllers(scenario: Scenario, points, tau_s: float | None, progress: bool,
                    engine: str = DEFAULT_ENGINE) -> tuple[list[dict], dict]:
    rows, traces = [], {}
    for ctrl in CONTROLLERS:
        res = run_inprocess(scenario, points, controller=ctrl, actuator_tau_s=tau_s, engine=engine)
        rows.append(res.summary)
        traces[ctrl] = res
        if progress:
            _progress(f"{scenario.name} {ctrl:8s} tau {res.summary['actuator_tau_s']:g} s", res.summary)
    return rows, traces


def fly_with_margins(scenario: Scenario, table: GainTable, points, out_dir: Path, progress: bool, engine: str,
                     prefix: str = "") -> tuple[list[dict], dict]:
    """The three controllers at both taus, Figs. 1-2 (``{prefix}fig1-tau*.png``, ``fig2``) and the rd2
    snapshot margins at t = 0 and at the end (Fig. 3, ``{prefix}fig3-tau*.png``)."""
    rows = []
    snapshots: dict[str, dict] = {}
    for tau in TAUS_S:
        tau_rows, results = run_controllers(scenario, points, tau, progress, engine)
        rows += tau_rows
        plot_tracking({c: r.trace for c, r in results.items()}, out_dir / f"{prefix}fig1-tau{tau:g}.png",
                      f"{scenario.name}: eta and A_z, true actuator tau = {tau:g} s")
        plot_adaptation({"rd2": results["rd2"].trace, "rd1": results["rd1"].trace},
                        out_dir / f"{prefix}fig2-tau{tau:g}.png",
                        f"{scenario.name}: adaptive parameter norms, tau = {tau:g} s")
        fc = results["rd2"].controller
        psi0 = np.zeros((fc.m + 2 * fc.n, fc.m))
        psi0[:fc.m] = np.eye(fc.m)
        t0, m0 = snapshot(table, scenario, tau, psi0, np.zeros((fc.p, fc.m)))
        end, m_end = snapshot(table, scenario, tau, fc.rd2_state.psi_lambda, fc.rd2_state.psi_m)
        state = fc.rd2_state
        estimates = {"lambda": state.psi_lambda[:fc.m].tolist(),
                     "psi1_norm": float(np.linalg.norm(state.psi_lambda[fc.m:fc.m + fc.n])),
                     "psi2_norm": float(np.linalg.norm(state.psi_lambda[fc.m + fc.n:])),
                     "psi_m_norm": float(np.linalg.norm(state.psi_m))}
        snapshots[f"{tau:g}"] = {"t0": t0, "end": {"time_s": results["rd2"].summary["sim_time_s"], **end,
                                                   "estimates": estimates}}
        plot_margins({"t = 0 (nominal estimates)": m0,
                      f"t = {results['rd2'].summary['sim_time_s']:.0f} s (rd2 estimates)": m_end},
                     str(out_dir / f"{prefix}fig3-tau{tau:g}.png"),
                     f"snapshot loop margins, {scenario.name}, tau = {tau:g} s (seed Fig. 3)")
    return rows, snapshots


def run_study(scenario: Scenario, table: GainTable, points, out_dir: Path, progress: bool = True,
              extra_scenarios: tuple[Scenario, ...] = (), engine: str = DEFAULT_ENGINE,
              margin_scenarios: tuple[Scenario, ...] = (), rd1_override: tuple = ()) -> dict:
    """The study; ``engine``: ``sitl.run.inprocess.run_inprocess``'s ("compiled", or "python", the reference).
    ``margin_scenarios`` fly like the main one (Figs. 1-3 with the scenario name as a prefix; the
    margin-calibrated scale); ``rd1_override`` (proto.adaptation) flies rd1 again on the main scenario at
    those rates (the fair comparison: rd1 at its best rates of the sweep, docs/study/adaptation-sweep/)."""
    out_dir.mkdir(parents=True, exist_ok=True)
    rows, snapshots = fly_with_margins(scenario, table, points, out_dir, progress, engine)
    margin_studies = []
    for extra in margin_scenarios:
        extra_rows, extra_snaps = fly_with_margins(extra, table, points, out_dir, progress, engine,
                                                   prefix=f"{extra.name}-")
        margin_studies.append({"scenario": extra.name, "uncertainty_scale": extra.uncertainty_scale,
                               "description": extra.description, "runs": extra_rows,
                               "snapshot_margins": extra_snaps})
    fair = []
    if rd1_override:
        from dataclasses import replace

        tuned = replace(scenario, adaptation=merge_overrides(scenario.adaptation, rd1_override, "rd1 override"))
        for tau in TAUS_S:
            res = run_inprocess(tuned, points, controller="rd1", actuator_tau_s=tau, engine=engine)
            fair.append(res.summary)
            if progress:
                _progress(f"{scenario.name} rd1 {dict(rd1_override)} tau {tau:g} s", res.summary)
    others = []
    for extra in extra_scenarios:
        extra_rows, results = run_controllers(extra, points, None, progress, engine)
        plot_tracking({c: r.trace for c, r in results.items()}, out_dir / f"{extra.name}.png",
                      f"{extra.name}: eta and A_z, true actuator tau = {extra.actuator_tau_s[0]:g} s")
        others.append({"scenario": extra.name, "description": extra.description, "runs": extra_rows})
    result = {"scenario": scenario.name, "uncertainty_scale": scenario.uncertainty_scale,
              "actuator_model": scenario.actuator_model, "gain_table_sha256": table.content_sha256,
              "adaptation": table.adaptation.to_dict(), "adaptation_rule": table.params.get("adaptation_rule"),
              "runs": rows, "snapshot_margins": snapshots, "targets": targets(rows, snapshots),
              "margin_studies": margin_studies,
              "rd1_best_rates": {"override": dict(rd1_override), "runs": fair}, "other_scenarios": others}
    (out_dir / "study.json").write_text(json.dumps(json_safe(result), indent=2))
    (out_dir / "study.md").write_text(markdown_table(result))
    return result


def _row(rows, ctrl, tau):
    return next(r for r in rows if r["controller"] == ctrl and r["actuator_tau_s"] == tau)


def targets(rows: list[dict], snapshots: dict) -> dict:
    """The issue's targets, each True or False on this run."""
    out: dict[str, bool] = {}
    for tau in TAUS_S:
        rd2, base = _row(rows, "rd2", tau), _row(rows, "baseline", tau)
        out[f"rd2_tracks_tau{tau:g}"] = tracks(rd2)
        out[f"baseline_fails_tau{tau:g}"] = bool(
            base["diverged"] or (not rd2["diverged"] and base["az_rms_error"] >= 3 * rd2["az_rms_error"]))
    out["rd1_tracks_tau1.5"] = tracks(_row(rows, "rd1", 1.5))
    rd2_4, rd1_4 = _row(rows, "rd2", 4.0), _row(rows, "rd1", 4.0)
    out["rd2_peak_below_rd1_tau4"] = bool((rd1_4["diverged"] and not rd2_4["diverged"]) or
                                          (not rd2_4["diverged"] and rd2_4["az_peak_error"] < rd1_4["az_peak_error"]))
    for tau, snap in snapshots.items():
        t0, end = snap["t0"], snap["end"]
        out[f"adaptation_improves_margins_tau{tau}"] = bool(
            end["stable"] and (not t0["stable"] or end["phase_margin_deg"] > t0["phase_margin_deg"]))
    return out


def _run_line(r: dict) -> str:
    if r["diverged"]:
        return (f"| {r['controller']} | {r['actuator_tau_s']:g} | yes, at {r['diverged_at_s']:.1f} s | - | - | - | - |")
    return (f"| {r['controller']} | {r['actuator_tau_s']:g} | no | {r['az_rms_error']:.3f} | "
            f"{r['eta_max_error_deg']:.3f} | {r['az_peak_error']:.3f} | {r['eta_peak_error_deg']:.3f} |")


HEADER = ["| controller | tau (s) | diverged | az_rms_error (ft/s^2) | eta_max_error (deg) | az_peak_error (ft/s^2) "
          "| eta_peak_error (deg) |", "|---|---|---|---|---|---|---|"]


def _margin_lines(snapshots: dict) -> list[str]:
    lines = ["Snapshot margins of the rd2 loop (seed Fig. 3; the seed: t = 0 [-4.0, 4.6] dB, +-23.8 deg; "
             "after adaptation [-7.9, 12.6] dB, +-41.6 deg); the end estimates' norms:", "",
             "| tau (s) | when | stable | max Re (1/s) | gain margin (dB) | phase margin (deg) | Lambda estimate "
             "| norm Psi_1, Psi_2, Psi_m |", "|---|---|---|---|---|---|---|---|"]
    for tau, snaps in snapshots.items():
        for when, s in snaps.items():
            gm = s["gain_margin_db"]
            gm_text = "-" if None in gm else f"[{gm[0]:.1f}, {gm[1]:.1f}]"
            est = s.get("estimates")
            lam = "I" if est is None else "[" + "; ".join(", ".join(f"{v:.2f}" for v in row)
                                                          for row in est["lambda"]) + "]"
            norms = "0, 0, 0" if est is None else (f"{est['psi1_norm']:.3f}, {est['psi2_norm']:.3f}, "
                                                   f"{est['psi_m_norm']:.3f}")
            lines.append(f"| {tau} | {when} | {s['stable']} | {s['max_real']:+.3f} | {gm_text} | "
                         f"{s['phase_margin_deg']:.1f} | {lam} | {norms} |")
    return lines


def markdown_table(result: dict) -> str:
    adaptation = result.get("adaptation") or {}
    rule = result.get("adaptation_rule") or {}
    lines = [f"# Seed study: {result['scenario']} (uncertainty scale {result['uncertainty_scale']}, actuator model "
             f"{result['actuator_model']})", "", f"Gain table sha256 `{result['gain_table_sha256']}`", ""]
    if adaptation:
        lines += [f"Adaptation (the gain table's, rule {rule.get('rule')!r}, factor rd2 {rule.get('factor_rd2')}, "
                  f"rd1 {rule.get('factor_rd1')}): Gamma_lambda {adaptation['gamma_lambda']:g}, Gamma_psi "
                  f"{adaptation['gamma_psi']:g}, Gamma_m {adaptation['gamma_m']:g} (rd1 "
                  f"{adaptation['rd1_gamma_lambda']:g} / {adaptation['rd1_gamma_psi']:g}), modification "
                  f"{adaptation['modification']!r}, projection "
                  f"||Lambda||_F <= {adaptation['lambda_max']:g}, ||Psi|| <= {adaptation['psi_max']:g}", ""]
    lines += [*HEADER, *(_run_line(r) for r in result["runs"]), "", *_margin_lines(result["snapshot_margins"])]
    lines += ["", "Targets (issue 23, the paper's Fig. 1):", ""] + [f"- {k}: **{v}**"
                                                                  for k, v in result["targets"].items()]
    fair = result.get("rd1_best_rates") or {}
    if fair.get("runs"):
        lines += ["", f"## rd1 at its best rates of the sweep ({fair['override']}; docs/study/adaptation-sweep/)", "",
                  *HEADER, *(_run_line(r) for r in fair["runs"])]
    for study in result.get("margin_studies", []):
        lines += ["", f"## {study['scenario']} (uncertainty scale {study['uncertainty_scale']})", "",
                  study["description"], "", *HEADER, *(_run_line(r) for r in study["runs"]), "",
                  *_margin_lines(study["snapshot_margins"])]
    for other in result["other_scenarios"]:
        lines += ["", f"## {other['scenario']}", "", other["description"], "", *HEADER]
        lines += [_run_line(r) for r in other["runs"]]
    return "\n".join(lines) + "\n"
