"""An independent, literal implementation of vfa-model.md with numpy matrices (H, R_x, R_y),
used only by the tests to check the scalar production model term by term."""

from __future__ import annotations

import numpy as np

from simulator.atmosphere import density_slug_ft3


def H(a: float, b: float) -> np.ndarray:
    ca, sa, cb, sb = np.cos(a), np.sin(a), np.cos(b), np.sin(b)
    return np.array([[ca * cb, -ca * sb, -sa], [sb, cb, 0.0], [sa * cb, -sa * sb, ca]])


def Rx(a: float) -> np.ndarray:
    return np.array([[1, 0, 0], [0, np.cos(a), np.sin(a)], [0, -np.sin(a), np.cos(a)]])


def Ry(a: float) -> np.ndarray:
    return np.array([[np.cos(a), 0, -np.sin(a)], [0, 1, 0], [np.sin(a), 0, np.cos(a)]])


P = dict(W=300.0, g=32.2, s=80.0, cw=8.0, St=40.0, lb=36.0, CLa=2 * np.pi, CLd=2.0, CM0=0.025,
         CMd=-0.25, CMa=0.0, CD0=0.007, kD=0.07, kk=4900.0, kc=141400.0)


def reference_derivatives(X, U, wind=(0.0, 0.0, 0.0, 0.0)) -> np.ndarray:
    V, alpha, h, theta, q, eta, eta_dot = X
    d_ac, d_ao, d_ec, d_eo, T = U
    g, s, cw, St, lb = P["g"], P["s"], P["cw"], P["St"], P["lb"]
    mstar = P["W"] / g
    m = 3 * mstar
    Ixx, Iyy, Izz = 30 * mstar, 2 * mstar, 18 * mstar
    Sw = s * cw
    rho = density_slug_ft3(h)
    v3 = np.array([
        V * np.cos(alpha) - (s / 6) * np.sin(eta) * q,
        (V * np.sin(alpha) + eta_dot * (s / 3) * np.cos(eta)) * np.sin(eta),
        (V * np.sin(alpha) + eta_dot * (s / 3) * np.cos(eta)) * np.cos(eta) - eta_dot * s / 2,
    ]) + Rx(eta) @ Ry(theta) @ np.array([wind[2], 0.0, wind[3]])
    v2 = np.array([V * np.cos(alpha) + (s / 3) * np.sin(eta) * q, 0.0,
                   V * np.sin(alpha) + (s / 3) * np.cos(eta) * eta_dot]) + Ry(theta) @ np.array([wind[0], 0, wind[1]])
    V3 = np.linalg.norm(v3)
    a3, b3 = np.arctan2(v3[2], v3[0]), np.arcsin(v3[1] / V3)
    V2 = np.linalg.norm(v2)
    a2 = np.arctan2(v2[2], v2[0])
    panels = [  # (V_i, alpha_i, beta_i, da_i, de_i, R_i)
        (V3, a3, -b3, d_ao, d_eo, Rx(eta)),
        (V2, a2, 0.0, d_ac, d_ec, np.eye(3)),
        (V3, a3, b3, d_ao, d_eo, Rx(-eta)),
    ]
    qbar = rho * V ** 2 / 2
    Pf, Pt, Ms, Wsum3 = [], [], [], None
    for Vi, ai, bi, dai, dei, Ri in panels:
        qi = rho * Vi ** 2 / 2
        CL = P["CLa"] * ai + P["CLd"] * dai
        L = qi * CL * Sw
        Lt = qi * P["CLa"] * (ai + dei) * St
        D = (P["CD0"] + P["kD"] * CL ** 2) * qbar * Sw
        W = np.array([-D, 0, -L])
        Wt = np.array([0, 0, -Lt])
        Pf.append(Ri @ H(ai, bi) @ (W + Wt))
        Pt.append(Ri @ H(ai, bi) @ Wt)
        Ms.append(qi * cw * Sw * (P["CM0"] + P["CMd"] * dai + P["CMa"] * ai))
        Wsum3 = H(ai, bi) @ (W + Wt)  # last one is panel 3
    Ptot = Pf[0] + Pf[1] + Pf[2]
    w = np.linalg.inv(H(alpha, 0.0)) @ Ptot
    L, D = -w[2], -w[0]
    l1 = l3 = s / 2 - (s / 3) * np.sin(eta)
    l2 = (s / 3) * np.sin(eta)
    M = sum(Ms[i] + lb * Pt[i][2] for i in range(3)) - l1 * Pf[0][0] + l2 * Pf[1][0] - l3 * Pf[2][0]
    Heta = -(s / 2) * (Wsum3[2] + mstar * g * np.cos(eta) * np.cos(theta))
    gamma = theta - alpha
    Vd = (T * np.cos(alpha) - D) / m - g * np.sin(gamma)
    ad = -(T * np.sin(alpha) + L) / (m * V) + q + g * np.cos(gamma) / V
    hd = V * np.sin(gamma)
    c1 = 3 * Iyy
    c2 = 2 * Izz - 2 * Iyy + mstar * s ** 2 / 6
    qd = (M - 2 * c2 * np.sin(eta) * np.cos(eta) * eta_dot * q) / (c1 + c2 * np.sin(eta) ** 2)
    d1 = (s / 2) * mstar * ((Vd * np.sin(alpha) + V * np.cos(alpha) * ad) * np.cos(eta)
                            - V * np.sin(alpha) * np.sin(eta) * eta_dot
                            - (2 * s / 3) * np.cos(eta) * np.sin(eta) * eta_dot ** 2)
    d2 = ((Iyy - Izz - mstar * s ** 2 / 12) * np.sin(eta) * np.cos(eta) * q ** 2
          - (s / 2) * mstar * np.cos(eta) * V * np.cos(alpha) * q)
    d3 = Ixx + mstar * (s ** 2 / 4 + (s ** 2 / 6) * np.cos(eta) ** 2)
    edd = (Heta - P["kc"] * eta_dot - P["kk"] * eta + d1 - d2) / d3
    return np.array([Vd, ad, hd, q, qd, eta_dot, edd])
