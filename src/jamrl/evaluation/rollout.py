"""Rollouts of a victim under an attack: returns, attack rates and their spread.

Episode ``i`` of a run is seeded with ``seed + i`` (environment and attack
alike), so a run's numbers do not depend on how many environments step in
parallel: ``n_envs > 1`` runs a Gymnasium vector env and batches the victim's
inference, and gives the same episodes as ``n_envs = 1`` -- up to the victim's
floating point: a batched forward can round differently in the last bits, which
changes the greedy action where two preferences tie to that precision
(docs: Getting started).

Every observation, reward and continuous action is checked for NaN and
infinity as it enters (one cheap check per batch, not per row; a victim's
preferences are checked by the victim); a non-finite value, or an exception
inside the env or the victim, stops the run with a ``RolloutError`` naming the
env, the episode's seed and the step. An env with no step limit needs
``horizon``: every episode stops there.

A victim with its own processing (``jamrl.victims.processing``: frame stack, frozen
normalisation, transpose) gets the env's sensor readings, processed per row; an
env factory whose outermost wrappers are ``FrameStackObservation`` /
``NormalizeObservation`` is split there (``jamrl.victims.sensor.split_env``): those
wrappers become the victim's processing and the env below is the sensor. A
Dict observation space is flattened to one Box per row (``jamrl.victims.dict_obs``).

The env may be an id, a factory, an env, a Gymnasium ``SyncVectorEnv`` or an SB3
``DummyVecEnv`` (``jamrl.envs.source``): an env plays one episode at a time, a vector
env's envs are the rows (its ``VecEnv`` wrappers join the victim's processing), and the
episodes are those of the env id. Envs passed are left open.
"""

from __future__ import annotations

import math
import time
import warnings
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any, Literal, NoReturn

import gymnasium as gym
import numpy as np

from jamrl.attack import AttackAt, Attacker, AttackSpec, check_attack_at
from jamrl.envs.horizon import episode_horizon, warn_step_units
from jamrl.envs.source import EnvSource, resolve
from jamrl.errors import JamrlError, NonFiniteError, RolloutError
from jamrl.evaluation.batch import Batch, _SingleEnv, batch_of, env_name, make_batch
from jamrl.evaluation.result import CLEAN, EvalResult, check_run
from jamrl.noise import noise_units
from jamrl.spaces import check_jammable
from jamrl.victims.base import Victim, check_compatible, processing_of
from jamrl.victims.prepare import prepare, sensor_factory
from jamrl.victims.processing import Processing

__all__ = ["EnvSource", "evaluate", "run_episodes"]

# The finite checks compute x . 0, NaN for an infinite x: the NonFiniteError that
# follows says so, numpy's "invalid value" warning would only repeat it.
warnings.filterwarnings("ignore", "invalid value encountered in dot", RuntimeWarning, __name__)


def evaluate(
    victim: Any,
    env: EnvSource,
    attack: AttackSpec | None = None,
    episodes: int = 10,
    seed: int = 0,
    n_envs: int | None = None,
    vector_mode: Literal["sync", "async"] = "sync",
    horizon: int | None = None,
    env_kwargs: dict[str, Any] | None = None,
    progress: Callable[[int, int], None] | None = None,
    attack_at: AttackAt = "sensor",
    obs_key: str | None = None,
) -> EvalResult:
    """Run ``episodes`` episodes of ``victim`` on ``env`` under ``attack``.

    Args:
        victim: the agent: a ``Victim``, a Stable-Baselines3 model, or a
            ``torch.nn.Module`` that ``jamrl.as_victim`` adapts without a ``kind``
            (an actor on Box actions, a CleanRL-style agent); wrap a Q-value or
            logits module with ``as_victim(module, kind=...)`` first.
        env: a Gymnasium id, a zero-argument factory, an env (``gym.make(...)``, wrapped
            or not), a Gymnasium ``SyncVectorEnv`` or an SB3 ``DummyVecEnv`` (under its
            ``VecEnv`` wrappers or not; ``jamrl.envs.source``).
        attack: the attack, or None for a clean run.
        episodes: number of episodes; episode i is seeded with ``seed + i``.
        seed: the base seed.
        n_envs: environments stepped together (a vector env when > 1); default 1, or a
            vector env's ``num_envs`` (no other); 1 with an env.
        vector_mode: ``sync`` steps them in this process, ``async`` in subprocesses (an
            id or a factory only).
        horizon: the episode length T in agent steps: the timings plan over it and
            every episode stops there. Needed when the env's spec has no
            ``max_episode_steps``; given with one, it wins (the spec's limit still
            ends an episode that reaches it first). A spec limit that counts frames
            under frame skip is warned about (``jamrl.envs.horizon``).
        env_kwargs: keyword arguments for ``gym.make`` (an env id only).
        progress: called with (episodes done, episodes) after each episode.
        attack_at: for a victim with its own processing, where the noise lands:
            ``"sensor"`` (the reading, kept by the victim's frame stack) or
            ``"observation"`` (the processed observation; see ``jamrl.attack``).
        obs_key: on a Dict observation space, the one key to jam (default: every
            Box key; ``jamrl.victims.dict_obs``); refused on other spaces.

    Examples:
        >>> import gymnasium as gym, torch
        >>> from jamrl import AttackSpec, as_victim
        >>> env = gym.make("CartPole-v1")
        >>> q = torch.nn.Linear(4, 2)  # Q-values of CartPole's 2 actions
        >>> net = as_victim(q, kind="q", observation_space=env.observation_space,
        ...                 action_space=env.action_space)
        >>> r = evaluate(net, "CartPole-v1", AttackSpec("random", "zero", budget=5), episodes=2)
        >>> r.episodes, bool(r.attacks.max() <= 5)
        (2, True)
    """
    source = resolve(env, env_kwargs)
    if vector_mode not in ("sync", "async"):
        raise JamrlError(f"vector_mode must be 'sync' or 'async', got {vector_mode!r}")
    n_envs = source.n_envs(n_envs, vector_mode)
    check_run(episodes, seed, n_envs)
    check_attack_at(attack_at)
    if horizon is not None and (isinstance(horizon, bool) or not isinstance(horizon, int)):
        raise JamrlError(f"horizon must be a whole number of steps, got {horizon!r}")
    if horizon is not None and horizon < 1:
        raise JamrlError(f"horizon must be >= 1 step, got {horizon}")
    n = min(n_envs, episodes)
    probe = source.first()
    name = source.env_id or env_name(probe)
    try:
        limit = probe.spec.max_episode_steps if probe.spec is not None else None
        warn_step_units(probe, horizon)
        if limit is None and horizon is None:
            raise JamrlError(
                f"{name} has no step limit (max_episode_steps): pass horizon=N "
                "(--horizon N), the most steps an episode may last"
            )
        # the one preparation path (victims.prepare)
        victim, probe = prepare(victim, probe, source.wrappers)
        if obs_key is not None and attack is None:
            raise JamrlError("obs_key names the Dict key to attack; a clean run takes none")
        check_compatible(victim, probe.observation_space, probe.action_space)
        if attack is not None:
            check_jammable(probe.observation_space)
        attacker = (
            attack.build(victim, probe, n, horizon, attack_at, obs_key)
            if attack is not None
            else None
        )
    except BaseException:
        if source.owned:
            probe.close()
        raise
    horizon_used = (
        episode_horizon(probe, horizon) if attacker is not None or limit is None else None
    )
    if n == 1:
        batch: Batch = _SingleEnv(probe)
    elif source.make is not None:
        probe.close()
        batch = make_batch(sensor_factory(source.make), n, vector_mode, name)
    else:  # the rows of a vector env passed, each prepared as the probe was
        batch = batch_of([probe, *(_sensor(e) for e in source.envs[1:n])], name)
    batch.name = name
    try:
        run = run_episodes(victim, batch, attacker, range(seed, seed + episodes), progress, horizon)
    finally:
        if source.owned:  # envs passed stay open: they are the caller's
            batch.close()
    return EvalResult(
        run.returns,
        run.attacks,
        run.lengths,
        run.seconds,
        timing=attack.timing_name if attack else CLEAN,
        noise=attack.noise_name if attack else "none",
        budget=attack.budget if attack else None,
        seed=seed,
        params=attacker.params() if attacker is not None else {},
        label=attack.label if attack else CLEAN,
        extra={"n_envs": n, "horizon": horizon_used}
        | ({"attack_at": attack_at} if processing_of(victim) is not None else {})
        | ({"obs_key": obs_key} if obs_key is not None else {})
        | _units(attacker),
    )


def _units(attacker: Attacker | None) -> dict[str, Any]:
    """``{"eps_units": ...}`` for a noise with sizes (eps, alpha), else nothing.

    ``jamrl.noise.noise_units`` of the space the noise lands in: ``"pixel"`` (the
    [0, 1]-scaled pixel of a uint8 image) or ``"observation"`` (its own units); key by key
    (``{key: units}``) on a Dict whose jammed keys differ.
    """
    if attacker is None or not attacker.noise.sizes:
        return {}
    if attacker.keys is None:
        return {"eps_units": noise_units(attacker.space)}
    units = {k.name: noise_units(k.space) for k in attacker.keys}
    one = set(units.values())
    return {"eps_units": one.pop() if len(one) == 1 else units}


def _sensor(env: gym.Env[Any, Any]) -> gym.Env[Any, Any]:
    """An env passed, as ``prepare`` leaves the probe: victim-side wrappers off, Dicts flat."""
    return sensor_factory(lambda: env)()


def run_episodes(
    victim: Victim,
    batch: Batch,
    attacker: Attacker | None,
    seeds: Sequence[int],
    progress: Callable[[int, int], None] | None = None,
    max_steps: int | None = None,
) -> EvalResult:
    """Play one episode per seed on ``batch``, under ``attacker`` (None: clean).

    The rollout engine behind ``evaluate`` and the adversary's training. Episode
    ``i`` resets its env and the attacker's row with ``seeds[i]``; the first
    ``batch.n`` episodes start on rows ``0..n-1`` and each row takes the next
    episode when its own ends, so the episodes do not depend on ``batch.n``.
    ``max_steps`` ends every episode there (for an env with no step limit).
    Memory grows with the episodes played, not with ``len(seeds)``.

    An episode is a whole game: on an env with an ``EpisodicLifeEnv`` (CleanRL's and
    SB3's Atari wrappers), a life lost resets the row unseeded, which plays on in the
    same game (the victim's frame stack refilled, as in training), and the episode ends
    when the game is over (``jamrl.evaluation.batch``), as ``evaluate_policy`` counts it.

    Raises:
        NonFiniteError: an observation, reward or continuous action is NaN or
            infinite (the message names the env, the episode's seed and step).
        RolloutError: the env, the victim or the attack raised (its type named).
    """
    start = time.perf_counter()
    episodes = len(seeds)
    n = batch.n
    returns: list[float] = []
    attacks: list[int] = []
    lengths: list[int] = []
    episode_of = np.arange(n)  # the episode each row plays; >= episodes when idle
    step_of = np.zeros(n, int)
    ret_of = np.zeros(n)
    rows = np.arange(n)
    acting = "the victim" if attacker is None else "the victim or the attack"
    where = _Where(batch.name, seeds, episode_of, step_of)

    def seed_of(ep: int) -> int | None:
        return seeds[ep] if ep < episodes else None

    def grow(ep: int) -> None:  # make room for episode ep's outcome
        while len(returns) <= min(ep, episodes - 1):
            returns.append(0.0)
            attacks.append(0)
            lengths.append(0)

    grow(n - 1)
    try:
        obs = batch.reset_rows(np.ones(n, bool), [seed_of(i) for i in range(n)])
    except Exception as exc:
        where.fail(exc, "the environment", at_reset=True)
    check_obs = obs.dtype.kind == "f"  # integer images are finite by construction
    check_actions = victim.kind == "continuous"
    # x . 0 is 0 for finite x and NaN when x holds a NaN or an infinity: an exact
    # check at a third of the cost of np.isfinite(x).all() on small batches
    obs_zeros = np.zeros(obs.size, obs.dtype)
    reward_zeros = np.zeros(n)
    if check_obs and not np.isfinite(obs).all():
        where.not_finite("observation", obs, at_reset=True)
    proc: Processing | None = None  # the victim's own processing, when clean
    if attacker is not None:
        attacker.bind_envs(batch.envs)  # for a timing that simulates (oracle)
        for row in range(n):
            attacker.reset(row, _row_seed(seeds, row))
    elif processing_of(victim) is not None:
        proc = processing_of(victim).start(n)  # type: ignore[union-attr]
    next_episode, done_count = n, 0
    while done_count < episodes:
        try:
            if proc is not None:
                actions = victim.act(proc.push(obs, rows))
            elif attacker is None:
                actions = victim.act(obs)
            else:
                actions, _ = attacker.act(obs, rows, step_of)
        except Exception as exc:
            where.fail(exc, acting, ahead=1)
        if check_actions and not np.isfinite(np.asarray(actions, float)).all():
            where.not_finite("action of the victim", actions, ahead=1)
        try:
            obs, reward, done = batch.step(actions)
        except Exception as exc:
            where.fail(exc, "the environment", ahead=1)
        ret_of += reward
        step_of += 1
        if not math.isfinite(reward.dot(reward_zeros)):
            where.not_finite("reward", reward)
        if check_obs and not math.isfinite(obs.ravel().dot(obs_zeros)):
            where.not_finite("observation", obs)
        cut = None if max_steps is None else step_of >= max_steps
        if cut is not None:
            done = done | cut
        if not done.any():
            continue
        fresh_seeds: list[int | None] = [None] * n
        if batch.episodic_life:  # a life lost: the game goes on, unseeded, in the same row
            try:
                lives = done & ~batch.games_over()
            except Exception as exc:
                where.fail(exc, "the environment")
            if cut is not None:
                lives &= ~cut  # the horizon ends the game
            for row in (int(r) for r in np.flatnonzero(lives)):
                _new_life(row, attacker, proc)
            ended = done & ~lives
        else:
            ended = done
        for row in (int(r) for r in np.flatnonzero(ended)):
            ep = int(episode_of[row])
            if ep < episodes:
                returns[ep], lengths[ep] = float(ret_of[row]), int(step_of[row])
                attacks[ep] = int(attacker.counts[row]) if attacker is not None else 0
                done_count += 1
                if progress is not None:
                    progress(done_count, episodes)
            episode_of[row] = next_episode
            grow(next_episode)
            next_episode += 1
            fresh_seeds[row] = seed_of(int(episode_of[row]))
            if attacker is not None:
                attacker.reset(row, _row_seed(seeds, int(episode_of[row])))
            elif proc is not None:
                proc.reset(np.array([row]))
            ret_of[row], step_of[row] = 0.0, 0
        if done_count < episodes:
            try:
                fresh = batch.reset_rows(done, fresh_seeds)
            except Exception as exc:
                where.fail(exc, "the environment", at_reset=True)
            if check_obs and not np.isfinite(fresh[done]).all():
                where.not_finite("observation", np.where(_expand(done, obs.ndim), fresh, 0), True)
            obs = np.where(_expand(done, obs.ndim), fresh, obs)
    return EvalResult(
        np.array(returns, float),
        np.array(attacks, int),
        np.array(lengths, int),
        time.perf_counter() - start,
    )


@dataclass
class _Where:
    """Where a rollout stands, for the message of an error (built only when one happens)."""

    env: str
    seeds: Sequence[int]
    episode_of: np.ndarray
    step_of: np.ndarray

    def rows(self, rows: Sequence[int], ahead: int = 0, at_reset: bool = False) -> str:
        """``env X, episode seed S, step T`` for the rows (of the run, idle rows left out)."""
        playing = [r for r in rows if self.episode_of[r] < len(self.seeds)] or list(rows)
        parts = []
        for r in playing[:4]:
            ep = int(self.episode_of[r])
            seed = self.seeds[ep] if ep < len(self.seeds) else "none (a filler episode)"
            step = "at reset" if at_reset else f"step {int(self.step_of[r]) + ahead}"
            parts.append(f"episode seed {seed}, {step}")
        more = f" (and {len(playing) - 4} more rows)" if len(playing) > 4 else ""
        return f"{self.env}, " + "; ".join(parts) + more

    def fail(self, exc: Exception, who: str, ahead: int = 0, at_reset: bool = False) -> NoReturn:
        """Raise for ``exc``, raised by ``who`` here: a ``RolloutError`` that says where.

        A ``JamrlError`` (bad input, already said in full) goes on as it is.
        """
        place = self.rows(range(len(self.step_of)), ahead, at_reset)
        if isinstance(exc, NonFiniteError):
            raise NonFiniteError(f"{exc.args[0] if exc.args else exc} ({place})") from exc
        if isinstance(exc, JamrlError):
            raise exc
        text = str(exc).strip().splitlines()[0] if str(exc).strip() else "(no message)"
        raise RolloutError(f"{who} raised {type(exc).__name__}: {text} ({place})") from exc

    def not_finite(
        self, what: str, values: np.ndarray, at_reset: bool = False, ahead: int = 0
    ) -> None:
        """Raise ``NonFiniteError`` for the rows of ``values`` that hold NaN or infinity."""
        flat = np.asarray(values, float).reshape(len(values), -1)
        bad = [int(r) for r in np.flatnonzero(~np.isfinite(flat).all(axis=1))]
        playing = [r for r in bad if self.episode_of[r] < len(self.seeds)]
        if not playing and len(bad) < len(values):
            return  # only an idle filler row past the run's last episode
        kinds = sorted({_kind(float(v)) for v in flat[bad].ravel() if not np.isfinite(v)})
        place = self.rows(playing or bad, ahead, at_reset)
        raise NonFiniteError(f"non-finite {what}: {', '.join(kinds)} ({place})")


def _kind(v: float) -> str:
    return "nan" if np.isnan(v) else ("inf" if v > 0 else "-inf")


def _new_life(row: int, attacker: Attacker | None, proc: Processing | None) -> None:
    """A life lost on ``row``, its game going on: the victim's processing (its frame
    stack) starts afresh, as at the reset that follows in training; the attack's budget,
    timing and noise stream go on with the game."""
    if attacker is not None and attacker.processing is not None:
        attacker.processing.reset(np.array([row]))
    elif proc is not None:
        proc.reset(np.array([row]))


def _row_seed(seeds: Sequence[int], ep: int) -> int:
    """The attacker's seed for episode ``ep``; an idle row past the last one continues the run."""
    return seeds[ep] if ep < len(seeds) else seeds[-1] + 1 + ep - len(seeds)


def _expand(mask: np.ndarray, ndim: int) -> np.ndarray:
    return mask.reshape((-1,) + (1,) * (ndim - 1))
