"""``TimedAttack``: an attack as a Gymnasium wrapper in front of a victim."""

from __future__ import annotations

from typing import Any, SupportsFloat

import gymnasium as gym
import numpy as np

from jamrl.attack.attacker import build_attacker
from jamrl.attack.rules import AttackAt
from jamrl.envs.source import EnvSource, resolve
from jamrl.errors import JamrlError
from jamrl.noise import Noise
from jamrl.timing import Timing
from jamrl.victims.prepare import prepare

__all__ = ["TimedAttack"]


class TimedAttack(gym.Wrapper[Any, Any, Any, Any]):
    """A Gymnasium wrapper: the agent sees the noisy observation on attacked steps.

    ``info`` carries ``attacked`` (this observation was jammed), ``attacks``
    (the running count this episode), ``potential`` (the timing's c) and
    ``victim_action`` (the victim's greedy action on the observation delivered,
    so a loop that drives the victim need not run it a second time). An episode's
    last observation (``terminated`` or ``truncated``) is nobody's to act on: it is
    not jammed: its ``info`` has ``attacked`` False, ``attacks`` and a NaN ``potential``
    (no decision), and no ``victim_action``.

    For a victim with its own processing (``jamrl.victims.processing``) the wrapper runs
    it: the env gives sensor readings, the wrapper's observations are the
    processed ones the victim's policy reads (for a recurrent victim, its LSTM's
    output: ``victim_action`` is the action). On a Dict env the wrapper flattens
    the readings to jam them key by key and hands back Dicts.

    Args:
        env: the environment: an env (``gym.make(...)``, wrapped or not), an env id, a
            zero-argument factory, or a Gymnasium ``SyncVectorEnv`` or SB3 ``DummyVecEnv``
            of one env (its ``VecEnv`` wrappers join the victim's processing;
            ``jamrl.envs.source``). Closing the wrapper closes it.
        victim: the agent whose preferences time the attack: a ``Victim``, a
            Stable-Baselines3 model or a ``torch.nn.Module`` (Q-values; it takes
            the env's spaces).
        timing: a timing name or object (``never``, ``always``, ``random``, ...).
        noise: a noise name or object (``zero``, ``gaussian``, ``fgsm``, ...).
        budget: at most this many attacked frames per episode.
        horizon: the episode length T, if the env's spec has no step limit.
        attack_at: ``"sensor"`` or ``"observation"`` (see ``Attacker``).
        obs_key: on a Dict observation space, the one key to jam (default: every Box key).
        **params: timing and noise parameters (``beta``, ``eps``, ``sigma``...).

    Examples:
        >>> import gymnasium as gym, torch
        >>> from jamrl.victims import TorchVictim
        >>> env = gym.make("CartPole-v1")
        >>> v = TorchVictim(torch.nn.Linear(4, 2), "q", env.observation_space, env.action_space)
        >>> env = TimedAttack(env, v, timing="always", noise="zero", budget=2)
        >>> obs, info = env.reset(seed=0)
        >>> info["attacked"], info["attacks"], float(abs(obs).sum())
        (True, 1, 0.0)
    """

    def __init__(
        self,
        env: EnvSource,
        victim: Any,
        timing: str | Timing = "never",
        noise: str | Noise = "zero",
        budget: int | None = None,
        horizon: int | None = None,
        attack_at: AttackAt = "sensor",
        obs_key: str | None = None,
        **params: Any,
    ) -> None:
        source = resolve(env)
        if len(source.envs) > 1:
            raise JamrlError(
                f"TimedAttack wraps one env, and the vector env passed holds {len(source.envs)}: "
                "make it with one env, or pass an env, an env id or a factory"
            )
        base = source.first()
        try:
            space = base.observation_space
            agent, sensor = prepare(victim, base, source.wrappers)
            super().__init__(sensor)
            self.attacker = build_attacker(
                agent,
                self.env,
                timing,
                noise,
                budget,
                1,
                horizon,
                attack_at=attack_at,
                obs_key=obs_key,
                **params,
            )
        except BaseException:
            if source.owned:  # made here: nobody else will close it
                base.close()
            raise
        self.attacker.bind_envs([self.env])
        self._dict = space if isinstance(space, gym.spaces.Dict) else None
        self.observation_space = space
        if self.attacker.processing is not None:
            self.observation_space = self.attacker.processing.observation_space
            self._dict = None
        self._step = 0
        self._rows = np.zeros(1, int)
        self._attack_seed = int(np.random.SeedSequence().generate_state(1)[0])

    def _jam(self, obs: Any, info: dict[str, Any]) -> tuple[Any, dict[str, Any]]:
        actions, d = self.attacker.decide_and_act(
            np.asarray(obs)[None], self._rows, np.array([self._step])
        )
        self._step += 1
        info = {
            **info,
            "attacked": bool(d.attacked[0]),
            "attacks": int(self.attacker.counts[0]),
            "potential": float(d.potential[0]),
            "victim_action": actions[0],
        }
        if self._dict is not None:
            return gym.spaces.unflatten(self._dict, d.obs[0]), info
        return d.obs[0], info

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[Any, dict[str, Any]]:
        obs, info = self.env.reset(seed=seed, options=options)
        if seed is not None:
            self._attack_seed = seed  # as evaluate seeds episode i's attack: with its seed
        self.attacker.reset(0, self._attack_seed)
        self._attack_seed += 1  # an unseeded reset next goes on from here
        self._step = 0
        return self._jam(obs, info)

    def step(self, action: Any) -> tuple[Any, SupportsFloat, bool, bool, dict[str, Any]]:
        self.attacker.record_actions(self._rows, np.asarray(action)[None])
        obs, reward, terminated, truncated, info = self.env.step(action)
        if terminated or truncated:
            obs, info = self._last(obs, info)
        else:
            obs, info = self._jam(obs, info)
        return obs, reward, terminated, truncated, info

    def _last(self, obs: Any, info: dict[str, Any]) -> tuple[Any, dict[str, Any]]:
        """An episode's last observation: no one acts on it, so it is neither jammed nor
        counted (as in ``evaluate``); a victim's processing still shows its view of it."""
        count = int(self.attacker.counts[0])
        info = {**info, "attacked": False, "attacks": count, "potential": float("nan")}
        proc = self.attacker.processing
        if proc is not None:
            return proc.view(np.asarray(obs)[None], self._rows)[0], info
        if self._dict is not None:
            return gym.spaces.unflatten(self._dict, obs), info
        return obs, info
