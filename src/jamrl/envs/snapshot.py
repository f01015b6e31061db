"""Snapshots of an environment's full state, through its whole wrapper chain.

The ``oracle`` timing (:mod:`jamrl.timing.oracle`) simulates a few steps ahead of
the real episode on the very environment the victim plays on and must then put
it back exactly: :func:`snapshot_env` saves every layer of a Gymnasium wrapper
chain and :func:`restore_env` writes it back, so that stepping on after a restore
gives bit-identical observations and rewards.

**The protocol.** An environment (or a wrapper) makes itself snapshotable with two
methods (:class:`Snapshotable`; a sketch, ``docs/oracle-any-env.md`` has a whole
example):

    def snapshot(self) -> Any:       # everything a step reads, RNGs included
        return (self.state.copy(), self.t, self.np_random.bit_generator.state)

    def restore(self, state: Any) -> None:   # may be called many times per state
        s, self.t, rng = state
        self.state = s.copy()
        self.np_random.bit_generator.state = rng

* it covers the layer itself, not what it wraps (each layer of the chain is saved
  in turn);
* the state it returns must not change afterwards: copy the arrays a step updates
  in place, both ways, since one state is restored many times;
* after ``restore(s)`` the layer must step exactly as it did after the
  ``snapshot()`` that gave ``s``: every random draw from a generator the state
  holds (``snapshot_rng`` / ``restore_rng`` save a ``gym.Env``'s ``np_random``),
  none from a global one (``np.random``, ``random``);
* ``snapshot()`` is called on every simulated branch, several times a step: keep
  it to a copy of the state, not a deep copy of the whole object.

Each layer is saved by the first of these that applies:

* an adapter for a few third-party base environments and wrappers: CartPole, the
  demo's, ALE games (the emulator cloned with its RNG) inside SB3's Atari
  wrappers or Gymnasium's ``AtariPreprocessing``, and SB3's ``Monitor`` (what
  rl-zoo3 folders' envs are made of), and a table of Gymnasium's stateful
  wrappers (``TimeLimit``'s elapsed steps, ``OrderEnforcing``'s reset flag,
  ``PassiveEnvChecker``'s flags and data);
* the layer's own ``snapshot()`` / ``restore()`` (jamrl's three scenarios define
  them);
* :data:`STATELESS_WRAPPERS`, those known to hold no state
  (:class:`jamrl.envs.discrete.DiscreteActions`);
* for the base environment only (``env.unwrapped``), when none of the above
  applies: the **generic saver**, a ``copy.deepcopy`` of the env's attributes
  (the other layers of the chain are kept, not copied). Its RNGs come with it:
  ``np_random`` and any other generator among its attributes, at any depth
  (``np.random.Generator``, ``RandomState``, ``random.Random`` copy their state);
  a restore writes a fresh deep copy back into the same object.

The generic saver is **verified** before it is used, once per environment (the
outermost layer passed to :func:`check_snapshotable` or :func:`snapshot_env`):
the chain is saved, reset with seed ``VERIFY_SEED``, saved again, stepped
``VERIFY_STEPS`` actions drawn from a seeded copy of its action space, restored
and stepped the same actions again; observations, rewards, ``terminated`` and
``truncated`` must match bit for bit, and the chain is then put back as it was. An
environment whose deep copy fails (LunarLander's Box2D world cannot be copied) or
does not replay (state outside its attributes, e.g. draws from ``np.random``'s
global generator) raises :class:`SnapshotError` naming it and what differed: give
it the protocol above. A handful of steps cannot prove every step replays: an env
that reads global state only now and then can pass; its own protocol is the
exact way.

Anything else (a wrapper that is in none of the lists) raises
:class:`SnapshotError` naming the layer, rather than being copied wholesale and
silently missing state.
"""

from __future__ import annotations

import copy
import weakref
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, NoReturn, Protocol, runtime_checkable

import gymnasium as gym
import numpy as np

from jamrl.errors import JamrlError

__all__ = [
    "STATELESS_WRAPPERS",
    "VERIFY_SEED",
    "VERIFY_STEPS",
    "EnvSnapshot",
    "RngState",
    "SnapshotError",
    "Snapshotable",
    "check_snapshotable",
    "restore_env",
    "restore_rng",
    "snapshot_env",
    "snapshot_rng",
]


class SnapshotError(JamrlError):
    """An environment (or one of its wrappers) cannot save and restore its state."""


@runtime_checkable
class Snapshotable(Protocol):
    """A layer that saves and restores its own full state (RNGs included)."""

    def snapshot(self) -> Any:
        """The layer's state, as a value later ``restore`` calls must not alter."""
        ...

    def restore(self, state: Any) -> None:
        """Put the layer back in ``state`` exactly."""
        ...


@dataclass(frozen=True)
class RngState:
    """A ``gym.Env``'s ``np_random`` (None: not drawn yet) and ``np_random_seed``."""

    state: dict[str, Any] | None
    seed: int | None


def snapshot_rng(env: gym.Env[Any, Any]) -> RngState:
    """The env's own generator state, without creating one if it has none yet."""
    rng: np.random.Generator | None = env._np_random
    # The getter builds a fresh dict on every call, and the setter copies out of one.
    state = None if rng is None else dict(rng.bit_generator.state)
    return RngState(state, env._np_random_seed)


def restore_rng(env: gym.Env[Any, Any], saved: RngState) -> None:
    """Put the env's ``np_random`` back as :func:`snapshot_rng` saw it."""
    if saved.state is None:
        env._np_random = None
    else:
        rng = env._np_random
        if rng is None or type(rng.bit_generator).__name__ != saved.state["bit_generator"]:
            bit_generator = getattr(np.random, saved.state["bit_generator"])()
            rng = env._np_random = np.random.Generator(bit_generator)
        rng.bit_generator.state = saved.state
    env._np_random_seed = saved.seed


# A layer's saver: what to save, and how to put it back.
Saver = tuple[Callable[[Any], Any], Callable[[Any, Any], None]]


def _attrs(*names: str, copied: bool = False) -> Saver:
    """Save and restore these attributes of a wrapper (those it has: versions differ).

    They are scalars or references to values that are replaced, never mutated;
    ``copied``: shallow copies both ways, for buffers a step overwrites in place.
    """
    take = copy.copy if copied else (lambda v: v)

    def save(layer: Any) -> dict[str, Any]:
        d = vars(layer)
        return {n: take(d[n]) for n in names if n in d}

    def load(layer: Any, state: dict[str, Any]) -> None:
        for n, v in state.items():
            setattr(layer, n, take(v))

    return save, load


_STATELESS: Saver = (lambda layer: None, lambda layer, state: None)


STATELESS_WRAPPERS: frozenset[str] = frozenset({"jamrl.envs.discrete.DiscreteActions"})
"""Wrappers (by module and class name, to import nothing) that hold no state to save."""

TIME_LIMITS: frozenset[str] = frozenset({"rl_zoo3.gym_patches.PatchedTimeLimit"})
"""Time limits that keep Gymnasium's ``TimeLimit`` state (its step count) and only change
``info``: rl-zoo3, once imported, puts its own in Gymnasium's place, so an env made after
that import has one even where jamrl saw Gymnasium's first."""


def _wrapper_savers() -> dict[type, Saver]:
    from gymnasium.wrappers import OrderEnforcing, PassiveEnvChecker, TimeLimit

    checker = (
        "checked_reset",
        "checked_step",
        "checked_render",
        "close_called",
        "checked_data_reuse",
        "_previous_data",  # the last (obs, info), for its data-reuse check
    )
    return {
        TimeLimit: _attrs("_elapsed_steps"),
        OrderEnforcing: _attrs("_has_reset"),
        PassiveEnvChecker: _attrs(*checker),
    }


def _cartpole_saver() -> dict[type, Saver]:
    from gymnasium.envs.classic_control.cartpole import CartPoleEnv

    def save(env: CartPoleEnv) -> tuple[Any, ...]:
        state = None if env.state is None else np.array(env.state, copy=True)
        return state, env.steps_beyond_terminated, snapshot_rng(env)

    def load(env: CartPoleEnv, saved: tuple[Any, ...]) -> None:
        state, env.steps_beyond_terminated, rng = saved
        env.state = None if state is None else np.array(state, copy=True)
        restore_rng(env, rng)

    return {CartPoleEnv: (save, load)}


def _atari_savers() -> dict[type, Saver]:
    """ALE games, SB3's Atari wrappers and ``Monitor``, Gymnasium's ``AtariPreprocessing``."""
    try:
        from ale_py.env import AtariEnv
        from stable_baselines3.common import atari_wrappers as aw
        from stable_baselines3.common.monitor import Monitor
    except ImportError:  # pragma: no cover - the atari extra
        return {}
    from gymnasium.wrappers import AtariPreprocessing

    def save_ale(env: AtariEnv) -> tuple[Any, RngState]:
        return env.ale.cloneState(include_rng=True), snapshot_rng(env)

    def load_ale(env: AtariEnv, saved: tuple[Any, RngState]) -> None:
        env.ale.restoreState(saved[0])
        restore_rng(env, saved[1])

    def save_monitor(env: Monitor) -> tuple[Any, ...]:
        ends = (len(env.episode_returns), len(env.episode_lengths), len(env.episode_times))
        return list(env.rewards), env.needs_reset, env.total_steps, ends

    def load_monitor(env: Monitor, saved: tuple[Any, ...]) -> None:
        rewards, env.needs_reset, env.total_steps, ends = saved
        env.rewards = list(rewards)
        names = ("episode_returns", "episode_lengths", "episode_times")
        for name, n in zip(names, ends, strict=True):
            del getattr(env, name)[n:]  # episodes a simulation ended never happened

    return {
        AtariEnv: (save_ale, load_ale),
        aw.NoopResetEnv: _STATELESS,
        aw.FireResetEnv: _STATELESS,
        aw.WarpFrame: _STATELESS,
        aw.ClipRewardEnv: _STATELESS,
        aw.AtariWrapper: _STATELESS,
        # Its max-pool buffer is rewritten each step, except on an episode ending mid-skip.
        aw.MaxAndSkipEnv: _attrs("_obs_buffer", copied=True),
        aw.EpisodicLifeEnv: _attrs("lives", "was_real_done"),
        aw.StickyActionEnv: _attrs("_sticky_action"),
        AtariPreprocessing: _attrs("game_over", "lives", "obs_buffer", copied=True),
        Monitor: (save_monitor, load_monitor),
    }


_SAVERS: dict[type, Saver] = {}


def _copy_out(layer: Any, keep: dict[int, Any]) -> dict[str, Any]:
    """The generic saver's state: a deep copy of ``layer``'s attributes, ``keep`` (the
    chain's layers, by id) kept as they are wherever the attributes point at them."""
    return copy.deepcopy(vars(layer), dict(keep))


def _copy_in(layer: Any, state: dict[str, Any], keep: dict[int, Any]) -> None:
    """Write a fresh deep copy of ``state`` back into ``layer``: ``state`` stays reusable."""
    attrs = vars(layer)
    fresh = copy.deepcopy(state, dict(keep))
    attrs.clear()
    attrs.update(fresh)


def _through_the_chain(*args: Any) -> NoReturn:
    raise AssertionError("the generic saver needs the chain: it runs through _Chain")


_GENERIC: Saver = (_through_the_chain, _through_the_chain)
"""The generic saver's marker: ``_Chain`` calls ``_copy_out`` / ``_copy_in`` with the chain."""


def _where(top: gym.Env[Any, Any]) -> str:
    """How a message names the env a layer is in: its id, else its base class's name."""
    spec = top.spec
    return f"{spec.id!r}" if spec is not None else type(top.unwrapped).__name__


def _saver(layer: gym.Env[Any, Any], top: gym.Env[Any, Any]) -> Saver:
    """How to save ``layer``, or a ``SnapshotError`` naming it and the env it is in."""
    saver = _SAVERS.get(type(layer))
    if saver is not None:
        return saver
    if not _SAVERS:  # first call: the known wrappers and adapters
        _SAVERS.update(_wrapper_savers())
        _SAVERS.update(_cartpole_saver())
        _SAVERS.update(_atari_savers())
        return _saver(layer, top)
    if isinstance(layer, Snapshotable):
        saver = _SAVERS[type(layer)] = (type(layer).snapshot, type(layer).restore)
        return saver
    name = f"{type(layer).__module__}.{type(layer).__qualname__}"
    if name in STATELESS_WRAPPERS:
        saver = _SAVERS[type(layer)] = _STATELESS
        return saver
    if name in TIME_LIMITS:  # rl-zoo3's, imported after the first snapshot
        saver = _SAVERS[type(layer)] = _attrs("_elapsed_steps")
        return saver
    if not isinstance(layer, gym.Wrapper):  # the base env: a verified deep copy
        saver = _SAVERS[type(layer)] = _GENERIC
        return saver
    raise SnapshotError(
        f"the oracle timing simulates ahead on the victim's environment, so it needs an "
        f"environment with snapshot()/restore(); the wrapper {type(layer).__name__} in "
        f"{_where(top)} has none (only the base environment may go without, when it "
        "replays from a deep copy; docs/oracle-any-env.md says how to add them)"
    )


def _layers(env: gym.Env[Any, Any]) -> list[gym.Env[Any, Any]]:
    layers = [env]
    while isinstance(layers[-1], gym.Wrapper):
        layers.append(layers[-1].env)
    return layers


@dataclass(frozen=True)
class EnvSnapshot:
    """The saved state of each layer of a wrapper chain, outermost first."""

    layers: tuple[Any, ...]


VERIFY_STEPS = 5
"""Actions the generic saver's check replays (module docstring): a handful, once per env."""
VERIFY_SEED = 0
"""The seed of the check's reset and of its actions."""

# The verdict on each env whose chain holds a generic layer: None (it replays) or why not.
_VERIFIED: weakref.WeakKeyDictionary[gym.Env[Any, Any], str | None] = weakref.WeakKeyDictionary()


@dataclass(frozen=True)
class _Chain:
    """An env's layers, outermost first, and how each is saved."""

    env: gym.Env[Any, Any]
    layers: list[gym.Env[Any, Any]]
    savers: list[Saver]

    @classmethod
    def of(cls, env: gym.Env[Any, Any]) -> _Chain:
        layers = _layers(env)
        return cls(env, layers, [_saver(layer, env) for layer in layers])

    @property
    def generic(self) -> bool:
        return any(s is _GENERIC for s in self.savers)

    def save(self) -> EnvSnapshot:
        keep = {id(layer): layer for layer in self.layers} if self.generic else {}
        return EnvSnapshot(
            tuple(
                _copy_out(layer, keep) if saver is _GENERIC else saver[0](layer)
                for layer, saver in zip(self.layers, self.savers, strict=True)
            )
        )

    def load(self, snap: EnvSnapshot) -> None:
        if len(self.layers) != len(snap.layers):
            raise SnapshotError(
                f"this snapshot has {len(snap.layers)} layers but the env has "
                f"{len(self.layers)}: restore a snapshot on the env it was taken from"
            )
        keep = {id(layer): layer for layer in self.layers} if self.generic else {}
        for layer, saver, state in zip(self.layers, self.savers, snap.layers, strict=True):
            if saver is _GENERIC:
                _copy_in(layer, state, keep)
            else:
                saver[1](layer, state)

    def verify(self) -> None:
        """Check once that a chain with a generic layer replays (module docstring)."""
        if not self.generic:
            return
        try:
            verdict = _VERIFIED[self.env]
        except KeyError:
            verdict = _VERIFIED[self.env] = self._replay_problem()
        except TypeError:  # an env that takes no weak reference: checked every time
            verdict = self._replay_problem()
        if verdict is not None:
            base = type(self.env.unwrapped).__name__
            raise SnapshotError(
                f"the oracle timing simulates ahead on the victim's environment, so it needs "
                f"one it can save and restore: {base} in {_where(self.env)} has no "
                f"snapshot()/restore() and {verdict}; give it snapshot()/restore() "
                "(docs/oracle-any-env.md)"
            )

    def _replay_problem(self) -> str | None:
        """Why the chain does not replay from its snapshots, or None when it does."""
        try:
            before = self.save()
        except Exception as exc:  # deepcopy raises what the objects it meets raise
            return f"a deep copy of it fails ({type(exc).__name__}: {exc})"
        try:
            self.env.reset(seed=VERIFY_SEED)
            start = self.save()
            space = copy.deepcopy(self.env.action_space)
            space.seed(VERIFY_SEED)
            actions = [space.sample() for _ in range(VERIFY_STEPS)]
            first = _play(self.env, actions)
            self.load(start)
            again = _play(self.env, actions)
        except Exception as exc:
            return f"checking that it replays from a deep copy raised {type(exc).__name__}: {exc}"
        finally:
            self.load(before)
        return _difference(first, again)


_Step = tuple[list[tuple[str, tuple[int, ...], bytes]], bytes, bool, bool]


def _leaves(obs: Any) -> list[tuple[str, tuple[int, ...], bytes]]:
    """An observation's arrays (through dicts, tuples and lists) as dtype, shape and bytes."""
    if isinstance(obs, dict):
        return [leaf for k in sorted(obs, key=str) for leaf in _leaves(obs[k])]
    if isinstance(obs, (tuple, list)):
        return [leaf for x in obs for leaf in _leaves(x)]
    a = np.asarray(obs)
    return [(a.dtype.str, a.shape, a.tobytes())]


def _play(env: gym.Env[Any, Any], actions: list[Any]) -> list[_Step]:
    out: list[_Step] = []
    for action in actions:
        obs, reward, terminated, truncated, _ = env.step(action)
        out.append((_leaves(obs), np.float64(reward).tobytes(), bool(terminated), bool(truncated)))
        if terminated or truncated:
            break
    return out


def _difference(first: list[_Step], again: list[_Step]) -> str | None:
    """What differed between a run and its replay (None: nothing, bit for bit)."""
    for t, (a, b) in enumerate(zip(first, again, strict=False), 1):
        for name, x, y in zip(
            ("observation", "reward", "terminated", "truncated"), a, b, strict=True
        ):
            if x != y:
                if name == "reward":
                    x, y = np.frombuffer(a[1])[0], np.frombuffer(b[1])[0]
                if name != "observation":
                    return f"does not replay from a deep copy: step {t}'s {name} was {x}, then {y}"
                return (
                    f"does not replay from a deep copy: step {t}'s observation differed (state "
                    "outside its attributes, e.g. draws from a global RNG?)"
                )
    if len(first) != len(again):
        return (
            f"does not replay from a deep copy: the episode ended after {len(first)} steps, "
            f"then after {len(again)}"
        )
    return None


def check_snapshotable(env: gym.Env[Any, Any]) -> None:
    """Raise ``SnapshotError`` now if some layer of ``env`` cannot be snapshotted.

    A base env saved by the generic saver is checked to replay from its snapshots here,
    once for this ``env`` (module docstring): it is reset and stepped a few times, then
    put back as it was.
    """
    _Chain.of(env).verify()


def snapshot_env(env: gym.Env[Any, Any]) -> EnvSnapshot:
    """Every layer's state: the wrappers' (e.g. ``TimeLimit``'s steps) and the env's, RNGs included.

    A chain the generic saver covers is verified first, once (:func:`check_snapshotable`).

    Examples:
        >>> import gymnasium as gym, jamrl
        >>> env = gym.make("jamrl/Banana-v0")
        >>> _ = env.reset(seed=0)
        >>> snap = snapshot_env(env)
        >>> a = env.step(0)[0]
        >>> restore_env(env, snap)
        >>> bool((env.step(0)[0] == a).all())
        True
    """
    layers = _layers(env)
    savers = [_saver(layer, env) for layer in layers]
    if any(saver is _GENERIC for saver in savers):
        chain = _Chain(env, layers, savers)
        chain.verify()
        return chain.save()
    return EnvSnapshot(tuple(saver[0](layer) for layer, saver in zip(layers, savers, strict=True)))


def restore_env(env: gym.Env[Any, Any], snap: EnvSnapshot) -> None:
    """Put every layer of ``env`` back as :func:`snapshot_env` saw it; ``snap`` stays reusable."""
    layers = _layers(env)
    savers = [_saver(layer, env) for layer in layers]
    if len(layers) != len(snap.layers) or any(saver is _GENERIC for saver in savers):
        _Chain(env, layers, savers).load(snap)  # says what is wrong, or restores a deep copy
        return
    for layer, saver, state in zip(layers, savers, snap.layers, strict=True):
        saver[1](layer, state)
