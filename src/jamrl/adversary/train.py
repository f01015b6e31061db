"""Training the black-box adversary with PEPG (the paper's PEPG-ASA, Section 3.3).

Each generation PEPG proposes ``2 * population`` parameter vectors (``mu +- eps``);
each plays ``episodes_per_eval`` episodes against the victim, all on the same
episode seeds within a generation (common random numbers: ``r+ - r-`` then
measures the perturbation, not the luck of the draw), and its fitness is the
mean adversarial reward of its episodes:

* ``"neg-abs"``: ``R_adv = -|R_env|``, the paper's definition;
* ``"neg"``: ``R_adv = -R_env``.

The episodes of a generation are cut into fixed chunks of ``CHUNK`` episodes,
each played in lockstep (one batched forward pass of the victim per step), and
the chunks are shared among ``workers`` processes (spawned; each rebuilds the
environment and the victim once from their spec strings). With ``workers = 1``
they run in this process. The victim runs on one torch thread either way, and
the chunks do not depend on ``workers``, so neither does the result: it
depends on the seed alone.

Black-box by construction: the trainer hands the victim spec to
``jamrl.adversary.channel.open_black_box`` and keeps only the ``BlackBox`` it
returns (``act`` and ``jam``); no Q-value, logit, weight or gradient of the
victim reaches the adversary or PEPG.
"""

from __future__ import annotations

import csv
import multiprocessing as mp
import textwrap
import time
from collections.abc import Callable, Iterator
from concurrent.futures import ProcessPoolExecutor
from contextlib import contextmanager
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

from jamrl.adversary.channel import VictimSource, open_black_box
from jamrl.adversary.optim import PEPG, PEPGConfig
from jamrl.adversary.policy import AdversaryArch, AdversaryPolicy
from jamrl.adversary.rollout import Episodes, rollout
from jamrl.attack import episode_horizon

EnvSource = str | Callable[[], gym.Env[Any, Any]]

CHUNK = 16  # episodes played in lockstep: a fixed split, so results do not depend on workers

REWARDS: dict[str, str] = {
    "neg-abs": "R_adv = -|R_env| per episode (the paper, Section 3.3)",
    "neg": "R_adv = -R_env per episode",
}


def adversarial_reward(returns: np.ndarray, reward: str) -> np.ndarray:
    """``-|R_env|`` (``"neg-abs"``) or ``-R_env`` (``"neg"``) per episode."""
    r = np.asarray(returns, np.float64)
    if reward == "neg-abs":
        return -np.abs(r)
    if reward == "neg":
        return -r
    raise ValueError(f"unknown reward {reward!r}; choose one of: {', '.join(REWARDS)}")


@dataclass(frozen=True)
class CurvePoint:
    """One generation of training, over all its episodes.

    Attributes:
        generation: 1 for the first generation.
        adv_reward: mean adversarial reward of the population's episodes.
        env_return: mean environment return of those episodes.
        attack_rate: attacked frames / frames over those episodes.
        best_adv_reward: the best parameter vector's fitness this generation.
        sigma: PEPG's mean exploration std after the update.
        episodes: episodes played this generation.
        seconds: wall time since training began.
    """

    generation: int
    adv_reward: float
    env_return: float
    attack_rate: float
    best_adv_reward: float
    sigma: float
    episodes: int
    seconds: float


def _env_maker(env: EnvSource) -> Callable[[], gym.Env[Any, Any]]:
    if isinstance(env, str):
        env_id = env

        def make() -> gym.Env[Any, Any]:
            import jamrl  # noqa: F401 - registers the scenarios in worker processes

            return gym.make(env_id)

        return make
    return env


class EpisodeRunner:
    """Plays batches of adversary episodes against one black box.

    Built once per worker process (or once here for ``workers = 1``); it grows
    a pool of environments to the size of the batches it is asked to play.
    """

    def __init__(
        self,
        env: EnvSource,
        victim: VictimSource,
        noise: str,
        arch: AdversaryArch,
        budget: int,
        noise_params: dict[str, Any] | None = None,
        horizon: int | None = None,
    ) -> None:
        self._make = _env_maker(env)
        probe = self._make()
        self.horizon = episode_horizon(probe, horizon)
        self.box = open_black_box(
            victim, noise, probe.observation_space, probe.action_space, noise_params
        )
        self.envs = [probe]
        self.arch, self.budget = arch, budget

    def run(self, thetas: np.ndarray, seeds: np.ndarray) -> Episodes:
        while len(self.envs) < len(thetas):
            self.envs.append(self._make())
        return rollout(self.envs, self.arch, thetas, seeds, self.box, self.budget, self.horizon)

    def close(self) -> None:
        for env in self.envs:
            env.close()


_RUNNER: EpisodeRunner | None = None


@contextmanager
def _torch_threads(n: int) -> Iterator[None]:
    """Run the victim's forward passes on ``n`` threads, as in the workers."""
    import torch

    before = torch.get_num_threads()
    torch.set_num_threads(n)
    try:
        yield
    finally:
        torch.set_num_threads(before)


def _init_worker(*args: Any) -> None:
    import torch

    torch.set_num_threads(1)
    global _RUNNER
    _RUNNER = EpisodeRunner(*args)


def _run_chunk(thetas: np.ndarray, seeds: np.ndarray) -> Episodes:
    assert _RUNNER is not None, "worker not initialised"
    return _RUNNER.run(thetas, seeds)


def check_settings(
    budget: int, generations: int, population: int, reward: str, episodes: int, workers: int
) -> None:
    """Raise ``ValueError`` with a clear message on a bad training setting."""
    if budget < 1:
        raise ValueError(f"budget must be >= 1 attacked frame per episode, got {budget}")
    if generations < 1:
        raise ValueError(f"generations must be >= 1, got {generations}")
    if population < 1:
        raise ValueError(f"population must be >= 1 (symmetric pairs), got {population}")
    if reward not in REWARDS:
        raise ValueError(f"unknown reward {reward!r}; choose one of: {', '.join(REWARDS)}")
    if episodes < 1:
        raise ValueError(f"episodes_per_eval must be >= 1, got {episodes}")
    if workers < 1:
        raise ValueError(f"workers must be >= 1, got {workers}")


class AdversaryTrainer:
    """PEPG-ASA, one generation per ``step``; ``policy`` is the adversary at mu.

    Args:
        env: a Gymnasium id (or, for ``workers = 1``, a zero-argument factory).
        victim: a victim spec string (or, for ``workers = 1``, a factory).
        noise: what the adversary injects on the frames it strikes.
        budget: H, at most this many attacked frames per episode.
        population: symmetric pairs per generation.
        reward: ``"neg-abs"`` (the paper) or ``"neg"``.
        seed: seeds PEPG and the episodes.
        episodes_per_eval: episodes per parameter vector per generation.
        workers: processes playing a generation's episodes.
        hidden: the adversary network's hidden units (0: linear).
        pepg: PEPG's other knobs (its ``population`` is replaced by ``population``).
        noise_params: the noise's parameters (``eps``, ``sigma``).
        horizon: the episode length T, if the env's spec has no step limit.

    Example:
        >>> with AdversaryTrainer("CartPole-v1", victim_spec, "zero") as t:  # doctest: +SKIP
        ...     point = t.step()
        ...     adversary = t.policy
    """

    def __init__(
        self,
        env: EnvSource,
        victim: VictimSource,
        noise: str,
        budget: int = 40,
        population: int = 16,
        reward: str = "neg-abs",
        seed: int = 0,
        episodes_per_eval: int = 2,
        workers: int = 1,
        hidden: int = 8,
        pepg: PEPGConfig | None = None,
        noise_params: dict[str, Any] | None = None,
        horizon: int | None = None,
    ) -> None:
        check_settings(budget, 1, population, reward, episodes_per_eval, workers)
        if workers > 1 and not (isinstance(env, str) and isinstance(victim, str)):
            raise ValueError("workers > 1 rebuild env and victim from spec strings; pass strings")
        probe = _env_maker(env)()
        try:
            self.arch = AdversaryArch.from_spaces(
                probe.observation_space, probe.action_space, budget, hidden
            )
        finally:
            probe.close()
        self.reward, self.episodes_per_eval = reward, episodes_per_eval
        config = replace(pepg if pepg is not None else PEPGConfig(), population=population)
        pepg_seq, episode_seq = np.random.SeedSequence(seed).spawn(2)
        self.optimizer = PEPG(self.arch.n_params, config, int(pepg_seq.generate_state(1)[0]))
        self._episode_rng = np.random.default_rng(episode_seq)
        args = (env, victim, noise, self.arch, budget, noise_params, horizon)
        self._runner: EpisodeRunner | None = EpisodeRunner(*args)  # also checks the fit
        self._pool: ProcessPoolExecutor | None = None
        self.workers = workers
        if workers > 1:
            self._runner.close()
            self._runner = None
            self._pool = ProcessPoolExecutor(
                workers, mp_context=mp.get_context("spawn"), initializer=_init_worker,
                initargs=args,
            )  # fmt: skip
        self._start = time.perf_counter()

    @property
    def policy(self) -> AdversaryPolicy:
        """The deterministic adversary at PEPG's current mean."""
        return AdversaryPolicy(self.arch, self.optimizer.mu.copy())

    def _play(self, thetas: np.ndarray, seeds: np.ndarray) -> Episodes:
        parts = [np.arange(i, min(i + CHUNK, len(thetas))) for i in range(0, len(thetas), CHUNK)]
        if self._pool is None:
            runner = self._runner
            assert runner is not None
            with _torch_threads(1):
                done = [runner.run(thetas[p], seeds[p]) for p in parts]
        else:
            done = list(
                self._pool.map(_run_chunk, [thetas[p] for p in parts], [seeds[p] for p in parts])
            )
        return Episodes(
            np.concatenate([d.returns for d in done]),
            np.concatenate([d.attacks for d in done]),
            np.concatenate([d.lengths for d in done]),
        )

    def step(self) -> CurvePoint:
        """Play one generation and update PEPG; returns the generation's figures."""
        e = self.episodes_per_eval
        thetas = self.optimizer.ask()
        seeds = self._episode_rng.integers(0, 2**31 - 1, e)
        episodes = self._play(np.repeat(thetas, e, axis=0), np.tile(seeds, len(thetas)))
        fitness = adversarial_reward(episodes.returns, self.reward).reshape(len(thetas), e)
        fitness = fitness.mean(axis=1)
        self.optimizer.tell(fitness)
        return CurvePoint(
            generation=self.optimizer.generation,
            adv_reward=float(fitness.mean()),
            env_return=float(episodes.returns.mean()),
            attack_rate=float(episodes.attacks.sum() / max(episodes.lengths.sum(), 1)),
            best_adv_reward=float(fitness.max()),
            sigma=float(self.optimizer.sigma.mean()),
            episodes=len(episodes.returns),
            seconds=time.perf_counter() - self._start,
        )

    def close(self) -> None:
        if self._pool is not None:
            self._pool.shutdown()
            self._pool = None
        if self._runner is not None:
            self._runner.close()
            self._runner = None

    def __enter__(self) -> AdversaryTrainer:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def train_adversary(
    env_id: EnvSource,
    victim_spec: VictimSource,
    noise: str,
    budget: int = 40,
    generations: int = 30,
    population: int = 16,
    reward: str = "neg-abs",
    seed: int = 0,
    episodes_per_eval: int = 2,
    workers: int = 1,
    progress: Callable[[CurvePoint], None] | None = None,
    hidden: int = 8,
    pepg: PEPGConfig | None = None,
    noise_params: dict[str, Any] | None = None,
    horizon: int | None = None,
) -> tuple[AdversaryPolicy, list[CurvePoint]]:
    """Train a PEPG-ASA adversary against ``victim_spec`` on ``env_id``.

    See ``AdversaryTrainer`` for the arguments; ``progress`` is called with
    each generation's ``CurvePoint``.

    Returns:
        the adversary at PEPG's final mean, and the learning curve.
    """
    check_settings(budget, generations, population, reward, episodes_per_eval, workers)
    curve: list[CurvePoint] = []
    with AdversaryTrainer(
        env_id, victim_spec, noise, budget, population, reward, seed, episodes_per_eval,
        workers, hidden, pepg, noise_params, horizon,
    ) as trainer:  # fmt: skip
        for _ in range(generations):
            curve.append(trainer.step())
            if progress is not None:
                progress(curve[-1])
        return trainer.policy, curve


CURVE_FIELDS = tuple(CurvePoint.__dataclass_fields__)


def write_curve(curve: list[CurvePoint], prefix: Path, title: str) -> tuple[Path, Path]:
    """The learning curve as ``PREFIX.curve.csv`` and ``PREFIX.curve.png``."""
    csv_path = prefix.parent / f"{prefix.name}.curve.csv"
    png_path = prefix.parent / f"{prefix.name}.curve.png"
    with csv_path.open("w", newline="") as f:
        writer = csv.DictWriter(f, CURVE_FIELDS)
        writer.writeheader()
        writer.writerows(asdict(p) for p in curve)
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    g = [p.generation for p in curve]
    fig, (top, bottom) = plt.subplots(2, 1, figsize=(6, 5), sharex=True)
    top.plot(g, [p.env_return for p in curve], label="victim return (mean)")
    top.plot(g, [p.adv_reward for p in curve], label="adversarial reward (mean)")
    top.plot(g, [p.best_adv_reward for p in curve], ":", label="best adversarial reward")
    top.set_ylabel("per episode")
    top.legend(fontsize="small")
    top.set_title(textwrap.fill(title, 60), fontsize=10)
    bottom.plot(g, [100 * p.attack_rate for p in curve], color="C3")
    bottom.set_ylabel("attack rate (%)")
    bottom.set_xlabel("generation")
    fig.tight_layout()
    fig.savefig(png_path, dpi=100)
    plt.close(fig)
    return csv_path, png_path
