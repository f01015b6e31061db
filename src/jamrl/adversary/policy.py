"""The black-box adversary's policy: what it observes -> attack or not, from one flat theta.

The adversary sees what a black-box attacker can (``jamrl.timing.BlackBoxView``):
the clean observation, the victim's previous action, the budget left and the
time elapsed. A fixed featurisation turns these into an input vector ``x``:

* **observation** — a vector is centred and scaled by its space's bounds,
  ``(s - mid) / half_range``, per entry (an entry whose bound is infinite or
  above 1e6, e.g. CartPole's velocities, is taken as it is); an image
  ``(H, W, C)`` becomes the channel means over a ``grid x grid`` grid of cells
  (4 x 4 by default: 48 numbers for RGB; cell edges ``floor(linspace(0, H, grid
  + 1))``, likewise for W), scaled from the pixel range to [-1, 1];
* **last action** — one-hot for discrete actions (all zeros at an episode's
  first step), the action scaled to [-1, 1] by its bounds for continuous ones;
* **remaining budget** — ``clip(remaining / budget, 0, 1)``, ``budget`` the H
  the adversary was trained with;
* **elapsed** — ``clip(step / T, 0, 1)``, T the episode horizon.

A network with one ``tanh`` hidden layer (or none: ``hidden=0`` is linear)
maps ``x`` to a scalar ``c``; the adversary attacks iff ``c > 0``. Its weights
are one flat vector theta, the thing PEPG searches. Every sum runs along the
last axis of each row on its own, so a row's decision does not depend on the
batch it is computed in.

Saved as ``PREFIX.safetensors`` (theta, float64) and ``PREFIX.json`` (the
architecture, provenance and the weights' SHA-256), never as a pickle.
"""

from __future__ import annotations

import hashlib
import json
import math
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

BOUND_LIMIT = 1e6  # a Box bound at or above this is treated as unbounded


class AdversaryError(ValueError):
    """An adversary cannot be built, loaded or does not fit the environment."""


def _center_scale(low: np.ndarray, high: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    low, high = np.asarray(low, np.float64), np.asarray(high, np.float64)
    ok = (
        np.isfinite(low)
        & np.isfinite(high)
        & (np.abs(low) < BOUND_LIMIT)
        & (np.abs(high) < BOUND_LIMIT)
        & (high > low)
    )
    low, high = np.where(ok, low, -1.0), np.where(ok, high, 1.0)  # no inf - inf below
    return (high + low) / 2, (high - low) / 2


def _bin_edges(n: int, grid: int) -> np.ndarray:
    """Start indices of ``grid`` near-equal bins over ``range(n)``."""
    return np.linspace(0, n, grid + 1).astype(int)[:-1]


@dataclass(frozen=True)
class AdversaryArch:
    """The featurisation and the network shape: everything but theta.

    Build one with ``AdversaryArch.from_spaces``; it round-trips through JSON.

    Attributes:
        obs_shape: the observation's shape; three axes mean an ``(H, W, C)`` image.
        obs_center: per-entry centre (vectors) or one value (images).
        obs_scale: per-entry half-range (vectors) or one value (images).
        n_actions: the victim's number of discrete actions, or None.
        action_center: continuous actions' centres (empty for discrete).
        action_scale: continuous actions' half-ranges (empty for discrete).
        budget: the H the adversary plans with (the remaining-budget feature's unit).
        hidden: ``tanh`` units in the hidden layer; 0 for a linear policy.
        grid: cells per side of an image's grid of channel means.

    Example:
        >>> import gymnasium as gym
        >>> env = gym.make("CartPole-v1")
        >>> arch = AdversaryArch.from_spaces(env.observation_space, env.action_space, 40, 8)
        >>> arch.n_inputs, arch.n_params  # 4 obs + 2 one-hot + remaining + elapsed
        (8, 81)
    """

    obs_shape: tuple[int, ...]
    obs_center: tuple[float, ...]
    obs_scale: tuple[float, ...]
    n_actions: int | None
    action_center: tuple[float, ...] = ()
    action_scale: tuple[float, ...] = ()
    budget: int = 40
    hidden: int = 8
    grid: int = 4
    version: int = 1

    @classmethod
    def from_spaces(
        cls,
        observation_space: gym.Space[Any],
        action_space: gym.Space[Any],
        budget: int,
        hidden: int = 8,
        grid: int = 4,
    ) -> AdversaryArch:
        """The architecture for an environment's spaces and a budget H."""
        if not isinstance(observation_space, gym.spaces.Box):
            raise AdversaryError(f"the adversary reads Box observations, not {observation_space}")
        if budget < 1:
            raise AdversaryError(f"budget must be >= 1 attacked frame per episode, got {budget}")
        if hidden < 0 or grid < 1:
            raise AdversaryError(f"need hidden >= 0 and grid >= 1, got {hidden} and {grid}")
        shape = tuple(int(d) for d in observation_space.shape)
        if len(shape) == 3:
            grid = min(grid, shape[0], shape[1])
            lo, hi = float(np.min(observation_space.low)), float(np.max(observation_space.high))
            c, s = _center_scale(np.array([lo]), np.array([hi]))
            center: tuple[float, ...] = (float(c[0]),)
            scale: tuple[float, ...] = (float(s[0]),)
        else:
            c, s = _center_scale(observation_space.low.ravel(), observation_space.high.ravel())
            center, scale = tuple(map(float, c)), tuple(map(float, s))
        if isinstance(action_space, gym.spaces.Discrete):
            return cls(shape, center, scale, int(action_space.n), (), (), budget, hidden, grid)
        if isinstance(action_space, gym.spaces.Box):
            ac, asc = _center_scale(action_space.low.ravel(), action_space.high.ravel())
            return cls(
                shape, center, scale, None, tuple(map(float, ac)), tuple(map(float, asc)),
                budget, hidden, grid,
            )  # fmt: skip
        raise AdversaryError(f"unsupported action space {action_space}")

    @property
    def is_image(self) -> bool:
        return len(self.obs_shape) == 3

    @property
    def n_obs_features(self) -> int:
        if self.is_image:
            return self.grid * self.grid * self.obs_shape[2]
        return math.prod(self.obs_shape)

    @property
    def n_action_features(self) -> int:
        return self.n_actions if self.n_actions is not None else len(self.action_center)

    @property
    def n_inputs(self) -> int:
        return self.n_obs_features + self.n_action_features + 2

    @property
    def n_params(self) -> int:
        n, h = self.n_inputs, self.hidden
        return n + 1 if h == 0 else h * n + 2 * h + 1

    # --- the featurisation -----------------------------------------------------------------

    def features(
        self,
        obs: np.ndarray,
        last_actions: np.ndarray,
        remaining: np.ndarray,
        elapsed: np.ndarray,
    ) -> np.ndarray:
        """The input rows ``x``, ``(n, n_inputs)``, from what the attacker observes."""
        obs = np.asarray(obs)
        n = len(obs)
        if tuple(obs.shape[1:]) != self.obs_shape:
            raise AdversaryError(
                f"the adversary was built for observations of shape {self.obs_shape}, "
                f"got {tuple(obs.shape[1:])}: train one for this environment"
            )
        parts = [self._obs_features(obs).reshape(n, -1)]
        last = np.asarray(last_actions)
        if self.n_actions is not None:
            a = last.reshape(n).astype(int)
            parts.append((a[:, None] == np.arange(self.n_actions)).astype(np.float64))
        else:
            center, scale = np.asarray(self.action_center), np.asarray(self.action_scale)
            parts.append((last.reshape(n, -1).astype(np.float64) - center) / scale)
        frac = np.asarray(remaining, np.float64).reshape(n, 1) / self.budget
        parts.append(np.clip(frac, 0.0, 1.0))
        parts.append(np.clip(np.asarray(elapsed, np.float64).reshape(n, 1), 0.0, 1.0))
        return np.concatenate(parts, axis=1)

    def _obs_features(self, obs: np.ndarray) -> np.ndarray:
        x = obs.astype(np.float64)
        if self.is_image:  # channel means over a grid x grid grid of cells
            h, w = self.obs_shape[0], self.obs_shape[1]
            eh, ew = _bin_edges(h, self.grid), _bin_edges(w, self.grid)
            sums = np.add.reduceat(np.add.reduceat(x, eh, axis=1), ew, axis=2)
            counts = np.diff(np.append(eh, h))[:, None] * np.diff(np.append(ew, w))[None, :]
            x = sums / counts[None, :, :, None]
        return (x.reshape(len(x), -1) - np.asarray(self.obs_center)) / np.asarray(self.obs_scale)

    # --- the network -----------------------------------------------------------------------

    def output(self, theta: np.ndarray, x: np.ndarray) -> np.ndarray:
        """The network's scalar ``c`` per row.

        Args:
            theta: one parameter vector ``(n_params,)`` for every row, or one
                per row ``(n, n_params)``.
            x: input rows ``(n, n_inputs)``.

        Layout of theta: ``W1`` (hidden x n_inputs, row-major), ``b1``, ``w2``,
        ``b2``; for ``hidden = 0`` it is ``w`` (n_inputs) then ``b``.
        """
        theta = np.asarray(theta, np.float64)
        if theta.shape[-1] != self.n_params:
            raise AdversaryError(
                f"theta has {theta.shape[-1]} parameters, this architecture {self.n_params}"
            )
        t = theta if theta.ndim == 2 else theta[None]
        n, h = self.n_inputs, self.hidden
        if h == 0:
            return np.asarray((t[:, :n] * x).sum(axis=-1) + t[:, n])
        w1 = t[:, : h * n].reshape(len(t), h, n)
        b1 = t[:, h * n : h * n + h]
        w2 = t[:, h * n + h : h * n + 2 * h]
        b2 = t[:, -1]
        z = np.tanh((w1 * x[:, None, :]).sum(axis=-1) + b1)
        return np.asarray((w2 * z).sum(axis=-1) + b2)

    def to_json(self) -> dict[str, Any]:
        return asdict(self)

    @classmethod
    def from_json(cls, data: dict[str, Any]) -> AdversaryArch:
        fixed = dict(data)
        fixed["obs_shape"] = tuple(int(d) for d in data["obs_shape"])
        for key in ("obs_center", "obs_scale", "action_center", "action_scale"):
            fixed[key] = tuple(float(v) for v in data.get(key, ()))
        try:
            return cls(**fixed)
        except TypeError as exc:
            raise AdversaryError(f"bad adversary architecture {data}: {exc}") from exc


@dataclass(frozen=True)
class AdversaryPolicy:
    """A deterministic black-box adversary: attack iff ``c(x; theta) > 0``.

    Args:
        arch: the featurisation and network shape.
        theta: the flat parameter vector, ``(arch.n_params,)``.
        meta: provenance kept with a saved adversary (its manifest).

    Example:
        >>> import gymnasium as gym, numpy as np
        >>> env = gym.make("CartPole-v1")
        >>> arch = AdversaryArch.from_spaces(env.observation_space, env.action_space, 40, 0)
        >>> theta = np.zeros(arch.n_params); theta[-1] = 1.0  # bias 1: always attack
        >>> p = AdversaryPolicy(arch, theta)
        >>> p.decide(np.zeros((2, 4)), np.array([-1, 1]), np.array([40, 0]), np.zeros(2))[0]
        array([ True,  True])
    """

    arch: AdversaryArch
    theta: np.ndarray
    meta: dict[str, Any] = field(default_factory=dict, compare=False)

    def __post_init__(self) -> None:
        theta = np.array(self.theta, np.float64).reshape(-1)
        if theta.shape != (self.arch.n_params,):
            raise AdversaryError(
                f"theta has {theta.size} parameters, the architecture needs {self.arch.n_params}"
            )
        theta.setflags(write=False)
        object.__setattr__(self, "theta", theta)

    def potential(
        self,
        obs: np.ndarray,
        last_actions: np.ndarray,
        remaining: np.ndarray,
        elapsed: np.ndarray,
    ) -> np.ndarray:
        """The network's output ``c`` for a batch of what the attacker observes."""
        x = self.arch.features(obs, last_actions, remaining, elapsed)
        return self.arch.output(self.theta, x)

    def decide(
        self,
        obs: np.ndarray,
        last_actions: np.ndarray,
        remaining: np.ndarray,
        elapsed: np.ndarray,
    ) -> tuple[np.ndarray, np.ndarray]:
        """``(attack, c)`` with ``attack = c > 0``; the caller enforces the budget."""
        c = self.potential(obs, last_actions, remaining, elapsed)
        return c > 0, c

    def save(self, prefix: str | Path, meta: dict[str, Any] | None = None) -> Path:
        """Write ``PREFIX.safetensors`` and ``PREFIX.json``; returns the manifest's path."""
        return save_adversary(self, prefix, meta)


def entry_paths(prefix: str | Path) -> tuple[Path, Path]:
    """``(PREFIX.json, PREFIX.safetensors)``; a trailing ``.json`` / ``.safetensors`` is dropped."""
    p = Path(prefix)
    if p.suffix in (".json", ".safetensors"):
        p = p.with_suffix("")
    return p.parent / f"{p.name}.json", p.parent / f"{p.name}.safetensors"


def _sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def save_adversary(
    policy: AdversaryPolicy, prefix: str | Path, meta: dict[str, Any] | None = None
) -> Path:
    """Save an adversary as a zoo-style entry (weights + manifest with their hash)."""
    from safetensors.numpy import save_file

    manifest_path, weights = entry_paths(prefix)
    weights.parent.mkdir(parents=True, exist_ok=True)
    save_file({"theta": np.ascontiguousarray(policy.theta)}, str(weights))
    data = {
        **(meta if meta is not None else policy.meta),
        "kind": "adversary",
        "name": weights.stem,
        "arch": policy.arch.to_json(),
        "weights": weights.name,
        "sha256": _sha256(weights),
    }
    manifest_path.write_text(json.dumps(data, indent=2) + "\n")
    return manifest_path


def load_adversary(spec: str | Path) -> AdversaryPolicy:
    """Load an adversary from ``PATH`` (prefix, ``.json`` or ``.safetensors``) or ``zoo:NAME``.

    The weights are checked against the manifest's SHA-256; nothing is unpickled.
    """
    from safetensors.numpy import load_file

    text = str(spec)
    if text.startswith("zoo:"):
        from jamrl.zoo import ZOO_DIR

        manifest_path, weights = entry_paths(ZOO_DIR / text[4:])
        if not manifest_path.is_file():
            from jamrl.zoo import names

            known = ", ".join(names("adversary")) or "none yet"
            raise AdversaryError(f"no zoo adversary {text[4:]!r}; the zoo's adversaries: {known}")
    else:
        manifest_path, weights = entry_paths(text)
    if not manifest_path.is_file():
        raise AdversaryError(
            f"adversary manifest {str(manifest_path)!r} not found; "
            "train one with `jamrl train-adversary --out PREFIX`"
        )
    meta = json.loads(manifest_path.read_text())
    if meta.get("kind") != "adversary":
        raise AdversaryError(f"{manifest_path} is a {meta.get('kind', 'victim')}, not an adversary")
    weights = manifest_path.parent / meta.get("weights", weights.name)
    if not weights.is_file():
        raise AdversaryError(f"adversary {manifest_path.name} has no weights file {weights.name}")
    if _sha256(weights) != meta.get("sha256"):
        raise AdversaryError(f"{weights.name} does not match the hash in {manifest_path.name}")
    arch = AdversaryArch.from_json(meta["arch"])
    return AdversaryPolicy(arch, load_file(str(weights))["theta"], meta)
