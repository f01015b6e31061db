"""The paper's three environments, rebuilt as Gymnasium scenarios.

Each scenario keeps its original's observation, action and reward (see
``DESIGN.md``) and ships a scripted reference controller that shows what good
play scores. Modules are imported lazily: registering costs nothing.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import gymnasium as gym


@dataclass(frozen=True)
class Scenario:
    """One registered scenario: where it lives and what it stands for."""

    env_id: str
    entry_point: str
    reference: str
    max_episode_steps: int
    description: str


SCENARIOS: dict[str, Scenario] = {
    s.env_id: s
    for s in (
        Scenario(
            "jamrl/Reacher-v0",
            "jamrl.envs.reacher:ReacherEnv",
            "jamrl.envs.reacher:reference_action",
            1000,
            "Unity Reacher: 2-link arm on MuJoCo, 4 torques, +0.1 per step in the moving goal",
        ),
        Scenario(
            "jamrl/Banana-v0",
            "jamrl.envs.banana:BananaEnv",
            "jamrl.envs.banana:reference_action",
            300,
            "Unity Banana Collector: 37-float ray sensor, 4 moves, +1 yellow / -1 blue",
        ),
        Scenario(
            "jamrl/Donkey-v0",
            "jamrl.envs.donkey:DonkeyEnv",
            "jamrl.envs.donkey:reference_action",
            1250,
            "Donkey Car: 80x80 RGB camera, steering, cross-track-error reward / 1000",
        ),
    )
}


def register_scenarios() -> None:
    """Register every scenario with Gymnasium (idempotent)."""
    for s in SCENARIOS.values():
        if s.env_id not in gym.registry:
            gym.register(s.env_id, entry_point=s.entry_point, max_episode_steps=s.max_episode_steps)


def _load(path: str) -> Any:
    module, name = path.split(":")
    return getattr(importlib.import_module(module), name)


def reference_policy(env_id: str) -> Callable[[gym.Env], Any]:
    """Return the scripted reference controller of a scenario.

    The controller maps an environment (any wrapper around the scenario) to the
    action a good driver takes now; it may read the simulator's privileged state.

    Example:
        >>> import gymnasium as gym, jamrl
        >>> from jamrl.envs import reference_policy
        >>> env = gym.make("jamrl/Banana-v0")
        >>> _ = env.reset(seed=0)
        >>> act = reference_policy("jamrl/Banana-v0")
        >>> env.action_space.contains(act(env))
        True
    """
    if env_id not in SCENARIOS:
        known = ", ".join(SCENARIOS)
        raise KeyError(f"no reference controller for {env_id!r}; scenarios: {known}")
    controller = _load(SCENARIOS[env_id].reference)

    def act(env: gym.Env) -> Any:
        return controller(env.unwrapped)

    return act
