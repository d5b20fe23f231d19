"""Squaring-up (seed Lemma 3): relative degrees, zero placement with margin, refusal of unstable zeros."""

from __future__ import annotations

import numpy as np
import pytest

from fsw.design.errors import DesignCheckError
from fsw.design.rd1 import rd1_model
from fsw.design.squaring_up import square_up
from fsw.design.statespace import transmission_zeros
from tests.test_design_synthetic import model_with_zero, synthetic_model


@pytest.mark.parametrize("seed", [0, 1, 2])
@pytest.mark.parametrize("margin", [0.0, 0.5])
def test_relative_degree_two_squaring(seed: int, margin: float) -> None:
    model = synthetic_model(seed)
    result = square_up(model.a, model.b2, model.c, zero_margin=margin)
    assert result.recursion_depth == 2
    assert result.relative_degrees == (2, 2, 2)
    np.testing.assert_allclose(model.c @ result.b_s, 0.0, atol=1e-10 * np.linalg.norm(result.b_s))
    assert result.zeros.size == model.n - 2 * model.p
    assert np.max(result.zeros.real) < -margin
    # the zeros come from the Rosenbrock pencil, independently of the construction
    np.testing.assert_allclose(result.zeros, transmission_zeros(model.a, np.hstack([model.b2, result.b_s]), model.c))


def test_filtered_input_adds_one_zero_per_column() -> None:
    model = synthetic_model(4)
    result = square_up(model.a, model.b2, model.c)
    a1_1, a1_0 = 0.2, 1.0
    bbar = (a1_1 * model.a + a1_0 * np.eye(model.n)) @ np.hstack([model.b2, result.b_s])
    zeros = transmission_zeros(model.a, bbar, model.c)
    filter_zeros = zeros[np.abs(zeros + a1_0 / a1_1) < 1e-3]
    assert filter_zeros.size == 3
    assert zeros.size == result.zeros.size + 3


def test_relative_degree_one_squaring() -> None:
    model = rd1_model(synthetic_model(0))
    result = square_up(model.a, model.b, model.c, zero_margin=0.2)
    assert result.recursion_depth == 1
    assert result.relative_degrees == (1, 1, 1)
    assert result.zeros.size == model.n - model.c.shape[0]
    assert np.max(result.zeros.real) < -0.2


def test_rejects_unstable_pre_existing_zero() -> None:
    model = model_with_zero(0.5)
    with pytest.raises(DesignCheckError, match=r"transmission zero at 0.5.*no B_s can move it"):
        square_up(model.a, model.b2, model.c)


def test_keeps_stable_pre_existing_zero() -> None:
    model = model_with_zero(-2.0)
    result = square_up(model.a, model.b2, model.c, zero_margin=0.1)
    assert np.min(np.abs(result.zeros + 2.0)) < 1e-6
    assert np.min(np.abs(result.pre_existing_zeros + 2.0)) < 1e-6


def test_rejects_pre_existing_zero_inside_margin() -> None:
    model = model_with_zero(-0.05)
    with pytest.raises(DesignCheckError, match="Re >= -0.1"):
        square_up(model.a, model.b2, model.c, zero_margin=0.1)


def test_rejects_square_input() -> None:
    model = synthetic_model(0)
    with pytest.raises(DesignCheckError, match="more outputs than inputs"):
        square_up(model.a, model.b2, model.c[:2])
