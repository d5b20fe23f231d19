"""ground.plots: the adaptive parameter norms get one panel each, on its own y scale (issue 25, item 16).

||Lambda|| sits near 1 while the Psi norms are often near 1e-3: on one shared axis the Psi traces lay
flat on zero. Both front ends are checked through their public functions (``plot_adaptation`` for the
SITL runners, ``plot_run`` for ``vfa-ground plot``), reading the figure they save.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from matplotlib.axes import Axes
from matplotlib.figure import Figure

from ground.plots import NORM_KEYS, RunSeries, plot_adaptation, plot_run

GROUP_NAMES = {"lambda_norm": "Lambda", "psi1_norm": "Psi_1", "psi2_norm": "Psi_2", "psi_m_norm": "Psi_m"}
PSI_KEYS = ("psi1_norm", "psi2_norm", "psi_m_norm")


@pytest.fixture
def saved_figures(monkeypatch) -> list[Figure]:
    """The figures the plot functions save (they still write their PNG)."""
    figures: list[Figure] = []
    savefig = Figure.savefig

    def spy(self: Figure, *args, **kwargs):
        figures.append(self)
        return savefig(self, *args, **kwargs)

    monkeypatch.setattr(Figure, "savefig", spy)
    return figures


def _synthetic_norms(time_s: np.ndarray, psi_size: float, adapting_from_s: float = 0.0) -> dict[str, np.ndarray]:
    """||Lambda|| ~ 1.4 (||I||_F), the Psi norms ~ ``psi_size``; NaN before ``adapting_from_s``."""
    norms = {"lambda_norm": np.sqrt(2.0) + 0.05 * np.sin(time_s / 20.0),
             "psi1_norm": psi_size * (1.0 - np.exp(-time_s / 30.0)),
             "psi2_norm": 2.0 * psi_size * (1.0 - np.exp(-time_s / 60.0)),
             "psi_m_norm": 0.5 * psi_size * np.abs(np.sin(time_s / 25.0))}
    for values in norms.values():
        values[time_s < adapting_from_s] = np.nan
    return norms


def _lines_of(axis: Axes) -> list[np.ndarray]:
    return [np.asarray(line.get_ydata(), dtype=float) for line in axis.get_lines()]


def _axis_of_each_group(axes: list[Axes], norms: dict[str, np.ndarray]) -> dict[str, Axes]:
    """The one axis that draws each norm's data; fails when a group is drawn on no or several axes, or
    shares its axis with another group."""
    found: dict[str, Axes] = {}
    for key in NORM_KEYS:
        data = norms[key][np.isfinite(norms[key])]
        holders = [axis for axis in axes if any(y.shape == data.shape and np.array_equal(y, data)
                                                for y in _lines_of(axis))]
        assert len(holders) == 1, f"{key} is drawn on {len(holders)} axes"
        found[key] = holders[0]
    assert len({id(axis) for axis in found.values()}) == len(NORM_KEYS), "parameter groups share an axis"
    return found


def _assert_readable(axis: Axes, key: str, data: list[np.ndarray]) -> None:
    """Labelled with the group, as a Frobenius norm with its unit, and the data span most of the y range."""
    label = axis.get_ylabel()
    assert GROUP_NAMES[key] in label and "_F" in label and ("unitless" in label or "units" in label), label
    low, high = axis.get_ylim()
    values = np.concatenate([y[np.isfinite(y)] for y in data])
    span = (values.max() - values.min()) / (high - low)
    assert span > 0.5, f"{key} spans {span:.1%} of its axis ({low:g} to {high:g})"


def test_plot_adaptation_gives_each_parameter_group_its_own_readable_axis(tmp_path: Path, saved_figures) -> None:
    time_s = np.linspace(0.0, 300.0, 3001)
    rd2 = {"time_s": time_s, **_synthetic_norms(time_s, 1e-3, adapting_from_s=5.0)}
    rd1 = {"time_s": time_s, **_synthetic_norms(time_s, 3e-3)}
    rd1["psi2_norm"][:] = np.nan   # rd1 has one Psi and no Psi_m: NaN, as sitl/run/inprocess.py records it
    rd1["psi_m_norm"][:] = np.nan

    png = plot_adaptation({"rd2": rd2, "rd1": rd1}, tmp_path / "adaptation.png", "synthetic")
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    [figure] = saved_figures
    axes = [axis for axis in figure.axes if axis.get_lines()]
    by_group = _axis_of_each_group(axes, rd2)
    for key, axis in by_group.items():
        _assert_readable(axis, key, _lines_of(axis))
        expected = {"rd2", "rd1"} if key in ("lambda_norm", "psi1_norm") else {"rd2"}
        legend = axis.get_legend()
        assert legend is not None and {t.get_text() for t in legend.get_texts()} == expected   # one entry per run
    shared = by_group["lambda_norm"].get_shared_x_axes()
    assert all(shared.joined(by_group["lambda_norm"], axis) for axis in by_group.values())   # one time axis


def test_plot_adaptation_says_when_no_run_has_a_group(tmp_path: Path, saved_figures) -> None:
    time_s = np.linspace(0.0, 10.0, 101)
    rd1 = {"time_s": time_s, **_synthetic_norms(time_s, 1e-3)}
    rd1["psi2_norm"][:] = np.nan
    del rd1["psi_m_norm"]
    plot_adaptation({"rd1": rd1}, tmp_path / "adaptation.png")
    [figure] = saved_figures
    empty = [axis for axis in figure.axes if not axis.get_lines()]
    assert len(empty) == 2
    assert all("no data" in [text.get_text() for text in axis.texts] for axis in empty)
    assert {axis.get_ylabel().split("\n")[0] for axis in empty} == {"||Psi_2||_F", "||Psi_m||_F"}


def _run(time_s: np.ndarray, norms: dict[str, np.ndarray]) -> RunSeries:
    n = len(time_s)
    return RunSeries(time_s=time_s, eta=np.full(n, 0.17), eta_cmd=np.full(n, 0.17), az=np.sin(time_s),
                     az_cmd=np.zeros(n), u_cmd=np.zeros((n, 2)), failsafe=np.zeros(n, dtype=bool), mode=["rd2"] * n,
                     truth_time_s=np.array([]), truth_eta=np.array([]), norms_time_s=time_s, norms=norms)


def test_plot_run_of_a_log_gives_each_parameter_group_its_own_readable_axis(tmp_path: Path, saved_figures) -> None:
    time_s = np.linspace(0.0, 100.0, 1001)
    norms = _synthetic_norms(time_s, 1e-3)
    png = plot_run(_run(time_s, norms), tmp_path / "run.png", "log.mcap")
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    [figure] = saved_figures
    labels = [axis.get_ylabel() for axis in figure.axes]
    assert labels[:3] == ["eta (deg)", "A_z (ft/s$^2$)", "u_p (deg)"]   # the other panels are unchanged
    for key, axis in _axis_of_each_group(figure.axes, norms).items():
        _assert_readable(axis, key, _lines_of(axis))
    assert figure.axes[-1].get_xlabel() == "simulation time (s)"


def test_plot_run_without_adaptation_data_says_so_in_each_norm_panel(tmp_path: Path, saved_figures) -> None:
    time_s = np.linspace(0.0, 10.0, 101)
    plot_run(_run(time_s, {}), tmp_path / "run.png", "log.mcap", norms_missing="no vfa/adaptation messages")
    [figure] = saved_figures
    norm_axes = figure.axes[3:]
    assert len(norm_axes) == len(NORM_KEYS)
    assert all([text.get_text() for text in axis.texts] == ["no vfa/adaptation messages"] for axis in norm_axes)
