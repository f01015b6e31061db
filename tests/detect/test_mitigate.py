"""Tests for jamrl.detect.mitigate: acting on the predicted frame where the detector alarms."""

from __future__ import annotations

import math

import gymnasium as gym
import numpy as np
import pytest
import torch

from jamrl.attack import AttackSpec
from jamrl.detect.mitigate import MITIGATORS, Mitigator
from jamrl.detect.predictor import HOLD, Predictor, PredictorArch
from jamrl.detect.run import watch
from jamrl.detect.train import load_detector
from jamrl.errors import JamrlError
from jamrl.victims.torch_modules import TorchVictim

SPACE = gym.spaces.Box(-1.0, 1.0, (2,), np.float32)
ENV, VICTIM = "jamrl/Banana-v0", "zoo:banana-dqn"


def persistence() -> Predictor:
    """A predictor that predicts the last frame again (its net outputs 0)."""
    p = Predictor(PredictorArch((2,), 2, hidden=(4,)), SPACE)
    for param in p.net.parameters():
        torch.nn.init.zeros_(param)
    return p


def sign_victim() -> TorchVictim:
    """Action 1 where x0 > 0, else 0."""
    net = torch.nn.Linear(2, 2)
    with torch.no_grad():
        net.weight.copy_(torch.tensor([[-1.0, 0.0], [1.0, 0.0]]))
        net.bias.zero_()
    return TorchVictim(net, "q", SPACE, gym.spaces.Discrete(2))


def test_an_alarm_swaps_in_the_action_on_the_prediction() -> None:
    v = sign_victim()
    m = Mitigator(persistence(), v, "residual", threshold=0.5)
    x = np.array([0.8, 0.0], np.float32)
    prefs = lambda r: v.preferences(r[None])[0]  # noqa: E731
    assert m.act(0, x, 1, prefs(x)) is None  # the first frame: no prediction yet
    assert m.act(0, x, 1, prefs(x)) is None  # predicted exactly: no alarm
    jam = np.array([-0.8, 0.0], np.float32)  # the victim would turn to action 0
    assert v.act(jam[None])[0] == 0
    assert m.act(0, jam, 0, prefs(jam)) == 1  # acts on the predicted x instead
    # the prediction entered the past in the jam's place: x again is no surprise
    assert m.act(0, x, 1, prefs(x)) is None


def test_no_swap_at_an_infinite_threshold_and_at_most_hold_in_a_row() -> None:
    v = sign_victim()
    quiet = Mitigator(persistence(), v, "residual", threshold=math.inf)
    jam = np.array([-0.8, 0.0], np.float32)
    x = np.array([0.8, 0.0], np.float32)
    quiet.act(0, x, 1, v.preferences(x[None])[0])
    assert quiet.act(0, jam, 0, v.preferences(jam[None])[0]) is None
    m = Mitigator(persistence(), v, "foresight", threshold=0.01, hold=2)
    m.act(0, x, 1, v.preferences(x[None])[0])
    swaps = [m.act(0, jam, 0, v.preferences(jam[None])[0]) for _ in range(5)]
    assert swaps[:2] == [1, 1] and swaps[2] is None  # re-anchored on the readings after 2
    assert HOLD >= 1 and MITIGATORS == ("residual", "foresight")


def test_bad_mitigators_are_refused() -> None:
    with pytest.raises(JamrlError, match="choose one of residual, foresight"):
        Mitigator(persistence(), sign_victim(), "margin")
    with pytest.raises(JamrlError, match="threshold is a number"):
        Mitigator(persistence(), sign_victim(), "residual", threshold=math.nan)


@pytest.fixture(scope="module")
def banana():
    from jamrl.victims.load import load_victim

    return load_victim(VICTIM), load_detector("zoo:banana-dqn-detector", VICTIM, ENV)


def test_watch_defended_recovers_return_under_heavy_zeroing(banana) -> None:
    """Zeroing 40 of 100 frames: the shipped residual detector catches the jams and the
    victim, acting on the predicted frames there, gets back much of what it lost."""
    victim, trained = banana
    spec = AttackSpec("random", "zero", budget=40)
    plain = watch(victim, ENV, [], spec, episodes=10, seed=0, horizon=100)
    clean = watch(victim, ENV, [], None, episodes=10, seed=0, horizon=100)
    defended = watch(victim, ENV, [], spec, 10, 0, 100, mitigate=trained.mitigator(victim))
    assert plain.mitigated == [] and len(defended.mitigated) == 10
    jammed = np.concatenate(defended.attacked)
    swapped = np.concatenate(defended.mitigated)
    assert swapped[jammed].mean() > 0.9  # nearly every jam acted on the prediction
    lost = clean.returns.mean() - plain.returns.mean()
    regained = defended.returns.mean() - plain.returns.mean()
    assert lost > 1.0 and regained > 0.5 * lost, (clean.returns, plain.returns, defended.returns)
    # an infinite threshold never swaps: the very episodes of the plain attack
    never = Mitigator(trained.predictor, victim, "residual", math.inf)
    same = watch(victim, ENV, [], spec, 10, 0, 100, mitigate=never)
    assert same.returns.tolist() == plain.returns.tolist()
    assert not np.concatenate(same.mitigated).any()


def test_the_entry_offers_only_predictive_mitigators(banana) -> None:
    victim, trained = banana
    assert trained.mitigator(victim, "foresight").threshold == trained.thresholds["foresight"]
    with pytest.raises(JamrlError, match="choose one of residual, foresight"):
        trained.mitigator(victim, "entropy")
