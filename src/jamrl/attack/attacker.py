"""TimedAttack: a timing x a noise x an optional budget, in front of a victim.

``Attacker`` is the batched core shared by the Gymnasium wrapper and the
vectorised evaluation: per environment row it keeps the timing's state, the
count of attacked frames and a noise RNG seeded per episode, so the same seeds
give the same attack whatever the batch size.

A victim that carries its own processing (``jamrl.victims.processing``: frame stack,
frozen normalisation, transpose) is attacked where ``attack_at`` says:

* ``"sensor"`` (the default): the timing reads the victim's preferences on the
  view of the clean reading; the noise lands on the sensor reading, the victim
  sees the view of the jammed reading, and the jammed reading is what its
  processing keeps, so a frame jammed at t stays in a 4-stack until t + 3;
* ``"observation"``: the noise lands on the processed observation the policy
  reads, and the processing keeps the clean reading (nothing persists).

Without processing both are the same: the reading is the observation. A
recurrent victim's LSTM state (``jamrl.victims.recurrent``) is the last, ``memory``
stage of its processing: it advances once per step on what the policy read, the
jammed observation at either level, so a jam persists in its memory.

On a Dict observation space (flattened, ``jamrl.victims.dict_obs``) the noise is applied
key by key in each key's own space: every Box key, or only ``obs_key``.
"""

from __future__ import annotations

import copy
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, NamedTuple

import gymnasium as gym
import numpy as np

from jamrl.attack.rules import (
    AttackAt,
    check_attack_at,
    check_budget,
    check_name,
    split_params,
)
from jamrl.envs.horizon import episode_horizon
from jamrl.errors import JamrlError, NonFiniteError, VictimError
from jamrl.noise import NOISES, Noise, make_noise
from jamrl.timing import (
    TIMINGS,
    BlackBoxView,
    EnvAccess,
    LookaheadPlayer,
    StatelessPlayer,
    Timing,
    make_timing,
)
from jamrl.victims.base import Victim, check_compatible, processing_of
from jamrl.victims.dict_obs import Key, layout_of
from jamrl.victims.processing import Processing
from jamrl.victims.torch_modules import TorchVictim


class StepDecision(NamedTuple):
    """What the attacker did to a batch of observations (a tuple: cheap to make each step).

    ``obs`` is what the policy reads (processed, for a victim with processing);
    ``reading`` what the victim's processing received (the jammed reading, at
    sensor level; the clean one, at observation level).
    """

    obs: np.ndarray
    attacked: np.ndarray
    potential: np.ndarray
    prefs: np.ndarray | None
    reading: np.ndarray | None = None


class _FGSMView:
    """What FGSM reads of a wrapped ``victim``: its kind and device (and, in subclasses,
    ``torch_preferences`` on the part of the input the noise may move)."""

    victim: Any

    @property
    def kind(self) -> Any:
        return self.victim.kind

    @property
    def device(self) -> Any:
        return getattr(self.victim, "device", None)


@dataclass
class _SensorVictim(_FGSMView):
    """A victim read through its processing on given rows: FGSM's view of a sensor reading.

    ``start``: the stage the input enters at (the memory's, for an observation-level jam).
    """

    victim: Victim
    processing: Processing
    rows: np.ndarray
    start: int = 0

    def torch_preferences(self, x: Any) -> Any:
        return self.victim.torch_preferences(self.processing.torch_view(x, self.rows, self.start))


@dataclass
class _KeyVictim(_FGSMView):
    """FGSM's view of one Dict key: the other keys held at their clean readings."""

    victim: Any
    clean: np.ndarray
    key: Key

    def torch_preferences(self, x: Any) -> Any:
        import torch

        full = torch.as_tensor(self.clean, dtype=x.dtype, device=x.device)
        k = self.key
        parts = [full[:, : k.start], x.reshape(len(x), -1), full[:, k.stop :]]
        return self.victim.torch_preferences(torch.cat(parts, dim=1))


class _ProcessedPlayer:
    """A victim with its own processing in the lookahead (``LookaheadPlayer``).

    Plays on a one-row copy of the attacker's processing, loaded from the real
    row's state at ``begin``; a jammed reading goes through ``attack_at`` as in
    the real attack, with a copy of the row's noise stream (later simulated jams
    reuse the frame's draw).
    """

    _ROW = np.zeros(1, int)

    def __init__(self, attacker: Attacker) -> None:
        assert attacker.processing is not None
        self._attacker, self._real = attacker, attacker.processing
        self.persistence = attacker.processing.persistence
        self.draws = attacker.noise.uses_rng
        self._proc = attacker.processing.start(1)
        self._row = 0

    def begin(self, row: int) -> None:
        self._row = row
        self._proc.load(0, self._real.save(row))

    def act(self, reading: np.ndarray, jam: bool) -> Any:
        a, x = self._attacker, reading[None]
        if jam:
            rng = a._rngs[self._row]
            obs, _ = a._deliver_jammed(
                self._proc, x, self._ROW, self._ROW, copy.deepcopy(rng) if a.noise.uses_rng else rng
            )
        else:
            obs = self._proc.push(x, self._ROW)
        return a.victim.act(obs)[0]

    def act_many(self, readings: Sequence[np.ndarray], jams: Sequence[bool]) -> list[Any]:
        """``act`` on each reading in turn: each goes through the simulated processing."""
        return [self.act(x, j) for x, j in zip(readings, jams, strict=True)]

    def save(self) -> list[Any]:
        return self._proc.save(0)

    def load(self, state: list[Any]) -> None:
        self._proc.load(0, state)


def _any(mask: np.ndarray) -> bool:
    """``mask.any()``, without numpy's call overhead on the one-env batch of every step."""
    return bool(mask[0]) if len(mask) == 1 else bool(mask.any())


class Attacker:
    """Batched attack logic: which rows to strike and their noisy observations.

    Args:
        victim: the agent under attack (its preferences feed the timing).
        timing: when to strike.
        noise: what to inject.
        observation_space: a ``Box``; every noisy observation stays inside it.
        horizon: the episode length T.
        budget: at most this many attacked frames per episode, for any timing.
        n_envs: number of environment rows.
        attack_at: ``"sensor"`` or ``"observation"`` (module docstring); only a
            victim with processing tells them apart.
        keys: on a flattened Dict observation, the keys to jam (``jamrl.victims.dict_obs``);
            None jams the whole observation.

    ``observation_space`` is the environment's: for a victim with processing, its
    sensor readings. Calling the attacker delivers each row's reading to the
    victim's processing (``self.processing``, one state per row), once per step.
    """

    def __init__(
        self,
        victim: Victim,
        timing: Timing,
        noise: Noise,
        observation_space: gym.Space[Any],
        horizon: int,
        budget: int | None = None,
        n_envs: int = 1,
        attack_at: AttackAt = "sensor",
        keys: Sequence[Key] | None = None,
    ) -> None:
        if not isinstance(observation_space, gym.spaces.Box):
            raise VictimError(f"jamrl attacks Box observations, not {observation_space}")
        check_budget(budget)
        check_attack_at(attack_at)
        template = processing_of(victim)
        if timing.needs_preferences and victim.kind == "continuous":
            raise VictimError(
                f"timing {timing.name!r} reads per-action preferences, but this victim has "
                "continuous actions; use random, always or pepg"
            )
        if noise.needs_gradient and victim.kind == "continuous":
            raise VictimError(
                f"{noise.name} needs a victim with discrete actions; try zero or gaussian"
            )
        space = victim.action_space
        d = int(space.n) if isinstance(space, gym.spaces.Discrete) else None
        timing.start(n_envs, d, victim.kind, horizon)
        self.victim, self.timing, self.noise = victim, timing, noise
        self.attack_at: AttackAt = attack_at
        self.processing = template.start(n_envs) if template is not None else None
        self.space: gym.spaces.Box = observation_space
        self.axes: tuple[int, ...] | None = None
        if self.processing is not None:
            self.space = (
                self.processing.sensor_space
                if attack_at == "sensor"
                else self.processing.policy_space
            )
            self.axes = self.processing.spatial_axes(attack_at)
        if isinstance(self.space, gym.spaces.Box):
            noise.check_space(self.space)  # an eps past the readings' range is a typo
        if keys is not None and self.processing is not None and self.processing.n_front:
            raise VictimError(
                "a victim on a Dict observation with its own frame stack or normalisation "
                "cannot be attacked key by key; jamrl jams Dict keys of victims without one"
            )
        self.keys = list(keys) if keys is not None else None
        self._noise_kw: dict[str, Any] = (
            {"axes": self.axes} if self.noise.spatial and self.axes is not None else {}
        )
        self.budget = budget
        self.counts = np.zeros(n_envs, int)
        self.horizon = horizon
        act_shape = () if d is not None else tuple(space.shape or ())
        self.last_actions = np.full((n_envs, *act_shape), -1 if d is not None else 0.0)
        self._rngs = [np.random.default_rng(0) for _ in range(n_envs)]
        self._seen_key, self._seen_actions = b"", np.zeros(0, int)
        self._obs = np.zeros((0, *observation_space.shape))
        self._rows_cache: dict[int, np.ndarray] = {}
        self._check_prefs = not isinstance(victim, TorchVictim)  # a TorchVictim checks its own

    def params(self) -> dict[str, Any]:
        """Every attack parameter in force: the timing's, the noise's and the budget."""
        return {**self.timing.params(), **self.noise.params(), "budget": self.budget}

    def reset(self, row: int, seed: int) -> None:
        """Start a new episode on ``row``: counts to 0, timing, noise and processing reset."""
        self.counts[row] = 0
        if self.processing is not None:
            self.processing.reset(np.array([row]))
        self.last_actions[row] = -1 if self.last_actions.ndim == 1 else 0.0
        ss = np.random.SeedSequence(seed).spawn(2)
        self.timing.reset(row, int(ss[0].generate_state(1)[0]))
        self._rngs[row] = np.random.default_rng(ss[1])

    def bind_envs(self, envs: Sequence[gym.Env[Any, Any]] | None) -> None:
        """Hand a timing that simulates (``needs_envs``, e.g. ``oracle``) the rows' envs.

        ``envs[i]`` is row ``i``'s environment, the chain the victim steps on;
        None means they live in other processes. A no-op for other timings.
        """
        if not self.timing.needs_envs:
            return
        name = self.timing.name
        if envs is None:
            raise JamrlError(
                f"timing {name!r} simulates on the environments, so they must live in this "
                "process: use n_envs=1 or vector_mode='sync'"
            )
        if len(envs) != len(self.counts):
            raise JamrlError(f"{len(envs)} environments for {len(self.counts)} attacker rows")
        player: LookaheadPlayer = (
            StatelessPlayer(self.victim, self.preview, draws=self.noise.uses_rng)
            if self.processing is None
            else _ProcessedPlayer(self)
        )
        self.timing.bind_envs(EnvAccess(tuple(envs), player))

    def preview(self, obs: np.ndarray, row: int) -> np.ndarray:
        """The noisy observation an attack on ``row`` would deliver for ``obs`` (one row).

        Draws from a copy of the row's noise stream, so the real attack, if it
        follows, injects the very same noise.
        """
        rng = copy.deepcopy(self._rngs[row]) if self.noise.uses_rng else self._rngs[row]
        return np.asarray(self._noisy(obs[None], rng, self.victim))[0]

    def _noisy(self, x: np.ndarray, rng: np.random.Generator, victim: Any) -> np.ndarray:
        """The noise on a batch ``x``: whole, or key by key on a flattened Dict."""
        if self.keys is None:
            return self.noise(x, self.space, rng, victim, **self._noise_kw)
        out = x.copy()
        for key in self.keys:
            space: gym.spaces.Box = key.space  # type: ignore[assignment]
            kw = {"axes": key.axes} if self.noise.spatial and key.axes is not None else {}
            sub = key.take(x).astype(space.dtype)
            v = _KeyVictim(victim, x, key) if self.noise.needs_gradient else victim
            noisy = self.noise(sub, space, rng, v, **kw)  # type: ignore[arg-type]
            out[:, key.start : key.stop] = np.asarray(noisy).reshape(len(x), -1)
        return out

    def _jam(
        self,
        x: np.ndarray,
        rows: np.ndarray,
        idx: np.ndarray,
        victim: Any,
        rng: np.random.Generator | None = None,
    ) -> np.ndarray:
        """``x`` with the noise on entries ``idx`` (rows ``rows[idx]``), each row its own RNG
        (or ``rng``, for one entry)."""
        out = x.copy()
        if self.noise.uses_rng and len(idx) > 1:  # each row draws from its own stream
            for i in idx:
                rng = self._rngs[int(rows[i])]
                out[i : i + 1] = self._noisy(x[i : i + 1], rng, victim(idx[i : i + 1]))
        else:
            rng = self._rngs[int(rows[idx[0]])] if rng is None else rng
            out[idx] = self._noisy(x[idx], rng, victim(idx))
        return out

    def _deliver_jammed(
        self,
        proc: Processing,
        obs: np.ndarray,
        rows: np.ndarray,
        idx: np.ndarray,
        rng: np.random.Generator | None = None,
        view: np.ndarray | None = None,
    ) -> tuple[np.ndarray, np.ndarray]:
        """Push readings ``obs`` into ``proc`` with entries ``idx`` jammed where ``attack_at``
        says: the policy's observations, and the readings the processing kept.

        ``view``: the rows' processed view of ``obs`` when the caller has it already
        (a chain without memory), spared recomputing at observation level.
        """
        if self.attack_at == "observation":
            k = proc.n_front
            seen = (
                view if view is not None and not proc.has_memory else proc.view(obs, rows, stop=k)
            )
            jammed = self._jam(
                seen, rows, idx, lambda i: _SensorVictim(self.victim, proc, rows[i], start=k), rng
            )
            return proc.push(obs, rows, jammed), obs
        sensor = lambda i: _SensorVictim(self.victim, proc, rows[i])  # noqa: E731
        reading = self._jam(obs, rows, idx, sensor, rng)
        return proc.push(reading, rows), reading

    def __call__(self, obs: np.ndarray, rows: np.ndarray, steps: np.ndarray) -> StepDecision:
        """Decide and apply the attack for a batch of rows at their episode steps.

        ``obs`` are the environment's observations (sensor readings, for a victim
        with processing, which receives them here: call once per step).
        """
        proc = self.processing
        self._obs = obs
        clean = obs if proc is None else proc.view(obs, rows)
        prefs = self.victim.preferences(clean) if self.timing.needs_preferences else None
        if prefs is not None and self._check_prefs and not np.isfinite(prefs).all():
            raise NonFiniteError("non-finite preferences from the victim: NaN or infinity")
        attacked, potential = self._decide(rows, steps, prefs)
        if not _any(attacked):
            if proc is not None:
                proc.push(obs, rows)
            return StepDecision(clean, attacked, potential, prefs, obs)
        idx = np.flatnonzero(attacked)
        if proc is None:
            out = self._jam(obs, rows, idx, lambda _: self.victim)
            return StepDecision(out, attacked, potential, prefs, out)
        seen, reading = self._deliver_jammed(proc, obs, rows, idx, view=clean)
        return StepDecision(seen, attacked, potential, prefs, reading)

    def _decide(
        self, rows: np.ndarray, steps: np.ndarray, prefs: np.ndarray | None
    ) -> tuple[np.ndarray, np.ndarray]:
        """The timing's decision, held to the budget; counts the attacked frames."""
        view = self._view(rows, steps) if self.timing.needs_view else None
        attacked, potential = self.timing.decide(rows, steps, prefs, view)
        if len(rows) == 1:  # one env: Python scalars cost a fraction of 1-element numpy ops
            row = int(rows[0])
            hit = bool(attacked[0]) and (self.budget is None or self.counts[row] < self.budget)
            self.counts[row] += hit
            return np.array([hit]), np.asarray(potential, float)
        attacked = np.asarray(attacked, bool)
        if self.budget is not None:
            attacked &= self.counts[rows] < self.budget
        self.counts[rows[attacked]] += 1
        return attacked, np.asarray(potential, float)

    def _view(self, rows: np.ndarray, steps: np.ndarray) -> BlackBoxView:
        left = self.horizon if self.budget is None else self.budget
        return BlackBoxView(
            obs=self._obs,
            last_actions=self.last_actions[rows],
            remaining=left - self.counts[rows],
            elapsed=steps / self.horizon,
        )

    def record_actions(self, rows: np.ndarray, actions: np.ndarray) -> None:
        """Remember what the victim did: a black-box timing sees it next step."""
        self.last_actions[rows] = actions

    def act(
        self, obs: np.ndarray, rows: np.ndarray, steps: np.ndarray
    ) -> tuple[np.ndarray, StepDecision]:
        """The victim's greedy actions under the attack, and the decision behind them.

        Same actions as ``victim.act(self(obs, rows, steps).obs)``, with fewer
        forward passes: un-attacked rows reuse the preferences the timing read,
        and a repeated noisy input (zero-out) is answered once.
        """
        actions, d = self.decide_and_act(obs, rows, steps)
        self.record_actions(rows, actions)
        return actions, d

    def decide_and_act(
        self, obs: np.ndarray, rows: np.ndarray, steps: np.ndarray
    ) -> tuple[np.ndarray, StepDecision]:
        """``act`` without recording the actions (the caller's loop may choose others)."""
        victim = self.victim
        if victim.kind == "continuous" or not self.timing.needs_preferences:
            d = self(obs, rows, steps)
            return victim.act(d.obs), d
        d = self(obs, rows, steps)
        assert d.prefs is not None
        actions = d.prefs.argmax(axis=-1)
        if _any(d.attacked):
            noisy = d.obs[d.attacked]
            key = noisy.tobytes()
            if key != self._seen_key:
                self._seen_key, self._seen_actions = key, victim.act(noisy)
            actions[d.attacked] = self._seen_actions
        return actions, d


def build_attacker(
    victim: Victim,
    env: gym.Env[Any, Any],
    timing: str | Timing,
    noise: str | Noise,
    budget: int | None = None,
    n_envs: int = 1,
    horizon: int | None = None,
    attack_at: AttackAt = "sensor",
    obs_key: str | None = None,
    **params: Any,
) -> Attacker:
    """Make an ``Attacker`` for ``env`` from names or objects, checking the victim fits.

    ``params`` (``beta``, ``eps``, ``sigma``, ...) go to whichever of the timing
    and noise takes them; a parameter neither takes is a ``TypeError``. For
    ``random``, ``budget`` is H. ``attack_at``: see ``Attacker``. On an env that
    observes a flattened Dict (``jamrl.victims.dict_obs``), ``obs_key`` names the one key
    to jam (default: every Box key); elsewhere it is refused.
    """
    check_attack_at(attack_at)
    layout = layout_of(env)
    if obs_key is not None and layout is None:
        raise JamrlError(
            f"obs_key (--obs-key) applies to a Dict observation space; this environment "
            f"observes {env.observation_space}"
        )
    keys = layout.targets(obs_key) if layout is not None else None
    check_name(timing, TIMINGS, "timing")
    check_name(noise, NOISES, "noise")
    check_compatible(victim, env.observation_space, env.action_space)
    tp, np_ = split_params(timing, noise, params)
    if timing == "random" and budget is not None:
        tp["budget"] = budget
    t = make_timing(timing, **tp) if isinstance(timing, str) else timing
    z = make_noise(noise, **np_) if isinstance(noise, str) else noise
    return Attacker(
        victim,
        t,
        z,
        env.observation_space,
        episode_horizon(env, horizon),
        budget,
        n_envs,
        attack_at,
        keys,
    )
