"""jamrl.victims.torch_modules: torch modules as victims, CleanRL agents, actors, eval mode."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
import torch
from torch import nn
from torch.distributions.categorical import Categorical
from torch.distributions.normal import Normal

from jamrl.attack import AttackSpec
from jamrl.errors import VictimError
from jamrl.evaluation import evaluate
from jamrl.victims.adapt import as_victim
from jamrl.victims.torch_modules import CleanRLLogits, ContinuousTorchVictim, EvalMode, TorchVictim

# --- CleanRL's agents, copied from cleanrl/ppo.py, ppo_atari.py, ppo_continuous_action.py ----


def layer_init(layer, std=np.sqrt(2), bias_const=0.0):  # noqa: B008 - CleanRL's own
    torch.nn.init.orthogonal_(layer.weight, std)
    torch.nn.init.constant_(layer.bias, bias_const)
    return layer


class Agent(nn.Module):
    """cleanrl/ppo.py."""

    def __init__(self, envs):
        super().__init__()
        n_obs = np.array(envs.single_observation_space.shape).prod()
        self.critic = nn.Sequential(
            layer_init(nn.Linear(n_obs, 64)),
            nn.Tanh(),
            layer_init(nn.Linear(64, 64)),
            nn.Tanh(),
            layer_init(nn.Linear(64, 1), std=1.0),
        )
        self.actor = nn.Sequential(
            layer_init(nn.Linear(n_obs, 64)),
            nn.Tanh(),
            layer_init(nn.Linear(64, 64)),
            nn.Tanh(),
            layer_init(nn.Linear(64, envs.single_action_space.n), std=0.01),
        )

    def get_value(self, x):
        return self.critic(x)

    def get_action_and_value(self, x, action=None):
        logits = self.actor(x)
        probs = Categorical(logits=logits)
        if action is None:
            action = probs.sample()
        return action, probs.log_prob(action), probs.entropy(), self.critic(x)


class AtariAgent(nn.Module):
    """cleanrl/ppo_atari.py: a Nature CNN trunk on (4, 84, 84) uint8 frames, scaled by 1/255."""

    def __init__(self, envs):
        super().__init__()
        self.network = nn.Sequential(
            layer_init(nn.Conv2d(4, 32, 8, stride=4)),
            nn.ReLU(),
            layer_init(nn.Conv2d(32, 64, 4, stride=2)),
            nn.ReLU(),
            layer_init(nn.Conv2d(64, 64, 3, stride=1)),
            nn.ReLU(),
            nn.Flatten(),
            layer_init(nn.Linear(64 * 7 * 7, 512)),
            nn.ReLU(),
        )
        self.actor = layer_init(nn.Linear(512, envs.single_action_space.n), std=0.01)
        self.critic = layer_init(nn.Linear(512, 1), std=1)

    def get_value(self, x):
        return self.critic(self.network(x / 255.0))

    def get_action_and_value(self, x, action=None):
        hidden = self.network(x / 255.0)
        logits = self.actor(hidden)
        probs = Categorical(logits=logits)
        if action is None:
            action = probs.sample()
        return action, probs.log_prob(action), probs.entropy(), self.critic(hidden)


class ContinuousAgent(nn.Module):
    """cleanrl/ppo_continuous_action.py."""

    def __init__(self, envs):
        super().__init__()
        n_obs = np.array(envs.single_observation_space.shape).prod()
        n_act = np.prod(envs.single_action_space.shape)
        self.critic = nn.Sequential(
            layer_init(nn.Linear(n_obs, 64)),
            nn.Tanh(),
            layer_init(nn.Linear(64, 64)),
            nn.Tanh(),
            layer_init(nn.Linear(64, 1), std=1.0),
        )
        self.actor_mean = nn.Sequential(
            layer_init(nn.Linear(n_obs, 64)),
            nn.Tanh(),
            layer_init(nn.Linear(64, 64)),
            nn.Tanh(),
            layer_init(nn.Linear(64, n_act), std=0.01),
        )
        self.actor_logstd = nn.Parameter(torch.zeros(1, n_act))

    def get_value(self, x):
        return self.critic(x)

    def get_action_and_value(self, x, action=None):
        action_mean = self.actor_mean(x)
        action_logstd = self.actor_logstd.expand_as(action_mean)
        action_std = torch.exp(action_logstd)
        probs = Normal(action_mean, action_std)
        if action is None:
            action = probs.sample()
        return action, probs.log_prob(action).sum(1), probs.entropy().sum(1), self.critic(x)


class FakeVecEnv:
    """The two attributes CleanRL's agents read off their vector env."""

    def __init__(self, observation_space: gym.Space, action_space: gym.Space) -> None:
        self.single_observation_space = observation_space
        self.single_action_space = action_space


ATARI = FakeVecEnv(gym.spaces.Box(0, 255, (4, 84, 84), np.uint8), gym.spaces.Discrete(6))


def cartpole_envs() -> gym.vector.SyncVectorEnv:
    return gym.vector.SyncVectorEnv([lambda: gym.make("CartPole-v1")])


def _exact_log_probs(agent: nn.Module, obs: np.ndarray, n: int) -> np.ndarray:
    """The agent's own log-probability of each action, one call per action."""
    x = torch.as_tensor(obs, dtype=torch.float32)
    with torch.no_grad():
        return np.stack(
            [agent.get_action_and_value(x, torch.full((len(x),), a))[1].numpy() for a in range(n)],
            axis=1,
        )


# --- kinds ----------------------------------------------------------------------------------


def test_a_plain_module_on_discrete_actions_must_say_q_or_policy():
    obs, acts = gym.spaces.Box(-1, 1, (4,)), gym.spaces.Discrete(2)
    net = nn.Linear(4, 2)
    with pytest.raises(VictimError, match=r"on Discrete\(2\) needs its kind: wrap it as"):
        as_victim(net, observation_space=obs, action_space=acts)
    assert as_victim(net, kind="q", observation_space=obs, action_space=acts).kind == "q"
    assert as_victim(net, kind="policy", observation_space=obs, action_space=acts).kind == "policy"
    with pytest.raises(VictimError, match="kind 'continuous' needs a Box action space"):
        as_victim(net, kind="continuous", observation_space=obs, action_space=acts)
    with pytest.raises(VictimError, match="kind must be 'q', 'policy' or 'continuous'"):
        as_victim(net, kind="logits", observation_space=obs, action_space=acts)  # type: ignore[arg-type]
    with pytest.raises(VictimError, match="needs a Discrete or Box action space"):
        as_victim(net, kind="q", observation_space=obs, action_space=gym.spaces.MultiBinary(2))


def test_kind_is_refused_where_the_victim_knows_its_own(dqn_cartpole, cartpole_linear_victim):
    with pytest.raises(VictimError, match="kind='policy' applies to a bare torch module only"):
        as_victim(dqn_cartpole[0], kind="policy")
    with pytest.raises(VictimError, match="a TorchVictim knows its own kind"):
        as_victim(cartpole_linear_victim, kind="q")


def test_a_logits_module_is_not_read_as_q_values():
    """The issue's case: wma on logits read as Q-values fires far more often."""
    torch.manual_seed(0)
    env = gym.make("CartPole-v1")
    net = nn.Linear(4, 2)
    with torch.no_grad():
        net.weight.mul_(3.0)  # logits confident enough for wma to fire at beta 0.3
    spec = AttackSpec("wma", "zero", None, {"beta": 0.3})
    rates = {
        kind: evaluate(
            as_victim(
                net,
                kind=kind,
                observation_space=env.observation_space,
                action_space=env.action_space,
            ),
            "CartPole-v1",
            spec,
            episodes=3,
        ).attack_rate
        for kind in ("q", "policy")
    }
    assert rates["q"] > 0.5 > 0.3 > rates["policy"] > 0.1  # 57% of frames against 27%


# --- deterministic actors (kind "continuous") -----------------------------------------------


def test_a_module_on_box_actions_is_a_clipped_deterministic_actor():
    obs, acts = gym.spaces.Box(-1, 1, (3,)), gym.spaces.Box(-2, 2, (2,))
    actor = nn.Linear(3, 2)
    with torch.no_grad():
        actor.weight.fill_(10.0)
        actor.bias.copy_(torch.tensor([0.0, -0.05]))
    v = as_victim(actor, observation_space=obs, action_space=acts)
    assert isinstance(v, ContinuousTorchVictim) and v.kind == "continuous"
    x = np.array([[0.0, 0.0, 0.0], [1.0, 1.0, 1.0], [-0.01, 0.0, 0.0]], np.float32)
    np.testing.assert_allclose(v.act(x), [[0.0, -0.05], [2.0, 2.0], [-0.1, -0.15]], atol=1e-6)
    assert as_victim(actor, kind="continuous", observation_space=obs, action_space=acts).kind
    with pytest.raises(VictimError, match="use a timing that does not read them"):
        v.preferences(x)
    with pytest.raises(VictimError, match="FGSM needs discrete-action preferences"):
        v.torch_preferences(torch.as_tensor(x))
    with pytest.raises(VictimError, match="kind 'q' needs a Discrete action space"):
        as_victim(actor, kind="q", observation_space=obs, action_space=acts)


def test_an_actor_whose_action_shape_is_not_the_spaces_is_refused_at_load():
    obs, acts = gym.spaces.Box(-1, 1, (3,)), gym.spaces.Box(-2, 2, (1,))
    with pytest.raises(VictimError, match=r"gives actions of shape \(2,\) per observation; .*"):
        as_victim(nn.Linear(3, 2), observation_space=obs, action_space=acts)
    with pytest.raises(VictimError, match=r"the actor fails on one observation of shape \(3,\)"):
        as_victim(nn.Linear(4, 1), observation_space=obs, action_space=acts)


def test_a_non_finite_action_is_an_error(cartpole_states):
    obs, acts = gym.spaces.Box(-1, 1, (3,)), gym.spaces.Box(-2, 2, (1,))
    actor = nn.Linear(3, 1)
    v = ContinuousTorchVictim(actor, obs, acts)
    with torch.no_grad():
        actor.bias.fill_(float("nan"))
    from jamrl.errors import NonFiniteError

    with pytest.raises(NonFiniteError, match="non-finite actions"):
        v.act(np.zeros((2, 3), np.float32))


def test_a_continuous_actor_runs_against_pendulum_and_refuses_preference_attacks():
    env = gym.make("Pendulum-v1")
    torch.manual_seed(0)
    actor = nn.Sequential(nn.Linear(3, 8), nn.Tanh(), nn.Linear(8, 1))
    short = {"max_episode_steps": 20}
    for noise in ("zero", "gaussian"):
        r = evaluate(
            actor, "Pendulum-v1", AttackSpec("random", noise, 5), episodes=2, env_kwargs=short
        )
        assert r.lengths.tolist() == [20, 20] and r.attacks.tolist() == [5, 5]
    with pytest.raises(VictimError, match="timing 'wma' reads per-action preferences"):
        evaluate(actor, "Pendulum-v1", AttackSpec("wma", "zero"), episodes=1)
    with pytest.raises(VictimError, match="fgsm needs a victim with discrete actions"):
        evaluate(actor, "Pendulum-v1", AttackSpec("always", "fgsm"), episodes=1)
    assert env.action_space.shape == (1,)


# --- CleanRL ---------------------------------------------------------------------------------


def test_cleanrl_ppo_agent_is_a_policy_read_through_its_actor(cartpole_states):
    torch.manual_seed(0)
    envs = cartpole_envs()
    agent = Agent(envs)
    v = as_victim(
        agent,
        observation_space=envs.single_observation_space,
        action_space=envs.single_action_space,
    )
    assert isinstance(v, TorchVictim) and v.kind == "policy"
    assert isinstance(v.module, CleanRLLogits) and v.module.path == "actor(x)"
    obs = cartpole_states(32)
    np.testing.assert_allclose(v.preferences(obs), _exact_log_probs(agent, obs, 2), atol=1e-6)
    with torch.no_grad():
        logits = agent.actor(torch.as_tensor(obs))
    np.testing.assert_array_equal(v.act(obs), logits.argmax(-1).numpy())
    with pytest.raises(VictimError, match="is a policy, not Q-values"):
        as_victim(
            agent,
            kind="q",
            observation_space=envs.single_observation_space,
            action_space=envs.single_action_space,
        )


def test_cleanrl_atari_agent_is_read_through_network_and_actor_with_its_scaling():
    torch.manual_seed(0)
    agent = AtariAgent(ATARI)
    v = as_victim(
        agent,
        observation_space=ATARI.single_observation_space,
        action_space=ATARI.single_action_space,
    )
    assert v.module.path == "actor(network(x / 255.0))"
    obs = np.random.default_rng(1).integers(0, 256, (3, 4, 84, 84)).astype(np.float32)
    np.testing.assert_allclose(v.preferences(obs), _exact_log_probs(agent, obs, 6), atol=1e-6)


class OddAgent(AtariAgent):
    """Preprocessing none of the short paths knows: only get_action_and_value says it."""

    def get_action_and_value(self, x, action=None):
        return super().get_action_and_value(x * 2.0 - 40.0, action)


def test_an_agent_no_short_path_matches_is_read_through_get_action_and_value():
    torch.manual_seed(0)
    agent = OddAgent(ATARI)
    v = as_victim(
        agent,
        observation_space=ATARI.single_observation_space,
        action_space=ATARI.single_action_space,
    )
    assert v.module.path == "get_action_and_value"
    obs = np.random.default_rng(2).integers(0, 256, (3, 4, 84, 84)).astype(np.float32)
    np.testing.assert_allclose(v.preferences(obs), _exact_log_probs(agent, obs, 6), atol=1e-6)
    x = torch.as_tensor(obs).requires_grad_(True)  # FGSM differentiates through it
    v.torch_preferences(x)[:, 0].sum().backward()
    assert x.grad is not None and torch.any(x.grad != 0)


def test_a_broken_cleanrl_agent_is_one_clear_error():
    envs = cartpole_envs()
    agent = Agent(FakeVecEnv(gym.spaces.Box(-1, 1, (5,)), envs.single_action_space))
    with pytest.raises(VictimError, match=r"get_action_and_value\(x, action\) fails on obs"):
        as_victim(
            agent,
            observation_space=envs.single_observation_space,
            action_space=envs.single_action_space,
        )


def test_cleanrl_continuous_agent_acts_its_actor_mean():
    torch.manual_seed(0)
    envs = gym.vector.SyncVectorEnv([lambda: gym.make("Pendulum-v1")])
    agent = ContinuousAgent(envs)
    v = as_victim(
        agent,
        observation_space=envs.single_observation_space,
        action_space=envs.single_action_space,
    )
    assert isinstance(v, ContinuousTorchVictim) and v.module is agent.actor_mean
    obs = np.random.default_rng(0).uniform(-1, 1, (5, 3)).astype(np.float32)
    with torch.no_grad():
        np.testing.assert_allclose(
            v.act(obs), agent.actor_mean(torch.as_tensor(obs)).numpy(), atol=1e-6
        )
    del agent.actor_mean
    with pytest.raises(VictimError, match="needs an actor_mean module"):
        as_victim(
            agent,
            observation_space=envs.single_observation_space,
            action_space=envs.single_action_space,
        )


@pytest.mark.parametrize("noise", ["zero", "gaussian", "fgsm"])
def test_a_cleanrl_agent_takes_every_timing_that_reads_preferences(noise):
    torch.manual_seed(0)
    agent = Agent(cartpole_envs())
    for timing in ("never", "always", "random", "lin", "wma"):
        r = evaluate(
            agent,
            "CartPole-v1",
            AttackSpec(timing, noise, 5),
            episodes=2,
            env_kwargs={"max_episode_steps": 30},
        )
        assert r.episodes == 2 and r.attacks.max() <= 5


# --- eval mode --------------------------------------------------------------------------------


class Noisy(nn.Module):
    """Dropout before a linear head: outputs differ between train and eval mode."""

    def __init__(self) -> None:
        super().__init__()
        self.drop = nn.Dropout(0.5)
        self.head = nn.Linear(4, 2)
        self.train_calls = 0

    def train(self, mode: bool = True):  # type: ignore[override]
        self.train_calls += 1
        return super().train(mode)

    def forward(self, x):
        return self.head(self.drop(x))


def test_inference_runs_in_eval_mode_and_gives_the_users_modes_back(cartpole_states):
    torch.manual_seed(0)
    net = Noisy()
    net.train()
    net.head.eval()  # a mixed tree: each submodule gets its own mode back
    before = {name: m.training for name, m in net.named_modules()}
    env = gym.make("CartPole-v1")
    v = as_victim(
        net, kind="q", observation_space=env.observation_space, action_space=env.action_space
    )
    obs = cartpole_states(64)
    first, second = v.preferences(obs), v.preferences(obs)
    np.testing.assert_array_equal(first, second)  # no dropout: eval mode
    with torch.no_grad():
        np.testing.assert_allclose(first, net.head(torch.as_tensor(obs)).numpy(), atol=1e-6)
    assert {name: m.training for name, m in net.named_modules()} == before
    net.eval()
    calls = net.train_calls
    v.preferences(obs)
    assert net.train_calls == calls  # the flags are set and restored, train() never called
    assert not any(m.training for m in net.modules())


def test_eval_mode_restores_the_modes_when_the_forward_pass_raises():
    net = Noisy().train()
    with pytest.raises(RuntimeError), EvalMode(net):
        assert not net.training and not net.drop.training
        raise RuntimeError("boom")
    assert net.training and net.drop.training


# --- modules whose forward returns several things (Tianshou's Net: (q, state)) ---------------


class TupleNet(nn.Module):
    """Tianshou's ``Net`` convention: ``forward(obs, state=None, info=None) -> (q, state)``."""

    def __init__(self) -> None:
        super().__init__()
        self.linear = nn.Linear(4, 2)

    def forward(self, obs, state=None, info=None):
        return self.linear(obs), state


class DictNet(nn.Module):
    def __init__(self) -> None:
        super().__init__()
        self.linear = nn.Linear(4, 2)

    def forward(self, obs):
        return {"logits": self.linear(obs), "value": obs.sum(-1)}


OBS4, TWO = gym.spaces.Box(-1, 1, (4,), np.float32), gym.spaces.Discrete(2)


def test_a_tuple_output_is_refused_in_one_line_until_it_is_named():
    with pytest.raises(VictimError, match=r"returns a tuple of 2 items.*output=0") as info:
        TorchVictim(TupleNet(), "q", OBS4, TWO)
    assert "\n" not in str(info.value) and "AttributeError" not in str(info.value)
    net = TupleNet()
    victim = TorchVictim(net, "q", OBS4, TWO, output=0)
    x = np.random.default_rng(0).uniform(-1, 1, (5, 4)).astype(np.float32)
    with torch.no_grad():
        want = net.linear(torch.as_tensor(x)).numpy()
    np.testing.assert_allclose(victim.preferences(x), want, atol=1e-6)
    assert as_victim(net, kind="q", observation_space=OBS4, action_space=TWO, output=0).kind == "q"


def test_a_dict_output_is_read_by_its_key_and_a_wrong_key_is_one_line():
    with pytest.raises(VictimError, match=r"dict with keys \['logits', 'value'\].*output='KEY'"):
        as_victim(DictNet(), kind="policy", observation_space=OBS4, action_space=TWO)
    v = as_victim(
        DictNet(), kind="policy", observation_space=OBS4, action_space=TWO, output="logits"
    )
    prefs = v.preferences(np.zeros((3, 4), np.float32))
    np.testing.assert_allclose(np.exp(prefs).sum(axis=1), 1.0, atol=1e-6)
    with pytest.raises(VictimError, match=r"output='q' is not in what the module returns"):
        TorchVictim(DictNet(), "q", OBS4, TWO, output="q")
    with pytest.raises(VictimError, match=r"shape \(\) per observation.*must give 2 values"):
        TorchVictim(DictNet(), "q", OBS4, TWO, output="value")


def test_output_on_a_module_returning_one_tensor_is_refused():
    """``out[0]`` of a tensor would silently read the batch's first row."""
    with pytest.raises(VictimError, match="returns one tensor; leave output out"):
        TorchVictim(nn.Linear(4, 2), "q", OBS4, TWO, output=0)


def test_a_continuous_actor_with_a_tuple_output_reads_the_named_item():
    class Actor(nn.Module):
        def forward(self, obs, state=None):
            return torch.tanh(obs[:, :1]), state

    box = gym.spaces.Box(-1, 1, (1,), np.float32)
    with pytest.raises(VictimError, match="output=0"):
        as_victim(Actor(), observation_space=OBS4, action_space=box)
    v = as_victim(Actor(), observation_space=OBS4, action_space=box, output=0)
    np.testing.assert_allclose(v.act(np.full((2, 4), 0.5, np.float32)), np.tanh(0.5), atol=1e-6)


class _Raises(nn.Module):
    """A module whose error runs to several lines, as torch's own shape errors can."""

    def forward(self, x):
        raise RuntimeError("shapes do not fit\n  at line 3 of a TorchScript trace\n  ...")


@pytest.mark.parametrize("acts", [gym.spaces.Discrete(2), gym.spaces.Box(-1, 1, (1,))])
def test_a_module_that_fails_on_one_observation_is_one_line_saying_what_to_check(acts):
    obs = gym.spaces.Box(-1, 1, (3,))
    kind = "q" if isinstance(acts, gym.spaces.Discrete) else None
    with pytest.raises(VictimError) as info:
        as_victim(_Raises(), kind=kind, observation_space=obs, action_space=acts)
    message = str(info.value)
    assert "\n" not in message and "RuntimeError: shapes do not fit;" in message
    assert "fails on one observation of shape (3,)" in message
    assert message.endswith("check that it was built for this environment's observation space")
    with pytest.raises(VictimError, match=r"\(n, 5\)"):  # the wrong width: torch's own error
        as_victim(nn.Linear(4, 2), kind="q", observation_space=gym.spaces.Box(-1, 1, (5,)),
                  action_space=gym.spaces.Discrete(2))  # fmt: skip
