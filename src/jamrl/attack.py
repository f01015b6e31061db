"""TimedAttack: a timing x a noise x an optional budget, in front of a victim.

``Attacker`` is the batched core shared by the Gymnasium wrapper and the
vectorised evaluation: per environment row it keeps the timing's state, the
count of attacked frames and a noise RNG seeded per episode, so the same seeds
give the same attack whatever the batch size.

A victim that carries its own processing (``jamrl.processing``: frame stack,
frozen normalisation, transpose) is attacked where ``attack_at`` says:

* ``"sensor"`` (the default): the timing reads the victim's preferences on the
  view of the clean reading; the noise lands on the sensor reading, the victim
  sees the view of the jammed reading, and the jammed reading is what its
  processing keeps, so a frame jammed at t stays in a 4-stack until t + 3;
* ``"observation"``: the noise lands on the processed observation the policy
  reads, and the processing keeps the clean reading (nothing persists).

Without processing both are the same: the reading is the observation. A
recurrent victim's LSTM state (``jamrl.recurrent``) is the last, ``memory``
stage of its processing: it advances once per step on what the policy read, the
jammed observation at either level, so a jam persists in its memory.

On a Dict observation space (flattened, ``jamrl.dict_obs``) the noise is applied
key by key in each key's own space: every Box key, or only ``obs_key``.
"""

from __future__ import annotations

import copy
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, Literal, NamedTuple, SupportsFloat

import gymnasium as gym
import numpy as np

from jamrl.dict_obs import Key, flatten_env, layout_of
from jamrl.errors import JamrlError, NonFiniteError, VictimError
from jamrl.noise import NOISES, Noise, make_noise
from jamrl.processing import Processing, processing_of
from jamrl.timing import (
    TIMINGS,
    BlackBoxView,
    EnvAccess,
    LookaheadPlayer,
    StatelessPlayer,
    Timing,
    check_params,
    make_timing,
)
from jamrl.victims import TorchVictim, Victim, as_victim, check_compatible

AttackAt = Literal["sensor", "observation"]
ATTACK_AT = ("sensor", "observation")
"""Where the noise lands: the sensor reading, or the victim's processed observation."""

MAX_BUDGET = 10**9
"""The largest budget H: attacked frames per episode (no episode is longer)."""


def check_budget(budget: Any, what: str = "budget") -> None:
    """``JamrlError`` unless ``budget`` is None or a whole number in [0, MAX_BUDGET]."""
    if budget is None:
        return
    whole = isinstance(budget, (int, np.integer)) or (
        isinstance(budget, float) and budget.is_integer()
    )
    if isinstance(budget, bool) or not whole:
        raise JamrlError(f"{what} must be a whole number >= 0, got {budget!r}")
    if not 0 <= budget <= MAX_BUDGET:
        raise JamrlError(f"{what} must be a whole number in [0, {MAX_BUDGET:_}], got {budget}")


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


def check_attack_at(attack_at: Any) -> None:
    """``JamrlError`` unless ``attack_at`` is ``"sensor"`` or ``"observation"``."""
    if attack_at not in ATTACK_AT:
        raise JamrlError(f"attack_at must be 'sensor' or 'observation', got {attack_at!r}")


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

    def save(self) -> list[Any]:
        return self._proc.save(0)

    def load(self, state: list[Any]) -> None:
        self._proc.load(0, state)


def _any(mask: np.ndarray) -> bool:
    """``mask.any()``, without numpy's call overhead on the one-env batch of every step."""
    return bool(mask[0]) if len(mask) == 1 else bool(mask.any())


def episode_horizon(
    env: gym.Env[Any, Any] | gym.vector.VectorEnv, default: int | None = None
) -> int:
    """The episode length T the timings plan over: the horizon given (``default``, in agent
    steps), else the spec's step limit."""
    spec = env.spec
    horizon = default
    if horizon is None:
        horizon = spec.max_episode_steps if spec is not None else None
    if horizon is None:
        raise JamrlError(
            "the environment has no max_episode_steps; pass horizon=... (the episode length T)"
        )
    return int(horizon)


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
        keys: on a flattened Dict observation, the keys to jam (``jamrl.dict_obs``);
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
            raise VictimError("fgsm needs a victim with discrete actions; try zero or gaussian")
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
            StatelessPlayer(self.victim, self.preview)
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


def split_params(
    timing: str | Timing, noise: str | Noise, params: dict[str, Any]
) -> tuple[dict[str, Any], dict[str, Any]]:
    """Send each parameter to the timing or the noise that takes it; ``TypeError`` otherwise.

    Parameters of a timing or noise given as an object are its own business: only
    names take keywords here.
    """
    t_names = TIMINGS[timing].parameter_names() if isinstance(timing, str) else ()
    n_names = NOISES[noise].parameter_names() if isinstance(noise, str) else ()
    t_names = tuple(n for n in t_names if n != "budget")  # random's H is the attack's budget
    if "budget" in params:
        raise TypeError("pass the budget as budget=H, not among the timing's parameters")
    t_label = timing if isinstance(timing, str) else type(timing).__name__
    n_label = noise if isinstance(noise, str) else type(noise).__name__
    check_params("attack", f"{t_label}/{n_label}", (*t_names, *n_names), params)
    tp = {k: v for k, v in params.items() if k in t_names}
    return tp, {k: v for k, v in params.items() if k not in tp}


def defaults_in_force(timing: str, noise: str, params: dict[str, Any]) -> dict[str, Any]:
    """Every parameter the named timing and noise would run with: ``params`` over defaults.

    Read from the constructors' signatures, so nothing is built (no adversary loaded).
    """
    import dataclasses
    import inspect

    out: dict[str, Any] = {}
    for name in TIMINGS[timing].parameter_names():
        default = inspect.signature(TIMINGS[timing].__init__).parameters[name].default
        if name != "budget" and default is not inspect.Parameter.empty:
            out[name] = default
    for f in dataclasses.fields(NOISES[noise]):  # type: ignore[arg-type]
        out[f.name] = f.default
    return {**out, **{k: v for k, v in params.items() if v is not None}}


def _check_name(value: str | Timing | Noise, registry: dict[str, Any], what: str) -> None:
    if isinstance(value, str) and value not in registry:
        raise KeyError(f"unknown {what} {value!r}; choose one of: {', '.join(registry)}")


@dataclass(frozen=True, init=False)
class AttackSpec:
    """A picklable description of an attack: a timing, a noise, a budget and parameters.

    The timing and the noise are names (``"lin"``, ``"fgsm"``) or objects
    (``Lin(beta=0.5)``, ``FGSMNoise(eps=0.1)``). Parameters are keywords (or a
    ``params`` mapping); each goes to whichever of the two takes it, and one that
    neither takes is a ``TypeError`` at construction. ``AttackSpec()`` is the clean
    baseline (timing ``never``).

    Example:
        >>> AttackSpec("random", "zero", budget=40).label
        'random/zero/H=40'
        >>> AttackSpec("lin", "fgsm", beta=0.5, eps=0.1).label
        'lin/fgsm/beta=0.5/eps=0.1'
    """

    timing: str | Timing
    noise: str | Noise
    budget: int | None
    params: tuple[tuple[str, Any], ...]

    def __init__(
        self,
        timing: str | Timing = "never",
        noise: str | Noise = "zero",
        budget: int | None = None,
        params: Any = (),
        **kwargs: Any,
    ) -> None:
        _check_name(timing, TIMINGS, "timing")
        _check_name(noise, NOISES, "noise")
        check_budget(budget)
        merged = {**dict(params), **kwargs}
        split_params(timing, noise, merged)  # TypeError on a parameter nothing takes
        object.__setattr__(self, "timing", timing)
        object.__setattr__(self, "noise", noise)
        object.__setattr__(self, "budget", None if budget is None else int(budget))
        object.__setattr__(self, "params", tuple(sorted(merged.items())))

    @property
    def timing_name(self) -> str:
        return self.timing if isinstance(self.timing, str) else self.timing.name

    @property
    def noise_name(self) -> str:
        return self.noise if isinstance(self.noise, str) else self.noise.name

    @property
    def label(self) -> str:
        """``timing/noise[/H=budget][/name=value...]`` with the parameters given explicitly."""
        extra = "".join(f"/{k}={_short(v)}" for k, v in self.params)
        budget = "" if self.budget is None else f"/H={self.budget}"
        return f"{self.timing_name}/{self.noise_name}{budget}{extra}"

    def build(
        self,
        victim: Victim,
        env: gym.Env[Any, Any],
        n_envs: int = 1,
        horizon: int | None = None,
        attack_at: AttackAt = "sensor",
        obs_key: str | None = None,
    ) -> Attacker:
        """A fresh ``Attacker`` for ``env`` (see ``build_attacker``)."""
        return build_attacker(
            victim,
            env,
            self.timing,
            self.noise,
            self.budget,
            n_envs,
            horizon,
            attack_at=attack_at,
            obs_key=obs_key,
            **dict(self.params),
        )


def _short(value: Any) -> str:
    """A parameter as a label shows it: an adversary by its name, not its object."""
    meta = getattr(value, "meta", None)
    if isinstance(meta, dict) and "name" in meta:
        return str(meta["name"])
    return str(value)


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
    observes a flattened Dict (``jamrl.dict_obs``), ``obs_key`` names the one key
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
    _check_name(timing, TIMINGS, "timing")
    _check_name(noise, NOISES, "noise")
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


class TimedAttack(gym.Wrapper[Any, Any, Any, Any]):
    """A Gymnasium wrapper: the agent sees the noisy observation on attacked steps.

    ``info`` carries ``attacked`` (this observation was jammed), ``attacks``
    (the running count this episode), ``potential`` (the timing's c) and
    ``victim_action`` (the victim's greedy action on the observation delivered,
    so a loop that drives the victim need not run it a second time).

    For a victim with its own processing (``jamrl.processing``) the wrapper runs
    it: the env gives sensor readings, the wrapper's observations are the
    processed ones the victim's policy reads (for a recurrent victim, its LSTM's
    output: ``victim_action`` is the action). On a Dict env the wrapper flattens
    the readings to jam them key by key and hands back Dicts.

    Args:
        env: the environment.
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

    Example:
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
        env: gym.Env[Any, Any],
        victim: Any,
        timing: str | Timing = "never",
        noise: str | Noise = "zero",
        budget: int | None = None,
        horizon: int | None = None,
        attack_at: AttackAt = "sensor",
        obs_key: str | None = None,
        **params: Any,
    ) -> None:
        space = env.observation_space
        super().__init__(flatten_env(env))
        agent = as_victim(victim, observation_space=space, action_space=env.action_space)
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
        self.attacker.bind_envs([self.env])
        self._dict = space if isinstance(space, gym.spaces.Dict) else None
        self.observation_space = space
        if self.attacker.processing is not None:
            self.observation_space = self.attacker.processing.observation_space
            self._dict = None
        self._step = 0
        self._rows = np.zeros(1, int)
        self._seeds = np.random.SeedSequence()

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
            self._seeds = np.random.SeedSequence(seed)
        self.attacker.reset(0, int(self._seeds.spawn(1)[0].generate_state(1)[0]))
        self._step = 0
        return self._jam(obs, info)

    def step(self, action: Any) -> tuple[Any, SupportsFloat, bool, bool, dict[str, Any]]:
        self.attacker.record_actions(self._rows, np.asarray(action)[None])
        obs, reward, terminated, truncated, info = self.env.step(action)
        obs, info = self._jam(obs, info)
        return obs, reward, terminated, truncated, info
