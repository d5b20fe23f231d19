"""The adaptation-rate sweep's report (project issue 23): ``vfa-sitl sweep-report DIR``.

Reads a campaign's ``results.parquet`` whose grid spans ``gamma_scale`` and ``modification``
(scenarios/campaign-adaptation-sweep.toml) and writes, into the same directory:

- ``sweep.md``: one row per (controller, tau, Theta_p* scale), one column per (modification,
  gamma_scale); a cell is the A_z RMS error over the evaluation window (ft/s^2), bold where the run
  tracks (sitl.analysis.metrics.tracks: A_z RMS <= 0.3 ft/s^2 and eta error <= 1 deg), or "DIV t" where it left
  the envelope at t s; then, per controller and modification, the band of gamma_scale values at which
  every (tau, scale) cell tracks, and the best gamma_scale (the most cells tracking, then the lowest
  median A_z RMS error over the cells);
- ``sweep.png``: the same as heatmaps, one panel per controller and modification (x: gamma_scale,
  y: (tau, scale)), colour the A_z RMS error, an x where the run left the envelope;
- ``sweep.json``: the band and the best value per controller and modification.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from statistics import median

from sitl.analysis.metrics import tracks

ROW_AXES = ("controller", "actuator_tau_s", "uncertainty_scale")


def _key(row: dict) -> tuple:
    return tuple(row[a] for a in ROW_AXES)


def _cell_text(row: dict | None) -> str:
    if row is None:
        return "-"
    if row.get("diverged"):
        at = row.get("diverged_at_s")
        return f"DIV {at:.0f}" if at is not None else "DIV"
    az = row.get("az_rms_error")
    if az is None or not math.isfinite(az):
        return "error"
    return f"**{az:.3f}**" if tracks(row) else f"{az:.3f}"


def summarize(rows: list[dict]) -> dict:
    """Per controller and modification: the tracking band over gamma_scale and the best gamma_scale."""
    out: dict = {}
    controllers = sorted({r["controller"] for r in rows})
    modifications = sorted({r["modification"] for r in rows})
    scales = sorted({r["gamma_scale"] for r in rows})
    for controller in controllers:
        for modification in modifications:
            per_scale = {}
            for g in scales:
                cells = [r for r in rows if r["controller"] == controller and r["modification"] == modification
                         and r["gamma_scale"] == g]
                if not cells:
                    continue
                tracking = [r for r in cells if tracks(r)]
                finite = [r["az_rms_error"] for r in cells if not r.get("diverged")
                          and r.get("az_rms_error") is not None and math.isfinite(r["az_rms_error"])]
                per_scale[g] = {"cells": len(cells), "tracking": len(tracking),
                                "diverged": sum(1 for r in cells if r.get("diverged")),
                                "median_az_rms_error": median(finite) if len(finite) == len(cells) else None,
                                "worst_az_peak_error": max((r["az_peak_error"] for r in cells
                                                            if r.get("az_peak_error") is not None), default=None)}
            band = [g for g, s in per_scale.items() if s["tracking"] == s["cells"]]
            best = min(per_scale, key=lambda g: (-per_scale[g]["tracking"],
                                                 per_scale[g]["median_az_rms_error"] or math.inf))
            out[f"{controller}/{modification}"] = {"controller": controller, "modification": modification,
                                                    "band": band, "best_gamma_scale": best,
                                                    "per_gamma_scale": per_scale}
    return out


def markdown(rows: list[dict], summary: dict, title: str) -> str:
    modifications = sorted({r["modification"] for r in rows})
    scales = sorted({r["gamma_scale"] for r in rows})
    by = {(*_key(r), r["modification"], r["gamma_scale"]): r for r in rows}
    columns = [(m, g) for m in modifications for g in scales]
    lines = [f"# {title}", "",
             "A_z RMS error over the evaluation window (ft/s^2); **bold**: tracks (A_z RMS <= 0.3 ft/s^2, eta error "
             "<= 1 deg); DIV t: left the envelope at t s. gamma_scale multiplies the gain table's designed Gammas "
             "(1 = the gradient-match rule; 1/13 = 0.077 the reference's unscaled values).", "",
             "| controller | tau (s) | scale | " + " | ".join(f"{m} x{g:g}" for m, g in columns) + " |",
             "|---|---|---|" + "---|" * len(columns)]
    for key in sorted({_key(r) for r in rows}):
        cells = [_cell_text(by.get((*key, m, g))) for m, g in columns]
        lines.append(f"| {key[0]} | {key[1]:g} | {key[2]:g} | " + " | ".join(cells) + " |")
    lines += ["", "| controller | modification | gamma_scale tracking every cell | best gamma_scale | cells tracking "
              "at best | median A_z RMS at best (ft/s^2) | worst A_z peak at best (ft/s^2) |",
              "|---|---|---|---|---|---|---|"]
    for item in summary.values():
        best = item["per_gamma_scale"][item["best_gamma_scale"]]
        med, peak = best["median_az_rms_error"], best["worst_az_peak_error"]
        lines.append(f"| {item['controller']} | {item['modification']} | "
                     f"{', '.join(f'{g:g}' for g in item['band']) or 'none'} | {item['best_gamma_scale']:g} | "
                     f"{best['tracking']} of {best['cells']} | {'-' if med is None else f'{med:.3f}'} | "
                     f"{'-' if peak is None else f'{peak:.2f}'} |")
    return "\n".join(lines) + "\n"


def plot(rows: list[dict], path: Path, title: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    controllers = sorted({r["controller"] for r in rows})
    modifications = sorted({r["modification"] for r in rows})
    scales = sorted({r["gamma_scale"] for r in rows})
    ys = sorted({(r["actuator_tau_s"], r["uncertainty_scale"]) for r in rows})
    fig, axes = plt.subplots(len(controllers), len(modifications), figsize=(3.6 * len(modifications) + 2.5,
                                                                             0.5 * len(ys) * len(controllers) + 2.0),
                             squeeze=False, constrained_layout=True)
    image = None
    for i, controller in enumerate(controllers):
        for j, modification in enumerate(modifications):
            ax = axes[i][j]
            grid = np.full((len(ys), len(scales)), np.nan)
            for r in rows:
                if r["controller"] != controller or r["modification"] != modification:
                    continue
                y, x = ys.index((r["actuator_tau_s"], r["uncertainty_scale"])), scales.index(r["gamma_scale"])
                if r.get("diverged"):
                    ax.text(x, y, "x", ha="center", va="center", color="black", fontsize=11)
                elif r.get("az_rms_error") is not None:
                    grid[y, x] = r["az_rms_error"]
            image = ax.imshow(grid, cmap="viridis_r", vmin=0.1, vmax=1.0, aspect="auto", origin="lower")
            for y in range(len(ys)):
                for x in range(len(scales)):
                    if math.isfinite(grid[y, x]):
                        ax.text(x, y, f"{grid[y, x]:.2f}", ha="center", va="center", fontsize=7,
                                color="white" if grid[y, x] > 0.55 else "black")
            ax.set_xticks(range(len(scales)), [f"{g:g}" for g in scales])
            ax.set_yticks(range(len(ys)), [f"tau {t:g} s, scale {s:g}" for t, s in ys] if j == 0 else [])
            ax.set_title(f"{controller}, {modification}", fontsize=10)
            if i == len(controllers) - 1:
                ax.set_xlabel("gamma_scale (x the table's Gammas)")
    fig.suptitle(title + "\nA_z RMS error (ft/s^2; colour capped at 1.0); x: left the envelope", fontsize=10)
    if image is not None:
        fig.colorbar(image, ax=axes, shrink=0.6, label="A_z RMS error (ft/s^2)")
    fig.savefig(path, dpi=110)
    plt.close(fig)


def write_sweep_report(directory: Path) -> dict:
    from sitl.campaign.runner import read_results

    rows = [r for r in read_results(directory / "results.parquet") if r.get("status") != "error"]
    if not rows or any(r.get("gamma_scale") is None or r.get("modification") is None for r in rows):
        raise ValueError(f"{directory}/results.parquet: not a sweep over gamma_scale and modification "
                         "(scenarios/campaign-adaptation-sweep.toml)")
    title = f"Adaptation sweep ({len(rows)} runs)"
    summary = summarize(rows)
    (directory / "sweep.md").write_text(markdown(rows, summary, title))
    (directory / "sweep.json").write_text(json.dumps(summary, indent=2, default=str))
    plot(rows, directory / "sweep.png", title)
    return summary
