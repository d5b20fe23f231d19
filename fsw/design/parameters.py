"""Design parameters of the offline design (every number the gain table depends on).

Defaults are the starting values of control-design.md; each is recorded in the gain table's
provenance so a table can be rebuilt from its own file.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, fields
from typing import Any, Literal

from fsw.design.errors import DesignCheckError
from fsw.design.lqr import DEFAULT_R_DIAG, DEFAULT_RD1_Q_DIAG, DEFAULT_RD2_Q_DIAG
from fsw.gain_table import BS1_VARIANTS

EpsilonPolicy = Literal["min_transient", "uniform", "per_point", "fixed"]
EpsilonBasis = Literal["nominal", "seed_uncertainty"]
Bs1Variant = Literal["relative-degree-one", "filtered-relative-degree-two"]

#: The fictitious inputs B_s1 of Lemma 3 this package builds (control-design.md "Squaring-up"):
#: "relative-degree-one" = the seed's Lemma 3: [B2, B_s1] has input relative degrees (2, 2, 1),
#: C B_s1 != 0, and only the real inputs are filtered, Bbar2^1 = [a1^1 A B2 + a1^0 B2, B_s1] (14);
#: "filtered-relative-degree-two" = C B_s1 = 0 (spec step 3) and all three columns filtered,
#: Bbar2^1 = (a1^1 A + a1^0 I)[B2, B_s1].
#: The variant of tables written before `bs1_variant` was a parameter (they were all filtered).
LEGACY_BS1_VARIANT = "filtered-relative-degree-two"
EPSILON_POLICIES: tuple[str, ...] = ("min_transient", "uniform", "per_point", "fixed")


@dataclass(frozen=True)
class DesignParams:
    """Parameters of the design (control-design.md sections in brackets)."""

    # filter (22) and differentiator a1^1 s + a1^0 ["L, S, R^-1"]
    a1_1: float = 0.2
    a1_0: float = 1.0
    # nominal actuator time constant, c = 1 / tau ["Design model"]
    tau_nominal_s: float = 1.0
    # y = [q, w_eta, w_Az / V0] ["L, S, R^-1": scale y before the design]
    scale_az_by_speed: bool = True
    # fictitious input B_s1 of Lemma 3 (fsw.gain_table.BS1_VARIANTS) ["Squaring-up"]
    bs1_variant: Bs1Variant = "relative-degree-one"
    # squaring-up ["Squaring-up" step 4]: zeros in Re s < -zero_margin, C22 by LQR(q22 I, r22 I)
    zero_margin: float = 0.1
    squaring_q22: float = 1.0
    squaring_r22: float = 1.0
    # S of (23): "polar" = orthogonal polar factor of (C Bbar)^T, "transpose" = (C Bbar)^T
    s_choice: Literal["polar", "transpose"] = "polar"
    # epsilon of (24), (27): "min_transient" = among the candidates transient_epsilon_factors x the
    # largest per-point minimal epsilon, the one with the smallest transient measure that certifies
    # (fsw.design.transient; one epsilon for the table); "uniform" = epsilon_margin x the largest
    # per-point minimal epsilon; "per_point" = epsilon_margin x each point's minimal epsilon;
    # "fixed" = epsilon_fixed everywhere.
    epsilon_policy: EpsilonPolicy = "min_transient"
    epsilon_margin: float = 1.5
    epsilon_fixed: float | None = None
    # what "minimal epsilon" certifies: "nominal" = {A - LC, Bbar, SC} SPR (Lemma 1 without
    # uncertainty); "seed_uncertainty" = also {A* - L*C, Bbar*, SC} SPR for the seed's Theta_p*,
    # Lambda* (scaled by lemma1_theta_scale) with each true actuator tau in lemma1_tau_cases_s,
    # a computable stand-in for the seed's epsilon_max (27). Both are reported per point.
    epsilon_basis: EpsilonBasis = "seed_uncertainty"
    lemma1_tau_cases_s: tuple[float, ...] = (1.0, 1.5, 4.0)
    lemma1_theta_scale: float = 1.0
    # transient measure of the "min_transient" policy (fsw.design.transient): t = 0 snapshot loop
    # (baseline observer-based controller, CRM as observer) on the uncertain plant with the seed's
    # Theta_p* x transient_theta_scale, Lambda*, seed actuator form with each true tau, unit A_z step.
    # The scale is not lemma1_theta_scale: at the seed's full Theta_p* the t = 0 loop is unstable on
    # this airframe for every epsilon and both B_s1 variants, so it has no transient (docs/design.md).
    transient_theta_scale: float = 0.3
    transient_tau_cases_s: tuple[float, ...] = (1.5, 4.0)
    transient_epsilon_factors: tuple[float, ...] = (1.0, 1.25, 1.5, 2.0, 3.0, 4.0)
    # a candidate certifies only with an SPR decay margin sigma >= min_spr_margin (rad/s) at every point:
    # the minimal epsilon itself certifies with sigma near 0 (0.007 at 8 deg), and on the nonlinear
    # plant that loop bursts after the second A_z step (docs/design.md, "Epsilon")
    min_spr_margin: float = 0.1
    transient_horizon_s: float = 60.0
    transient_sample_s: float = 0.01
    # baseline LQR ["Baseline (18)"]
    rd2_q_diag: tuple[float, ...] = DEFAULT_RD2_Q_DIAG
    rd2_r_diag: tuple[float, ...] = DEFAULT_R_DIAG
    rd1_q_diag: tuple[float, ...] = DEFAULT_RD1_Q_DIAG
    rd1_r_diag: tuple[float, ...] = DEFAULT_R_DIAG
    # Assumptions 5-6 bounds (used for Psi_bar_max of (12) and by the runtime projection)
    lambda_max: float = 2.0
    psi_max: float = 30.0
    # adaptation rates and robustness modification (project issue 23, fsw.design.adaptation_rates):
    # "gradient-match" = the reference's Gammas times the factor that gives this design's gradient S2 e_y
    # the size the reference's unscaled design gives it on the same errors; "reference" = the reference's
    # Gammas unchanged (the rates before issue 23). The factor is rounded to adaptation_factor_digits
    # significant figures. adaptation_modification: proto.adaptation.MODIFICATIONS.
    adaptation_rate_rule: Literal["gradient-match", "reference"] = "gradient-match"
    adaptation_factor_digits: int = 2
    adaptation_modification: str = "none"
    # gain-scheduling grid ["Gain scheduling"] and flight condition (vfa-model.md)
    eta_min_deg: float = 8.0
    eta_max_deg: float = 14.0
    eta_step_deg: float = 0.5
    speed_ft_s: float = 68.0
    altitude_ft: float = 40_000.0
    alpha_deg: float = 2.8

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            if isinstance(value, float) and not math.isfinite(value):
                raise DesignCheckError(f"design parameter {f.name} must be finite, got {value!r}")
        for name in ("a1_1", "a1_0", "tau_nominal_s", "epsilon_margin", "squaring_r22", "lambda_max",
                     "psi_max", "eta_step_deg", "speed_ft_s", "transient_theta_scale", "transient_horizon_s",
                     "transient_sample_s"):
            if not getattr(self, name) > 0:
                raise DesignCheckError(f"design parameter {name} must be > 0, got {getattr(self, name)!r}")
        if not self.min_spr_margin >= 0:
            raise DesignCheckError(f"design parameter min_spr_margin must be >= 0, got {self.min_spr_margin!r}")
        if self.zero_margin < 0 or self.squaring_q22 < 0:
            raise DesignCheckError(
                f"zero_margin and squaring_q22 must be >= 0, got {self.zero_margin!r}, {self.squaring_q22!r}"
            )
        if self.bs1_variant not in BS1_VARIANTS:
            raise DesignCheckError(f"bs1_variant must be one of {BS1_VARIANTS}, got {self.bs1_variant!r}")
        if self.epsilon_policy not in EPSILON_POLICIES:
            raise DesignCheckError(f"epsilon_policy must be one of {EPSILON_POLICIES}, got {self.epsilon_policy!r}")
        if not self.transient_tau_cases_s or not all(t > 0 for t in self.transient_tau_cases_s):
            raise DesignCheckError(f"transient_tau_cases_s must be positive time constants, got "
                                   f"{self.transient_tau_cases_s}")
        factors = self.transient_epsilon_factors
        if not factors or not all(f >= 1 for f in factors) or list(factors) != sorted(set(factors)):
            raise DesignCheckError(f"transient_epsilon_factors must be increasing factors >= 1, got {factors}")
        if self.transient_sample_s >= self.transient_horizon_s:
            raise DesignCheckError(f"transient_sample_s {self.transient_sample_s} must be < transient_horizon_s "
                                   f"{self.transient_horizon_s}")
        if self.epsilon_policy == "fixed" and not (self.epsilon_fixed is not None and self.epsilon_fixed > 0):
            raise DesignCheckError(f"epsilon_policy 'fixed' needs epsilon_fixed > 0, got {self.epsilon_fixed!r}")
        if self.epsilon_basis not in ("nominal", "seed_uncertainty"):
            raise DesignCheckError(f"epsilon_basis must be nominal or seed_uncertainty, got {self.epsilon_basis!r}")
        if not self.lemma1_tau_cases_s or not all(t > 0 for t in self.lemma1_tau_cases_s):
            raise DesignCheckError(f"lemma1_tau_cases_s must be positive time constants, got {self.lemma1_tau_cases_s}")
        if self.s_choice not in ("polar", "transpose"):
            raise DesignCheckError(f"s_choice must be 'polar' or 'transpose', got {self.s_choice!r}")
        if self.adaptation_rate_rule not in ("gradient-match", "reference"):
            raise DesignCheckError(f"adaptation_rate_rule must be 'gradient-match' or 'reference', got "
                                   f"{self.adaptation_rate_rule!r}")
        if isinstance(self.adaptation_factor_digits, bool) or self.adaptation_factor_digits not in range(1, 7):
            raise DesignCheckError(f"adaptation_factor_digits must be an integer in [1, 6], got "
                                   f"{self.adaptation_factor_digits!r}")
        from proto.adaptation import MODIFICATIONS
        if self.adaptation_modification not in MODIFICATIONS:
            raise DesignCheckError(f"adaptation_modification must be one of {MODIFICATIONS}, got "
                                   f"{self.adaptation_modification!r}")
        if self.eta_max_deg < self.eta_min_deg:
            raise DesignCheckError(f"eta_max_deg {self.eta_max_deg} < eta_min_deg {self.eta_min_deg}")

    def eta_grid_deg(self) -> list[float]:
        """Dihedral grid eta_min, eta_min + step, ..., eta_max (deg), rounded to 1e-9."""
        count = int(math.floor((self.eta_max_deg - self.eta_min_deg) / self.eta_step_deg + 1e-9)) + 1
        return [round(self.eta_min_deg + i * self.eta_step_deg, 9) for i in range(count)]

    def to_dict(self) -> dict[str, Any]:
        data = asdict(self)
        for key, value in data.items():
            if isinstance(value, tuple):
                data[key] = list(value)
        return data

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> DesignParams:
        """Parameters from `to_dict` output; a dictionary without bs1_variant is a table written before
        the variant was a parameter, i.e. LEGACY_BS1_VARIANT (validated by __post_init__)."""
        known = {f.name for f in fields(cls)}
        unknown = set(data) - known
        if unknown:
            raise DesignCheckError(f"unknown design parameters: {sorted(unknown)}")
        values = {k: (tuple(v) if isinstance(v, list) else v) for k, v in data.items() if k in known}
        values.setdefault("bs1_variant", LEGACY_BS1_VARIANT)
        return cls(**values)
