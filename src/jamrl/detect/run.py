"""Attack episodes with detectors watching: per frame, each detector's score and whether
the frame was jammed.

Episode ``i`` is seeded with ``seed + i``, environment and attack alike, as in
``jamrl.evaluate`` (one env, ``n_envs = 1``): the same seeds give the same episodes,
so an attacked run and its clean twin pair up by seed. The episodes play through
``TimedAttack`` in a plain loop: at each frame the victim acts on the reading it was
delivered (``info["victim_action"]``), and every detector scores that reading with the
victim's action and preferences on it, in order; detectors only watch (the victim's
play does not depend on them). An episode's last observation is nobody's to act on
and is not scored. Detectors that score a frame from the readings alone (``batchable``:
``score_episode``) score each episode after it ends, in batches, with the same scores.

With ``mitigate`` (a ``jamrl.detect.mitigate.Mitigator``) the victim is defended, as Lin
et al. (2017b) use their foresight model: where the mitigator's detector alarms, the
victim acts on the frame the model predicted instead of the reading
(``Watched.mitigated`` marks those frames), and the action it took is the one the
other detectors and the attacker's record see.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import gymnasium as gym
import numpy as np

from jamrl.attack import AttackSpec, TimedAttack
from jamrl.detect.base import Detector, score_episode
from jamrl.envs.horizon import episode_horizon
from jamrl.errors import JamrlError
from jamrl.evaluation import CLEAN, check_run
from jamrl.victims.base import Victim

if TYPE_CHECKING:
    from jamrl.detect.mitigate import Mitigator

__all__ = ["EnvSource", "Frame", "Watched", "attacked_env", "play", "watch"]

EnvSource = str | Callable[[], gym.Env[Any, Any]]


@dataclass(frozen=True)
class Frame:
    """One frame the victim acted on: what it saw, did and preferred, and whether it was jammed."""

    step: int
    reading: np.ndarray
    action: Any
    preferences: np.ndarray
    attacked: bool


@dataclass(frozen=True)
class Watched:
    """A run of episodes watched by detectors.

    Attributes:
        label: the attack's label (``never``, ``jamrl.evaluation.CLEAN``, for none).
        seeds: each episode's seed.
        returns: each episode's return.
        attacked: per episode, a boolean per acted frame: was it jammed.
        scores: per detector name, per episode, a float per acted frame (NaN: no score).
        mitigated: per episode, a boolean per acted frame: did the victim act on the
            prediction there (empty without mitigation).
    """

    label: str
    seeds: np.ndarray
    returns: np.ndarray
    attacked: list[np.ndarray]
    scores: dict[str, list[np.ndarray]]
    mitigated: list[np.ndarray] = field(default_factory=list)

    @property
    def episodes(self) -> int:
        return len(self.seeds)

    @property
    def lengths(self) -> np.ndarray:
        return np.array([len(a) for a in self.attacked], int)

    @property
    def attack_rate(self) -> float:
        """Jammed frames / acted frames over the run."""
        return float(sum(int(a.sum()) for a in self.attacked) / max(self.lengths.sum(), 1))

    @property
    def mitigation_rate(self) -> float:
        """Frames the victim acted on the prediction / acted frames (0 without mitigation)."""
        return float(sum(int(m.sum()) for m in self.mitigated) / max(self.lengths.sum(), 1))


def attacked_env(
    victim: Victim | str,
    env: EnvSource,
    attack: AttackSpec | None = None,
    horizon: int | None = None,
    env_kwargs: dict[str, Any] | None = None,
) -> tuple[TimedAttack, Victim]:
    """``env`` behind a ``TimedAttack`` (timing ``never`` when ``attack`` is None), and the
    victim as it plays there (adapted, with its processing)."""
    if isinstance(env, str):
        from jamrl.envs.make import make_env

        base = make_env(env, **(env_kwargs or {}))
    else:
        base = env()
    try:
        if isinstance(victim, str):
            from jamrl.victims.load import load_victim

            victim = load_victim(victim, base.observation_space)
        spec = attack if attack is not None else AttackSpec()
        wrapped = TimedAttack(
            base, victim, spec.timing, spec.noise, spec.budget, horizon, **dict(spec.params)
        )
    except BaseException:
        base.close()
        raise
    return wrapped, wrapped.attacker.victim


def play(
    env: TimedAttack,
    victim: Victim,
    seed: int,
    on_frame: Callable[[Frame], Any],
    horizon: int | None = None,
) -> float:
    """One episode on ``env`` seeded ``seed``, calling ``on_frame`` at each frame the victim
    acts on; ``horizon`` ends it there. Returns the episode's return.

    ``on_frame`` may return an action: the victim takes it instead of its own on the
    reading (a mitigation); None keeps the victim's."""
    obs, info = env.reset(seed=seed)
    total, step = 0.0, 0
    while True:
        action = info["victim_action"]
        reading = np.array(obs)  # a copy: the wrapper may reuse its buffer
        prefs = np.asarray(victim.preferences(reading[None]))[0]
        instead = on_frame(Frame(step, reading, action, prefs, bool(info["attacked"])))
        if instead is not None:
            action = instead
        obs, reward, terminated, truncated, info = env.step(action)
        total += float(reward)
        step += 1
        if terminated or truncated or (horizon is not None and step >= horizon):
            return total


def watch(
    victim: Victim | str,
    env: EnvSource,
    detectors: Sequence[Detector],
    attack: AttackSpec | None = None,
    episodes: int = 10,
    seed: int = 0,
    horizon: int | None = None,
    env_kwargs: dict[str, Any] | None = None,
    mitigate: Mitigator | None = None,
) -> Watched:
    """Play ``episodes`` episodes under ``attack`` (None: clean) with ``detectors`` watching.

    Args:
        victim: a ``Victim`` or a victim spec (``zoo:banana-dqn``).
        env: a Gymnasium id or a zero-argument factory.
        detectors: each scores every acted frame (names must differ); each is reset on
            row 0 at every episode's start.
        attack: the attack, or None for a clean run. An ``EvasiveTiming``
            (``jamrl.detect.adaptive``) as its timing is handed the attack's noise.
        episodes: episode i is seeded ``seed + i`` (as ``jamrl.evaluate``).
        horizon: T, the episode length the timing plans over and where episodes stop.
        env_kwargs: keyword arguments for ``gym.make``.
        mitigate: where its detector alarms, the victim acts on the predicted frame
            (``jamrl.detect.mitigate``); None: the victim acts on its readings.
    """
    check_run(episodes, seed, 1)
    names = [d.name for d in detectors]
    if len(set(names)) != len(names):
        raise JamrlError(f"two detectors share a name: {names}")
    wrapped, agent = attacked_env(victim, env, attack, horizon, env_kwargs)
    try:
        bind_timing(wrapped)
        limit = episode_horizon(wrapped, horizon)
        seeds = np.arange(seed, seed + episodes, dtype=np.int64)
        returns = np.zeros(episodes)
        attacked: list[np.ndarray] = []
        mitigated: list[np.ndarray] = []
        scores: dict[str, list[np.ndarray]] = {n: [] for n in names}
        online = [d for d in detectors if not getattr(d, "batchable", False)]
        for i, s in enumerate(seeds):
            frames: list[Frame] = []
            swapped: list[bool] = []
            rows: dict[str, list[float]] = {d.name: [] for d in online}
            for d in detectors:
                d.reset(0)
            if mitigate is not None:
                mitigate.reset(0)

            def on_frame(
                f: Frame,
                frames: list[Frame] = frames,
                swapped: list[bool] = swapped,
                rows: Any = rows,
            ) -> Any:
                instead = None
                if mitigate is not None:
                    instead = mitigate.act(0, f.reading, f.action, f.preferences)
                    swapped.append(instead is not None)
                    if instead is not None:
                        f = Frame(f.step, f.reading, instead, f.preferences, f.attacked)
                frames.append(f)
                for d in online:
                    rows[d.name].append(d.score(0, f.reading, f.action, f.preferences))
                return instead

            returns[i] = play(wrapped, agent, int(s), on_frame, limit)
            attacked.append(np.array([f.attacked for f in frames], bool))
            mitigated += [np.array(swapped, bool)] if mitigate is not None else []
            if len(online) < len(detectors):
                readings = np.stack([f.reading for f in frames])
                acts = np.stack([np.asarray(f.action) for f in frames])
                prefs = np.stack([f.preferences for f in frames])
            for d in detectors:
                if d in online:
                    scores[d.name].append(np.array(rows[d.name], np.float64))
                else:
                    scores[d.name].append(score_episode(d, readings, acts, prefs))
    finally:
        wrapped.close()
    label = attack.label if attack is not None else CLEAN
    return Watched(label, seeds, returns, attacked, scores, mitigated)


def bind_timing(wrapped: TimedAttack) -> None:
    """Hand an ``EvasiveTiming`` (``jamrl.detect.adaptive``) the attack's noise and victim."""
    from jamrl.detect.adaptive import EvasiveTiming

    timing = wrapped.attacker.timing
    if isinstance(timing, EvasiveTiming):
        timing.bind_attacker(wrapped.attacker)
