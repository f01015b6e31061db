"""The public face: ``import jamrl`` gives what a user needs, and it takes models as they are."""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
import pytest
import torch

import jamrl


def test_the_public_names_resolve() -> None:
    for name in jamrl.__all__:
        assert getattr(jamrl, name) is not None, name
    assert jamrl.Lin(beta=0.3).beta == 0.3 and jamrl.FGSM(eps=0.3).eps == 0.3
    assert jamrl.Random().budget == 40
    with pytest.raises(AttributeError, match="no attribute 'nope'"):
        jamrl.nope  # noqa: B018


def test_evaluate_takes_an_sb3_model_directly(dqn_cartpole: tuple[Any, Any]) -> None:
    model, _ = dqn_cartpole
    spec = jamrl.AttackSpec(jamrl.Lin(beta=0.0), jamrl.FGSM(eps=0.3), budget=5)
    result = jamrl.evaluate(model, "CartPole-v1", spec, episodes=3, seed=0)
    manual = jamrl.evaluate(jamrl.as_victim(model), "CartPole-v1", spec, episodes=3, seed=0)
    np.testing.assert_array_equal(result.returns, manual.returns)
    assert result.episodes == 3 and result.attacks.max() <= 5
    assert result.params == {
        "beta": 0.0,
        "temperature": 1.0,
        "spend": "first",
        "eps": 0.3,
        "budget": 5,
    }
    text = str(result)
    assert text.startswith("lin/fgsm/H=5: ") and "over 3 episodes" in text
    assert "% of frames attacked" in text and "\n" not in text


def test_evaluate_and_the_wrapper_take_a_torch_module_once_its_kind_is_said() -> None:
    torch.manual_seed(0)
    module = torch.nn.Linear(4, 2)
    with pytest.raises(jamrl.VictimError, match=r"needs its kind: wrap it as jamrl\.as_victim"):
        jamrl.evaluate(module, "CartPole-v1", episodes=1)  # Q-values or logits? it cannot tell
    spaces = gym.make("CartPole-v1")
    net = jamrl.as_victim(
        module,
        kind="q",
        observation_space=spaces.observation_space,
        action_space=spaces.action_space,
    )
    r = jamrl.evaluate(net, "CartPole-v1", jamrl.AttackSpec("random", "zero", 3), episodes=2)
    assert r.episodes == 2 and r.attacks.max() <= 3
    env = jamrl.TimedAttack(gym.make("CartPole-v1"), net, timing="always", noise="zero")
    obs, info = env.reset(seed=0)
    assert info["attacked"] and float(np.abs(obs).sum()) == 0.0
    with torch.no_grad():
        expected = int(module(torch.as_tensor(obs[None])).argmax())
    assert info["victim_action"] == expected  # the victim's action on what it was shown


def test_a_clean_result_is_labelled_never(cartpole_linear_victim: Any) -> None:
    r = jamrl.evaluate(cartpole_linear_victim, "CartPole-v1", episodes=2)
    assert (r.timing, r.label, r.params) == ("never", "never", {})
    assert str(r).startswith("never: ")
