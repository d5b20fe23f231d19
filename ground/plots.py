"""The figures of a VFA run in the style of the seed's Fig. 1 and Fig. 2, drawn from plain arrays.

This is the one module that draws a run (time histories of one flight or several); it knows nothing
about where the arrays came from. The analysis figures of other tools (the campaign report, the
robustness map, the design margins, the trim sweep) are drawn where they are computed. Two front ends
feed it:

* ``vfa-ground plot`` (:mod:`ground.plot`) decodes an MCAP log into a :class:`RunSeries` and calls
  :func:`plot_run`: one PNG of panels against simulation time (eta, A_z, u_p, then one panel per
  adaptive parameter norm), failsafe intervals shaded and controller mode changes marked;
* the SITL runners (``sitl.cli``, ``sitl.run.launcher``, ``sitl.analysis.study``) pass their traces, dicts of arrays, to
  :func:`plot_tracking` (Fig. 1: eta and A_z with their commands, one column per run label) and
  :func:`plot_adaptation` (Fig. 2: the adaptive parameter norms, one panel per parameter group, one line
  per run label).

The adaptive parameter norms differ by orders of magnitude (||Lambda|| near 1, the Psi norms often near
1e-3), so each group has its own panel and y scale (issue 25, item 16); :data:`NORM_LABELS` names them.
:func:`adaptation_figure` and :func:`run_figure` build the figures without saving them.

A trace has the arrays ``time_s`` (s), ``eta``, ``eta_cmd`` (rad), ``az``, ``az_cmd`` (ft/s^2) and, for
:func:`plot_adaptation`, any of ``lambda_norm``, ``psi1_norm``, ``psi2_norm``, ``psi_m_norm`` (NaN where
the law was not adapting). Rendering uses matplotlib's Agg canvas directly: no pyplot, no display, no
global backend state.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from matplotlib.axes import Axes
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

Trace = Mapping[str, np.ndarray]

NORM_KEYS = ("lambda_norm", "psi1_norm", "psi2_norm", "psi_m_norm")
"""The adaptive parameter norms (Frobenius) a trace or log may carry: Lambda, Psi_1, Psi_2, Psi_m."""

NORM_LABELS = {
    "lambda_norm": "||Lambda||_F\n(unitless)",     # multiplies the baseline input: no unit
    "psi1_norm": "||Psi_1||_F\n(mixed units)",     # rd1: its single Psi; the rows act on states of several units
    "psi2_norm": "||Psi_2||_F\n(mixed units)",
    "psi_m_norm": "||Psi_m||_F\n(mixed units)",    # acts on the output errors [A_z ft/s^2, eta rad, ...]
}
"""The y label of each norm's panel: the quantity, that it is a Frobenius norm, and its unit."""


@dataclass(frozen=True)
class RunSeries:
    """One run as arrays, for :func:`plot_run`.

    ``time_s``, ``eta``, ``eta_cmd``, ``az``, ``az_cmd``, ``failsafe`` and ``mode`` share one time base
    (the control telemetry); ``u_cmd`` is (N, 2): the commanded [d_ao, d_ec] from trim (rad), NaN where
    absent. ``truth_time_s``/``truth_eta`` are the plant truth (empty when the run has none);
    ``norms`` maps :data:`NORM_KEYS` to arrays on ``norms_time_s`` (empty when the run has none).
    """

    time_s: np.ndarray
    eta: np.ndarray
    eta_cmd: np.ndarray
    az: np.ndarray
    az_cmd: np.ndarray
    u_cmd: np.ndarray
    failsafe: np.ndarray
    mode: Sequence[str]
    truth_time_s: np.ndarray
    truth_eta: np.ndarray
    norms_time_s: np.ndarray
    norms: Mapping[str, np.ndarray]


def _figure(figsize: tuple[float, float], layout: str | None = None) -> Figure:
    figure = Figure(figsize=figsize, layout=layout)
    FigureCanvasAgg(figure)  # Agg renders the PNG
    return figure


def _save(figure: Figure, path: str | Path, dpi: int) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    figure.savefig(path, dpi=dpi)
    return path


def _finish(axis: Axes, fontsize: int | str) -> None:
    axis.grid(True, alpha=0.3)
    if axis.get_legend_handles_labels()[0]:
        axis.legend(loc="best", fontsize=fontsize)


def intervals(time_s: Sequence[float] | np.ndarray, flags: Sequence[bool] | np.ndarray) -> list[tuple[float, float]]:
    """The (start, end) times of the runs of true ``flags``; an open run ends at the last time."""
    spans = []
    start = None
    for t, flag in zip(time_s, flags, strict=True):
        if flag and start is None:
            start = float(t)
        elif not flag and start is not None:
            spans.append((start, float(t)))
            start = None
    if start is not None:
        spans.append((start, float(time_s[-1])))
    return spans


def mode_changes(time_s: Sequence[float] | np.ndarray, mode: Sequence[str]) -> list[tuple[float, str]]:
    """(time, mode) at the first sample and wherever the mode changes."""
    changes = []
    previous = None
    for t, name in zip(time_s, mode, strict=True):
        if name != previous:
            changes.append((float(t), name))
            previous = name
    return changes


def _draw_norms(axes: Sequence[Axes], runs: Sequence[tuple[str | None, np.ndarray, Mapping[str, np.ndarray]]],
                missing: str) -> None:
    """One panel per :data:`NORM_KEYS` entry, in order, each on its own y scale (issue 25, item 16). ``runs``
    are (legend label or None, time (s), norms by key); NaN samples (the law not adapting) are left out. A
    panel no run has data for says ``missing``."""
    for axis, key in zip(axes, NORM_KEYS, strict=True):
        drawn = False
        for index, (label, time_s, norms) in enumerate(runs):
            values = norms.get(key)
            if values is None:
                continue
            values = np.asarray(values, dtype=float)
            ok = np.isfinite(values)
            if np.any(ok):
                axis.plot(np.asarray(time_s)[ok], values[ok], lw=1.0, color=f"C{index}", label=label)
                drawn = True
        if not drawn:
            axis.text(0.5, 0.5, missing, ha="center", va="center", transform=axis.transAxes)
        axis.set_ylabel(NORM_LABELS[key])


# --- trace front end: the SITL runners ---------------------------------------------------------------

def plot_tracking(traces: Mapping[str, Trace], path: str | Path, title: str = "") -> Path:
    """Fig. 1 style: one column per run label, eta (deg) and A_z (ft/s^2) with their commands."""
    labels = list(traces)
    figure = _figure((5.2 * len(labels), 6.5))
    axes = figure.subplots(2, len(labels), squeeze=False, sharex=True)
    for j, label in enumerate(labels):
        tr = traces[label]
        ax_eta, ax_az = axes[0, j], axes[1, j]
        ax_eta.plot(tr["time_s"], np.degrees(tr["eta"]), lw=1.0, label="eta")
        ax_eta.plot(tr["time_s"], np.degrees(tr["eta_cmd"]), "k--", lw=0.8, label="eta_cmd")
        ax_az.plot(tr["time_s"], tr["az"], lw=1.0, label="A_z")
        ax_az.plot(tr["time_s"], tr["az_cmd"], "k--", lw=0.8, label="A_z_cmd")
        ax_eta.set_title(label)
        ax_eta.set_ylabel("eta (deg)")
        ax_az.set_ylabel("A_z (ft/s^2)")
        ax_az.set_xlabel("time (s)")
        finite = tr["az"][np.isfinite(tr["az"])]
        if finite.size and np.max(np.abs(finite)) > 6:
            ax_az.set_ylim(-6, 6)
        eta_f = np.degrees(tr["eta"][np.isfinite(tr["eta"])])
        if eta_f.size and np.ptp(eta_f) > 12:
            ax_eta.set_ylim(np.degrees(tr["eta_cmd"][0]) - 6, np.degrees(tr["eta_cmd"][0]) + 6)
        for ax in (ax_eta, ax_az):
            _finish(ax, 8)
    if title:
        figure.suptitle(title)
    figure.tight_layout()
    return _save(figure, path, dpi=100)


def adaptation_figure(traces: Mapping[str, Trace], title: str = "") -> Figure:
    """Fig. 2 style: the norms of Lambda, Psi_1, Psi_2 and Psi_m over time, one panel per parameter group
    (stacked, sharing the time axis, each on its own y scale: issue 25, item 16), one line per run label."""
    figure = _figure((8.0, 9.0))
    axes = figure.subplots(len(NORM_KEYS), 1, sharex=True, squeeze=False)[:, 0]
    _draw_norms(axes, [(label, tr["time_s"], tr) for label, tr in traces.items()], "no data")
    axes[-1].set_xlabel("time (s)")
    for axis in axes:
        _finish(axis, 8)
    figure.align_ylabels(axes)
    if title:
        figure.suptitle(title)
    figure.tight_layout()
    return figure


def plot_adaptation(traces: Mapping[str, Trace], path: str | Path, title: str = "") -> Path:
    """Draw :func:`adaptation_figure` into the PNG ``path``; return it."""
    return _save(adaptation_figure(traces, title), path, dpi=100)


# --- log front end: vfa-ground plot ------------------------------------------------------------------

def run_figure(run: RunSeries, title: str, norms_missing: str = "no adaptation data") -> Figure:
    """Panels against simulation time: eta and its command (deg, with the plant truth when there is one),
    A_z and its command (ft/s^2), the commanded u_p = [d_ao, d_ec] (deg from trim), then one panel per
    adaptive parameter norm, each on its own y scale (issue 25, item 16; ``norms_missing`` is written in a
    norm's panel when the run has none). Failsafe intervals are shaded, mode changes marked, and the title
    gets the controller modes appended."""
    figure = _figure((10, 15), layout="constrained")
    axes = figure.subplots(3 + len(NORM_KEYS), 1, sharex=True,
                           gridspec_kw={"height_ratios": [3, 3, 3] + [2] * len(NORM_KEYS)})
    eta_axis, az_axis, input_axis, *norm_axes = axes

    eta_axis.plot(run.time_s, np.degrees(run.eta), label="eta (measured)")
    eta_axis.plot(run.time_s, np.degrees(run.eta_cmd), "--", label="eta command")
    if len(run.truth_time_s):
        eta_axis.plot(run.truth_time_s, np.degrees(run.truth_eta), ":", linewidth=1.0, label="eta (truth)")
    eta_axis.set_ylabel("eta (deg)")

    az_axis.plot(run.time_s, run.az, label="A_z (measured)")
    az_axis.plot(run.time_s, run.az_cmd, "--", label="A_z command")
    az_axis.set_ylabel("A_z (ft/s$^2$)")

    for index, name in enumerate(("d_ao", "d_ec")):
        input_axis.plot(run.time_s, np.degrees(run.u_cmd[:, index]), label=f"{name} command (from trim)")
    input_axis.set_ylabel("u_p (deg)")

    _draw_norms(norm_axes, [(None, run.norms_time_s, run.norms)], norms_missing if not run.norms else "no data")
    norm_axes[-1].set_xlabel("simulation time (s)")
    figure.align_ylabels(axes)

    failsafe = intervals(run.time_s, run.failsafe)
    changes = mode_changes(run.time_s, run.mode)
    for axis in axes:
        for start, end in failsafe:
            axis.axvspan(start, end, color="tab:red", alpha=0.15, linewidth=0)
        for time_s, _ in changes[1:]:
            axis.axvline(time_s, color="grey", linewidth=0.8, linestyle="-.")
        _finish(axis, "small")
    modes = ", ".join(f"{name} from {time_s:.1f} s" for time_s, name in changes)
    eta_axis.set_title(f"{title}\ncontroller: {modes}" + (", failsafe shaded" if failsafe else ""))
    return figure


def plot_run(run: RunSeries, path: str | Path, title: str, norms_missing: str = "no adaptation data") -> Path:
    """Draw :func:`run_figure` into the PNG ``path``; return it."""
    return _save(run_figure(run, title, norms_missing), path, dpi=110)
