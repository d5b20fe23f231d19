"""Offline control design for the VFA adaptive output-feedback controller (project issue #3).

One module per concept, functions over plain state-space data (numpy arrays):

- `statespace`: transmission zeros (Rosenbrock pencil), PBH minimality, relative degrees.
- `design_model`: the integral-augmented design model of seed eqs. (8)-(10) and the checks of
  Assumptions 1-4.
- `squaring_up`: Lemma 3 (Qu, Wiese, Annaswamy, Lavretsky 2014), recursive for relative degree two.
- `input_normal_form`: T_in and the structure checks of seed eqs. (11)-(16).
- `spr`: S, R_in^-1, L of seed eqs. (23)-(26), the epsilon policy and the SPR certificate (Lemma 1).
- `lqr`: the baseline gain K of seed eq. (18).
- `rd1`: the relative-degree-one comparison design (the seed's ref. [14]).
- `margins`: singular-value margins of the baseline and snapshot loops (seed Fig. 3).
- `uncertainty`: least-squares fit of Theta and Lambda at off-equilibrium points (seed Sec. V).
- `gain_table`: the design over a dihedral grid, built into a `fsw.gain_table.GainTable` (the
  versioned, hashed file, its validating loader and the point classes live in `fsw.gain_table`).

Every check raises `DesignCheckError` with a message naming the quantity and its value.
"""

from fsw.design.errors import DesignCheckError

__all__ = ["DesignCheckError"]
