"""The campaign report (sitl/campaign/report.py) on synthetic result rows: axis choice, cell aggregation, the
Markdown table and the figures (with and without Monte Carlo, partial campaigns, error rows)."""

from __future__ import annotations

import itertools
import math
from pathlib import Path

import pytest

from sitl.campaign.report import (
    METRICS,
    aggregate_cells,
    aggregated_over,
    cell_label,
    cell_table_markdown,
    choose_axes,
    controllers,
    finite,
    plot_distributions,
    run_status,
    write_report,
)

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
GRID = {"controller": ["baseline", "rd1", "rd2"], "actuator_tau_s": [1.5, 4.0],
        "uncertainty_scale": [0.1, 0.3, 0.5]}


def row(cell: int = 0, status: str = "ok", az: float | None = 0.2, draw: int | None = None, **axes) -> dict:
    values = {"controller": "rd2", "actuator_tau_s": 1.5, "uncertainty_scale": 0.1, **axes}
    diverged = status == "diverged"
    metrics = {m: (None if status == "error" else (math.nan if diverged else az)) for m in METRICS}
    return {"run_key": f"c{cell}-d{draw}", "cell": cell, "draw": draw, **values, "status": status,
            "message": "boom" if status == "error" else None, **metrics,
            "diverged": None if status == "error" else diverged, "diverged_at_s": 12.0 if diverged else None,
            "wall_time_s": 1.0, "theta_p_relative_perturbation_rms": 0.1 if draw is not None else None,
            "gust_amplitude_ft_s": None, "gust_start_s": None, "noise_seed": draw or 0}


def campaign(grid: dict[str, list], draws: int | None = None) -> list[dict]:
    """Every cell of ``grid``: rd2 diverges at the largest scale, the others track with az ~ scale."""
    rows = []
    for cell, values in enumerate(itertools.product(*grid.values())):
        axes = dict(zip(grid, values, strict=True))
        for draw in range(draws) if draws else [None]:
            scale = axes.get("uncertainty_scale", 0.1)
            diverged = axes.get("controller", "rd2") == "rd2" and scale == max(grid.get("uncertainty_scale", [0.1]))
            rows.append(row(cell, "diverged" if diverged else "ok", az=scale * (1 + 0.1 * (draw or 0)),
                            draw=draw, **axes))
    return rows


def assert_png(path: Path) -> None:
    assert path.stat().st_size > 1000
    assert path.read_bytes()[:8] == PNG_SIGNATURE


# ---------------------------------------------------------------------------------------------------- choose_axes

def test_choose_axes_most_values_ties_in_file_order():
    grid = {"controller": ["baseline", "rd2"], "actuator_tau_s": [1.5, 4.0], "sigma": [0.1, 0.2],
            "uncertainty_scale": [0.1, 0.2, 0.3]}
    assert choose_axes(grid) == ("uncertainty_scale", "actuator_tau_s")


def test_choose_axes_requested_and_one_dimensional():
    assert choose_axes(GRID, ("actuator_tau_s", "uncertainty_scale")) == ("actuator_tau_s", "uncertainty_scale")
    assert choose_axes({"controller": ["rd2"], "uncertainty_scale": [0.1, 0.2]}) == ("uncertainty_scale", None)
    assert choose_axes(GRID, ("uncertainty_scale", None)) == ("uncertainty_scale", None)


@pytest.mark.parametrize(("grid", "requested", "match"), [
    (GRID, ("actuator_tau_s", "sigma"), "'sigma' is not a grid axis"),
    (GRID, ("controller", "uncertainty_scale"), "'controller' cannot be an envelope axis"),
    (GRID, ("uncertainty_scale", "uncertainty_scale"), "same"),
    ({"controller": ["rd1", "rd2"]}, None, "no axis besides 'controller'"),
])
def test_choose_axes_errors(grid, requested, match):
    with pytest.raises(ValueError, match=match):
        choose_axes(grid, requested)


# ---------------------------------------------------------------------------------------------------- aggregation

def test_finite_and_status_fallback():
    assert finite(None) is None and finite(math.nan) is None and finite(math.inf) is None and finite("x") is None
    assert finite(2) == 2.0
    assert run_status({"status": "weird", "diverged": True}) == "diverged"
    assert run_status({"az_rms_error": 0.1}) == "ok"
    assert run_status({"az_rms_error": math.nan}) == "error"


def test_aggregate_cells_divergence_probability_and_medians():
    rows = [row(0, az=1.0), row(0, az=3.0), row(0, az=2.0), row(0, "diverged"), row(0, "error"),
            row(0, az=math.inf),                                    # ok but non-finite: counted, no value
            row(1, "diverged", uncertainty_scale=0.3), row(1, "diverged", uncertainty_scale=0.3),
            row(1, "error", uncertainty_scale=0.3),
            row(2, "error", uncertainty_scale=0.5)]
    cells = aggregate_cells(rows, ("controller", "uncertainty_scale"))
    mixed, all_div, errors = cells[("rd2", 0.1)], cells[("rd2", 0.3)], cells[("rd2", 0.5)]
    assert (mixed.n, mixed.n_ok, mixed.n_diverged, mixed.n_error) == (6, 4, 1, 1)
    assert mixed.divergence_probability == pytest.approx(1 / 5)     # the error run is in neither count
    assert mixed.median("az_rms_error") == pytest.approx(2.0)
    assert mixed.percentile("az_rms_error", 90) == pytest.approx(2.8)
    assert all_div.divergence_probability == 1.0 and all_div.all_diverged
    assert all_div.median("az_rms_error") is None
    assert errors.only_errors and errors.divergence_probability is None


def test_aggregate_over_other_axes_and_draws():
    rows = campaign(GRID, draws=3)
    cells = aggregate_cells(rows, ("controller", "uncertainty_scale"))
    assert len(cells) == 9
    assert cells[("rd2", 0.5)].n == 6 and cells[("rd2", 0.5)].divergence_probability == 1.0
    assert cells[("rd1", 0.3)].median("az_rms_error") == pytest.approx(0.33)
    assert aggregated_over(GRID, ("uncertainty_scale", None)) == ["actuator_tau_s"]
    assert aggregated_over(GRID, ("uncertainty_scale", "actuator_tau_s")) == []


def test_controller_order_and_cell_label():
    assert controllers([{"controller": "zeta"}, {"controller": "rd2"}], {"controller": ["baseline"]}) == [
        "baseline", "rd2", "zeta"]
    keys = ["controller", "actuator_tau_s", "uncertainty_scale"]
    assert cell_label(("rd2", 4.0, 0.3), keys, GRID) == "rd2 tau4 s0.3"
    assert cell_label(("rd2", 4.0, 0.3), keys, {**GRID, "actuator_tau_s": [4.0]}) == "rd2 s0.3"
    grid = {**GRID, "sigma": [0.0, 0.1], "gust_level": [1.0, 2.0], "modification": ["sigma", "e"]}
    keys = [*keys, "sigma", "gust_level", "modification"]
    assert cell_label(("rd1", 1.5, 0.1, 0.1, 2.0, "e"), keys, grid) == "rd1 tau1.5 s0.1 sigma0.1 gl2 e"


# ---------------------------------------------------------------------------------------------------- table

def test_cell_table_one_line_per_cell_with_dashes():
    rows = [r for r in campaign(GRID) if r["cell"] != 0] + [row(0, "error", controller="baseline")]
    table = cell_table_markdown(rows, GRID, "t")
    lines = [line for line in table.splitlines() if line.startswith("| ") and "P(div)" not in line]
    assert len(lines) == 18
    assert lines[0].startswith("| baseline | 1.5 | 0.1 | 1 | 0 | 1 | - | - |")
    rd2_div = next(line for line in lines if line.startswith("| rd2 | 1.5 | 0.5 |"))
    assert "| 1 | 1 | 0 | 1.00 | - | - | - | - |" in rd2_div


# ---------------------------------------------------------------------------------------------------- figures

def test_write_report_without_monte_carlo(tmp_path):
    written = write_report(tmp_path / "out", campaign(GRID), GRID, "demo")
    assert [Path(p).name for p in written] == ["envelope.png", "cells.md"]
    assert_png(tmp_path / "out" / "envelope.png")
    assert not (tmp_path / "out" / "distributions.png").exists()
    assert plot_distributions(campaign(GRID), GRID, tmp_path / "d.png", "t") is False
    assert not (tmp_path / "d.png").exists()


def test_write_report_monte_carlo_partial_with_errors(tmp_path):
    grid = {**GRID, "sigma": [0.0, 0.1]}
    rows = [r for r in campaign(grid, draws=4) if r["cell"] % 5 != 0]          # a partial campaign
    rows += [row(0, "error", draw=0, controller="baseline", sigma=0.0),
             row(3, "error", draw=1, controller="baseline", actuator_tau_s=4.0, uncertainty_scale=0.1, sigma=0.1)]
    rows[1]["az_rms_error"] = math.inf
    written = write_report(tmp_path, rows, grid, "mc", axes=("uncertainty_scale", "actuator_tau_s"))
    assert [Path(p).name for p in written] == ["envelope.png", "distributions.png", "cells.md"]
    assert_png(tmp_path / "envelope.png")
    assert_png(tmp_path / "distributions.png")
    assert (tmp_path / "cells.md").read_text().count("\n| ") == 36 + 1


def test_write_report_one_axis_only_controller_and_empty(tmp_path):
    one_axis = {"controller": ["rd2"], "uncertainty_scale": [0.1, 0.5]}
    assert len(write_report(tmp_path / "a", campaign(one_axis, draws=2), one_axis, "1d")) == 3
    assert_png(tmp_path / "a" / "envelope.png")
    only_controller = {"controller": ["baseline", "rd2"]}
    written = write_report(tmp_path / "b", campaign(only_controller, draws=2), only_controller, "c")
    assert [Path(p).name for p in written] == ["distributions.png", "cells.md"]
    written = write_report(tmp_path / "c", [], GRID, "empty")
    assert [Path(p).name for p in written] == ["envelope.png", "cells.md"]
    assert_png(tmp_path / "c" / "envelope.png")
