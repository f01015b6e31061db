"""The action-conditioned next-observation model behind visual foresight (Lin et al. 2017b).

``f(x_{t-k..t-1}, a_{t-k..t-1}) -> x_hat_t`` (``DESIGN.md``), kept cheap on a CPU:

* it works on *features* ``z = pool(x)``: a flat observation is its own feature; an
  image (``jamrl.spaces.spatial_axes``) is average-pooled by ``pool`` on both spatial
  axes (an 80x80x3 Donkey frame by 4: 1,200 numbers), so the model predicts a
  downsampled image;
* an MLP (``jamrl.nets.mlp``) on the k standardised past features and the k encoded
  actions (one-hot for a ``Discrete`` space, the values for a ``Box``) predicts the
  standardised change ``z_t - z_{t-1}``;
* the full-resolution prediction the victim is shown is the last reading plus the
  predicted change, upsampled and clipped to the space's bounds:
  ``x_hat_t = clip(x_{t-1} + up(z_hat_t - z_{t-1}))`` (for a flat observation, just
  ``clip(z_hat_t)``): the past frame's detail with the predicted coarse motion, built
  from the past alone.

Early in an episode (fewer than k past frames) the window repeats the oldest frame
with zero actions (``window``), in training and online alike. ``PredictorState``
keeps each env row's past; the detectors (``foresight``, ``residual``) share it.
"""

from __future__ import annotations

import itertools
import math
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import gymnasium as gym
import numpy as np
import torch
from torch import nn

from jamrl.detect.base import NO_SCORE
from jamrl.errors import JamrlError
from jamrl.nets import MAX_OBS_SIZE, MAX_PARAMS, mlp
from jamrl.spaces import spatial_axes

__all__ = [
    "FEATURE_BUDGET",
    "HOLD",
    "Predictor",
    "PredictorArch",
    "PredictorState",
    "auto_pool",
    "window",
]

HOLD = 8
"""The most frames in a row a ``PredictorState`` replaces by their predictions under alarms."""
FEATURE_BUDGET = 1536
"""``auto_pool`` pools an image until one frame's features number at most this many."""
BATCH = 256
"""Frames per forward pass when a whole episode is scored at once (``score_episode``)."""


def auto_pool(space: gym.spaces.Box) -> int:
    """The smallest factor dividing both spatial sides that brings an image's features
    under ``FEATURE_BUDGET``; 1 for a flat observation.

    Examples:
        >>> auto_pool(gym.spaces.Box(0, 255, (80, 80, 3), np.uint8))
        4
        >>> auto_pool(gym.spaces.Box(-1, 1, (37,)))
        1
    """
    axes = spatial_axes(space)
    if axes is None:
        return 1
    shape = tuple(space.shape)
    h, w = shape[axes[0]], shape[axes[1]]
    rest = math.prod(shape) // (h * w)
    for p in range(1, min(h, w) + 1):
        if h % p == 0 and w % p == 0 and (h // p) * (w // p) * rest <= FEATURE_BUDGET:
            return p
    return 1


@dataclass(frozen=True)
class PredictorArch:
    """A predictor's shape, as a manifest records it (``to_json`` / ``from_json``).

    Attributes:
        obs_shape: one observation's shape.
        n_actions: the one-hot width of a ``Discrete`` action space, or a ``Box``'s size.
        discrete: whether actions are one-hot encoded (``Discrete``) or taken as values.
        context: k, the past frames (and actions) the prediction conditions on.
        hidden: the MLP's hidden widths.
        pool: the average-pooling factor on an image's spatial axes (1: none).
    """

    obs_shape: tuple[int, ...]
    n_actions: int
    discrete: bool = True
    context: int = 1
    hidden: tuple[int, ...] = (128, 128)
    pool: int = 1

    def __post_init__(self) -> None:
        shape = tuple(int(d) for d in self.obs_shape)
        object.__setattr__(self, "obs_shape", shape)
        object.__setattr__(self, "hidden", tuple(int(h) for h in self.hidden))
        if not shape or min(shape) < 1 or math.prod(shape) > MAX_OBS_SIZE:
            raise JamrlError(f"a predictor's obs_shape must be positive sizes, got {shape}")
        if (
            self.context < 1
            or self.n_actions < 1
            or self.pool < 1
            or min(self.hidden, default=1) < 1
        ):
            raise JamrlError(f"a predictor needs context, n_actions, pool, hidden >= 1: {self}")
        axes = self.axes
        if self.pool > 1 and (
            axes is None or shape[axes[0]] % self.pool or shape[axes[1]] % self.pool
        ):
            raise JamrlError(f"pool {self.pool} does not divide the image sides of {shape}")
        if self.n_params > MAX_PARAMS:
            raise JamrlError(f"a predictor of {self.n_params:,} parameters is over {MAX_PARAMS:,}")

    @property
    def axes(self) -> tuple[int, ...] | None:
        """The spatial axes pooled (``jamrl.spaces.spatial_axes``), or None (``pool`` 1)."""
        if self.pool == 1:
            return None
        shape = self.obs_shape
        return spatial_axes(
            gym.spaces.Box(0, 255, shape, np.uint8 if len(shape) == 2 else np.float32)
        )

    @property
    def feature_shape(self) -> tuple[int, ...]:
        """One frame's pooled shape (the observation's own, unpooled)."""
        if self.axes is None:
            return self.obs_shape
        s = list(self.obs_shape)
        for a in self.axes:
            s[a] //= self.pool
        return tuple(s)

    @property
    def n_features(self) -> int:
        return math.prod(self.feature_shape)

    @property
    def n_params(self) -> int:
        widths = [self.context * (self.n_features + self.n_actions), *self.hidden, self.n_features]
        return sum((a + 1) * b for a, b in itertools.pairwise(widths))

    def to_json(self) -> dict[str, Any]:
        return {
            "kind": "mlp-delta",
            "obs_shape": list(self.obs_shape),
            "n_actions": self.n_actions,
            "discrete": self.discrete,
            "context": self.context,
            "hidden": list(self.hidden),
            "pool": self.pool,
            "feature_shape": list(self.feature_shape),
        }

    @classmethod
    def from_json(cls, data: Any) -> PredictorArch:
        """The arch a manifest records; ``JamrlError`` on a malformed one."""
        try:
            if data.get("kind") != "mlp-delta":
                raise JamrlError(f"unknown predictor kind {data.get('kind')!r}")
            return cls(
                tuple(int(d) for d in data["obs_shape"]),
                int(data["n_actions"]),
                bool(data["discrete"]),
                int(data["context"]),
                tuple(int(h) for h in data["hidden"]),
                int(data["pool"]),
            )
        except (AttributeError, KeyError, TypeError, ValueError) as exc:
            raise JamrlError(f"a malformed predictor arch ({type(exc).__name__}: {exc})") from exc

    @classmethod
    def for_spaces(
        cls,
        observation_space: gym.Space[Any],
        action_space: gym.Space[Any],
        context: int = 1,
        hidden: Sequence[int] = (128, 128),
        pool: int | None = None,
    ) -> PredictorArch:
        """The arch for a victim's spaces (``pool`` None: ``auto_pool``)."""
        if not isinstance(observation_space, gym.spaces.Box):
            raise JamrlError(f"a predictor reads Box observations, not {observation_space}")
        if isinstance(action_space, gym.spaces.Discrete):
            n, discrete = int(action_space.n), True
        elif isinstance(action_space, gym.spaces.Box):
            n, discrete = math.prod(action_space.shape), False
        else:
            raise JamrlError(f"a predictor takes Discrete or Box actions, not {action_space}")
        p = auto_pool(observation_space) if pool is None else pool
        return cls(tuple(observation_space.shape), n, discrete, context, tuple(hidden), p)

    def encode_actions(self, actions: Any) -> np.ndarray:
        """A batch of actions as ``(n, n_actions)`` floats (one-hot for ``Discrete``)."""
        a = np.asarray(actions)
        if self.discrete:
            idx = a.reshape(-1).astype(np.int64)
            out = np.zeros((len(idx), self.n_actions), np.float32)
            out[np.arange(len(idx)), idx] = 1.0
            return out
        return np.asarray(a, np.float32).reshape(-1, self.n_actions)

    def features(self, obs: np.ndarray) -> np.ndarray:
        """A batch of observations ``(n, *obs_shape)`` as pooled flat features ``(n, F)``."""
        x = np.asarray(obs, np.float32).reshape(-1, *self.obs_shape)
        if self.axes is not None:
            i, j = (a + 1 for a in self.axes)  # the batch axis comes first
            shape = list(x.shape)
            split = [*shape[:i], shape[i] // self.pool, self.pool]
            split += [shape[j] // self.pool, self.pool, *shape[j + 1 :]]
            x = x.reshape(split).mean(axis=(i + 1, i + 3))
        return x.reshape(len(x), -1)

    def upsample(self, z: np.ndarray) -> np.ndarray:
        """Flat features ``(n, F)`` back to observation shape, each value repeated ``pool``
        times on both spatial axes."""
        x = np.asarray(z, np.float32).reshape(-1, *self.feature_shape)
        if self.axes is not None:
            for a in self.axes:
                x = np.repeat(x, self.pool, axis=a + 1)
        return x


def window(
    features: np.ndarray, actions: np.ndarray, context: int
) -> tuple[np.ndarray, np.ndarray]:
    """The last ``context`` features ``(k, F)`` and encoded actions ``(k, A)`` of a past of
    ``t >= 1`` frames; a short past repeats its oldest frame with zero actions in front."""
    t = len(features)
    if t >= context:
        return features[t - context :], actions[t - context :]
    pad = context - t
    z = np.concatenate([np.repeat(features[:1], pad, axis=0), features])
    a = np.concatenate([np.zeros((pad, actions.shape[1]), actions.dtype), actions])
    return z, a


class Predictor(nn.Module):
    """The next-frame model: an MLP on standardised past features and actions.

    ``forward(z, a)`` maps ``(n, k, F)`` past features and ``(n, k, A)`` encoded actions to
    the predicted next features ``(n, F)``: ``z_{t-1} + delta_mean + delta_std * mlp(...)``.
    Its buffers hold the clean statistics it was trained with: ``in_mean`` / ``in_std``
    (features), ``delta_mean`` / ``delta_std`` (one step's change), ``residual_std`` (the
    clean residuals' per-feature std, set after training) and ``low`` / ``high`` (the
    observation space's bounds).

    Examples:
        >>> arch = PredictorArch((4,), 2, hidden=(8,))
        >>> p = Predictor(arch, gym.spaces.Box(-1, 1, (4,)))
        >>> tuple(p(torch.zeros(3, 1, 4), torch.zeros(3, 1, 2)).shape)
        (3, 4)
    """

    in_mean: torch.Tensor
    in_std: torch.Tensor
    delta_mean: torch.Tensor
    delta_std: torch.Tensor
    residual_std: torch.Tensor
    low: torch.Tensor
    high: torch.Tensor

    def __init__(self, arch: PredictorArch, observation_space: gym.spaces.Box) -> None:
        super().__init__()
        if tuple(observation_space.shape) != arch.obs_shape:
            raise JamrlError(
                f"the predictor reads observations of shape {arch.obs_shape}, "
                f"the space is {tuple(observation_space.shape)}"
            )
        self.arch = arch
        f = arch.n_features
        self.net = mlp(arch.context * (f + arch.n_actions), arch.hidden, f)
        for name in ("in_mean", "delta_mean"):
            self.register_buffer(name, torch.zeros(f))
        for name in ("in_std", "delta_std", "residual_std"):
            self.register_buffer(name, torch.ones(f))
        bounds = (
            np.broadcast_to(observation_space.low, arch.obs_shape),
            np.broadcast_to(observation_space.high, arch.obs_shape),
        )
        self.register_buffer("low", torch.as_tensor(np.array(bounds[0], np.float32)))
        self.register_buffer("high", torch.as_tensor(np.array(bounds[1], np.float32)))

    def forward(self, z: torch.Tensor, a: torch.Tensor) -> torch.Tensor:
        x = torch.cat([((z - self.in_mean) / self.in_std).flatten(1), a.flatten(1)], dim=1)
        return z[:, -1] + self.delta_mean + self.delta_std * self.net(x)

    def predict(self, z: np.ndarray, a: np.ndarray) -> np.ndarray:
        """``forward`` on numpy batches, without gradients."""
        with torch.inference_mode():
            out = self(torch.as_tensor(z, dtype=torch.float32), torch.as_tensor(a))
        return out.numpy()

    def image(self, last: np.ndarray, last_z: np.ndarray, z_hat: np.ndarray) -> np.ndarray:
        """The full-resolution prediction ``clip(x_{t-1} + up(z_hat - z_{t-1}))``, batched."""
        x = np.asarray(last, np.float32) + self.arch.upsample(z_hat - last_z)
        return np.clip(x, self.low.numpy(), self.high.numpy())


class PredictorState:
    """Each env row's past for a ``Predictor``, and the prediction of its next frame.

    ``predict(row)`` is None before the row's first frame; ``push(row, reading, action)``
    adds the frame the victim saw and the action it took on it. Given a ``threshold``,
    a frame whose score (``push``'s ``score``) raises an alarm enters the past as its
    prediction ``x_hat`` instead, as Lin et al. (2017b) carry on from the
    predicted frame under attack: a jam then cannot become the reference the next jam
    is predicted from (a second zeroed frame after a first would look predicted). At
    most ``hold`` frames in a row are replaced, so the past re-anchors on the readings
    when the prediction has drifted from them. Without a threshold the past is the
    readings as seen. Keeping predictions costs false alarms (one tends to bring the
    next), so ``jamrl.detect.train.TrainedDetector`` leaves it off unless asked.

    Examples:
        >>> arch = PredictorArch((4,), 2, hidden=(8,))
        >>> state = PredictorState(Predictor(arch, gym.spaces.Box(-1, 1, (4,))))
        >>> state.predict(0) is None
        True
        >>> state.push(0, np.zeros(4, np.float32), 1)
        >>> [a.shape for a in state.predict(0)]
        [(4,), (4,)]
    """

    def __init__(
        self, predictor: Predictor, threshold: float | None = None, hold: int = HOLD
    ) -> None:
        if hold < 0:
            raise JamrlError(f"hold must be >= 0 frames, got {hold}")
        self.predictor, self.threshold, self.hold = predictor, threshold, hold
        self.arch = predictor.arch
        self._past: dict[int, deque[tuple[np.ndarray, np.ndarray]]] = {}
        self._last: dict[int, np.ndarray] = {}
        self._held: dict[int, int] = {}

    def reset(self, row: int) -> None:
        self._past.pop(row, None)
        self._last.pop(row, None)
        self._held.pop(row, None)

    def push(
        self,
        row: int,
        reading: np.ndarray,
        action: Any,
        score: float = math.nan,
        predicted: tuple[np.ndarray, np.ndarray] | None = None,
    ) -> None:
        """Add a frame to the row's past: the reading, or under an alarm (``score`` over the
        threshold, ``predicted`` given, fewer than ``hold`` frames replaced in a row) its
        prediction."""
        held = self._held.get(row, 0)
        alarm = (
            self.threshold is not None
            and predicted is not None
            and score > self.threshold
            and held < self.hold
        )
        self._held[row] = held + 1 if alarm else 0
        if alarm:
            assert predicted is not None
            z, frame = predicted[0].astype(np.float32), predicted[1].astype(np.float32)
        else:
            frame = np.array(reading, np.float32)  # a copy: the caller may reuse its buffer
            z = self.arch.features(frame[None])[0]
        a = self.arch.encode_actions(np.asarray(action)[None])[0]
        self._past.setdefault(row, deque(maxlen=self.arch.context)).append((z, a))
        self._last[row] = frame

    def predict(self, row: int) -> tuple[np.ndarray, np.ndarray] | None:
        """``(z_hat, x_hat)``: the next frame's predicted features and observation."""
        past = self._past.get(row)
        if not past:
            return None
        zs = np.stack([p[0] for p in past])
        acts = np.stack([p[1] for p in past])
        z, a = window(zs, acts, self.arch.context)
        z_hat = self.predictor.predict(z[None], a[None])
        x_hat = self.predictor.image(self._last[row][None], zs[-1:], z_hat)
        return z_hat[0], x_hat[0]


class PredictiveDetector:
    """A detector that scores each reading against the frame its row's past predicted.

    ``score`` asks ``PredictorState`` for the prediction (``NO_SCORE`` before the row's
    first frame), scores the reading against it (``_against``), and pushes the frame;
    the residual and visual-foresight detectors differ only in ``_against``.
    """

    state: PredictorState

    def reset(self, row: int) -> None:
        self.state.reset(row)

    def score(self, row: int, reading: np.ndarray, action: Any, preferences: np.ndarray) -> float:
        predicted = self.state.predict(row)
        if predicted is None:
            self.state.push(row, reading, action)
            return NO_SCORE
        score = self._against(predicted, reading, preferences)
        self.state.push(row, reading, action, score, predicted)
        return score

    def _against(
        self, predicted: tuple[np.ndarray, np.ndarray], reading: np.ndarray, preferences: np.ndarray
    ) -> float:
        """The score of ``reading`` (the victim's ``preferences`` on it) against ``predicted``
        (``(z_hat, x_hat)``)."""
        raise NotImplementedError

    @property
    def batchable(self) -> bool:
        """Whether ``score_episode`` gives the online scores: only when the past is the
        readings as seen (no threshold: no prediction kept under an alarm)."""
        return self.state.threshold is None

    def score_episode(
        self, readings: np.ndarray, actions: np.ndarray, preferences: np.ndarray
    ) -> np.ndarray:
        """The scores ``score`` gives a whole episode's frames in order, from a fresh row,
        computed in batches (``batchable`` detectors only): NaN for the first frame."""
        if not self.batchable:
            raise JamrlError("a detector that keeps its predictions scores online only")
        x = np.asarray(readings, np.float32)
        out = np.full(len(x), NO_SCORE)
        if len(x) < 2:
            return out
        arch, predictor = self.state.arch, self.state.predictor
        z, e = arch.features(x), arch.encode_actions(np.asarray(actions))
        past = [window(z[:t], e[:t], arch.context) for t in range(1, len(x))]
        pz, pa = np.stack([p[0] for p in past]), np.stack([p[1] for p in past])
        for lo in range(0, len(pz), BATCH):
            hi = min(lo + BATCH, len(pz))
            z_hat = predictor.predict(pz[lo:hi], pa[lo:hi])
            x_hat = predictor.image(x[lo:hi], z[lo:hi], z_hat)
            out[lo + 1 : hi + 1] = self._against_batch(
                z_hat, x_hat, x[lo + 1 : hi + 1], np.asarray(preferences)[lo + 1 : hi + 1]
            )
        return out

    def _against_batch(
        self, z_hat: np.ndarray, x_hat: np.ndarray, readings: np.ndarray, preferences: np.ndarray
    ) -> np.ndarray:
        """``_against`` on a batch of frames."""
        return np.array(
            [
                self._against((z_hat[i], x_hat[i]), readings[i], preferences[i])
                for i in range(len(readings))
            ]
        )

    def peek(self, row: int, reading: np.ndarray, preferences: np.ndarray) -> float:
        """The score ``score`` would give ``reading`` now, without adding it to the past."""
        predicted = self.state.predict(row)
        return NO_SCORE if predicted is None else self._against(predicted, reading, preferences)
