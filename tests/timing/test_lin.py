"""Tests for jamrl.timing.lin: Lin et al.'s potential against hand-computed values."""

from __future__ import annotations

import math

import numpy as np
import pytest

from jamrl.timing import Lin, lin_potential, make_timing


@pytest.mark.parametrize(
    ("q", "temperature", "expected"),
    [
        ([2.0, 0.0], 1.0, math.tanh(1.0)),  # (e^2 - 1) / (e^2 + 1)
        ([2.0, 0.0], 2.0, math.tanh(0.5)),  # the temperature divides Q
        ([1.0, 1.0, 1.0], 1.0, 0.0),
        ([0.0, math.log(2), math.log(3)], 1.0, 3 / 6 - 1 / 6),  # softmax = (1, 2, 3) / 6
        ([1000.0, 999.0], 1.0, math.tanh(0.5)),  # huge Q: no overflow
        ([-1000.0, -999.0], 1.0, math.tanh(0.5)),
        ([50.0, 0.0, -50.0], 1.0, 1.0 - math.exp(-100)),
        ([0.0, 0.0, 0.0, math.log(5)], 1.0, 5 / 8 - 1 / 8),
    ],
)
def test_lin_potential_q_by_hand(q, temperature, expected):
    c = lin_potential(np.array([q]), "q", temperature)
    assert c.shape == (1,)
    assert np.isfinite(c).all()
    assert c[0] == pytest.approx(expected, rel=1e-9, abs=1e-12)


@pytest.mark.parametrize(
    ("probs", "expected"),
    [
        ([0.7, 0.2, 0.1], 0.6),
        ([0.5, 0.5], 0.0),
        ([0.25, 0.25, 0.4, 0.1], 0.3),
        ([0.99, 0.01], 0.98),
    ],
)
def test_lin_potential_policy_uses_the_action_distribution(probs, expected):
    log_p = np.log(np.array([probs]))
    assert lin_potential(log_p, "policy")[0] == pytest.approx(expected, rel=1e-9)
    # The temperature applies to Q-values only.
    assert lin_potential(log_p, "policy", temperature=5.0)[0] == pytest.approx(expected, rel=1e-9)
    # Unnormalised logits give the same distribution.
    assert lin_potential(log_p + 3.0, "policy")[0] == pytest.approx(expected, rel=1e-9)


def test_lin_potential_is_row_wise_and_takes_float32():
    prefs = np.array([[2.0, 0.0], [0.0, 0.0], [0.0, 2.0]], np.float32)
    np.testing.assert_allclose(
        lin_potential(prefs, "q"), [math.tanh(1), 0.0, math.tanh(1)], rtol=1e-6
    )


def test_lin_attacks_when_the_potential_exceeds_beta():
    t = Lin(beta=0.3)
    t.start(3, 2, "q", horizon=100)
    prefs = np.array([[2.0, 0.0], [0.1, 0.0], [0.0, 0.7]])  # c = 0.76, 0.05, 0.336
    attack, c = t.decide(np.arange(3), np.zeros(3, int), prefs)
    np.testing.assert_array_equal(attack, [True, False, True])
    np.testing.assert_allclose(c, [math.tanh(1), math.tanh(0.05), math.tanh(0.35)])
    strict = Lin(beta=0.5)
    strict.start(3, 2, "q", horizon=100)
    np.testing.assert_array_equal(
        strict.decide(np.arange(3), np.zeros(3, int), prefs)[0], [True, False, False]
    )


def test_lin_threshold_is_strict():
    t = Lin(beta=0.0)
    t.start(2, 2, "q", horizon=10)
    attack, _ = t.decide(np.arange(2), np.zeros(2, int), np.array([[1.0, 1.0], [1.0, 1.1]]))
    np.testing.assert_array_equal(attack, [False, True])  # c = 0 is not > 0
    never = Lin(beta=1.0)
    never.start(1, 2, "q", horizon=10)
    assert not never.decide(np.arange(1), np.zeros(1, int), np.array([[100.0, -100.0]]))[0][0]


def test_lin_temperature_changes_decisions():
    prefs = np.array([[1.0, 0.0]])  # c = tanh(0.5) = 0.46 at T=1, tanh(0.125) = 0.12 at T=4
    hot, cold = Lin(beta=0.3, temperature=4.0), Lin(beta=0.3)
    for t in (hot, cold):
        t.start(1, 2, "q", horizon=10)
    assert not hot.decide(np.arange(1), np.zeros(1, int), prefs)[0][0]
    assert cold.decide(np.arange(1), np.zeros(1, int), prefs)[0][0]


def test_lin_validates_and_builds_by_name():
    for bad in (-0.1, 1.5):
        with pytest.raises(ValueError):
            Lin(beta=bad)
    with pytest.raises(ValueError):
        Lin(temperature=0.0)
    t = make_timing("lin", beta=0.5)
    assert isinstance(t, Lin) and t.beta == 0.5 and t.needs_preferences
    assert t.params() == {"beta": 0.5, "temperature": 1.0}
    with pytest.raises(TypeError, match=r"eps; it takes: beta, temperature"):
        make_timing("lin", beta=0.5, eps=0.3)
    with pytest.raises(TypeError, match="beat"):
        make_timing("lin", beat=0.99)
    assert make_timing("lin", beta=None).beta == 0.3
