"""The least reward the rest of an episode can add, where a scenario knows it.

The oracle's whole-episode plans (``jamrl.timing.oracle``) stop simulating a plan once
its return so far plus this floor already rules it out, which leaves every decision as it
was. A scenario states its floor as ``rest_reward_floor`` (None: unknown); only wrappers
known to pass rewards through unchanged may stand between it and the env the oracle
steps, or there is no floor.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym

PASS_THROUGH: frozenset[str] = frozenset(
    {
        "gymnasium.wrappers.common.TimeLimit",
        "gymnasium.wrappers.common.OrderEnforcing",
        "gymnasium.wrappers.common.PassiveEnvChecker",
        "jamrl.envs.discrete.DiscreteActions",
        "rl_zoo3.gym_patches.PatchedTimeLimit",
    }
)
"""Wrappers (by module and class name, so a reloaded module still counts) that leave every
reward as it is: a time limit only ends an episode sooner (rl-zoo3, once imported, puts
its own TimeLimit in Gymnasium's place; it changes only ``info``)."""


def rest_floor(env: gym.Env[Any, Any]) -> float | None:
    """The least sum of rewards the rest of any episode of ``env`` can add, or None.

    Examples:
        >>> import gymnasium as gym
        >>> from jamrl.envs import register_scenarios
        >>> register_scenarios()
        >>> rest_floor(gym.make("jamrl/DonkeyDiscrete-v0"))  # one crash step: -1 x 1/1000
        -0.001
        >>> rest_floor(gym.make("jamrl/Banana-v0")) is None  # each blue banana: -1
        True
    """
    inner: Any = env
    while isinstance(inner, gym.Wrapper):
        if f"{type(inner).__module__}.{type(inner).__qualname__}" not in PASS_THROUGH:
            return None
        inner = inner.env
    floor = getattr(inner, "rest_reward_floor", None)
    return None if floor is None else float(floor)
