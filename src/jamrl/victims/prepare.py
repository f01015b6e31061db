"""One path from (victim, env) to (victim with its own processing, sensor-level env).

``evaluate``, ``TimedAttack`` and the threshold calibration all go through
``prepare``: the env's outer victim-side wrappers (``FrameStackObservation``,
``NormalizeObservation``; ``jamrl.victims.sensor``) are peeled off into the
victim's processing, so noise lands on the sensor reading and a jammed frame stays
in the victim's stack (``DESIGN.md``, "Where the noise lands"); a Dict observation
space is flattened to one Box (``jamrl.victims.dict_obs``).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

import gymnasium as gym

from jamrl.victims.adapt import as_victim
from jamrl.victims.base import Victim
from jamrl.victims.dict_obs import flatten_env
from jamrl.victims.processed import ProcessedVictim
from jamrl.victims.processing import Processing
from jamrl.victims.sensor import split_env, vec_stages

__all__ = ["prepare", "sensor_factory"]


def prepare(
    victim: Any, env: gym.Env[Any, Any], wrappers: Sequence[Any] = ()
) -> tuple[Victim, gym.Env[Any, Any]]:
    """``victim`` adapted to ``env`` and carrying the env's victim-side wrappers, and the env
    below them (flattened, on a Dict observation space).

    A bare module or SB3 model is adapted on the spaces it plays in (the wrapped env's);
    the stages split off the env then become its processing. ``wrappers``: SB3 ``VecEnv``
    wrappers above ``env``, innermost first (``jamrl.envs.source``): the victim plays in the
    outermost's spaces, and their stages (``vec_stages``) follow the env's own.

    Examples:
        >>> import gymnasium as gym, torch
        >>> env = gym.wrappers.FrameStackObservation(gym.make("CartPole-v1"), 3)
        >>> net = torch.nn.Sequential(torch.nn.Flatten(), torch.nn.Linear(12, 2))
        >>> from jamrl.victims.adapt import as_victim
        >>> v = as_victim(net, kind="q", observation_space=env.observation_space,
        ...               action_space=env.action_space)
        >>> victim, sensor = prepare(v, env)
        >>> sensor.observation_space.shape, victim.processing.observation_space.shape
        ((4,), (3, 4))
    """
    outer = wrappers[-1] if wrappers else env
    victim = as_victim(
        victim, observation_space=outer.observation_space, action_space=outer.action_space
    )
    sensor, stages = split_env(env)
    if wrappers:
        stages += vec_stages(list(wrappers))
    if stages:  # the env's outer wrappers are the victim's own processing
        victim = ProcessedVictim(victim, Processing(stages, sensor.observation_space))
    return victim, flatten_env(sensor)  # a Dict observation space: one flat Box per row


def sensor_factory(make: Callable[[], gym.Env[Any, Any]]) -> Callable[[], gym.Env[Any, Any]]:
    """``make`` giving the env ``prepare`` plays in: victim-side wrappers off, Dicts flat."""

    def sensor() -> gym.Env[Any, Any]:
        return flatten_env(split_env(make())[0])

    return sensor
