"""Continuous-time adaptive laws (spec control-design.md; seed Sec. IV-C, IV-F).

These are the right-hand sides the discrete controller implements and the continuous-time
reference integrates. Notation (seed): n = 10 design states x = [x_p, u_p, w], m = 2 inputs,
p = 3 measured outputs y = [q, w_eta, w_Az / V0].

Relative degree two, state of the controller (control-design.md, "Relative-degree-two adaptive
controller"):
- x_m (n): the closed-loop reference model (CRM), seed eq. (20);
- ubar_bl (m), xbar_m (n), ebar_ys (p): the filters of seed eq. (22);
- Psi_Lambda ((m + 2n) x m) = [Lambda; Psi_1; Psi_2] and Psi_m (p x m), adapted by seed eq. (35).

The operator (a1^1 s + a1^0) in seed eqs. (19)-(20) is applied by the product rule,
d/dt(Psi^T chibar) = Psi_dot^T chibar + Psi^T chibar_dot, with Psi_dot from (35) and chibar_dot from
the filter and CRM equations: nothing is differentiated numerically.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from proto.adaptation import CONFIG_FIELDS, GAMMA_FIELDS, check_value


@dataclass(frozen=True)
class Rd2Gains:
    """The relative-degree-two design at one point, in the design coordinates x = [x_p, u_p, w].

    The first eleven fields are everything the law needs (seed eqs. (17)-(22), (35)); the keyword
    fields after them are the design record the gain table stores with it (:mod:`fsw.gain_table`),
    None when the gains were made for the law alone.
    """

    A: np.ndarray      # (n, n)  seed eq. (10)
    B2: np.ndarray     # (n, m)
    Bz: np.ndarray     # (n, r)
    C: np.ndarray      # (p, n)
    K: np.ndarray      # (m, n)  u_bl = -K x_m, seed eq. (18)
    L: np.ndarray      # (n, p)  seed eq. (26)
    S: np.ndarray      # (p, p)  seed eq. (23)
    S2: np.ndarray     # (m, p)  first m rows of S (seed, after Lemma 1)
    Rinv: np.ndarray   # (p, p)  seed eq. (24)
    a1_1: float        # a1^1 of the filter (a1^1 s + a1^0), seed eq. (19)
    a1_0: float        # a1^0, seed eq. (19)
    # -- design record (the gain-table file; control-design.md "Gain scheduling")
    B1: np.ndarray | None = None                 # (n, m)  seed eq. (10): [B_p; 0; D_z] = A B2 / c + B2
    Cz: np.ndarray | None = None                 # (r, n)  z = C_z x = [C_pz, D_z, 0] x, seed eq. (8)
    Dz: np.ndarray | None = None                 # (r, m)  D_z of seed eq. (8) (for reference; C_z holds it)
    Bs1: np.ndarray | None = None                # (n, p - m)  fictitious input of Lemma 3
    Bbar: np.ndarray | None = None               # (n, p)  Bbar2^1 of seed eq. (14)
    P_kyp: np.ndarray | None = None              # (n, n)  KYP certificate of Lemma 1: P Bbar = (S C)^T
    zeros: np.ndarray | None = None              # squared-up zeros of {A, [B2, Bs1], C} (Lemma 3)
    zeros_Bbar: np.ndarray | None = None         # (n - p,)  transmission zeros of {A, Bbar, C}
    crm_poles: np.ndarray | None = None          # (n,)  eig(A - L C), the CRM of seed eq. (20)
    epsilon: float | None = None                 # epsilon of seed eq. (24)
    epsilon_min: float | None = None             # smallest certifying epsilon on the chosen basis
    epsilon_min_nominal: float | None = None     # ... for the nominal SPR condition (Lemma 1, no uncertainty)
    epsilon_min_seed_uncertainty: float | None = None   # ... for Lemma 1 at the seed's uncertainty
    spr_margin: float | None = None              # decay sigma with G(s - sigma) still SPR (spr.certify_spr)
    tau_nominal_s: float | None = None           # nominal actuator time constant, c = 1/tau, seed eq. (9)


@dataclass(frozen=True)
class Rd2Stacked:
    """Rd2Gains rearranged for few matrix products per step (the same equations):
    out_map = [C; K] (e_y and u_bl from one product), error_map = [Rinv S; S2] (e_ys and S2 e_y),
    xi_matrix, xi_input = F, G of xi' = F xi + G [y; z_cmd; psi_term] (:func:`rd2_linear_part`:
    seed eqs. (18), (20)-(22) for xi = [x_m, ubar_bl, xbar_m, ebar_ys]), and chi_select, the signed
    selection chibar = [ubar_bl; -x_m; -xbar_m] = chi_select xi."""

    out_map: np.ndarray
    error_map: np.ndarray
    xi_matrix: np.ndarray
    xi_input: np.ndarray
    chi_select: np.ndarray
    a1_1: float
    a1_0: float

    @classmethod
    def from_gains(cls, g: Rd2Gains) -> Rd2Stacked:
        F, G = rd2_linear_part(g)
        return cls(np.vstack([g.C, g.K]), np.vstack([g.Rinv @ g.S, g.S2]), F, G, chi_selection(*g.B2.shape,
                   g.C.shape[0]), g.a1_1, g.a1_0)


def chi_selection(n: int, m: int, p: int) -> np.ndarray:
    """chibar = [ubar_bl; -x_m; -xbar_m] (seed, after eq. 19) as a signed selection of xi."""
    sel = np.zeros((m + 2 * n, 2 * n + m + p))
    sel[:m, n:n + m] = np.eye(m)
    sel[m:m + n, :n] = -np.eye(n)
    sel[m + n:, n + m:2 * n + m] = -np.eye(n)
    return sel


def rd2_linear_part(g: Rd2Gains) -> tuple[np.ndarray, np.ndarray]:
    """F (2n + m + p square) and G ((2n + m + p) x (p + r + m)) of xi' = F xi + G [y; z_cmd; psi_term]:
      x_m'     = (A - B2 K - L C) x_m + L y + Bz z_cmd + B2 psi_term      (20), u_bl = -K x_m (18)
      ubar_bl' = (-K x_m - a1^0 ubar_bl) / a1^1                            (22)
      xbar_m'  = (x_m - a1^0 xbar_m) / a1^1                                (22)
      ebar_ys' = Rinv S (y - C x_m) - (a1^0 / a1^1) ebar_ys                (21), (22)"""
    n, m = g.B2.shape
    p, r = g.C.shape[0], g.Bz.shape[1]
    a11, a10 = g.a1_1, g.a1_0
    size = 2 * n + m + p
    F = np.zeros((size, size))
    G = np.zeros((size, p + r + m))
    ix, iu, ixb, ie = slice(0, n), slice(n, n + m), slice(n + m, 2 * n + m), slice(2 * n + m, size)
    F[ix, ix] = g.A - g.B2 @ g.K - g.L @ g.C
    F[iu, ix] = -g.K / a11
    F[iu, iu] = -(a10 / a11) * np.eye(m)
    F[ixb, ix] = np.eye(n) / a11
    F[ixb, ixb] = -(a10 / a11) * np.eye(n)
    F[ie, ix] = -g.Rinv @ g.S @ g.C
    F[ie, ie] = -(a10 / a11) * np.eye(p)
    G[ix, :p] = g.L
    G[ix, p:p + r] = g.Bz
    G[ix, p + r:] = g.B2
    G[ie, :p] = g.Rinv @ g.S
    return F, G


@dataclass(frozen=True)
class Rd1Gains:
    """The relative-degree-one comparison law (seed ref. [14]): model without actuator states.

    The first seven fields are what the law needs; the keyword fields after them are the design
    record the gain table stores with it (:mod:`fsw.gain_table`), None for the law alone.
    """

    A: np.ndarray      # (n1, n1), n1 = 8, x = [x_p, w]
    B: np.ndarray      # (n1, m) = [B_p; 0; D_z] without the actuator states
    Bz: np.ndarray     # (n1, r)
    C: np.ndarray      # (p, n1)
    K: np.ndarray      # (m, n1)  u_bl = -K x_m, seed eq. (18) on the rd1 model
    L: np.ndarray      # (n1, p)  L = Bbar R^-1 S, seed eqs. (25)-(26) with Bbar = [B, Bs]
    S_m: np.ndarray    # (m, p)  first m rows of S
    # -- design record (the gain-table file; control-design.md "Relative-degree-one adaptive controller")
    Bs: np.ndarray | None = None           # (n1, p - m)  fictitious input of the squaring-up (Lemma 3)
    Bbar: np.ndarray | None = None         # (n1, p)  [B, Bs]
    Cz: np.ndarray | None = None           # (r, n1)  z = Cz x + Dz u
    Dz: np.ndarray | None = None           # (r, m)
    S: np.ndarray | None = None            # (p, p)  seed eq. (23) with Bbar = [B, Bs]
    Rinv: np.ndarray | None = None         # (p, p)  seed eq. (24) with Bbar = [B, Bs]
    P_kyp: np.ndarray | None = None        # (n1, n1)  KYP certificate (Lemma 1): P Bbar = (S C)^T
    zeros: np.ndarray | None = None        # (n1 - p,)  squared-up zeros of {A, Bbar, C}
    crm_poles: np.ndarray | None = None    # (n1,)  eig(A - L C)
    epsilon: float | None = None           # epsilon of seed eq. (24)
    epsilon_min: float | None = None       # smallest certifying epsilon
    spr_margin: float | None = None        # decay sigma with G(s - sigma) still SPR (spr.certify_spr)


#: Gammas of the spec's starting values (control-design.md "Relative-degree-two adaptive controller"),
#: taken from a reference design whose outputs are NOT scaled: this design's y = [q, w_eta, w_Az / V0]
#: makes the gradient S2 e_y smaller, so the flight software flies the gain table's Gammas, derived from
#: these by fsw.design.adaptation_rates (project issue 23), never these directly.
REFERENCE_GAMMAS = {"gamma_lambda": 2000.0, "gamma_psi": 0.2, "gamma_m": 400.0,
                    "rd1_gamma_lambda": 2000.0, "rd1_gamma_psi": 0.2}


@dataclass(frozen=True)
class AdaptationConfig:
    """Adaptation gains, projection bounds (control-design.md; seed Assumptions 5-6) and the robustness
    modification of the adaptive laws. The modification goes BEYOND THE SEED (its (35) has projection
    only); it is what fielded adaptive flight control adds (Lavretsky and Wise 2013, ch. 11):

    - "none" (default, project issue 23): the seed's (35) with projection only;
    - "sigma": sigma-modification, Psi_dot += -Gamma sigma (Psi - Psi_0);
    - "e-modification": Psi_dot += -Gamma sigma ||e_y|| (Psi - Psi_0) (Narendra and
      Annaswamy 1987): the leakage scales with the tracking error, so it acts in a burst and fades
      when the loop tracks;
    - "dead-zone": no adaptation while ||e_y|| < dead_zone (y in the scaled design units).

    The leakage gain is ``sigma`` on the Psi_1, Psi_2 and Psi_m rows and ``sigma_lambda`` on the Lambda
    rows: the Lambda estimate must be free to travel far from I when effectiveness is lost (its ideal
    value is Lambda_eff*^-1), so it leaks ten times more weakly. Psi_0 is the nominal start (Lambda = I,
    Psi_1 = Psi_2 = Psi_m = 0): the leakage pulls towards the baseline controller, never away from it.
    The leakage biases the estimate towards Psi_0 and, at the reference's rates, pinned it near its start
    (docs/study/adaptation-sweep/): projection is the default robustness tool (issue 23).

    The field defaults are the reference's Gammas (REFERENCE_GAMMAS) for the law's unit tests; the
    designed values travel in the gain table (``params.adaptation``, :meth:`from_dict`) and a scenario
    or campaign overrides them (:meth:`with_overrides`, proto.adaptation).

    Bounds: ``psi_max`` is the seed's Psi_max (Assumption 5) for Psi_1, Psi_2 and Psi_m; ``lambda_max``
    bounds ||Lambda estimate||_F. The Lambda estimate targets Lambda_eff*^-1, not Lambda* (sitl/analysis/ideal.py),
    so Assumption 6's Lambda_max = 2 (a bound on ||Lambda*||) does not bound it: the ball is sized for an
    effectiveness down to 0.1 per channel (||10 I||_F = 14.1 < 15). The launcher checks per scenario that
    the ideal estimate lies inside it and that Assumption 6 holds (sitl/analysis/assumptions.py).
    """

    gamma_lambda: float = 2000.0       # Gamma on the Lambda rows of Psi_Lambda (REFERENCE_GAMMAS)
    gamma_psi: float = 0.2             # Gamma on the Psi_1 and Psi_2 rows
    gamma_m: float = 400.0             # Gamma_m of Psi_m
    lambda_max: float = 15.0           # ||Lambda estimate||_F bound (see the class docstring)
    psi_max: float = 30.0              # ||Psi_1||, ||Psi_2|| bound (Assumption 5); also used for Psi_m
    rd1_gamma_lambda: float = 2000.0   # relative-degree-one law: Gamma on Lambda
    rd1_gamma_psi: float = 0.2         # relative-degree-one law: Gamma on Psi
    modification: str = "none"         # MODIFICATIONS (class docstring)
    sigma: float = 0.1                 # leakage gain of "sigma" and "e-modification" (Psi rows)
    dead_zone: float = 1e-3            # ||e_y|| threshold of "dead-zone"
    sigma_lambda: float = 0.01         # leakage gain on the Lambda rows (0: projection only there)

    def validate(self, where: str = "adaptation") -> AdaptationConfig:
        """Every field checked by the contract (proto.adaptation.check_value); raises naming it."""
        for name in CONFIG_FIELDS:
            check_value(name, getattr(self, name), where)
        return self

    def to_dict(self) -> dict:
        """The fields as the gain table's ``params.adaptation`` stores them."""
        return {name: getattr(self, name) for name in CONFIG_FIELDS}

    @classmethod
    def from_dict(cls, data: dict, where: str = "adaptation") -> AdaptationConfig:
        """From a gain table's ``params.adaptation``: every field present and valid, nothing else."""
        if not isinstance(data, dict):
            raise ValueError(f"{where}: must be an object, got {data!r}")
        missing = [name for name in CONFIG_FIELDS if name not in data]
        unknown = [name for name in data if name not in CONFIG_FIELDS]
        if missing or unknown:
            raise ValueError(f"{where}: missing field(s) {missing}, unknown field(s) {unknown} "
                             f"(fields: {', '.join(CONFIG_FIELDS)})")
        values = {name: check_value(name, data[name], where) for name in CONFIG_FIELDS}
        return cls(**values).validate(where)

    def with_overrides(self, override, where: str = "adaptation") -> AdaptationConfig:
        """This configuration with a validated override (proto.adaptation.parse_overrides) applied: the
        named fields replaced, then every Gamma multiplied by ``gamma_scale`` if it is given."""
        values = self.to_dict()
        scale = 1.0
        for name, value in override:
            if name == "gamma_scale":
                scale = float(value)
            else:
                values[name] = value
        for name in GAMMA_FIELDS:
            values[name] = float(values[name]) * scale
        return AdaptationConfig(**values).validate(where)

    def leakage(self, e_y: np.ndarray) -> float:
        """sigma_eff of the leakage term -Gamma sigma_eff (Psi - Psi_0) (0 for "none", "dead-zone")."""
        if self.modification == "sigma":
            return self.sigma
        if self.modification == "e-modification":
            return self.sigma * math.sqrt(float(np.dot(e_y, e_y)))
        return 0.0

    def leakage_gains(self, gamma_rows: np.ndarray, m: int) -> np.ndarray:
        """Per-row gain of the leakage -Gamma sigma_eff (Psi - Psi_0): Gamma_i, with the first m (Lambda)
        rows scaled by sigma_lambda / sigma."""
        gains = np.array(gamma_rows, dtype=float)
        gains[:m] *= self.sigma_lambda / self.sigma
        return gains

    def in_dead_zone(self, e_y: np.ndarray) -> bool:
        return self.modification == "dead-zone" and float(np.dot(e_y, e_y)) < self.dead_zone * self.dead_zone


def deviation_from_nominal(params: np.ndarray, m: int) -> np.ndarray:
    """Psi - Psi_0 for a stacked estimate whose first m rows are Lambda (nominal I) and the rest Psi
    (nominal 0): what the robustness leakage pulls back."""
    deviation = params.copy()
    deviation[:m] -= np.eye(m)
    return deviation


def project_rate(param: np.ndarray, rate: np.ndarray, bound: float) -> np.ndarray:
    """Projection operator on the ball ||param||_F <= bound: on or outside the boundary, remove
    the outward normal component of the rate (Lavretsky & Wise 2013, ch. 11; control-design.md
    "Add projection to the bounds of Assumptions 5-6")."""
    norm2 = float(np.vdot(param, param))
    if norm2 >= bound * bound * (1.0 - 1e-9):   # on the boundary up to rounding, or outside
        outward = float(np.vdot(param, rate))
        if outward > 0.0:
            return rate - param * (outward / norm2)
    return rate


def clip_in_place(block: np.ndarray, bound: float) -> float:
    """:func:`clip_to_ball` on a view, in place; returns the squared norm after clipping."""
    norm2 = float(np.vdot(block, block))
    if norm2 > bound * bound:
        block *= bound / norm2 ** 0.5
        return bound * bound
    return norm2


def clip_to_ball(param: np.ndarray, bound: float) -> tuple[np.ndarray, float]:
    """Keep a discretely updated parameter on the projection set; returns it and its squared norm."""
    norm2 = float(np.vdot(param, param))
    if norm2 > bound * bound:
        return param * (bound / norm2 ** 0.5), bound * bound
    return param, norm2


@dataclass
class Rd2State:
    """xi = [x_m (n), ubar_bl (m), xbar_m (n), ebar_ys (p)] in one array (the ZOH-discretized part)
    and the adaptive parameters."""

    xi: np.ndarray                    # (2n + m + p)
    psi_lambda: np.ndarray            # (m + 2n, m) = [Lambda; Psi_1; Psi_2]
    psi_m: np.ndarray                 # (p, m)
    n: int
    m: int
    # Squared Frobenius norms of [Lambda, Psi_1, Psi_2, Psi_m] if the owner keeps them current (the
    # discrete controller does, after each update): projection is skipped for a block well inside
    # its ball. None: always evaluate the projection operator.
    block_norms2: list[float] | None = None

    @property
    def crm_state(self) -> np.ndarray:           # x_m, seed eq. (20)
        return self.xi[:self.n]

    @classmethod
    def nominal(cls, n: int, m: int, p: int) -> Rd2State:
        """Nominal estimates: Lambda = I, Psi_1 = Psi_2 = 0, Psi_m = 0 (control-design.md, "Baseline")."""
        psi_lambda = np.zeros((m + 2 * n, m))
        psi_lambda[:m, :m] = np.eye(m)
        return cls(np.zeros(2 * n + m + p), psi_lambda, np.zeros((p, m)), n, m)


@dataclass(frozen=True)
class Rd2Rates:
    u: np.ndarray                 # control input to the actuators (m)
    u_bl: np.ndarray              # baseline, seed eq. (18)
    e_y: np.ndarray               # y - y_m, seed eq. (21)
    psi_term: np.ndarray          # (a1^1 s + a1^0)(Psi_m^T ebar_ys), seed eq. (20)
    xi_rate: np.ndarray           # d/dt [x_m, ubar_bl, xbar_m, ebar_ys]
    psi_lambda_rate: np.ndarray
    psi_m_rate: np.ndarray


def rd2_rates(g: Rd2Stacked, st: Rd2State, y: np.ndarray, z_cmd: np.ndarray, adapt: bool,
              cfg: AdaptationConfig, gamma_rows: np.ndarray) -> Rd2Rates:
    """Seed eqs. (17)-(22) and (35) at one instant. ``gamma_rows`` is the diagonal of Gamma_Lambda
    (:func:`rd2_gamma_rows`)."""
    n, m = st.n, st.m
    a11, a10 = g.a1_1, g.a1_0
    xi = st.xi
    ebar = xi[2 * n + m:]
    cx_kx = g.out_map @ xi[:n]
    p = cx_kx.shape[0] - m
    e_y = y - cx_kx[:p]                                 # (21): e_y = y - y_m, y_m = C x_m
    u_bl = -cx_kx[p:]                                   # (18)
    es = g.error_map @ e_y
    e_ys = es[:p]                                       # (21): e_ys = R_in^-1 S e_y
    s2_e_y = es[p:]                                     # (e_y^T S2^T)^T
    chibar = g.chi_select @ xi                          # chibar = [ubar_bl; -x_m; -xbar_m]
    psi_lambda, psi_m = st.psi_lambda, st.psi_m
    if adapt and cfg.in_dead_zone(e_y):
        adapt = False
    if adapt:
        psi_lambda_rate = np.multiply.outer(-gamma_rows * chibar, s2_e_y)          # (35), chibar for chi
        psi_m_rate = np.multiply.outer(cfg.gamma_m * ebar, s2_e_y)                # (35)
        sigma_eff = cfg.leakage(e_y)
        if sigma_eff > 0.0:   # robustness modification (AdaptationConfig): leakage towards Psi_0
            psi_lambda_rate -= sigma_eff * (cfg.leakage_gains(gamma_rows, m)[:, None]
                                            * deviation_from_nominal(psi_lambda, m))
            psi_m_rate -= (sigma_eff * cfg.gamma_m) * psi_m
        norms2 = st.block_norms2
        lam2, psi2 = (cfg.lambda_max * (1 - 1e-6)) ** 2, (cfg.psi_max * (1 - 1e-6)) ** 2
        if norms2 is None or norms2[0] >= lam2:
            psi_lambda_rate[:m] = project_rate(psi_lambda[:m], psi_lambda_rate[:m], cfg.lambda_max)
        if norms2 is None or norms2[1] >= psi2:
            psi_lambda_rate[m:m + n] = project_rate(psi_lambda[m:m + n], psi_lambda_rate[m:m + n], cfg.psi_max)
        if norms2 is None or norms2[2] >= psi2:
            psi_lambda_rate[m + n:] = project_rate(psi_lambda[m + n:], psi_lambda_rate[m + n:], cfg.psi_max)
        if norms2 is None or norms2[3] >= psi2:
            psi_m_rate = project_rate(psi_m, psi_m_rate, cfg.psi_max)
        # (20): (a1^1 s + a1^0)(Psi_m^T ebar_ys) by the product rule; with (22),
        # a1^1 ebar_ys' + a1^0 ebar_ys = a1^1 e_ys.
        psi_term = a11 * (psi_m_rate.T @ ebar + psi_m.T @ e_ys)
    else:
        psi_lambda_rate = None
        psi_m_rate = None
        psi_term = a11 * (psi_m.T @ e_ys)
    xi_rate = g.xi_matrix @ xi + g.xi_input @ np.concatenate((y, z_cmd, psi_term))   # (18), (20)-(22)
    # (17) + (19): u = (a1^1 s + a1^0)(Psi_Lambda^T chibar), by the product rule:
    # Psi^T (a1^1 chibar' + a1^0 chibar) + a1^1 Psi'^T chibar, chibar' = chi_select xi'.
    u = psi_lambda.T @ (g.chi_select @ (a11 * xi_rate + a10 * xi))
    if psi_lambda_rate is not None:
        u = u + a11 * (psi_lambda_rate.T @ chibar)
    return Rd2Rates(u, u_bl, e_y, psi_term, xi_rate, psi_lambda_rate, psi_m_rate)


def rd2_gamma_rows(cfg: AdaptationConfig, n: int, m: int) -> np.ndarray:
    """Diagonal of Gamma_Lambda: gamma_lambda on the Lambda rows, gamma_psi on Psi_1 and Psi_2."""
    gamma = np.full(m + 2 * n, cfg.gamma_psi)
    gamma[:m] = cfg.gamma_lambda
    return gamma


def rd1_linear_part(g: Rd1Gains) -> tuple[np.ndarray, np.ndarray]:
    """F, G of x_m' = (A - B K - L C) x_m + [L, Bz] [y; z_cmd] (the rd1 CRM with u_bl = -K x_m)."""
    return g.A - g.B @ g.K - g.L @ g.C, np.hstack([g.L, g.Bz])


@dataclass
class Rd1State:
    crm_state: np.ndarray      # x_m (n1)
    lambda_psi: np.ndarray     # [Lambda; Psi] ((m + n1) x m)

    @classmethod
    def nominal(cls, n1: int, m: int) -> Rd1State:
        lp = np.zeros((m + n1, m))
        lp[:m, :m] = np.eye(m)
        return cls(np.zeros(n1), lp)


@dataclass(frozen=True)
class Rd1Rates:
    u: np.ndarray
    u_bl: np.ndarray
    e_y: np.ndarray
    crm_rate: np.ndarray
    lambda_psi_rate: np.ndarray


def rd1_rates(g: Rd1Gains, st: Rd1State, y: np.ndarray, z_cmd: np.ndarray, adapt: bool,
              cfg: AdaptationConfig) -> Rd1Rates:
    """Relative-degree-one CRM adaptive law (control-design.md, "Relative-degree-one adaptive
    controller"): u = Lambda^T u_bl - Psi^T x_m, [Lambda; Psi]_dot = -Gamma [u_bl; -x_m] e_y^T S_m^T."""
    m = g.B.shape[1]
    x_m = st.crm_state
    u_bl = -g.K @ x_m
    e_y = y - g.C @ x_m
    regressor = np.concatenate([u_bl, -x_m])
    u = st.lambda_psi.T @ regressor            # = Lambda^T u_bl - Psi^T x_m
    if adapt and cfg.in_dead_zone(e_y):
        adapt = False
    if adapt:
        gamma = np.full(regressor.shape[0], cfg.rd1_gamma_psi)
        gamma[:m] = cfg.rd1_gamma_lambda
        rate = -(gamma * regressor)[:, None] * (g.S_m @ e_y)[None, :]
        sigma_eff = cfg.leakage(e_y)
        if sigma_eff > 0.0:   # robustness modification (AdaptationConfig): leakage towards [I; 0]
            rate -= sigma_eff * cfg.leakage_gains(gamma, m)[:, None] * deviation_from_nominal(st.lambda_psi, m)
        rate[:m] = project_rate(st.lambda_psi[:m], rate[:m], cfg.lambda_max)
        rate[m:] = project_rate(st.lambda_psi[m:], rate[m:], cfg.psi_max)
    else:
        rate = np.zeros_like(st.lambda_psi)
    crm_rate = g.A @ x_m + g.B @ u_bl + g.Bz @ z_cmd + g.L @ e_y
    return Rd1Rates(u, u_bl, e_y, crm_rate, rate)
