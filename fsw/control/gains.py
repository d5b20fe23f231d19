"""From a validated gain table (:mod:`fsw.design.gain_table`) to what the runtime controller uses."""

from __future__ import annotations

import math
from pathlib import Path

from fsw.control.flight_controller import DesignPointGains
from fsw.control.laws import Rd1Gains, Rd2Gains
from fsw.design.gain_table import GainTable, load_gain_table


def points_from_table(table: GainTable) -> list[DesignPointGains]:
    points = []
    for pt in table.points:
        rd2 = Rd2Gains(A=pt.a, B2=pt.b2, Bz=pt.bz, C=pt.c, K=pt.k, L=pt.l_gain, S=pt.s, S2=pt.s2, Rinv=pt.rinv,
                       a1_1=pt.a1_1, a1_0=pt.a1_0)
        r1 = pt.rd1
        rd1 = Rd1Gains(A=r1.a, B=r1.b, Bz=r1.bz, C=r1.c, K=r1.k, L=r1.l_gain, S_m=r1.s_m)
        points.append(DesignPointGains(eta_rad=math.radians(pt.eta_deg), trim_state=pt.trim_state,
                                       trim_input=pt.trim_input, y_scale=pt.y_scale, rd2=rd2, rd1=rd1))
    return points


def load_controller_points(path: str | Path) -> list[DesignPointGains]:
    """Load, validate (shape, version, hash, certificates) and convert a gain-table file."""
    return points_from_table(load_gain_table(path))
