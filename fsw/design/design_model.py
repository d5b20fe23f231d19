"""Integral-augmented design model of seed eqs. (8)-(10) and the checks of Assumptions 1-4.

Per control-design.md "Design model": with the plant linearization (A_p, B_p, C_pz, D_z) at a
trim, the actuator model u_p' = -c u_p + c u (c = 1/tau_nominal) and the integral errors
w = int(z - z_cmd), the state is x = [x_p, u_p, w] (n = n_p + 2m) and

    A  = [[A_p, B_p, 0], [0, -c I, 0], [C_pz, D_z, 0]]      B2 = [0; c I; 0]
    B1 = [B_p; 0; D_z] (= A B2 / c + B2, Assumption 4)        B_z = [0; 0; -I]
    y  = C x = [C_py x_p; diag(integral_output_scale) w]     z  = C_z x = [C_pz, D_z, 0] x.

For the VFA: x_p = [V, alpha, theta, q, eta, eta_dot], u_p = [d_ao, d_ec], z = [eta, A_z],
y = [q, w_eta, w_Az / V0] (w_Az scaled by the trim airspeed, control-design.md "L, S, R^-1":
the raw units make (24) badly conditioned). The y scaling is recorded so the runtime applies it.
Note: z = C_z x already contains D_z u_p through the actuator states, so the runtime must form
z_m = C_z x_m (the separate D_z is stored for reference only).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from fsw.design.errors import DesignCheckError
from fsw.design.statespace import input_relative_degrees, require_minimal, transmission_zeros

#: Plant state order of the simulator (vfa-model.md).
PLANT_STATE_NAMES: tuple[str, ...] = ("V", "alpha", "h", "theta", "q", "eta", "eta_dot")
#: Plant input order of the simulator (vfa-model.md).
PLANT_INPUT_NAMES: tuple[str, ...] = ("d_ac", "d_ao", "d_ec", "d_eo", "T")
#: Indices of x_p = [V, alpha, theta, q, eta, eta_dot] in the plant state (altitude dropped).
DESIGN_PLANT_STATE_INDICES: tuple[int, ...] = (0, 1, 3, 4, 5, 6)
#: Indices of u_p = [d_ao, d_ec] in the plant input.
CONTROL_INPUT_INDICES: tuple[int, ...] = (1, 2)
#: Position of q and eta inside x_p.
XP_Q_INDEX = 3
XP_ETA_INDEX = 4
#: Names of the design-model state x = [x_p, u_p, w].
DESIGN_STATE_NAMES: tuple[str, ...] = (
    "V", "alpha", "theta", "q", "eta", "eta_dot", "u_ao", "u_ec", "w_eta", "w_Az",
)
MEASURED_OUTPUT_NAMES: tuple[str, ...] = ("q", "w_eta", "w_Az")
TRACKED_OUTPUT_NAMES: tuple[str, ...] = ("eta", "A_z")

#: Relative size below which a matrix product (C B2) is taken as zero.
STRUCTURAL_ZERO_RTOL = 1e-10


@dataclass(frozen=True)
class DesignModel:
    """State-space data of seed eq. (10) at one trim (nominal: Psi1* = Psi2* = 0, Lambda* = I)."""

    a: np.ndarray        # (n, n)
    b1: np.ndarray       # (n, m)   matched plant-uncertainty input, seed (10)
    b2: np.ndarray       # (n, m)   control input through the nominal actuators
    bz: np.ndarray       # (n, r)   command input, z_cmd
    c: np.ndarray        # (p, n)   scaled measured outputs y
    cz: np.ndarray       # (r, n)   tracked outputs z = C_z x
    dz: np.ndarray       # (r, m)   D_z of seed (8) (already inside C_z through u_p)
    a_p: np.ndarray      # (n_p, n_p)
    b_p: np.ndarray      # (n_p, m)
    c_pz: np.ndarray     # (r, n_p)
    c_py: np.ndarray     # (p - r, n_p) plant rows of y (unscaled)
    y_scale: np.ndarray  # (p,) y = diag(y_scale) [C_py x_p; w]
    tau_nominal: float

    @property
    def n(self) -> int:
        return self.a.shape[0]

    @property
    def m(self) -> int:
        return self.b2.shape[1]

    @property
    def p(self) -> int:
        return self.c.shape[0]

    @property
    def n_p(self) -> int:
        return self.a_p.shape[0]

    @property
    def actuator_bandwidth(self) -> float:
        """c = 1 / tau_nominal of the nominal actuator model."""
        return 1.0 / self.tau_nominal


def build_design_model(a_p: np.ndarray, b_p: np.ndarray, c_pz: np.ndarray, d_z: np.ndarray,
                       c_py: np.ndarray, y_scale: np.ndarray, tau_nominal: float = 1.0) -> DesignModel:
    """Assemble eqs. (9)-(10) (control-design.md "Design model") from plant matrices.

    `y_scale` has one entry per measured output [C_py x_p; w]; the integral states w are measured
    (they are the controller's own integrators of the measured z).
    """
    a_p, b_p, c_pz, d_z, c_py = (np.atleast_2d(np.asarray(x, dtype=float)) for x in (a_p, b_p, c_pz, d_z, c_py))
    y_scale = np.asarray(y_scale, dtype=float).ravel()
    n_p, m = b_p.shape
    r = c_pz.shape[0]
    p_plant = c_py.shape[0]
    if a_p.shape != (n_p, n_p) or c_pz.shape != (r, n_p) or d_z.shape != (r, m) or c_py.shape[1] != n_p:
        raise DesignCheckError(
            f"plant matrix shapes do not match: A_p {a_p.shape}, B_p {b_p.shape}, C_pz {c_pz.shape}, "
            f"D_z {d_z.shape}, C_py {c_py.shape}"
        )
    if y_scale.shape != (p_plant + r,) or not np.all(y_scale > 0):
        raise DesignCheckError(f"y_scale must be {p_plant + r} positive numbers, got {y_scale}")
    if not tau_nominal > 0:
        raise DesignCheckError(f"tau_nominal must be > 0, got {tau_nominal}")
    c_act = 1.0 / tau_nominal
    n = n_p + m + r
    a = np.zeros((n, n))
    a[:n_p, :n_p] = a_p
    a[:n_p, n_p:n_p + m] = b_p
    a[n_p:n_p + m, n_p:n_p + m] = -c_act * np.eye(m)
    a[n_p + m:, :n_p] = c_pz
    a[n_p + m:, n_p:n_p + m] = d_z
    b2 = np.zeros((n, m))
    b2[n_p:n_p + m] = c_act * np.eye(m)
    b1 = np.vstack([b_p, np.zeros((m, m)), d_z])
    bz = np.zeros((n, r))
    bz[n_p + m:] = -np.eye(r)
    c_unscaled = np.zeros((p_plant + r, n))
    c_unscaled[:p_plant, :n_p] = c_py
    c_unscaled[p_plant:, n_p + m:] = np.eye(r)
    c = np.diag(y_scale) @ c_unscaled
    cz = np.hstack([c_pz, d_z, np.zeros((r, r))])
    return DesignModel(a=a, b1=b1, b2=b2, bz=bz, c=c, cz=cz, dz=d_z.copy(), a_p=a_p.copy(), b_p=b_p.copy(),
                       c_pz=c_pz.copy(), c_py=c_py.copy(), y_scale=y_scale, tau_nominal=float(tau_nominal))


def vfa_plant_matrices(a_full: np.ndarray, b_full: np.ndarray, c_az_full: np.ndarray,
                       d_az_full: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Extract (A_p, B_p, C_pz, D_z) from the simulator's 7-state, 5-input linearization.

    A_p = A[x_p, x_p], B_p = B[x_p, (d_ao, d_ec)], C_pz = [e_eta^T; C_az[x_p]],
    D_z = [0 0; D_az[(d_ao, d_ec)]] (docs/sitl-contracts.md orders).
    """
    xi, ui = list(DESIGN_PLANT_STATE_INDICES), list(CONTROL_INPUT_INDICES)
    a_full, b_full = np.asarray(a_full, float), np.asarray(b_full, float)
    c_az_full, d_az_full = np.atleast_2d(np.asarray(c_az_full, float)), np.atleast_2d(np.asarray(d_az_full, float))
    if a_full.shape != (7, 7) or b_full.shape != (7, 5) or c_az_full.shape != (1, 7) or d_az_full.shape != (1, 5):
        raise DesignCheckError(
            f"linearization shapes must be A 7x7, B 7x5, C_az 1x7, D_az 1x5; got {a_full.shape}, "
            f"{b_full.shape}, {c_az_full.shape}, {d_az_full.shape}"
        )
    a_p = a_full[np.ix_(xi, xi)]
    b_p = b_full[np.ix_(xi, ui)]
    e_eta = np.zeros((1, len(xi)))
    e_eta[0, XP_ETA_INDEX] = 1.0
    c_pz = np.vstack([e_eta, c_az_full[:, xi]])
    d_z = np.vstack([np.zeros((1, len(ui))), d_az_full[:, ui]])
    return a_p, b_p, c_pz, d_z


def vfa_design_model(a_full: np.ndarray, b_full: np.ndarray, c_az_full: np.ndarray, d_az_full: np.ndarray,
                     trim_speed_ft_s: float, tau_nominal: float = 1.0,
                     scale_az_by_speed: bool = True) -> DesignModel:
    """VFA design model: y = [q, w_eta, w_Az / V0] (or unscaled if `scale_az_by_speed` is False)."""
    a_p, b_p, c_pz, d_z = vfa_plant_matrices(a_full, b_full, c_az_full, d_az_full)
    c_py = np.zeros((1, a_p.shape[0]))
    c_py[0, XP_Q_INDEX] = 1.0
    if not trim_speed_ft_s > 0:
        raise DesignCheckError(f"trim airspeed must be > 0 ft/s, got {trim_speed_ft_s}")
    az_scale = 1.0 / trim_speed_ft_s if scale_az_by_speed else 1.0
    return build_design_model(a_p, b_p, c_pz, d_z, c_py, np.array([1.0, 1.0, az_scale]), tau_nominal)


@dataclass(frozen=True)
class AssumptionReport:
    """Numbers behind Assumptions 1-4 of the seed at one design point."""

    controllability_margin: float   # PBH sigma_min / norm, Assumption 1
    observability_margin: float     # PBH sigma_min / norm, Assumption 1
    zeros: np.ndarray               # transmission zeros of the non-square {A, B2, C}, Assumption 2
    relative_cb2: float             # ||C B2|| / (||C|| ||B2||), Assumption 3
    cab2_singular_values: np.ndarray  # of C A B2, Assumption 3
    b1_residual: float              # ||B1 - (A B2 / c + B2)|| / ||B1||, Assumption 4


def check_assumptions(model: DesignModel, zero_margin: float = 0.0) -> AssumptionReport:
    """Check Assumptions 1-4 of the seed numerically; raise `DesignCheckError` on the first failure.

    1. (A, B2, C) minimal (PBH controllability and observability).
    2. every transmission zero of {A, B2, C} has Re < -zero_margin.
    3. uniform relative degree two: C B2 = 0 and rank C A B2 = m; n - n_z - 2m >= p - m.
    4. B1 = A B2 / c + B2 and Psi1*^T B2 = 0 for every Psi1*^T = [Theta_p*^T, 0, 0], i.e. B2 has
       no component on x_p.
    """
    a, b2, c = model.a, model.b2, model.c
    ctrb, obsv = require_minimal(a, b2, c, "design model (A, B2, C), Assumption 1")
    zeros = transmission_zeros(a, b2, c)
    if zeros.size and not np.max(zeros.real) < -zero_margin:
        raise DesignCheckError(
            f"Assumption 2: {{A, B2, C}} has a transmission zero at {zeros[-1]:.6g} "
            f"(Re >= -{zero_margin:g}); zeros {np.array2string(zeros, precision=4)}"
        )
    scale = np.linalg.norm(c, 2) * np.linalg.norm(b2, 2)
    relative_cb2 = float(np.linalg.norm(c @ b2, 2) / scale)
    if relative_cb2 > STRUCTURAL_ZERO_RTOL:
        raise DesignCheckError(
            f"Assumption 3: C B2 must be 0 (relative degree two), ||C B2||/(||C|| ||B2||) = {relative_cb2:.3g}"
        )
    rd = input_relative_degrees(a, b2, c)
    cab2_sv = np.linalg.svd(c @ a @ b2, compute_uv=False)
    if rd.degrees != (2,) * model.m or rd.rank != model.m:
        raise DesignCheckError(
            f"Assumption 3: uniform relative degree two needs rank C A B2 = m = {model.m}; relative "
            f"degrees {rd.degrees}, singular values of C A B2 {np.array2string(cab2_sv, precision=4)}"
        )
    n_z = zeros.size
    if model.n - n_z - 2 * model.m < model.p - model.m:
        raise DesignCheckError(
            f"Assumption 3: n - n_z - 2m = {model.n} - {n_z} - {2 * model.m} < p - m = {model.p - model.m}"
        )
    b1_expected = a @ b2 / model.actuator_bandwidth + b2
    b1_residual = float(np.linalg.norm(model.b1 - b1_expected) / max(np.linalg.norm(model.b1), 1e-300))
    if b1_residual > 1e-12:
        raise DesignCheckError(f"Assumption 4: ||B1 - (A B2/c + B2)|| / ||B1|| = {b1_residual:.3g} > 1e-12")
    b2_on_plant_states = float(np.linalg.norm(b2[:model.n_p]))
    if b2_on_plant_states != 0.0:
        raise DesignCheckError(
            f"Assumption 4: Psi1*^T B2 = 0 needs B2 = 0 on the x_p rows, ||B2[x_p]|| = {b2_on_plant_states:.3g}"
        )
    return AssumptionReport(ctrb, obsv, zeros, relative_cb2, cab2_sv, b1_residual)
