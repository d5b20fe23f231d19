"""The seed's simulation study (Sec. V, Figs. 1-3): three controllers x two true actuator time
constants on the nonlinear VFA, a table, Fig. 1/2-style plots and the snapshot margins (Fig. 3)
at t = 0 and at the end of each rd2 run. One command regenerates everything:

    vfa-sitl study --out docs/study
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np

from fsw.design.gain_table import GainTable
from fsw.design.margins import snapshot_margins
from proto.scenario import Scenario
from sitl.inprocess import run_inprocess
from sitl.plots import plot_adaptation, plot_tracking

CONTROLLERS = ("baseline", "rd1", "rd2")
TAUS_S = (1.5, 4.0)


def _margins_json(m) -> dict:
    return {"stable": bool(m.closed_loop_stable), "max_real": float(m.closed_loop_max_real),
            "alpha": float(m.alpha), "beta": float(m.beta),
            "gain_margin_db": [float(x) for x in m.formulas.gain_margin_db],
            "phase_margin_deg": float(m.formulas.phase_margin_deg)}


def snapshot(table: GainTable, scenario: Scenario, tau_s: float, psi_lambda: np.ndarray, psi_m: np.ndarray) -> dict:
    """Seed Fig. 3: the uncertain LTI plant at the scenario's trim with frozen adaptive parameters."""
    point = min(table.points, key=lambda p: abs(p.eta_deg - scenario.eta0_deg))
    theta = scenario.uncertainty_scale * np.asarray(scenario.uncertainty_theta_p_t)
    m = snapshot_margins(point, theta, np.asarray(scenario.uncertainty_lambda), np.array([tau_s, tau_s]),
                         psi_lambda, psi_m)
    return {"eta_deg": point.eta_deg, **_margins_json(m)}


def run_study(scenario: Scenario, table: GainTable, points, out_dir: Path, progress: bool = True) -> dict:
    out_dir.mkdir(parents=True, exist_ok=True)
    rows = []
    traces: dict[float, dict[str, dict]] = {tau: {} for tau in TAUS_S}
    snapshots = {}
    for tau in TAUS_S:
        for ctrl in CONTROLLERS:
            if progress:
                print(f"study: {ctrl:8s} tau = {tau} s ...", file=sys.stderr, flush=True)
            res = run_inprocess(scenario, points, controller=ctrl, actuator_tau_s=tau)
            rows.append(res.summary)
            traces[tau][ctrl] = res.trace
            if progress:
                s = res.summary
                print(f"       diverged={s['diverged']} az_rms={s['az_rms_error']:.3f} "
                      f"eta_max={s['eta_max_error_deg']:.3f} deg az_peak={s['az_peak_error']:.3f} "
                      f"({s['wall_time_s']:.1f} s)", file=sys.stderr, flush=True)
            if ctrl == "rd2":
                st = res.controller.rd2_state
                n, m, p = res.controller.n, res.controller.m, res.controller.p
                psi0 = np.zeros((m + 2 * n, m))
                psi0[:m] = np.eye(m)
                snapshots[str(tau)] = {
                    "t0": snapshot(table, scenario, tau, psi0, np.zeros((p, m))),
                    "end": {"time_s": res.summary["sim_time_s"],
                            **snapshot(table, scenario, tau, st.psi_lambda, st.psi_m)},
                }
        plot_tracking(traces[tau], out_dir / f"fig1-tau{tau:g}.png",
                      f"{scenario.name}: eta and A_z, true actuator tau = {tau:g} s")
        plot_adaptation({"rd2": traces[tau]["rd2"], "rd1": traces[tau]["rd1"]}, out_dir / f"fig2-tau{tau:g}.png",
                        f"adaptive parameter norms, tau = {tau:g} s")
    result = {"scenario": scenario.name, "uncertainty_scale": scenario.uncertainty_scale,
              "gain_table_sha256": table.content_sha256, "runs": rows, "snapshot_margins": snapshots,
              "findings": findings(rows)}
    (out_dir / "study.json").write_text(json.dumps(result, indent=2, allow_nan=True))
    (out_dir / "study.md").write_text(markdown_table(result))
    return result


def _row(rows, ctrl, tau):
    return next(r for r in rows if r["controller"] == ctrl and r["actuator_tau_s"] == tau)


def findings(rows: list[dict]) -> dict:
    """The issue's targets and the seed's three findings, evaluated on this run."""
    out = {}
    for tau in TAUS_S:
        rd2, base, rd1 = _row(rows, "rd2", tau), _row(rows, "baseline", tau), _row(rows, "rd1", tau)
        rd2_ok = (not rd2["diverged"]) and rd2["az_rms_error"] <= 0.3 and rd2["eta_max_error_deg"] <= 1.0
        base_worse = base["diverged"] or (base["az_rms_error"] >= 3 * rd2["az_rms_error"])
        out[f"tau{tau:g}"] = {"rd2_meets_targets": bool(rd2_ok), "baseline_fails_or_3x": bool(base_worse),
                              "rd1_tracks": bool(not rd1["diverged"] and rd1["az_rms_error"] <= 0.3)}
    rd2_4, rd1_4 = _row(rows, "rd2", 4.0), _row(rows, "rd1", 4.0)
    out["tau4_rd2_peak_below_rd1"] = bool(rd2_4["az_peak_error"] < rd1_4["az_peak_error"] or
                                          (rd1_4["diverged"] and not rd2_4["diverged"]))
    return out


def markdown_table(result: dict) -> str:
    lines = [f"# Seed study: {result['scenario']} (uncertainty scale {result['uncertainty_scale']})", "",
             f"Gain table sha256 `{result['gain_table_sha256']}`", "",
             "| controller | tau (s) | diverged | az_rms_error (ft/s^2) | eta_max_error (deg) | az_peak_error (ft/s^2) "
             "| sim time (s) |", "|---|---|---|---|---|---|---|"]
    for r in result["runs"]:
        lines.append(f"| {r['controller']} | {r['actuator_tau_s']:g} | {r['diverged']} | {r['az_rms_error']:.3f} | "
                     f"{r['eta_max_error_deg']:.3f} | {r['az_peak_error']:.3f} | {r['sim_time_s']:.1f} |")
    lines += ["", "Snapshot margins of the rd2 loop (seed Fig. 3):", "",
              "| tau (s) | when | stable | max Re | gain margin (dB) | phase margin (deg) |",
              "|---|---|---|---|---|---|"]
    for tau, snaps in result["snapshot_margins"].items():
        for when, s in snaps.items():
            gm = s["gain_margin_db"]
            lines.append(f"| {tau} | {when} | {s['stable']} | {s['max_real']:+.3f} | [{gm[0]:.1f}, {gm[1]:.1f}] | "
                         f"{s['phase_margin_deg']:.1f} |")
    lines += ["", "Findings: `" + json.dumps(result["findings"]) + "`", ""]
    return "\n".join(lines)
