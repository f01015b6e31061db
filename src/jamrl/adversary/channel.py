"""The thin outer layer: a victim spec and a noise, reduced to a ``BlackBox``.

This is the only place in ``jamrl.adversary`` where a victim object exists. It
loads the victim, checks that it fits the environment and hands on two
closures: ``act`` (observations to chosen actions) and ``jam`` (the noise,
which may need the victim itself, e.g. FGSM's gradient). The adversary's
training and rollouts receive those callables and nothing else.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import gymnasium as gym
import numpy as np

from jamrl.adversary.rollout import BlackBox
from jamrl.noise import NOISES, make_noise
from jamrl.victims import Victim, VictimError, check_compatible, load_victim

VictimSource = str | Callable[[], Victim]


def open_black_box(
    victim: VictimSource,
    noise: str,
    observation_space: gym.Space[Any],
    action_space: gym.Space[Any],
    noise_params: dict[str, Any] | None = None,
) -> BlackBox:
    """Build the ``BlackBox`` of ``victim`` under ``noise`` for an environment's spaces.

    Args:
        victim: a spec string (``zoo:NAME``, ``PATH.zip``, ``dqn:PATH``...) or a
            zero-argument factory returning a ``Victim``.
        noise: a noise name (``zero``, ``gaussian``, ``fgsm``...).
        observation_space: the environment's observations (a ``Box``).
        action_space: the environment's actions.
        noise_params: the noise's parameters (``eps``, ``sigma``).

    Example:
        >>> import gymnasium as gym, numpy as np, torch
        >>> from jamrl.victims import TorchVictim
        >>> env = gym.make("CartPole-v1")
        >>> net = torch.nn.Linear(4, 2)
        >>> make = lambda: TorchVictim(net, "q", env.observation_space, env.action_space)
        >>> box = open_black_box(make, "zero", env.observation_space, env.action_space)
        >>> box.jam(np.ones((1, 4), np.float32), np.random.default_rng(0))
        array([[0., 0., 0., 0.]], dtype=float32)
    """
    if noise not in NOISES:
        raise KeyError(f"unknown noise {noise!r}; choose one of: {', '.join(NOISES)}")
    if not isinstance(observation_space, gym.spaces.Box):
        raise VictimError(f"jamrl attacks Box observations, not {observation_space}")
    agent = load_victim(victim) if isinstance(victim, str) else victim()
    check_compatible(agent, observation_space, action_space)
    z = make_noise(noise, **(noise_params or {}))
    if z.needs_gradient and agent.kind == "continuous":
        raise VictimError(f"{noise} needs a victim with discrete actions; try zero or gaussian")
    space: gym.spaces.Box = observation_space

    def act(obs: np.ndarray) -> np.ndarray:
        return agent.act(obs)

    def jam(obs: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        return z(obs, space, rng, agent)

    return BlackBox(act, jam, z.uses_rng)
