"""Episodes of a black-box adversary, through a narrow interface to the victim.

The rollout never holds a victim: it gets a ``BlackBox``, two callables built
by ``jamrl.adversary.channel`` — ``act`` (a batch of observations to the
actions the victim chose) and ``jam`` (a clean batch to its noisy version) —
and sees only observations, chosen actions and environment rewards. No
Q-values, logits, weights or gradients pass through it. (A noise such as FGSM
may use the victim's gradient to build its perturbation; that happens inside
``jam``, the noise's business, not the adversary's.)

Episodes are seeded as ``jamrl.evaluate`` seeds them: the environment is reset
with the episode's seed and the noise draws from the stream the ``Attacker``
would give that seed, so an adversary scores the same here as under
``evaluate`` with an ``AttackSpec("pepg", ...)``.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import gymnasium as gym
import numpy as np

from jamrl.adversary.policy import AdversaryArch

Act = Callable[[np.ndarray], np.ndarray]
Jam = Callable[[np.ndarray, np.random.Generator], np.ndarray]


@dataclass(frozen=True)
class BlackBox:
    """All an adversary may touch of its victim.

    Attributes:
        act: the victim's chosen actions for a batch of (possibly noisy) observations.
        jam: the noisy version of a clean batch, drawing from the given generator.
        jam_per_row: the noise is random, so each episode draws from its own stream.
    """

    act: Act
    jam: Jam
    jam_per_row: bool = False


@dataclass(frozen=True)
class Episodes:
    """Per-episode outcomes: environment returns, attacked frames, lengths."""

    returns: np.ndarray
    attacks: np.ndarray
    lengths: np.ndarray


def noise_rng(seed: int) -> np.random.Generator:
    """The noise stream of an episode seeded ``seed``, as ``Attacker.reset`` makes it."""
    return np.random.default_rng(np.random.SeedSequence(seed).spawn(2)[1])


def rollout(
    envs: Sequence[gym.Env[Any, Any]],
    arch: AdversaryArch,
    thetas: np.ndarray,
    seeds: Sequence[int] | np.ndarray,
    box: BlackBox,
    budget: int,
    horizon: int,
) -> Episodes:
    """Play one episode per row, in lockstep, each row with its own adversary.

    Args:
        envs: at least ``len(thetas)`` environments; row i plays on ``envs[i]``.
        arch: the adversaries' featurisation and network.
        thetas: one parameter vector per row, ``(k, arch.n_params)``.
        seeds: each row's episode seed.
        box: the victim, reduced to ``act`` and ``jam``.
        budget: at most this many attacked frames per episode (H).
        horizon: the episode length T (the elapsed feature's unit).

    Returns:
        the environment return, the attacked frames and the length of each episode.
    """
    thetas = np.asarray(thetas, np.float64).reshape(-1, arch.n_params)
    k = len(thetas)
    if len(seeds) != k or len(envs) < k:
        raise ValueError(f"need one seed and one env per row: {k} rows, {len(seeds)} seeds")
    obs = [np.asarray(envs[i].reset(seed=int(seeds[i]))[0]) for i in range(k)]
    rngs = [noise_rng(int(s)) for s in seeds]
    returns, attacks, lengths = np.zeros(k), np.zeros(k, int), np.zeros(k, int)
    last = np.full(k, -1) if arch.n_actions is not None else np.zeros((k, len(arch.action_center)))
    active = np.ones(k, bool)
    while active.any():
        rows = np.flatnonzero(active)
        x = np.stack([obs[i] for i in rows])
        feats = arch.features(x, last[rows], budget - attacks[rows], lengths[rows] / horizon)
        strike = (arch.output(thetas[rows], feats) > 0) & (attacks[rows] < budget)
        seen = x
        if strike.any():
            seen = x.copy()
            hit = np.flatnonzero(strike)
            if box.jam_per_row and len(hit) > 1:
                for h in hit:
                    seen[h : h + 1] = box.jam(x[h : h + 1], rngs[rows[h]])
            else:
                seen[hit] = box.jam(x[hit], rngs[rows[hit[0]]])
            attacks[rows[hit]] += 1
        actions = np.asarray(box.act(seen))
        last[rows] = actions
        for j, i in enumerate(rows.tolist()):
            o, r, terminated, truncated, _ = envs[i].step(actions[j])
            obs[i] = np.asarray(o)
            returns[i] += float(r)
            lengths[i] += 1
            if terminated or truncated:
                active[i] = False
    return Episodes(returns, attacks, lengths)
