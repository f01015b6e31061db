"""Tests for jamrl.timing.wma: Eq. (3)'s potentials by hand, Algorithm 1, Proposition 1."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from jamrl.timing import WMA, make_timing, wma_potential, wma_update
from jamrl.timing.wma import wma_eta


def log(*w: float) -> np.ndarray:
    return np.log(np.array([w], float))


def test_wma_eta_is_algorithm_1_step_2():
    assert wma_eta(4, 100) == pytest.approx(math.sqrt(2 * math.log(4) / 100))
    assert wma_eta(2, 8) == pytest.approx(math.sqrt(math.log(2) / 4))
    assert wma_eta(18, 1000) == pytest.approx(math.sqrt(2 * math.log(18) / 1000))


# --- Eq. (3), value-based victim --------------------------------------------------------------


@pytest.mark.parametrize(
    ("log_w", "q", "expected"),
    [
        (log(0.5, 0.5), [0.0, 2.0], math.tanh(1.0)),  # e = (1, e^-2) / 2
        (log(0.25, 0.75), [0.0, math.log(3)], 0.0),  # e = (0.25, 0.25): the weights cancel Q
        (log(0.5, 0.25, 0.25), [0.0, 0.0, math.log(2)], 0.375 / 0.875),  # e = (.5, .25, .125)
        (log(1, 1, 1), [1.0, 2.0, 3.0], (1 - math.exp(-2)) / (1 + math.exp(-1) + math.exp(-2))),
        (log(5, 3, 2), [0.0, 0.0, 0.0], 0.3),  # un-normalised log-weights: w = (.5, .3, .2)
        # Q of 50 and beyond: naive exp(-Q) underflows (float32 at ~104, float64 at ~745).
        (log(0.5, 0.5), [50.0, 52.0], math.tanh(1.0)),
        (log(0.5, 0.5), [800.0, 802.0], math.tanh(1.0)),
        (log(1, 1, 1), [1000.0, 1000.0, 1003.0], (1 - math.exp(-3)) / (2 + math.exp(-3))),
        (log(0.5, 0.5), [-800.0, -798.0], math.tanh(1.0)),  # and exp(-Q) overflows
    ],
)
def test_wma_potential_q_by_hand(log_w, q, expected):
    c = wma_potential(log_w, np.array([q]), "q")
    assert c.shape == (1,)
    assert np.isfinite(c).all()
    assert c[0] == pytest.approx(expected, rel=1e-9, abs=1e-12)


def test_wma_potential_float32_q_of_150_is_finite_and_correct():
    q = np.array([[150.0, 151.0], [50.0, 50.0]], np.float32)  # float32 exp(-150) == 0
    assert np.exp(-q[0]).max() == 0.0
    c = wma_potential(np.full((2, 2), math.log(0.5)), q, "q")
    assert np.isfinite(c).all()
    np.testing.assert_allclose(c, [math.tanh(0.5), 0.0], rtol=1e-6, atol=1e-7)


# --- the footnote, policy victim ------------------------------------------------------------


@pytest.mark.parametrize(
    ("log_w", "pi", "expected"),
    [
        (log(0.5, 0.5), [0.9, 0.1], 0.45 - 0.05),  # not renormalised: 0.4, not 0.8
        (log(0.5, 0.3, 0.2), [0.2, 0.3, 0.5], 0.10 - 0.09),
        (log(5, 3, 2), [0.2, 0.3, 0.5], 0.10 - 0.09),  # w is normalised first
        (log(0.25, 0.25, 0.25, 0.25), [0.4, 0.3, 0.2, 0.1], 0.075),
        (log(0.9, 0.1), [0.1, 0.9], 0.0),
    ],
)
def test_wma_potential_policy_footnote_literal_by_hand(log_w, pi, expected):
    logits = np.log(np.array([pi])) + 7.0  # logits: log-probabilities up to a constant
    for z in (logits, logits - 7.0):
        c = wma_potential(log_w, z, "policy", policy_reading="literal")
        assert c[0] == pytest.approx(expected, abs=1e-12)


@pytest.mark.parametrize(
    ("log_w", "pi", "expected"),
    [
        (log(0.5, 0.5), [0.9, 0.1], 0.8),  # p ∝ w pi = (.45, .05) -> (.9, .1)
        (log(0.5, 0.3, 0.2), [0.2, 0.3, 0.5], (0.10 - 0.09) / 0.29),  # w pi = (.1, .09, .1)
        (log(5, 3, 2), [0.2, 0.3, 0.5], (0.10 - 0.09) / 0.29),  # w is normalised first
        (log(0.25, 0.25, 0.25, 0.25), [0.4, 0.3, 0.2, 0.1], 0.3),  # uniform w: Lin's spread
        (log(0.9, 0.1), [0.1, 0.9], 0.0),
        (log(0.5, 0.5), [1 - 1e-12, 1e-12], 1 - 2e-12),  # stays below 1 in float64
    ],
)
def test_wma_potential_policy_normalised_by_hand(log_w, pi, expected):
    logits = np.log(np.array([pi])) + 7.0
    for z in (logits, logits - 7.0, logits.astype(np.float32)):
        c = wma_potential(log_w, z, "policy")  # the default reading
        assert c[0] == pytest.approx(expected, abs=1e-6 if z.dtype == np.float32 else 1e-12)
    assert wma_potential(log_w, logits, "policy", "normalised")[0] == pytest.approx(expected)


@settings(max_examples=100, deadline=None)
@given(
    d=st.integers(2, 6),
    seed=st.integers(0, 2**31),
    scale=st.sampled_from([0.1, 1.0, 10.0]),
)
def test_normalised_reading_is_the_literal_one_renormalised(d, seed, scale):
    """normalised = literal / sum_a w_a pi_a >= literal; and the literal one stays <= max w."""
    rng = np.random.default_rng(seed)
    log_w = np.log(rng.dirichlet(np.ones(d), size=3))
    logits = rng.normal(0, scale, (3, d))
    lit = wma_potential(log_w, logits, "policy", "literal")
    norm = wma_potential(log_w, logits, "policy", "normalised")
    w, pi = np.exp(log_w), np.exp(logits) / np.exp(logits).sum(axis=1, keepdims=True)
    np.testing.assert_allclose(norm, lit / (w * pi).sum(axis=1), rtol=1e-9, atol=1e-12)
    assert (norm >= lit - 1e-12).all() and (lit <= w.max(axis=1) + 1e-12).all()


def test_the_reading_changes_nothing_for_a_value_based_victim():
    q = np.array([[0.0, 2.0, 1.0]])
    log_w = log(0.2, 0.3, 0.5)
    expected = wma_potential(log_w, q, "q")
    for reading in ("literal", "normalised"):
        assert wma_potential(log_w, q, "q", reading)[0] == expected[0]
        t = WMA(beta=0.3, policy_reading=reading)
        t.start(1, 3, "q", horizon=8)
        t.reset(0, seed=0)
        uniform = wma_potential(np.full((1, 3), -math.log(3)), q, "q")[0]
        assert t.decide(np.array([0]), np.array([0]), q)[1][0] == pytest.approx(uniform)


# --- Algorithm 1, step 12 -------------------------------------------------------------------


def test_wma_update_by_hand():
    out = wma_update(log(0.5, 0.5), np.array([[1.0, 2.0]]), eta=0.5)
    w = np.exp(out[0])
    expected = np.array([math.exp(-0.5), math.exp(-1.0)])
    np.testing.assert_allclose(w, expected / expected.sum(), rtol=1e-12)
    assert np.exp(out).sum() == pytest.approx(1.0)  # normalised by Z_t
    # A constant added to every revenue changes no normalised weight.
    np.testing.assert_allclose(wma_update(log(0.5, 0.5), np.array([[1001.0, 1002.0]]), 0.5), out)
    # Revenues of 1000 keep the log-weights finite.
    big = wma_update(log(0.5, 0.5), np.array([[1000.0, 0.0]]), eta=1.0)
    assert np.isfinite(big).all()
    assert np.exp(big[0, 0]) == pytest.approx(0.0, abs=1e-300)


# --- the WMA timing -------------------------------------------------------------------------


def test_wma_timing_sequence_by_hand():
    t = WMA(beta=0.3)
    t.start(1, 2, "q", horizon=8)
    t.reset(0, seed=0)
    eta = math.sqrt(math.log(2) / 4)
    assert t.eta == pytest.approx(eta)
    row, step = np.array([0]), np.array([0])
    attack, c = t.decide(row, step, np.array([[0.0, 1.0]]))
    assert c[0] == pytest.approx(math.tanh(0.5)) and attack[0]  # uniform weights before update
    # After the update w ∝ (1, e^-eta); with Q = (0, 0), c = tanh(eta / 2) = 0.205 < beta.
    attack, c = t.decide(row, step + 1, np.array([[0.0, 0.0]]))
    assert c[0] == pytest.approx(math.tanh(eta / 2)) and not attack[0]
    # A third step: w ∝ (1, e^-eta) again (Q = 0 moved nothing); Q = (eta, 0) cancels it.
    attack, c = t.decide(row, step + 2, np.array([[eta, 0.0]]))
    assert c[0] == pytest.approx(0.0, abs=1e-12) and not attack[0]


@pytest.mark.parametrize("reading", ["literal", "normalised"])
def test_wma_policy_timing_feeds_log_probs_to_the_update(reading):
    t = WMA(beta=0.3, policy_reading=reading)
    t.start(1, 2, "policy", horizon=8)
    t.reset(0, seed=0)
    eta = t.eta
    row, step = np.array([0]), np.array([0])
    attack, c = t.decide(row, step, np.log([[0.9, 0.1]]))
    assert c[0] == pytest.approx(0.4 if reading == "literal" else 0.8) and attack[0]
    w = np.array([0.9**-eta, 0.1**-eta])  # w_a ∝ exp(-eta log pi_a)
    w /= w.sum()
    _, c = t.decide(row, step + 1, np.log([[0.5, 0.5]]))
    # pi uniform: literal 0.5 (w1 - w0); normalised (w1 - w0) / (w0 + w1) = w1 - w0
    assert c[0] == pytest.approx((0.5 if reading == "literal" else 1.0) * (w[1] - w[0]))


def test_the_default_reading_is_normalised_and_fires_where_the_literal_cannot():
    """4 actions, uniform weights: the literal c is at most 1/4 < beta = 0.3 (the paper's)."""
    assert WMA().policy_reading == "normalised"
    confident = np.log([[0.97, 0.01, 0.01, 0.01]])
    fired = {}
    for reading in ("literal", "normalised"):
        t = WMA(beta=0.3, policy_reading=reading)
        t.start(1, 4, "policy", horizon=100)
        t.reset(0, seed=0)
        fired[reading] = bool(t.decide(np.array([0]), np.array([0]), confident)[0][0])
    assert fired == {"literal": False, "normalised": True}


@settings(max_examples=60, deadline=None)
@given(
    kind=st.sampled_from(["q", "policy"]),
    reading=st.sampled_from(["literal", "normalised"]),
    d=st.integers(2, 8),
    steps=st.integers(1, 12),
    scale=st.sampled_from([0.5, 3.0, 40.0]),
    seed=st.integers(0, 2**31),
)
def test_scalar_and_batched_paths_agree(kind, reading, d, steps, scale, seed):
    """One row goes through Python floats (``_decide_one``), several through numpy."""
    rng = np.random.default_rng(seed)
    prefs = rng.normal(0, scale, (steps, 3, d)).astype(np.float32)
    one = [WMA(beta=0.3, policy_reading=reading) for _ in range(3)]
    many = WMA(beta=0.3, policy_reading=reading)
    many.start(3, d, kind, horizon=50)
    for r, t in enumerate(one):
        t.start(1, d, kind, horizon=50)
        t.reset(0, seed=r)
        many.reset(r, seed=r)
    for s in range(steps):
        a_many, c_many = many.decide(np.arange(3), np.full(3, s), prefs[s])
        for r, t in enumerate(one):
            a_one, c_one = t.decide(np.array([0]), np.array([s]), prefs[s, r : r + 1])
            assert c_one[0] == pytest.approx(c_many[r], rel=1e-9, abs=1e-12)
            if abs(c_many[r] - 0.3) > 1e-9:
                assert a_one[0] == a_many[r]
    np.testing.assert_allclose(many.log_w, np.vstack([t.log_w for t in one]), atol=1e-9)


def test_wma_rows_are_independent_and_reset_restarts_weights():
    t = WMA(beta=0.3)
    t.start(2, 2, "q", horizon=8)
    for row in range(2):
        t.reset(row, seed=row)
    t.decide(np.array([0]), np.array([0]), np.array([[0.0, 3.0]]))  # only row 0 learns
    _, c = t.decide(np.arange(2), np.ones(2, int), np.zeros((2, 2)))
    assert c[0] > 0.1 and c[1] == pytest.approx(0.0)
    t.reset(0, seed=5)
    _, c = t.decide(np.array([0]), np.array([0]), np.zeros((1, 2)))
    assert c[0] == pytest.approx(0.0)


def test_wma_carry_weights_keeps_them_across_episodes():
    t = WMA(beta=0.3, carry_weights=True)
    t.start(1, 2, "q", horizon=8)
    t.reset(0, seed=0)
    t.decide(np.array([0]), np.array([0]), np.array([[0.0, 3.0]]))
    t.reset(0, seed=1)
    _, c = t.decide(np.array([0]), np.array([0]), np.zeros((1, 2)))
    assert c[0] == pytest.approx(math.tanh(3 * t.eta / 2))


def test_wma_validates_and_builds_by_name():
    for bad in (-0.01, 1.01):
        with pytest.raises(ValueError):
            WMA(beta=bad)
    with pytest.raises(ValueError):
        WMA().start(1, None, "continuous", horizon=10)
    t = make_timing("wma", beta=0.2)
    assert isinstance(t, WMA) and t.beta == 0.2 and t.needs_preferences
    assert t.params() == {
        "beta": 0.2,
        "carry_weights": False,
        "policy_reading": "normalised",
        "spend": "first",
    }
    with pytest.raises(TypeError, match="eps"):
        make_timing("wma", beta=0.2, eps=0.1)
    assert make_timing("wma", policy_reading="literal").params()["policy_reading"] == "literal"
    with pytest.raises(ValueError, match="policy_reading"):
        WMA(policy_reading="renormalised")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="spend"):
        WMA(spend="last")  # type: ignore[arg-type]


# --- Proposition 1 --------------------------------------------------------------------------


def hedge_regret(losses: np.ndarray, eta: float, adversary: bool = False) -> float:
    """Regret of the forecaster whose weights ``wma_update`` maintains.

    With ``adversary``, row t of ``losses`` is ignored and the loss is 1 on the
    currently heaviest expert, 0 elsewhere (an adaptive worst case).
    """
    t_rounds, d = losses.shape
    log_w = np.full((1, d), -math.log(d))
    suffered, total = 0.0, np.zeros(d)
    for t in range(t_rounds):
        w = np.exp(log_w[0])
        w /= w.sum()
        loss = losses[t]
        if adversary:
            loss = np.zeros(d)
            loss[int(np.argmax(w))] = 1.0
        suffered += float(w @ loss)
        total += loss
        log_w = wma_update(log_w, loss[None], eta)
    return suffered - float(total.min())


@settings(max_examples=60)
@given(
    d=st.integers(2, 10),
    extra=st.integers(1, 300),
    mode=st.sampled_from(["uniform", "binary", "one-good-expert", "switching", "adversary"]),
    seed=st.integers(0, 2**31),
)
def test_proposition_1_regret_bound(d, extra, mode, seed):
    t_rounds = math.ceil(2 * math.log(d)) + extra  # T > 2 log d
    rng = np.random.default_rng(seed)
    if mode == "uniform":
        losses = rng.uniform(size=(t_rounds, d))
    elif mode == "binary":
        losses = rng.integers(0, 2, (t_rounds, d)).astype(float)
    elif mode == "one-good-expert":
        losses = rng.uniform(0.5, 1.0, (t_rounds, d))
        losses[:, rng.integers(d)] = rng.uniform(0.0, 0.5, t_rounds)
    elif mode == "switching":  # the best expert changes halfway
        losses = np.ones((t_rounds, d))
        losses[: t_rounds // 2, 0] = 0.0
        losses[t_rounds // 2 :, 1] = 0.0
    else:
        losses = np.zeros((t_rounds, d))
    eta = wma_eta(d, t_rounds)
    regret = hedge_regret(losses, eta, adversary=mode == "adversary")
    assert regret <= math.sqrt(2 * math.log(d) * t_rounds) + 1e-9


def test_proposition_1_bound_is_not_vacuous():
    """A forecaster that does not learn (eta = 0) breaks the bound on an easy sequence."""
    d, t_rounds = 4, 200
    losses = np.ones((t_rounds, d))
    losses[:, 2] = 0.0
    bound = math.sqrt(2 * math.log(d) * t_rounds)
    assert hedge_regret(losses, 0.0) > bound
    assert hedge_regret(losses, wma_eta(d, t_rounds)) <= bound
