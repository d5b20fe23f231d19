"""Trims and eigenvalues over dihedral (the way Gibson et al. 2011, Figs. 6-7, show them)."""

from __future__ import annotations

import numpy as np

from simulator.params import AirframeParams
from simulator.trim import linearize, trim


def dihedral_sweep(eta_from_deg: float, eta_to_deg: float, eta_step_deg: float, speed_ft_s: float = 68.0,
                   altitude_ft: float = 40_000.0, alpha_deg: float = 2.8,
                   params: AirframeParams | None = None) -> list[dict]:
    """One row per dihedral: the trim and the eigenvalues of A (spec vfa-model.md)."""
    if not eta_step_deg > 0:
        raise ValueError(f"--step must be > 0 deg, got {eta_step_deg}")
    if eta_to_deg < eta_from_deg:
        raise ValueError(f"--to ({eta_to_deg}) must be >= --from ({eta_from_deg})")
    count = int(np.floor((eta_to_deg - eta_from_deg) / eta_step_deg + 1e-9)) + 1
    rows = []
    for i in range(count):
        eta = eta_from_deg + i * eta_step_deg
        tp = trim(eta, speed_ft_s, altitude_ft, alpha_deg, params)
        eig = np.linalg.eigvals(linearize(tp).A)
        eig = eig[np.argsort(eig.real)]
        rows.append({"eta_deg": round(eta, 10), "trim": tp.to_json(),
                     "eigenvalues": [[float(e.real), float(e.imag)] for e in eig]})
    return rows


def phugoid_real_part(row: dict) -> float:
    """Real part of the lightly damped oscillatory pair with |imag| < 2 rad/s (the phugoid/pitch mode)."""
    pair = [e for e in row["eigenvalues"] if 0.05 < abs(e[1]) < 2.0]
    if not pair:
        raise ValueError(f"no phugoid pair at eta = {row['eta_deg']} deg")
    return max(e[0] for e in pair)


def plot_sweep(rows: list[dict], path: str) -> None:
    """Root locus of the eigenvalues over dihedral, and the trim inputs against dihedral."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    etas = np.array([r["eta_deg"] for r in rows])
    fig, (ax_root, ax_zoom, ax_trim) = plt.subplots(1, 3, figsize=(16, 5))
    cmap = plt.get_cmap("viridis")
    for r in rows:
        eig = np.array(r["eigenvalues"])
        color = cmap((r["eta_deg"] - etas.min()) / max(float(np.ptp(etas)), 1e-9))
        ax_root.scatter(eig[:, 0], eig[:, 1], color=color, s=12)
        ax_zoom.scatter(eig[:, 0], eig[:, 1], color=color, s=12)
    for ax in (ax_root, ax_zoom):
        ax.axvline(0.0, color="k", lw=0.6)
        ax.set_xlabel("real (1/s)")
        ax.set_ylabel("imag (rad/s)")
        ax.grid(True, alpha=0.3)
    ax_root.set_title("eigenvalues of A over dihedral")
    ax_zoom.set_xlim(-0.05, 0.05)
    ax_zoom.set_ylim(-1.0, 1.0)
    ax_zoom.set_title("phugoid pair (zoom)")
    sm = plt.cm.ScalarMappable(cmap=cmap, norm=plt.Normalize(etas.min(), etas.max()))
    fig.colorbar(sm, ax=ax_zoom, label="dihedral eta (deg)")
    names = ["aileron_outer", "elevator_center", "elevator_outer"]
    for name in names:
        ax_trim.plot(etas, [np.degrees(r["trim"]["input"][name]) for r in rows], marker="o", ms=3, label=name)
    ax_thrust = ax_trim.twinx()
    ax_thrust.plot(etas, [r["trim"]["input"]["thrust"] for r in rows], "k--", label="thrust")
    ax_thrust.set_ylabel("thrust (lbf)")
    ax_trim.set_xlabel("dihedral eta (deg)")
    ax_trim.set_ylabel("trim deflection (deg)")
    ax_trim.legend(loc="upper left")
    ax_trim.set_title("trim inputs")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
