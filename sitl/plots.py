"""Plots of a run like the seed's Fig. 1 (eta and A_z with commands) and Fig. 2 (adaptive parameter
norms), from an in-process trace or the same columns decoded from an MCAP log."""

from __future__ import annotations

from pathlib import Path

import numpy as np


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _save(plt, fig, path, title: str) -> None:
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def plot_tracking(traces: dict[str, dict[str, np.ndarray]], path: str | Path, title: str = "") -> None:
    """Fig. 1 style: one column per run label, eta (deg) and A_z (ft/s^2) with their commands."""
    plt = _pyplot()
    labels = list(traces)
    fig, axes = plt.subplots(2, len(labels), figsize=(5.2 * len(labels), 6.5), squeeze=False, sharex=True)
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
            ax.grid(True, alpha=0.3)
            ax.legend(loc="best", fontsize=8)
    _save(plt, fig, path, title)


def plot_adaptation(traces: dict[str, dict[str, np.ndarray]], path: str | Path, title: str = "") -> None:
    """Fig. 2 style: norms of Lambda, Psi_1, Psi_2, Psi_m over time, one panel per run label."""
    plt = _pyplot()
    labels = list(traces)
    fig, axes = plt.subplots(1, len(labels), figsize=(5.2 * len(labels), 3.8), squeeze=False)
    for j, label in enumerate(labels):
        tr = traces[label]
        ax = axes[0, j]
        t = tr["time_s"]
        for key, name in (("lambda_norm", "||Lambda||"), ("psi1_norm", "||Psi_1||"), ("psi2_norm", "||Psi_2||"),
                          ("psi_m_norm", "||Psi_m||")):
            vals = tr.get(key)
            if vals is None:
                continue
            ok = np.isfinite(vals)
            if np.any(ok):
                ax.plot(t[ok], vals[ok], lw=1.0, label=name)
        ax.set_title(label)
        ax.set_xlabel("time (s)")
        ax.set_ylabel("Frobenius norm")
        ax.grid(True, alpha=0.3)
        ax.legend(loc="best", fontsize=8)
    _save(plt, fig, path, title)
