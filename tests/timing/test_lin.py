"""Tests for jamrl.timing.lin: Lin et al.'s potential against hand-computed values."""

from __future__ import annotations

import math

import numpy as np
import pytest

from jamrl.errors import JamrlError
from jamrl.timing import BlackBoxView, Lin, lin_potential, make_timing
from jamrl.timing.lin import QuantileSpend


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
    assert t.params() == {"beta": 0.5, "temperature": 1.0, "spend": "first"}
    with pytest.raises(TypeError, match=r"eps; it takes: beta, temperature, spend"):
        make_timing("lin", beta=0.5, eps=0.3)
    with pytest.raises(TypeError, match="beat"):
        make_timing("lin", beat=0.99)
    assert make_timing("lin", beta=None).beta == 0.3


# --- spend="quantile": the budget-aware gate ----------------------------------------------


def test_lin_params_include_spend_and_refuse_an_unknown_one():
    assert Lin().params() == {"beta": 0.3, "temperature": 1.0, "spend": "first"}
    t = make_timing("lin", spend="quantile")
    assert t.spend == "quantile" and t.needs_view
    assert not Lin().needs_view and not Lin.needs_view  # the class default is untouched
    with pytest.raises(ValueError, match="spend"):
        Lin(spend="best")  # type: ignore[arg-type]


def view(remaining: list[int]) -> np.ndarray:
    """Each row's frames left to spend, as the gate takes them."""
    return np.array(remaining)


def test_quantile_gate_by_hand():
    g = QuantileSpend()
    g.start(1, horizon=10)
    row = np.array([0])
    # f = 2 / (10 - t). Step 0: no history, (0 + 1) / 1 > 0.2: closed (warm-up).
    assert not g.gate(row, np.array([0]), np.array([0.5]), view([2]))[0]
    # Step 1, f = 2/9: c = 0.9 beats the one earlier value: (0 + 1) / 2 = 0.5 > 0.22.
    assert not g.gate(row, np.array([1]), np.array([0.9]), view([2]))[0]
    # Steps 2-4 fill the history: [0.1, 0.2, 0.3, 0.5, 0.9] before step 5.
    for t, c in zip((2, 3, 4), (0.1, 0.2, 0.3), strict=True):
        g.gate(row, np.array([t]), np.array([c]), view([2]))
    # Step 5, f = 2/5 = 0.4: c = 0.95 is above all 5: 1/6 <= 0.4, open; 0.4: 3/6 > 0.4, closed.
    assert g.gate(row, np.array([5]), np.array([0.95]), view([2]))[0]
    assert not g.gate(row, np.array([6]), np.array([0.4]), view([1]))[0]  # f = 1/4 < 4/7
    # Ties count against the frame: 0.9 equals an earlier 0.9, so (2 + 1) / 8 > f = 1/3
    # (were the tie not counted, 2/8 would pass).
    assert not g.gate(row, np.array([7]), np.array([0.9]), view([1]))[0]
    # The budget covers every remaining step (f >= 1): open whatever c is.
    assert g.gate(row, np.array([9]), np.array([0.0]), view([1]))[0]
    # Nothing left: closed.
    assert not g.gate(row, np.array([8]), np.array([2.0]), view([0]))[0]
    g.reset(0)
    assert g.seen[0] == []


def identity_attacker(timing, budget, horizon):
    import gymnasium as gym
    import torch

    from jamrl.attack import Attacker
    from jamrl.noise import make_noise
    from jamrl.victims.torch_modules import TorchVictim

    space = gym.spaces.Box(-100.0, 100.0, (2,))
    victim = TorchVictim(torch.nn.Identity(), "q", space, gym.spaces.Discrete(2))
    return Attacker(victim, timing, make_noise("zero"), space, horizon, budget, n_envs=2)


def run_attacker(attacker, obs_seq):
    """Feed both rows the same observations; per row, the potentials of the attacked frames."""
    for row in range(2):
        attacker.reset(row, seed=row)
    hit = [[], []]
    for t, obs in enumerate(obs_seq):
        d = attacker(np.stack([obs, obs]), np.arange(2), np.full(2, t))
        for row in range(2):
            if d.attacked[row]:
                hit[row].append(float(d.potential[row]))
    return hit


def test_quantile_spends_the_budget_where_the_potential_is_highest():
    rng = np.random.default_rng(0)
    horizon, budget = 200, 20
    gaps = rng.exponential(1.0, horizon)
    obs_seq = [np.array([g, 0.0], np.float32) for g in gaps]
    c = np.tanh(gaps / 2)
    first = run_attacker(identity_attacker(Lin(beta=0.0), budget, horizon), obs_seq)
    quant = run_attacker(
        identity_attacker(Lin(beta=0.0, spend="quantile"), budget, horizon), obs_seq
    )
    assert len(first[0]) == budget and first[0] == first[1]
    assert quant[0] == quant[1]  # rows are independent and deterministic
    assert budget * 0.6 <= len(quant[0]) <= budget  # about H frames, never more
    assert np.mean(quant[0]) > np.mean(first[0])
    assert np.mean(quant[0]) > np.quantile(c, 0.8)  # mostly the top of the episode
    # beta still applies: nothing at or below it is attacked
    high = run_attacker(
        identity_attacker(Lin(beta=0.9, spend="quantile"), budget, horizon), obs_seq
    )
    assert all(x > 0.9 for x in high[0])


def test_quantile_without_a_budget_is_first():
    obs_seq = [np.array([g, 0.0], np.float32) for g in np.linspace(0, 3, 50)]
    first = run_attacker(identity_attacker(Lin(beta=0.3), None, 50), obs_seq)
    quant = run_attacker(identity_attacker(Lin(beta=0.3, spend="quantile"), None, 50), obs_seq)
    assert first == quant and len(first[0]) > 0


def test_quantile_state_resets_per_episode():
    obs_seq = [np.array([g, 0.0], np.float32) for g in np.linspace(3, 0, 40)]
    attacker = identity_attacker(Lin(beta=0.0, spend="quantile"), 4, 40)
    once = run_attacker(attacker, obs_seq)
    again = run_attacker(attacker, obs_seq)  # reset() clears the potentials seen
    assert once == again


@pytest.mark.parametrize("name", ["lin", "wma"])
def test_a_log_gap_threshold_flags_what_the_same_beta_flags(name):
    rng = np.random.default_rng(3)
    prefs = rng.normal(0.0, 2.0, (200, 4))
    by_beta, by_gap = make_timing(name, beta=0.6), make_timing(name, log_gap=math.log(0.4))
    for t in (by_beta, by_gap):
        t.start(1, 4, "q", horizon=200)
        t.reset(0, seed=0)
    rows = np.array([0])
    for i in range(200):
        a, _ = by_beta.decide(rows, np.array([i]), prefs[i : i + 1])
        b, _ = by_gap.decide(rows, np.array([i]), prefs[i : i + 1])
        assert a.tolist() == b.tolist()
    assert by_gap.beta == pytest.approx(0.6) and by_gap.params()["log_gap"] == math.log(0.4)
    assert "log_gap" not in by_beta.params()
    for bad in (0.5, math.inf, math.nan):
        with pytest.raises(ValueError, match="log_gap"):
            make_timing(name, log_gap=bad)


def _play_rate(timing, potentials_by_episode, horizon):
    """Drive a rate-mode timing through whole episodes of given Q rows; attacks per episode."""
    timing.start(1, 2, "q", horizon)
    counts = []
    rows = np.array([0])
    for qs in potentials_by_episode:
        timing.reset(0, seed=0)
        spent = 0
        for step, q in enumerate(qs):
            view = BlackBoxView(
                obs=np.zeros((1, 1)),
                last_actions=np.array([-1]),
                remaining=np.array([horizon - spent]),
                elapsed=np.array([step / horizon]),
            )
            attack, _ = timing.decide(rows, np.array([step]), np.array([q]), view)
            spent += int(attack[0])
        counts.append(spent)
    return counts


@pytest.mark.parametrize("cls", ["lin", "wma"])
def test_a_rate_jams_round_r_t_frames_in_every_episode_whatever_the_potentials_level(cls):
    rng = np.random.default_rng(0)
    horizon = 400
    # one episode of small gaps, one of large: a single beta would jam ~0% of one and ~100%
    # of the other; the rate holds in each
    calm = [[g, 0.0] for g in rng.uniform(0.0, 0.01, horizon)]
    tense = [[g, 0.0] for g in rng.uniform(5.0, 6.0, horizon)]
    timing = make_timing(cls, rate=0.05)
    assert timing.params()["rate"] == 0.05
    assert _play_rate(timing, [calm, tense, calm], horizon) == [20, 20, 20]


def test_a_rate_spends_on_the_frames_whose_potential_ranks_highest():
    horizon = 200
    qs = [[0.0, 0.0]] * horizon
    peaks = list(range(50, 200, 10))  # 15 frames far above the rest, after a warm-up
    qs = [[5.0, 0.0] if t in peaks else [0.01 * (t % 7), 0.0] for t in range(horizon)]
    timing = Lin(rate=15 / horizon)
    timing.start(1, 2, "q", horizon)
    timing.reset(0, seed=0)
    hits = []
    for step, q in enumerate(qs):
        view = BlackBoxView(np.zeros((1, 1)), np.array([-1]), np.array([horizon]), np.zeros(1))
        attack, _ = timing.decide(np.array([0]), np.array([step]), np.array([q]), view)
        if attack[0]:
            hits.append(step)
    # the pace spends a few frames before the first peak (frame 50); by chance 1 in 13
    # frames would be a peak, here at least 11 of the 15 are
    assert len(hits) == 15 and len(set(hits) & set(peaks)) >= 11, hits


def test_a_rate_replaces_the_threshold():
    with pytest.raises(ValueError, match="not both"):
        Lin(beta=0.3, rate=0.1)
    with pytest.raises(ValueError, match="not both"):
        make_timing("wma", log_gap=-3.0, rate=0.1)
    for bad in (0.0, 1.0, -0.5, True, "0.1"):
        with pytest.raises(ValueError, match="rate must be a share"):
            Lin(rate=bad)
    assert Lin().beta == 0.3 and "rate" not in Lin().params()  # the paper's default


def test_a_rate_never_runs_ahead_of_its_pace_when_the_potential_keeps_rising():
    horizon = 1000
    qs = [[0.01 * t, 0.0] for t in range(100)]  # each frame the episode's highest so far
    timing = Lin(rate=0.1)
    timing.start(1, 2, "q", horizon)
    timing.reset(0, seed=0)
    spent = []
    for step, q in enumerate(qs):
        view = BlackBoxView(np.zeros((1, 1)), np.array([-1]), np.array([horizon]), np.zeros(1))
        attack, _ = timing.decide(np.array([0]), np.array([step]), np.array([q]), view)
        spent.append(int(attack[0]))
    cumulative = np.cumsum(spent)
    assert all(cumulative[t] <= 0.1 * (t + 1) + 1 for t in range(100))
    assert 9 <= cumulative[-1] <= 11  # an episode that ends at step 100 jammed ~10% of it


def test_a_rate_holds_in_an_episode_far_shorter_than_its_horizon():
    rng = np.random.default_rng(1)
    horizon, length = 27_000, 800  # Pong: a game against the ALE's frame cap
    qs = [[g, 0.0] for g in rng.uniform(0.0, 1.0, length)]
    timing = Lin(rate=0.05)
    (count,) = _play_rate(timing, [qs], horizon)
    # short of R by at most the R * RATE_WINDOW frames it may save: within 1.5 points
    assert 0.035 * length <= count <= 0.05 * length + 1, count


_GAP = pytest.mark.xfail(
    strict=True,
    reason="the gate alone (issue 24, item 9): an episode that ends early may jam as little "
    "as R / 2 of its frames, since the gate may save R * (t + 1) / 2 frames for a burst; a cap "
    "on the saving took the room bursts need, so runs are landed on R instead "
    "(jamrl.evaluation.landing, tests/evaluation/test_landing.py; docs/rates.md)",
)
_LANDER = (0.05, 1000, (350, 420, 510, 600, 300, 450), True)  # LunarLander: landed early
_PONG = (0.05, 27_000, (900, 1500, 2300), False)  # Pong's games against the ALE's cap
_WALKS = (0.2, 100, (6,) * 12, False)  # MiniGrid-Empty-5x5: 6-step walks, a 100-step cap


@pytest.mark.parametrize(
    ("cls", "rate", "horizon", "lengths", "falling"),
    [
        pytest.param("lin", *_LANDER, marks=_GAP),
        ("wma", *_LANDER),
        ("lin", *_PONG),
        ("wma", *_PONG),
        pytest.param("lin", *_WALKS, marks=_GAP),
        pytest.param("wma", *_WALKS, marks=_GAP),
    ],
)
def test_a_rate_is_met_over_the_frames_of_episodes_that_end_early(
    cls, rate, horizon, lengths, falling
):
    rng = np.random.default_rng(2)
    # falling: the potential is highest at the start (a lander's descent) and every later
    # frame ranks low among the episode's earlier ones, so the rank gate alone refuses it
    # (the old gate jammed 0.4% of these episodes' frames at 5%)
    shape = [3.0 * np.exp(-np.arange(n) / 100) if falling else np.zeros(n) for n in lengths]
    episodes = [
        [[g, 0.0] for g in x + rng.uniform(0.0, 0.2 if falling else 3.0, len(x))] for x in shape
    ]
    counts = _play_rate(make_timing(cls, rate=rate), episodes, horizon)
    assert all(c <= rate * n + 1 for c, n in zip(counts, lengths, strict=True))  # no burst
    if max(lengths) >= 100:  # within a point of R over the frames played
        assert abs(sum(counts) / sum(lengths) - rate) <= 0.01, counts
    else:  # 1.2 frames a walk: one or two, never none
        assert all(1 <= c <= 2 for c in counts), counts


def test_a_revised_rate_gate_replays_rate_cells_and_no_other(monkeypatch):
    from jamrl.experiments.grid import Cell

    def key(**params):
        return Cell(env="e", victim="v", timing="lin", params=tuple(params.items())).key

    before = key(beta=0.3), key(rate=0.1)
    monkeypatch.setattr(Lin, "rate_revision", Lin.rate_revision + 1)
    assert key(beta=0.3) == before[0]  # Table 1's cells keep their keys
    assert key(rate=0.1) != before[1]  # a rate cell's old episodes are not reused


def test_a_rate_reports_no_beta():
    assert "beta" not in Lin(rate=0.1).params() and Lin(beta=0.2).params()["beta"] == 0.2


def test_the_gates_lead_is_a_rate_parameter_in_frames_ahead_of_the_pace():
    assert "lead" not in Lin(rate=0.1).params() and Lin(rate=0.1, lead=0.5).params()["lead"] == 0.5
    with pytest.raises(JamrlError, match="only with a rate"):
        Lin(beta=0.3, lead=0.5)
    with pytest.raises(JamrlError, match="finite number of frames >= 0"):
        Lin(rate=0.1, lead=-1.0)
    # a potential that always ranks first: the lead alone decides how far ahead it runs
    episodes = [[[1.0 + t, 0.0] for t in range(40)]]
    (ahead,) = _play_rate(make_timing("lin", rate=0.5), episodes, 100)
    (held,) = _play_rate(make_timing("lin", rate=0.5, lead=0.0), episodes, 100)
    assert held <= 0.5 * 40 < ahead
