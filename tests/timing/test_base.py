"""Tests for jamrl.timing.base: the row-wise softmax helpers, scalar and numpy paths alike."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from jamrl.timing.base import (
    SCALAR_ROW_MAX,
    log_softmax,
    softmax,
    softmax_spread,
    spread_log_gap,
)

rows = st.integers(1, SCALAR_ROW_MAX).flatmap(
    lambda d: arrays(np.float64, (1, d), elements=st.floats(-1e3, 1e3))
)


def by_numpy(f, x: np.ndarray) -> np.ndarray:
    """``f`` on x's one row by the numpy path: two rows never take the scalar one."""
    return f(np.concatenate([x, x]))[:1]


@settings(max_examples=200, deadline=None)
@given(rows)
def test_one_small_row_gives_what_the_numpy_path_gives(x):
    np.testing.assert_allclose(log_softmax(x), by_numpy(log_softmax, x), rtol=1e-12, atol=1e-9)
    np.testing.assert_allclose(softmax_spread(x), by_numpy(softmax_spread, x), atol=1e-12)
    assert log_softmax(x).shape == x.shape and softmax_spread(x).shape == (1,)


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_float32_rows_from_a_victim_take_the_same_values(dtype):
    q = np.array([[1.0, 2.0, 0.5, -3.0]], dtype)
    p = softmax(q.astype(float))
    assert softmax_spread(q)[0] == pytest.approx(p.max() - p.min())
    np.testing.assert_allclose(log_softmax(q), np.log(p), atol=1e-6)


def test_extreme_values_do_not_overflow():
    q = np.array([[1000.0, -1000.0]])
    assert softmax_spread(q)[0] == pytest.approx(1.0)
    np.testing.assert_allclose(log_softmax(q), [[0.0, -2000.0]])
    assert np.isfinite(by_numpy(log_softmax, q)).all()


def test_wide_rows_and_batches_use_numpy_and_agree_row_by_row():
    x = np.random.default_rng(0).normal(size=(3, SCALAR_ROW_MAX + 5))
    spread = softmax_spread(x)
    for i in range(3):
        p = softmax(x[i : i + 1])
        assert spread[i] == pytest.approx(p.max() - p.min())


def test_spread_log_gap_is_log_one_minus_the_spread_and_exact_near_one():
    rng = np.random.default_rng(0)
    z = rng.normal(0.0, 2.0, (50, 5))
    np.testing.assert_allclose(spread_log_gap(z), np.log1p(-softmax_spread(z)), rtol=1e-9)
    # one action 100 and 200 nats ahead: the spread is 1.0 in float64, the gaps are not
    wide = np.array([[100.0, 0.0, 0.0], [200.0, 0.0, 0.0]])
    assert (softmax_spread(wide) == 1.0).all()
    gaps = spread_log_gap(wide)
    np.testing.assert_allclose(gaps, [-100.0 + math.log(3.0), -200.0 + math.log(3.0)], rtol=1e-12)
    assert spread_log_gap(np.zeros((1, 4)))[0] == 0.0  # all tied: c = 0
    assert spread_log_gap(np.zeros((1, 1)))[0] == 0.0  # one action: c = 0


def test_a_stateless_player_acts_on_many_readings_as_on_each_alone() -> None:
    """Batched where the victim's batch is bitwise its rows (an MLP, probed on the first
    batch of four or more), one reading a call otherwise; jammed readings get the noise."""
    from jamrl.timing.base import StatelessPlayer
    from jamrl.victims.load import load_victim

    v = load_victim("zoo:banana-dqn")
    x = np.random.default_rng(1).normal(size=(9, 37)).astype(np.float32)
    jams = [i % 3 == 0 for i in range(9)]
    player = StatelessPlayer(v, lambda obs, row: np.zeros_like(obs))
    alone = [player.act(r, j) for r, j in zip(x, jams, strict=True)]
    assert player.act_many(list(x[:2]), jams[:2]) == alone[:2]  # too few rows to probe
    assert player._rows is None
    assert player.act_many(list(x), jams) == alone
    assert callable(player._rows)
