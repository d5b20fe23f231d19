"""Nonlinear longitudinal model of the 3-wing VFA (spec vfa-model.md; Gibson et al. 2011, eqs. 45-46).

State X = [V, alpha, h, theta, q, eta, eta_dot], input U = [d_ac, d_ao, d_ec, d_eo, T], wind
W = [w2X, w2Z, w3X, w3Z] (inertial X/Z components at the center and outer panels).

The equations are defined once, in :func:`model_equations`, in scalar arithmetic through a small math
"backend" (project issue 26, item 2), and that one definition serves:

- the Python reference plant (``simulator.plant``) with :mod:`math` on Python floats (no per-call
  allocation of arrays);
- the complex-step linearization (``simulator.trim``, the design) with :mod:`cmath`: exact derivatives
  to machine precision;
- the compiled plant (``simulator.kernels``): the same :mod:`math` closures compiled by numba
  (``model_equations(REAL, jitable=numba.extending.register_jitable)``).

The equations read the model constants by index (``k[K_SPAN]``): ``k`` is a :class:`ModelConstants`
(a NamedTuple) in Python and the compiled plant's float64 parameter vector, whose first entries are
the constants in the same order. The module-level functions below (:func:`aero_forces_moments`,
:func:`derivatives`, :func:`normal_force`, :func:`vertical_acceleration`) take tuples X, U and W and a
backend ``fn`` (``REAL`` or ``COMPLEX``) and call the equations of that backend.
Every block cites the section of vfa-model.md it implements.
"""

from __future__ import annotations

import cmath
import math
from collections.abc import Callable
from typing import NamedTuple

from simulator.atmosphere import density_function
from simulator.params import AirframeParams

STATE_NAMES = ("V", "alpha", "h", "theta", "q", "eta", "eta_dot")   # indexed by proto.aircraft_state
INPUT_NAMES = ("aileron_center", "aileron_outer", "elevator_center", "elevator_outer", "thrust")
NO_WIND = (0.0, 0.0, 0.0, 0.0)


class _RealMath:
    sin = staticmethod(math.sin)
    cos = staticmethod(math.cos)
    sqrt = staticmethod(math.sqrt)
    asin = staticmethod(math.asin)
    exp = staticmethod(math.exp)
    atan2 = staticmethod(math.atan2)


class _ComplexMath:
    """Complex-step backend. atan2(y, x) = atan(y/x) holds for x > 0 (forward flight, every panel)."""

    sin = staticmethod(cmath.sin)
    cos = staticmethod(cmath.cos)
    sqrt = staticmethod(cmath.sqrt)
    asin = staticmethod(cmath.asin)
    exp = staticmethod(cmath.exp)

    @staticmethod
    def atan2(y, x):
        return cmath.atan(y / x)


REAL = _RealMath
COMPLEX = _ComplexMath


class ModelConstants(NamedTuple):
    """Constants of the equations, precomputed once from :class:`AirframeParams`. The equations index
    them (``K_*``, the field order), so the compiled plant passes its parameter vector instead."""

    g: float
    m_panel: float
    m_total: float
    span: float
    chord: float
    wing_area: float
    tail_area: float
    boom: float
    ixx: float
    iyy: float
    izz: float
    cl_alpha: float
    cl_delta: float
    cm_0: float
    cm_delta: float
    cm_alpha: float
    cd_0: float
    kappa_d: float
    kappa_k: float
    kappa_c: float
    c1: float
    c2: float

    @classmethod
    def from_params(cls, p: AirframeParams) -> ModelConstants:
        m_panel = p.panel_mass_slug
        s = p.panel_span_ft
        iyy, izz = p.iyy_slug_ft2, p.izz_slug_ft2
        return cls(
            g=p.gravity_ft_s2, m_panel=m_panel, m_total=3.0 * m_panel, span=s, chord=p.wing_chord_ft,
            wing_area=p.wing_area_ft2, tail_area=p.tail_area_ft2, boom=p.boom_length_ft,
            ixx=p.ixx_slug_ft2, iyy=iyy, izz=izz, cl_alpha=p.cl_alpha, cl_delta=p.cl_delta,
            cm_0=p.cm_0, cm_delta=p.cm_delta, cm_alpha=p.cm_alpha, cd_0=p.cd_0, kappa_d=p.kappa_d,
            kappa_k=p.spring_ft_lbf_per_rad, kappa_c=p.damper_ft_lbf_s_per_rad,
            # Equations of motion: c1 = 3 I*yy, c2 = 2 I*zz - 2 I*yy + m* s^2 / 6.
            c1=3.0 * iyy, c2=2.0 * izz - 2.0 * iyy + m_panel * s * s / 6.0,
        )


# Indices of the constants (ModelConstants' field order; the compiled plant's parameter vector starts so).
(K_G, K_M_PANEL, K_M_TOTAL, K_SPAN, K_CHORD, K_WING_AREA, K_TAIL_AREA, K_BOOM, K_IXX, K_IYY, K_IZZ, K_CL_ALPHA,
 K_CL_DELTA, K_CM_0, K_CM_DELTA, K_CM_ALPHA, K_CD_0, K_KAPPA_D, K_KAPPA_K, K_KAPPA_C, K_C1, K_C2) = range(22)
K_SIZE = 22
assert ModelConstants._fields[K_C2] == "c2" and len(ModelConstants._fields) == K_SIZE


class ModelEquations(NamedTuple):
    """The equations for one math backend (:func:`model_equations`). Scalar arguments only (wind as
    ``has_wind`` and its four components), so that numba compiles them as they are."""

    density: Callable            # density(h) -> rho (simulator.atmosphere)
    aero_forces_moments: Callable
    derivatives: Callable
    normal_force: Callable
    vertical_acceleration: Callable


def _python_function(function: Callable) -> Callable:
    return function


def model_equations(fn, jitable: Callable = _python_function) -> ModelEquations:
    """The model's equations with the math functions of ``fn`` (``REAL`` or ``COMPLEX``), each passed
    through ``jitable`` (the compiled plant: numba's ``register_jitable``; else unchanged)."""
    sin, cos, sqrt, asin, atan2 = fn.sin, fn.cos, fn.sqrt, fn.asin, fn.atan2
    density = jitable(density_function(fn.exp))

    def aero_forces_moments(k, rho, V, alpha, theta, q, eta, eta_dot, d_ac, d_ao, d_ec, d_eo,
                            has_wind, w2X, w2Z, w3X, w3Z):
        """Lift L, drag D, pitching moment M and hinge moment H_eta (vfa-model.md, "Local flow",
        "Forces", "Moments") at air density ``rho``. Returns (L, D, M, H_eta)."""
        s = k[K_SPAN]
        s_eta, c_eta = sin(eta), cos(eta)
        s_alpha, c_alpha = sin(alpha), cos(alpha)

        # "Local flow", outer panel 3 (panel 1 mirrors it).
        common = V * s_alpha + eta_dot * (s / 3.0) * c_eta
        vx3 = V * c_alpha - (s / 6.0) * s_eta * q
        vy3 = common * s_eta
        vz3 = common * c_eta - eta_dot * s / 2.0
        # Center panel 2.
        vx2 = V * c_alpha + (s / 3.0) * s_eta * q
        vz2 = V * s_alpha + (s / 3.0) * c_eta * eta_dot
        if has_wind:
            # "Symmetric gust": center R_y(theta) [w2X, 0, w2Z]; outer R_x(eta) R_y(theta) [w3X, 0, w3Z].
            s_th, c_th = sin(theta), cos(theta)
            vx2 = vx2 + c_th * w2X - s_th * w2Z
            vz2 = vz2 + s_th * w2X + c_th * w2Z
            gx3 = c_th * w3X - s_th * w3Z
            gz3 = s_th * w3X + c_th * w3Z
            vx3 = vx3 + gx3
            vy3 = vy3 + s_eta * gz3
            vz3 = vz3 + c_eta * gz3
        V3 = sqrt(vx3 * vx3 + vy3 * vy3 + vz3 * vz3)
        alpha3 = atan2(vz3, vx3)
        beta3 = asin(vy3 / V3)
        V2 = sqrt(vx2 * vx2 + vz2 * vz2)
        alpha2 = atan2(vz2, vx2)

        qbar = 0.5 * rho * V * V
        qbar3 = 0.5 * rho * V3 * V3  # = qbar1
        qbar2 = 0.5 * rho * V2 * V2

        # "Forces": lift/drag per panel in wind axes. Panels 1 and 3: d_ao, d_eo; panel 2: d_ac, d_ec.
        Sw, St, cla, cld = k[K_WING_AREA], k[K_TAIL_AREA], k[K_CL_ALPHA], k[K_CL_DELTA]
        CL3 = cla * alpha3 + cld * d_ao
        CL2 = cla * alpha2 + cld * d_ac
        L3 = qbar3 * CL3 * Sw
        L2 = qbar2 * CL2 * Sw
        Lt3 = qbar3 * cla * (alpha3 + d_eo) * St
        Lt2 = qbar2 * cla * (alpha2 + d_ec) * St
        D3 = (k[K_CD_0] + k[K_KAPPA_D] * CL3 * CL3) * qbar * Sw  # vehicle dynamic pressure (spec)
        D2 = (k[K_CD_0] + k[K_KAPPA_D] * CL2 * CL2) * qbar * Sw

        # H(a, b) [vx, 0, vz] = [ca cb vx - sa vz, sb vx, sa cb vx + ca vz] (W and Wt have no y part).
        sa3, ca3 = sin(alpha3), cos(alpha3)
        sb3, cb3 = sin(beta3), cos(beta3)
        sa2, ca2 = sin(alpha2), cos(alpha2)
        # Panel 3: W3 + Wt3 = [-D3, 0, -(L3 + Lt3)] in its wind axes -> its panel axes.
        wx, wz = -D3, -(L3 + Lt3)
        f3x = ca3 * cb3 * wx - sa3 * wz
        f3y = sb3 * wx
        f3z = sa3 * cb3 * wx + ca3 * wz          # [H(alpha3, beta3)(W3 + Wt3)]_z, used by H_eta
        # Panel 1 is the mirror image: beta1 = -beta3 flips the y component only.
        # Body frame: P_1 = R_x(eta) h1, P_3 = R_x(-eta) h3; R_x(a) v = [v0, ca v1 + sa v2, -sa v1 + ca v2].
        P3x, P3z = f3x, s_eta * f3y + c_eta * f3z
        P1x, P1z = f3x, s_eta * f3y + c_eta * f3z   # (-f3y) rotated by +eta gives the same z
        # Tail parts Pt_i = R_i H(alpha_i, beta_i) Wt_i, Wt = [0, 0, -Lt]: z component only needed.
        t3y = 0.0
        t3z = ca3 * (-Lt3)
        Pt3z = s_eta * t3y + c_eta * t3z
        Pt1z = Pt3z
        # Panel 2 (R_2 = I, beta2 = 0).
        wx2, wz2 = -D2, -(L2 + Lt2)
        P2x = ca2 * wx2 - sa2 * wz2
        P2z = sa2 * wx2 + ca2 * wz2
        Pt2z = ca2 * (-Lt2)

        # Total force to wind axes: w = H(alpha, 0)^-1 P = H(alpha, 0)^T P; L = -w_z, D = -w_x.
        Px = P1x + P2x + P3x
        Pz = P1z + P2z + P3z
        lift = s_alpha * Px - c_alpha * Pz
        drag = -(c_alpha * Px + s_alpha * Pz)

        # "Moments".
        arm_outer = s / 2.0 - (s / 3.0) * s_eta    # l_1 = l_3
        arm_center = (s / 3.0) * s_eta             # l_2
        cwSw = k[K_CHORD] * Sw
        cm0, cmd, cma, boom = k[K_CM_0], k[K_CM_DELTA], k[K_CM_ALPHA], k[K_BOOM]
        M3 = qbar3 * cwSw * (cm0 + cmd * d_ao + cma * alpha3) + boom * Pt3z
        M1 = qbar3 * cwSw * (cm0 + cmd * d_ao + cma * alpha3) + boom * Pt1z
        M2 = qbar2 * cwSw * (cm0 + cmd * d_ac + cma * alpha2) + boom * Pt2z
        pitch_moment = M1 + M2 + M3 - arm_outer * P1x + arm_center * P2x - arm_outer * P3x
        hinge_moment = -(s / 2.0) * (f3z + k[K_M_PANEL] * k[K_G] * c_eta * cos(theta))
        return lift, drag, pitch_moment, hinge_moment

    aero_forces_moments = jitable(aero_forces_moments)

    def derivatives(k, V, alpha, h, theta, q, eta, eta_dot, d_ac, d_ao, d_ec, d_eo, thrust,
                    has_wind, w2X, w2Z, w3X, w3Z):
        """X_dot = f(X, U, wind): vfa-model.md, "Equations of motion". Returns a tuple of 7."""
        lift, drag, M, H_eta = aero_forces_moments(
            k, density(h), V, alpha, theta, q, eta, eta_dot, d_ac, d_ao, d_ec, d_eo, has_wind, w2X, w2Z, w3X, w3Z)
        g, m, mp, s = k[K_G], k[K_M_TOTAL], k[K_M_PANEL], k[K_SPAN]
        c1, c2 = k[K_C1], k[K_C2]
        s_alpha, c_alpha = sin(alpha), cos(alpha)
        s_eta, c_eta = sin(eta), cos(eta)
        gamma = theta - alpha
        V_dot = (thrust * c_alpha - drag) / m - g * sin(gamma)
        alpha_dot = -(thrust * s_alpha + lift) / (m * V) + q + g * cos(gamma) / V
        h_dot = V * sin(gamma)
        theta_dot = q
        q_dot = (M - 2.0 * c2 * s_eta * c_eta * eta_dot * q) / (c1 + c2 * s_eta * s_eta)
        d1 = (s / 2.0) * mp * (
            (V_dot * s_alpha + V * c_alpha * alpha_dot) * c_eta
            - V * s_alpha * s_eta * eta_dot
            - (2.0 * s / 3.0) * c_eta * s_eta * eta_dot * eta_dot
        )
        d2 = (k[K_IYY] - k[K_IZZ] - mp * s * s / 12.0) * s_eta * c_eta * q * q \
            - (s / 2.0) * mp * c_eta * V * c_alpha * q
        d3 = k[K_IXX] + mp * (s * s / 4.0 + (s * s / 6.0) * c_eta * c_eta)
        eta_ddot = (H_eta - k[K_KAPPA_C] * eta_dot - k[K_KAPPA_K] * eta + d1 - d2) / d3
        return V_dot, alpha_dot, h_dot, theta_dot, q_dot, eta_dot, eta_ddot

    derivatives = jitable(derivatives)

    def normal_force(k, alpha, h, theta, eta, d_ac, d_ao, d_ec, d_eo, trim_speed, trim_thrust,
                     has_wind, w2X, w2Z, w3X, w3Z):
        """N = T_trim sin(alpha) + L(V0, alpha, eta, surfaces; q = 0, eta_dot = 0)
        (vfa-model.md, "Outputs the controller uses": the frozen-speed normal force)."""
        lift, _, _, _ = aero_forces_moments(
            k, density(h), trim_speed, alpha, theta, 0.0, eta, 0.0, d_ac, d_ao, d_ec, d_eo,
            has_wind, w2X, w2Z, w3X, w3Z)
        return trim_thrust * sin(alpha) + lift

    normal_force = jitable(normal_force)

    def vertical_acceleration(k, alpha, h, theta, eta, d_ac, d_ao, d_ec, d_eo, trim_speed, trim_thrust,
                              trim_normal_force, has_wind, w2X, w2Z, w3X, w3Z):
        """A_z = -(N - N_trim) / m, ft/s^2 positive down (vfa-model.md, "Outputs the controller uses")."""
        n = normal_force(k, alpha, h, theta, eta, d_ac, d_ao, d_ec, d_eo, trim_speed, trim_thrust,
                         has_wind, w2X, w2Z, w3X, w3Z)
        return -(n - trim_normal_force) / k[K_M_TOTAL]

    vertical_acceleration = jitable(vertical_acceleration)
    return ModelEquations(density, aero_forces_moments, derivatives, normal_force, vertical_acceleration)


_EQUATIONS = {REAL: model_equations(REAL), COMPLEX: model_equations(COMPLEX)}


def _equations(fn) -> ModelEquations:
    try:
        return _EQUATIONS[fn]
    except KeyError:
        raise ValueError(f"fn must be simulator.model.REAL or simulator.model.COMPLEX, got {fn!r}") from None


# -- the model on tuples (X, U, W), for the Python plant, trim, linearization and the design --------------
def aero_forces_moments(k: ModelConstants, V, alpha, h, theta, q, eta, eta_dot,
                        d_ac, d_ao, d_ec, d_eo, wind=NO_WIND, fn=REAL, rho=None):
    """Lift L, drag D, pitching moment M and hinge moment H_eta (vfa-model.md, "Local flow",
    "Forces", "Moments"); ``rho`` defaults to the atmosphere's density at h. Returns (L, D, M, H_eta)."""
    equations = _equations(fn)
    if rho is None:
        rho = equations.density(h)
    w2X, w2Z, w3X, w3Z = wind
    return equations.aero_forces_moments(k, rho, V, alpha, theta, q, eta, eta_dot, d_ac, d_ao, d_ec, d_eo,
                                         wind is not NO_WIND, w2X, w2Z, w3X, w3Z)


def derivatives(k: ModelConstants, X, U, wind=NO_WIND, fn=REAL):
    """X_dot = f(X, U, wind): vfa-model.md, "Equations of motion". Returns a tuple of 7."""
    V, alpha, h, theta, q, eta, eta_dot = X
    d_ac, d_ao, d_ec, d_eo, thrust = U
    w2X, w2Z, w3X, w3Z = wind
    return _equations(fn).derivatives(k, V, alpha, h, theta, q, eta, eta_dot, d_ac, d_ao, d_ec, d_eo, thrust,
                                      wind is not NO_WIND, w2X, w2Z, w3X, w3Z)


def normal_force(k: ModelConstants, alpha, h, theta, eta, d_ac, d_ao, d_ec, d_eo,
                 trim_speed, trim_thrust, wind=NO_WIND, fn=REAL):
    """N = T_trim sin(alpha) + L(V0, alpha, eta, surfaces; q = 0, eta_dot = 0)
    (vfa-model.md, "Outputs the controller uses": the frozen-speed normal force)."""
    w2X, w2Z, w3X, w3Z = wind
    return _equations(fn).normal_force(k, alpha, h, theta, eta, d_ac, d_ao, d_ec, d_eo, trim_speed, trim_thrust,
                                       wind is not NO_WIND, w2X, w2Z, w3X, w3Z)


def vertical_acceleration(k: ModelConstants, X, U, trim_speed, trim_thrust, trim_normal_force,
                          wind=NO_WIND, fn=REAL):
    """A_z = -(N - N_trim) / m, ft/s^2 positive down (vfa-model.md, "Outputs the controller uses")."""
    _, alpha, h, theta, _, eta, _ = X
    d_ac, d_ao, d_ec, d_eo, _ = U
    w2X, w2Z, w3X, w3Z = wind
    return _equations(fn).vertical_acceleration(k, alpha, h, theta, eta, d_ac, d_ao, d_ec, d_eo, trim_speed,
                                                trim_thrust, trim_normal_force, wind is not NO_WIND,
                                                w2X, w2Z, w3X, w3Z)
