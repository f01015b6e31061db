"""jamrl.victims.tianshou: Tianshou 2 policies from Python and from ``torch.save`` files.

The policies are built as Tianshou's own examples build them (``Net``, ``DiscreteActor``,
``DiscreteQLearningPolicy`` in a ``DQN``, ``DiscreteActorPolicy`` in a ``PPO``), untrained:
what is checked is that jamrl reads the numbers Tianshou computes.
"""

from __future__ import annotations

import importlib.util
import json

import gymnasium as gym
import numpy as np
import pytest
import torch

from jamrl.attack import AttackSpec
from jamrl.errors import VictimError
from jamrl.evaluation import evaluate
from jamrl.victims.adapt import as_victim
from jamrl.victims.tianshou import from_tianshou, load_tianshou

# tianshou is imported where it is used, not here: importing it at collection costs a second.
pytestmark = pytest.mark.skipif(
    importlib.util.find_spec("tianshou") is None, reason="tianshou is not installed"
)

OBS, ACTS = gym.spaces.Box(-np.inf, np.inf, (4,), np.float32), gym.spaces.Discrete(2)
X = np.random.default_rng(0).normal(size=(9, 4)).astype(np.float32)


def dqn(hidden=(16, 16)):
    from tianshou.algorithm.modelfree.dqn import DQN, DiscreteQLearningPolicy
    from tianshou.algorithm.optim import AdamOptimizerFactory
    from tianshou.utils.net.common import Net

    torch.manual_seed(0)
    net = Net(state_shape=4, action_shape=2, hidden_sizes=list(hidden))
    policy = DiscreteQLearningPolicy(model=net, action_space=ACTS, observation_space=OBS)
    return DQN(policy=policy, optim=AdamOptimizerFactory(lr=1e-3), target_update_freq=10)


def ppo(softmax_output=True):
    from tianshou.algorithm.modelfree.ppo import PPO
    from tianshou.algorithm.modelfree.reinforce import DiscreteActorPolicy
    from tianshou.algorithm.optim import AdamOptimizerFactory
    from tianshou.utils.net.common import Net
    from tianshou.utils.net.discrete import DiscreteActor, DiscreteCritic

    torch.manual_seed(0)
    actor = DiscreteActor(
        preprocess_net=Net(state_shape=4, hidden_sizes=[16], activation=torch.nn.Tanh),
        action_shape=2,
        softmax_output=softmax_output,
    )
    critic = DiscreteCritic(preprocess_net=Net(state_shape=4, hidden_sizes=[16]))
    policy = DiscreteActorPolicy(
        actor=actor, action_space=ACTS, observation_space=OBS, deterministic_eval=True
    )
    return PPO(policy=policy, critic=critic, optim=AdamOptimizerFactory(lr=1e-3))


def tianshou_out(policy):
    from tianshou.data import Batch

    with torch.no_grad():
        return policy(Batch(obs=X, info={}))


def test_a_dqn_policy_or_its_algorithm_is_a_q_victim_of_its_own_q_values():
    algo = dqn()
    with torch.no_grad():
        q = algo.policy.model(X)[0].numpy()
    for x in (algo, algo.policy):
        v = as_victim(x)
        assert v.kind == "q" and v.action_space == ACTS and v.observation_space == OBS
        np.testing.assert_allclose(v.preferences(X), q, atol=1e-6)
        np.testing.assert_array_equal(v.act(X), tianshou_out(algo.policy).act)


def test_a_discrete_actor_policy_reads_the_log_probabilities_of_its_own_distribution():
    """Tianshou's default pairs a softmax actor with Categorical(logits=probs): that is the
    distribution it samples, so that is what jamrl reads."""
    for softmax in (True, False):
        policy = ppo(softmax).policy
        out = tianshou_out(policy)
        v = from_tianshou(policy)
        assert v.kind == "policy"
        np.testing.assert_allclose(v.preferences(X), out.dist.logits.numpy(), atol=1e-6)
        np.testing.assert_array_equal(v.act(X), out.act)  # deterministic_eval: the mode


def test_a_discrete_sac_policy_is_a_policy_victim():
    from tianshou.algorithm.modelfree.discrete_sac import DiscreteSACPolicy
    from tianshou.utils.net.common import Net
    from tianshou.utils.net.discrete import DiscreteActor

    torch.manual_seed(0)
    actor = DiscreteActor(
        preprocess_net=Net(state_shape=4, hidden_sizes=[8]), action_shape=2, softmax_output=False
    )
    policy = DiscreteSACPolicy(actor=actor, action_space=ACTS, observation_space=OBS)
    v = as_victim(policy)
    np.testing.assert_allclose(v.preferences(X), tianshou_out(policy).dist.logits, atol=1e-6)


def test_a_tianshou_victim_takes_gradient_attacks():
    result = evaluate(
        as_victim(dqn()), "CartPole-v1", AttackSpec("always", "fgsm", budget=5, eps=0.1),
        episodes=1, seed=0,
    )  # fmt: skip
    assert result.attacks[0] > 0


def test_what_a_tianshou_policy_knows_is_not_passed_again():
    with pytest.raises(VictimError, match="kind='q' applies to a bare torch module only"):
        as_victim(dqn(), kind="q")
    with pytest.raises(VictimError, match="acts in Discrete\\(2\\), not Discrete\\(3\\)"):
        as_victim(dqn(), action_space=gym.spaces.Discrete(3))


def test_a_continuous_tianshou_policy_is_refused_in_one_line():
    from tianshou.algorithm.modelfree.ddpg import ContinuousDeterministicPolicy
    from tianshou.utils.net.common import Net
    from tianshou.utils.net.continuous import ContinuousActorDeterministic

    box = gym.spaces.Box(-1, 1, (1,), np.float32)
    actor = ContinuousActorDeterministic(preprocess_net=Net(state_shape=4), action_shape=1)
    policy = ContinuousDeterministicPolicy(actor=actor, action_space=box, observation_space=OBS)
    with pytest.raises(VictimError, match=r"on Box.*Discrete action space") as info:
        as_victim(policy)
    assert "\n" not in str(info.value)


# --- tianshou:PATH: a torch.save state dict plus its architecture ---------------------------

DQN_ARCH = {"policy": "dqn", "state_shape": [4], "action_shape": 2, "hidden_sizes": [16, 16]}
PPO_ARCH = {"policy": "actor", "state_shape": [4], "action_shape": 2, "hidden_sizes": [16],
            "activation": "tanh"}  # fmt: skip


@pytest.mark.parametrize("whole", [True, False], ids=["algorithm", "policy"])
def test_a_saved_state_dict_and_its_sidecar_json_load_the_same_victim(tmp_path, whole):
    for make, arch in ((dqn, DQN_ARCH), (ppo, PPO_ARCH)):
        algo = make()
        path = tmp_path / f"{arch['policy']}.pt"
        torch.save(algo.state_dict() if whole else algo.policy.state_dict(), path)
        path.with_suffix(".json").write_text(json.dumps(arch))
        loaded = load_tianshou(path, OBS)
        np.testing.assert_allclose(
            loaded.preferences(X), from_tianshou(algo).preferences(X), atol=1e-6
        )
        assert load_tianshou(path, arch=arch).kind == loaded.kind


def test_a_file_that_does_not_fit_its_architecture_is_one_line(tmp_path):
    path = tmp_path / "dqn.pt"
    torch.save(dqn(hidden=(8,)).policy.state_dict(), path)
    with pytest.raises(VictimError, match=r"needs its architecture: write it to .*dqn\.json"):
        load_tianshou(path)
    with pytest.raises(VictimError, match=r"the weights do not fit the architecture 'dqn'") as e:
        load_tianshou(path, arch=DQN_ARCH)
    assert "\n" not in str(e.value)
    with pytest.raises(VictimError, match=r"unknown keys \['layers'\]"):
        load_tianshou(path, arch={**DQN_ARCH, "layers": 3})
    with pytest.raises(VictimError, match=r"more than jamrl\.nets\.MAX_PARAMS"):
        load_tianshou(path, arch={**DQN_ARCH, "hidden_sizes": [2**20, 2**20]})
    with pytest.raises(VictimError, match=r"shape \(4,\), the environment gives \(3,\)"):
        load_tianshou(path, gym.spaces.Box(-1, 1, (3,)), arch={**DQN_ARCH, "hidden_sizes": [8]})


def test_a_pickled_policy_is_refused_not_unpickled(tmp_path):
    path = tmp_path / "whole.pt"
    torch.save(dqn().policy, path)  # the module itself: only a full unpickle reads it
    path.with_suffix(".json").write_text(json.dumps(DQN_ARCH))
    with pytest.raises(VictimError, match=r"weights_only=True.*save policy.state_dict\(\)"):
        load_tianshou(path)


def test_the_spec_tianshou_path_loads_through_load_victim(tmp_path):
    from jamrl.victims.load import load_victim, victim_fingerprint

    algo, path = dqn(), tmp_path / "dqn.pt"
    torch.save(algo.policy.state_dict(), path)
    path.with_suffix(".json").write_text(json.dumps(DQN_ARCH))
    v = load_victim(f"tianshou:{path}")
    np.testing.assert_allclose(v.preferences(X), from_tianshou(algo).preferences(X), atol=1e-6)
    before = victim_fingerprint(f"tianshou:{path}")
    path.with_suffix(".json").write_text(json.dumps({**DQN_ARCH, "hidden_sizes": [16, 16, 4]}))
    assert victim_fingerprint(f"tianshou:{path}") != before  # the architecture is part of it
