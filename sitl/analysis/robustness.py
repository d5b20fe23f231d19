"""Robustness map and sensitivity table (issue 8): many in-process runs of one scenario over a grid.

- ``vfa-sitl map``: uncertainty scale x true actuator tau x controller; diverged or not and the four
  metrics (az_rms_error, eta_max_error_deg, az_peak_error, eta_peak_error_deg) as JSON, a Markdown
  table and a heatmap PNG.
- ``vfa-sitl sensitivity``: the rd2 outcome over the scale for several law sub-step counts and
  robustness modifications: is the outcome monotone in scale and repeatable in the sub-step count?

Runs are independent, so they go to a local process pool (``--workers``, default: the cores); each
run is deterministic, so the table does not depend on the pool. A campaign engine for many machines
is a separate issue (Dask); this is the one-machine study tool.
"""

from __future__ import annotations

import itertools
import json
import math
import os
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, replace
from pathlib import Path

from fsw.control.flight_controller import ControllerConfig
from proto.adaptation import merge_overrides
from proto.channels import CONTROLLER_MODES
from proto.controller_modes import LAW_RD1, controller_mode
from proto.scenario import Scenario
from sitl.analysis.metrics import METRICS, tracks

MAP_SCALES = (0.1, 0.2, 0.3, 0.5, 0.75, 0.95, 1.0)   # 0.3: seed-fig1-calibrated, 0.95: seed-fig1 (Fig. 1)
MAP_TAUS = (1.5, 4.0)
CONTROLLERS = CONTROLLER_MODES   # every controller mode; their order orders a map's columns


@dataclass(frozen=True)
class GridRun:
    """One run of the grid: the scenario with these overrides."""

    controller: str
    tau_s: float
    scale: float
    law_substeps: int | None = None
    modification: str | None = None
    sigma: float | None = None

    def label(self) -> dict:
        return {"controller": self.controller, "actuator_tau_s": self.tau_s, "uncertainty_scale": self.scale,
                "law_substeps": self.law_substeps, "modification": self.modification, "sigma": self.sigma}

    def adaptation_override(self) -> dict:
        """The fields this run sets over the scenario's [adaptation] (None: the gain table's value)."""
        return {name: value for name, value in (("modification", self.modification), ("sigma", self.sigma))
                if value is not None}


def _controller_config(run: GridRun) -> ControllerConfig:
    """The run's controller configuration: the adaptation parameters are the gain table's with the
    scenario's [adaptation] and the run's override (``_run_one``), never a code default (issue 23)."""
    return ControllerConfig(law_substeps=run.law_substeps)


def _run_one(args: tuple[Scenario, list, GridRun]) -> dict:
    from sitl.run.inprocess import run_inprocess

    scenario, points, run = args
    sc = replace(scenario, uncertainty_scale=run.scale,
                 adaptation=merge_overrides(scenario.adaptation, run.adaptation_override(), "grid run"))
    result = run_inprocess(sc, points, controller=run.controller, actuator_tau_s=run.tau_s,
                           controller_config=_controller_config(run), engine="compiled")
    s = result.summary
    row = {**run.label(), "diverged": bool(s["diverged"]), "diverged_at_s": s.get("diverged_at_s"),
           "effective_substeps": s["law_substeps"][1 if controller_mode(run.controller).law == LAW_RD1 else 0],
           "wall_time_s": s["wall_time_s"], "assumptions_hold": s["assumptions"]["holds"]}
    for key in METRICS:
        value = s[key]
        row[key] = None if (value is None or not math.isfinite(value)) else float(value)
    return row


def run_grid(scenario: Scenario, points, runs: list[GridRun], workers: int | None = None,
             progress: bool = True) -> list[dict]:
    """Every run of ``runs``; rows in the order of ``runs``."""
    workers = max(1, workers or os.cpu_count() or 1)
    jobs = [(scenario, points, r) for r in runs]
    rows: list[dict] = []
    t0 = time.perf_counter()
    if workers == 1:
        iterator = map(_run_one, jobs)
        pool = None
    else:
        pool = ProcessPoolExecutor(max_workers=workers)
        iterator = pool.map(_run_one, jobs)
    try:
        for i, row in enumerate(iterator, 1):
            rows.append(row)
            if progress:
                state = f"DIV {row['diverged_at_s']:.0f} s" if row["diverged"] else f"az_rms {row['az_rms_error']:.3f}"
                print(f"[{i:3d}/{len(jobs)}] {row['controller']:8s} tau {row['actuator_tau_s']:g} scale "
                      f"{row['uncertainty_scale']:g} sub {row['effective_substeps']} {row['modification'] or ''}: "
                      f"{state}  ({time.perf_counter() - t0:.0f} s)", file=sys.stderr, flush=True)
    finally:
        if pool is not None:
            pool.shutdown()
    return rows


def map_runs(scales=MAP_SCALES, taus=MAP_TAUS, controllers=CONTROLLERS) -> list[GridRun]:
    return [GridRun(c, t, s) for t, c, s in itertools.product(taus, controllers, scales)]


def _cell(row: dict) -> str:
    if row["diverged"]:
        return f"DIV {row['diverged_at_s']:.0f} s"
    return "/".join(f"{row[k]:.2f}" for k in METRICS)


def map_markdown(rows: list[dict], title: str) -> str:
    scales = sorted({r["uncertainty_scale"] for r in rows})
    cols = sorted({(r["controller"], r["actuator_tau_s"]) for r in rows}, key=lambda k: (k[1], CONTROLLERS.index(k[0])))
    lines = [f"# {title}", "",
             "Cells: az_rms_error (ft/s^2) / eta_max_error (deg) / az_peak_error (ft/s^2) / eta_peak_error (deg), "
             "or DIV at the time the run left the envelope.", "",
             "| scale | " + " | ".join(f"{c} tau {t:g}" for c, t in cols) + " |",
             "|---|" + "---|" * len(cols)]
    for s in scales:
        cells = []
        for c, t in cols:
            row = next(r for r in rows if r["uncertainty_scale"] == s and r["controller"] == c
                       and r["actuator_tau_s"] == t)
            cells.append(_cell(row))
        lines.append(f"| {s:g} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def plot_map(rows: list[dict], path: Path, title: str) -> None:
    """Heatmap of az_rms_error (log colour scale) with diverged cells marked."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np
    from matplotlib.colors import LogNorm

    scales = sorted({r["uncertainty_scale"] for r in rows})
    cols = sorted({(r["controller"], r["actuator_tau_s"]) for r in rows}, key=lambda k: (k[1], CONTROLLERS.index(k[0])))
    grid = np.full((len(scales), len(cols)), np.nan)
    fig, ax = plt.subplots(figsize=(1.3 * len(cols) + 2.5, 0.55 * len(scales) + 2.0))
    for i, s in enumerate(scales):
        for j, (c, t) in enumerate(cols):
            row = next(r for r in rows if r["uncertainty_scale"] == s and r["controller"] == c
                       and r["actuator_tau_s"] == t)
            if not row["diverged"] and row["az_rms_error"] is not None:
                grid[i, j] = max(row["az_rms_error"], 1e-3)
                ax.text(j, i, f"{row['az_rms_error']:.2f}", ha="center", va="center", fontsize=8)
            else:
                ax.text(j, i, f"DIV\n{row['diverged_at_s']:.0f} s", ha="center", va="center", fontsize=7,
                        color="white")
    ax.imshow(np.ones_like(grid), cmap="Greys", vmin=0, vmax=1.4, aspect="auto")   # diverged: dark grey
    im = ax.imshow(grid, cmap="viridis_r", norm=LogNorm(vmin=0.05, vmax=5.0), aspect="auto")
    ax.set_xticks(range(len(cols)), [f"{c}\ntau {t:g} s" for c, t in cols], fontsize=8)
    ax.set_yticks(range(len(scales)), [f"{s:g}" for s in scales])
    ax.set_ylabel("uncertainty scale (x seed Theta_p*)")
    fig.colorbar(im, ax=ax, label="az_rms_error (ft/s^2)")
    ax.set_title(title, fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def write_map(rows: list[dict], out_dir: Path, scenario: Scenario, gain_table_sha256: str, name: str = "robustness-map",
              wall_time_s: float | None = None) -> dict:
    out_dir.mkdir(parents=True, exist_ok=True)
    title = f"Robustness map: {scenario.name}, actuator model {scenario.actuator_model}"
    result = {"scenario": scenario.name, "actuator_model": scenario.actuator_model,
              "gain_table_sha256": gain_table_sha256, "metrics": list(METRICS), "runs": rows,
              "wall_time_s": wall_time_s}
    (out_dir / f"{name}.json").write_text(json.dumps(result, indent=2))
    (out_dir / f"{name}.md").write_text(map_markdown(rows, title))
    plot_map(rows, out_dir / f"{name}.png", title)
    return result


def sensitivity_runs(scales, substeps: list[int | None], modifications: list[str], taus=MAP_TAUS,
                     controller: str = "rd2") -> list[GridRun]:
    return [GridRun(controller, t, s, n, mod) for mod, n, t, s in itertools.product(modifications, substeps, taus,
                                                                                     scales)]


def sensitivity_markdown(rows: list[dict], title: str) -> str:
    scales = sorted({r["uncertainty_scale"] for r in rows})
    keys = sorted({(r["modification"], r["effective_substeps"], r["actuator_tau_s"]) for r in rows},
                  key=lambda k: (k[0], k[2], k[1]))
    lines = [f"# {title}", "", "Cells: az_rms_error (ft/s^2), or DIV at the time the run left the envelope. "
             "Monotone: no scale at which the run tracks (in the envelope, az_rms_error <= 0.3, "
             "eta_max_error <= 1 deg) lies above one at which it does not.", "",
             "| modification | tau (s) | sub-steps | " + " | ".join(f"scale {s:g}" for s in scales) + " | monotone |",
             "|---|---|---|" + "---|" * (len(scales) + 1)]
    for mod, n, t in keys:
        sel = sorted((r for r in rows
                      if (r["modification"], r["effective_substeps"], r["actuator_tau_s"]) == (mod, n, t)),
                     key=lambda r: r["uncertainty_scale"])
        cells = [f"DIV {r['diverged_at_s']:.0f}" if r["diverged"] else f"{r['az_rms_error']:.3f}" for r in sel]
        lines.append(f"| {mod} | {t:g} | {n} | " + " | ".join(cells) + f" | {is_monotone(sel)} |")
    return "\n".join(lines) + "\n"


def is_monotone(rows_by_scale: list[dict]) -> bool:
    """The outcome is monotone in scale: the scales at which the run tracks (sitl.analysis.metrics.tracks: in the
    envelope, az_rms_error <= 0.3, eta_max_error <= 1 deg) come first; once it stops tracking at a
    scale, it tracks at no larger one. Staying in the envelope alone is not the outcome: near the edge
    a run can survive with a 50 ft/s^2 A_z excursion, and whether it does is chaotic (changes with
    the last bit of rounding)."""
    lost = False
    for r in rows_by_scale:
        if not tracks(r):
            lost = True
        elif lost:
            return False
    return True
