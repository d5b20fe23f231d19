"""Report of a campaign (sitl/campaign/runner.py): its result rows as an envelope heatmap, metric distributions and
a table.

A campaign runs every cell of a full-factorial grid, optionally with Monte Carlo draws per cell; each run is one
row (a dict: the grid axis values, "controller", "status" ok / diverged / error, the four metrics, ...).

- ``envelope.png``: per controller, over two grid axes, the divergence probability (diverged runs over the runs that
  did not fail with an error) and the median az_rms_error of the runs that did not diverge (log colour scale, like
  the robustness map of sitl/analysis/robustness.py). Other grid axes and the Monte Carlo draws are aggregated in a
  cell.
- ``distributions.png`` (Monte Carlo only): per grid cell, box plots of the four metrics over its draws that did
  not diverge, with the count of diverged draws above each box.
- ``cells.md``: one line per grid cell: counts, divergence probability, median and 90th percentile of the metrics.

Non-finite metrics (NaN, inf, None) are missing values; a partial campaign (cells without rows) and error rows are
reported, not fatal.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

from sitl.analysis.metrics import METRICS

METRIC_LABELS = {"az_rms_error": "az_rms_error (ft/s^2)", "eta_max_error_deg": "eta_max_error (deg)",
                 "az_peak_error": "az_peak_error (ft/s^2)", "eta_peak_error_deg": "eta_peak_error (deg)"}
STATUSES = ("ok", "diverged", "error")
CONTROLLER_ORDER = ("baseline", "rd1", "rd2")
CONTROLLER_COLORS = {"baseline": "tab:gray", "rd1": "tab:blue", "rd2": "tab:orange"}
#: Short names of grid axes in the compact cell labels ("rd2 tau4 s0.3"); other axes: the initials of their words.
AXIS_ABBREVIATIONS = {"actuator_tau_s": "tau", "uncertainty_scale": "s", "gamma_scale": "G", "modification": "mod"}


# ---------------------------------------------------------------------------------------------------- aggregation

def finite(value) -> float | None:
    """``value`` as a float, or None if it is None, not a number, NaN or infinite."""
    if value is None or isinstance(value, bool):
        return None
    try:
        number = float(value)
    except (TypeError, ValueError):
        return None
    return number if math.isfinite(number) else None


def run_status(row: dict) -> str:
    """The row's "status"; without a valid one: diverged if "diverged" is true, ok if a metric is finite, else error."""
    status = row.get("status")
    if status in STATUSES:
        return status
    if row.get("diverged"):
        return "diverged"
    return "ok" if any(finite(row.get(m)) is not None for m in METRICS) else "error"


@dataclass
class CellStats:
    """The runs of one cell: counts by status and the finite metric values of its runs that did not diverge."""

    n: int = 0
    n_ok: int = 0
    n_diverged: int = 0
    n_error: int = 0
    values: dict[str, list[float]] = field(default_factory=lambda: {m: [] for m in METRICS})

    def add(self, row: dict) -> None:
        status = run_status(row)
        self.n += 1
        if status == "error":
            self.n_error += 1
        elif status == "diverged":
            self.n_diverged += 1
        else:
            self.n_ok += 1
            for metric in METRICS:
                value = finite(row.get(metric))
                if value is not None:
                    self.values[metric].append(value)

    @property
    def n_valid(self) -> int:
        """Runs that did not fail with an error: the denominator of the divergence probability."""
        return self.n_ok + self.n_diverged

    @property
    def divergence_probability(self) -> float | None:
        return self.n_diverged / self.n_valid if self.n_valid else None

    @property
    def all_diverged(self) -> bool:
        return self.n_diverged > 0 and self.n_ok == 0

    @property
    def only_errors(self) -> bool:
        return self.n_error > 0 and self.n_valid == 0

    def percentile(self, metric: str, q: float) -> float | None:
        """The ``q``-th percentile (0-100, linear interpolation) of ``metric`` over the runs that did not diverge."""
        import numpy as np

        values = self.values[metric]
        return float(np.percentile(values, q)) if values else None

    def median(self, metric: str) -> float | None:
        return self.percentile(metric, 50.0)


def aggregate_cells(rows: Iterable[dict], keys: Sequence[str]) -> dict[tuple, CellStats]:
    """The rows grouped by their values of ``keys`` (a tuple, in the order of ``keys``; a missing key is None)."""
    cells: dict[tuple, CellStats] = {}
    for row in rows:
        cells.setdefault(tuple(row.get(k) for k in keys), CellStats()).add(row)
    return cells


# ---------------------------------------------------------------------------------------------------- grid helpers

def _ordered_unique(values: Iterable) -> list:
    seen: list = []
    for value in values:
        if value not in seen:
            seen.append(value)
    return seen


def controllers(rows: Iterable[dict], grid: dict[str, list]) -> list[str]:
    """The controllers of the campaign: baseline, rd1, rd2 when present, then any others sorted."""
    present = set(grid.get("controller", [])) | {r.get("controller") for r in rows}
    present.discard(None)
    return [c for c in CONTROLLER_ORDER if c in present] + sorted(str(c) for c in present - set(CONTROLLER_ORDER))


def cell_keys(grid: dict[str, list]) -> list[str]:
    """The row keys that identify a grid cell: the grid axes in file order, "controller" first if it is not one."""
    return list(grid) if "controller" in grid else ["controller", *grid]


def axis_values(rows: Sequence[dict], grid: dict[str, list], axis: str) -> list:
    """The values of ``axis``: the grid's in file order (controllers: in the report order when not a grid axis)."""
    if axis == "controller" and axis not in grid:
        return controllers(rows, grid)
    return list(grid.get(axis, _ordered_unique(r.get(axis) for r in rows)))


def grid_cells(rows: Sequence[dict], grid: dict[str, list]) -> list[tuple]:
    """Every cell of the full-factorial grid (values of ``cell_keys(grid)``), in file order."""
    return list(itertools.product(*(axis_values(rows, grid, k) for k in cell_keys(grid))))


def fmt_value(value) -> str:
    """A grid value for labels: numbers with :g, anything else as str."""
    if isinstance(value, int | float) and not isinstance(value, bool):
        return f"{value:g}"
    return str(value)


def _abbreviations(axes: Sequence[str]) -> dict[str, str]:
    """Short axis names: AXIS_ABBREVIATIONS, else a one-word name itself, else the initials of its words; a
    short name that is not unique falls back to the full axis name (a known abbreviation wins)."""
    known = {a: AXIS_ABBREVIATIONS[a] for a in axes if a in AXIS_ABBREVIATIONS}
    guessed = {a: a if "_" not in a else "".join(w[0] for w in a.split("_") if w) for a in axes if a not in known}
    taken = list(known.values()) + list(guessed.values())
    return {**known, **{a: s if taken.count(s) == 1 else a for a, s in guessed.items()}}


def cell_label(cell: tuple, keys: Sequence[str], grid: dict[str, list]) -> str:
    """Compact label of a cell, e.g. "rd2 tau4 s0.3": the controller, then the axes of more than one value."""
    shown = [k for k in keys if k != "controller" and len(grid.get(k, [])) > 1]
    short = _abbreviations(shown)
    parts = [fmt_value(v) for k, v in zip(keys, cell, strict=True) if k == "controller"]
    for k, v in zip(keys, cell, strict=True):
        if k in shown:
            parts.append(fmt_value(v) if isinstance(v, str) else f"{short[k]}{fmt_value(v)}")
    return " ".join(parts)


def has_monte_carlo(rows: Iterable[dict]) -> bool:
    return any(r.get("draw") is not None for r in rows)


# ---------------------------------------------------------------------------------------------------- envelope

def choose_axes(grid: dict[str, list], requested: tuple[str, str | None] | None = None) -> tuple[str, str | None]:
    """The two envelope axes: ``requested``, or the two non-controller grid axes with the most values (ties: file
    order). With one non-controller axis only: (that axis, None), a one-row envelope."""
    candidates = [a for a in grid if a != "controller"]
    if requested is not None:
        for axis in requested:
            if axis == "controller":
                raise ValueError("'controller' cannot be an envelope axis: each controller has its own row of panels")
            if axis is not None and axis not in grid:
                raise ValueError(f"envelope axis {axis!r} is not a grid axis (grid axes: {', '.join(grid) or 'none'})")
        first, second = requested
        if first is None:
            raise ValueError("the first envelope axis must be a grid axis, not None")
        if first == second:
            raise ValueError(f"the two envelope axes are the same: {first!r}")
        return first, second
    if not candidates:
        raise ValueError(f"the grid has no axis besides 'controller' (grid axes: {', '.join(grid) or 'none'})")
    ranked = sorted(candidates, key=lambda a: -len(grid[a]))   # stable: ties keep file order
    return ranked[0], (ranked[1] if len(ranked) > 1 else None)


def aggregated_over(grid: dict[str, list], axes: tuple[str, str | None]) -> list[str]:
    """The grid axes (besides "controller" and the envelope ``axes``) that an envelope cell aggregates over."""
    return [a for a in grid if a != "controller" and a not in axes]


def envelope_title(title: str, rows: Sequence[dict], grid: dict[str, list], axes: tuple[str, str | None]) -> str:
    notes = []
    if others := aggregated_over(grid, axes):
        notes.append("aggregated over: " + ", ".join(others))
    if has_monte_carlo(rows):
        notes.append("and the Monte Carlo draws" if notes else "aggregated over the Monte Carlo draws")
    return title + ("\n" + " ".join(notes) if notes else "")


def _envelope_panels(ax_prob, ax_az, stats: dict[tuple, CellStats], x_values: list, y_values: list):
    """Fill the two heatmaps of one controller; return their images (for the colour bars)."""
    import numpy as np
    from matplotlib.colors import LogNorm

    shape = (len(y_values), len(x_values))
    prob, az = np.full(shape, np.nan), np.full(shape, np.nan)
    bg_prob, bg_az = np.zeros(shape), np.zeros(shape)   # background: 0 no runs (white), 0.35 err, 0.8 all DIV
    for (i, y), (j, x) in itertools.product(enumerate(y_values), enumerate(x_values)):
        cell = stats.get((x, y) if y_values != [None] else (x,))
        if cell is None or cell.n == 0:
            for ax in (ax_prob, ax_az):
                ax.text(j, i, "no runs", ha="center", va="center", fontsize=7, color="grey")
            continue
        if cell.only_errors:
            bg_prob[i, j] = bg_az[i, j] = 0.35
            for ax in (ax_prob, ax_az):
                ax.text(j, i, f"err\nn={cell.n_error}", ha="center", va="center", fontsize=7)
            continue
        errors = f" +{cell.n_error} err" if cell.n_error else ""
        p = cell.divergence_probability
        prob[i, j] = p
        ax_prob.text(j, i, f"{p:.2f}\nn={cell.n_valid}{errors}", ha="center", va="center", fontsize=7,
                     color="white" if p > 0.6 else "black")
        median = cell.median("az_rms_error")
        if cell.all_diverged:
            bg_az[i, j] = 0.8
            ax_az.text(j, i, f"all DIV\nn={cell.n_diverged}", ha="center", va="center", fontsize=7, color="white")
        elif median is None:
            ax_az.text(j, i, f"-\nn={cell.n_ok}", ha="center", va="center", fontsize=7)
        else:
            az[i, j] = max(median, 1e-3)
            ax_az.text(j, i, f"{median:.2f}\nn={cell.n_ok}", ha="center", va="center", fontsize=7)
    ax_prob.imshow(bg_prob, cmap="Greys", vmin=0, vmax=1, aspect="auto")
    ax_az.imshow(bg_az, cmap="Greys", vmin=0, vmax=1, aspect="auto")
    im_prob = ax_prob.imshow(prob, cmap="Reds", vmin=0.0, vmax=1.0, aspect="auto")     # NaN: transparent
    im_az = ax_az.imshow(az, cmap="viridis_r", norm=LogNorm(vmin=0.05, vmax=5.0), aspect="auto")
    return im_prob, im_az


def plot_envelope(rows: Sequence[dict], grid: dict[str, list], axes: tuple[str, str | None], path: Path,
                  title: str) -> None:
    """Per controller (a row of panels): divergence probability and median az_rms_error over ``axes`` (x, y)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    x_axis, y_axis = axes
    x_values = axis_values(rows, grid, x_axis)
    y_values = axis_values(rows, grid, y_axis) if y_axis is not None else [None]
    keys = ["controller", x_axis] + ([y_axis] if y_axis is not None else [])
    stats = aggregate_cells(rows, keys)
    names = controllers(rows, grid) or ["(none)"]
    width, height = 1.1 * len(x_values) + 2.6, 0.55 * len(y_values) + 1.4
    fig, panels = plt.subplots(len(names), 2, figsize=(2 * width, height * len(names) + 1.0), squeeze=False)
    for (ax_prob, ax_az), name in zip(panels, names, strict=True):
        own = {key[1:]: cell for key, cell in stats.items() if key[0] == name}
        im_prob, im_az = _envelope_panels(ax_prob, ax_az, own, x_values, y_values)
        fig.colorbar(im_prob, ax=ax_prob, label="P(diverged)")
        fig.colorbar(im_az, ax=ax_az, label="median az_rms_error (ft/s^2)")
        for ax, what in ((ax_prob, "divergence probability"), (ax_az, "median az_rms_error, not diverged")):
            ax.set_title(f"{name}: {what}", fontsize=9)
            ax.set_xticks(range(len(x_values)), [fmt_value(v) for v in x_values], fontsize=8)
            ax.set_xlabel(x_axis, fontsize=8)
            if y_axis is None:
                ax.set_yticks([])
            else:
                ax.set_yticks(range(len(y_values)), [fmt_value(v) for v in y_values], fontsize=8)
                ax.set_ylabel(y_axis, fontsize=8)
    fig.suptitle(envelope_title(title, rows, grid, axes), fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


# ---------------------------------------------------------------------------------------------------- distributions

def _controller_color(name: str) -> str:
    if name in CONTROLLER_COLORS:
        return CONTROLLER_COLORS[name]
    return f"C{3 + sum(map(ord, name)) % 7}"


def _metric_panel(ax, metric: str, cells: list[tuple], stats: dict[tuple, CellStats], colors: list[str]) -> None:
    data = [(pos, stats[c].values[metric], color) for pos, (c, color) in enumerate(zip(cells, colors, strict=True))
            if stats[c].values[metric]]
    if data:
        boxes = ax.boxplot([d for _, d, _ in data], positions=[p for p, _, _ in data], widths=0.6,
                           patch_artist=True, showfliers=True)
        for patch, (_, _, color) in zip(boxes["boxes"], data, strict=True):
            patch.set_facecolor(color)
            patch.set_alpha(0.75)
        values = [v for _, d, _ in data for v in d]
        if min(values) > 0 and max(values) / min(values) > 30:
            ax.set_yscale("log")
    transform = ax.get_xaxis_transform()
    for pos, cell in enumerate(cells):
        s = stats[cell]
        text = f"{s.n_diverged}" + (f"\n+{s.n_error} err" if s.n_error else "")
        ax.text(pos, 1.01, text, transform=transform, ha="center", va="bottom", fontsize=7,
                color="darkred" if s.n_diverged else "black")
    ax.set_xlim(-0.6, len(cells) - 0.4)
    ax.set_ylabel(METRIC_LABELS[metric], fontsize=8)
    ax.grid(axis="y", alpha=0.3)


def plot_distributions(rows: Sequence[dict], grid: dict[str, list], path: Path, title: str) -> bool:
    """Box plots of the four metrics per grid cell over its Monte Carlo draws that did not diverge (number of
    diverged draws above each box). False, and nothing written, if the rows have no Monte Carlo draws."""
    if not has_monte_carlo(rows):
        return False
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Patch

    keys = cell_keys(grid)
    stats = aggregate_cells(rows, keys)
    cells = [c for c in grid_cells(rows, grid) if c in stats]      # a partial campaign: the cells that ran
    names = [c[keys.index("controller")] for c in cells]
    colors = [_controller_color(str(n)) for n in names]
    fig, panels = plt.subplots(len(METRICS), 1, figsize=(max(6.0, 0.45 * len(cells) + 2.5), 11.0), sharex=True)
    for ax, metric in zip(panels, METRICS, strict=True):
        _metric_panel(ax, metric, cells, stats, colors)
    panels[-1].set_xticks(range(len(cells)), [cell_label(c, keys, grid) for c in cells], rotation=70, ha="right",
                          fontsize=7)
    handles = [Patch(facecolor=_controller_color(n), alpha=0.75, label=n) for n in _ordered_unique(names)]
    panels[0].legend(handles=handles, fontsize=7, loc="upper left", bbox_to_anchor=(1.0, 1.0))
    fig.suptitle(f"{title}\nnot diverged draws per cell; above each box: diverged draws (and error draws)",
                 fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return True


# ---------------------------------------------------------------------------------------------------- table

def _fmt_stat(value: float | None, digits: int = 3) -> str:
    return "-" if value is None else f"{value:.{digits}g}"


def cell_table_markdown(rows: Sequence[dict], grid: dict[str, list], title: str) -> str:
    """One line per grid cell (missing cells of a partial campaign: n = 0): counts, divergence probability, median
    and 90th percentile of az_rms_error and eta_max_error_deg over the runs that did not diverge."""
    keys = cell_keys(grid)
    stats = aggregate_cells(rows, keys)
    cells = grid_cells(rows, grid)
    ran = sum(1 for c in cells if c in stats)
    totals = CellStats()
    for row in rows:
        totals.add(row)
    lines = [f"# {title}", "",
             f"{len(rows)} runs in {ran} of {len(cells)} grid cells: {totals.n_diverged} diverged, "
             f"{totals.n_error} error. P(div) = diverged / (runs - error); medians and 90th percentiles (p90) over "
             "the runs that did not diverge; az_rms_error in ft/s^2, eta_max_error in deg.", "",
             "| " + " | ".join(keys) + " | n | diverged | error | P(div) | az_rms median | az_rms p90 "
             "| eta_max median | eta_max p90 |",
             "|" + "---|" * (len(keys) + 8)]
    for cell in cells:
        s = stats.get(cell, CellStats())
        p = s.divergence_probability
        numbers = [str(s.n), str(s.n_diverged), str(s.n_error), "-" if p is None else f"{p:.2f}",
                   _fmt_stat(s.median("az_rms_error")), _fmt_stat(s.percentile("az_rms_error", 90)),
                   _fmt_stat(s.median("eta_max_error_deg")), _fmt_stat(s.percentile("eta_max_error_deg", 90))]
        lines.append("| " + " | ".join([fmt_value(v) for v in cell] + numbers) + " |")
    return "\n".join(lines) + "\n"


# ---------------------------------------------------------------------------------------------------- report

def write_report(out_dir: Path, rows: list[dict], grid: dict[str, list], name: str,
                 axes: tuple[str, str | None] | None = None) -> list[str]:
    """Write envelope.png (unless the grid has no axis besides "controller" and no ``axes`` are given),
    distributions.png (Monte Carlo only) and cells.md into ``out_dir``; the paths written."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    written: list[str] = []
    title = f"Campaign {name}: {len(rows)} runs"
    if axes is not None or any(a != "controller" for a in grid):
        path = out_dir / "envelope.png"
        plot_envelope(rows, grid, choose_axes(grid, axes), path, f"{title}: flight envelope")
        written.append(str(path))
    path = out_dir / "distributions.png"
    if plot_distributions(rows, grid, path, f"{title}: Monte Carlo distributions"):
        written.append(str(path))
    path = out_dir / "cells.md"
    path.write_text(cell_table_markdown(rows, grid, f"{title}: grid cells"))
    written.append(str(path))
    return written
