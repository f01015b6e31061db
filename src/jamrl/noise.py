"""Noise patterns: *what* an attacker injects on the frames it strikes.

The paper's Eq. (1) writes ``noisy_s_t = s_t + noise(t)``; each pattern here
returns the noisy observation itself, batched, always inside the observation
space with its dtype and shape:

* ``zero`` — T1, pulsed zero-out: ``noisy_s_t = 0``.
* ``gaussian`` — T2, "sensor fusion": a Gaussian filter over an image's spatial
  axes only (never across stacked frames or channels), or along a vector's
  feature axis.
* ``fgsm`` — T3, Eq. (2): ``eps * sign(grad_x J(theta, x, y))`` with J the
  cross-entropy between the victim's action distribution and its own greedy
  action y; eps = 0.3 in the l-inf norm.
* ``pgd`` — FGSM's loss by projected gradient ascent (Madry et al. 2018).
* ``mad`` — the KL between the clean and the jammed action distributions by
  projected gradient ascent (Zhang et al. 2020, the MAD attack).
* ``shuffle`` — Algorithm 1, step 11: the observation's entries permuted.
* ``uniform`` — bounded random noise, ``U(-eps, eps)`` per entry.

eps (and alpha) are in the units of the observation they jam (``eps_scale``,
``noise_units``): on pixels (``jamrl.spaces.is_pixel_image``: a uint8 Box shaped like
an image, 2-D or with channels first or last, both sides >= 16) one unit is the
[0, 1]-scaled pixel, 255 levels (0.3 -> 76.5); on any other Box, a float vector or a
uint8 grid of indices (MiniGrid's 7x7x3), one unit is one unit of the observation
itself. An integer observation is rounded after the jam, so an eps under half its
unit (0.3 on MiniGrid's grid) would change nothing: it is refused.
The gradient noises read the victim through ``torch_preferences`` on the batch
they are given, so the attacker's view (the victim's own processing) is what
they differentiate.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from abc import ABC, abstractmethod
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any, ClassVar

import gymnasium as gym
import numpy as np
import torch
from scipy import ndimage

from jamrl.errors import JamrlError, VictimError
from jamrl.spaces import is_pixel_image, spatial_axes
from jamrl.victims.base import Victim

MAX_SIGMA = 1000.0
"""The widest Gaussian filter: its kernel spans 8 sigma, and past a few hundred
taps every observation jamrl attacks (at most a few hundred wide) is blurred flat."""


def check_size(name: str, value: Any, high: float = math.inf) -> float:
    """``value`` as a float in (0, high], finite; ``JamrlError`` naming ``name`` otherwise."""
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise JamrlError(f"{name} must be a number > 0, got {value!r}")
    if not (math.isfinite(value) and 0 < value <= high):
        limit = f", finite and <= {high:g}" if math.isfinite(high) else " and finite"
        raise JamrlError(f"{name} must be > 0{limit}, got {value}")
    return float(value)


def eps_scale(space: gym.spaces.Box) -> float:
    """One unit of eps in observation units: 255 on pixels, else 1.

    Pixels are what ``jamrl.spaces.is_pixel_image`` says: a uint8 Box shaped like an
    image (``(H, W)``, or channels / stacked frames first or last, fewer than either
    side) with both sides at least 16. There eps is in the [0, 1]-scaled pixel; on any
    other Box (float vectors, MiniGrid's uint8 ``(7, 7, 3)`` grid of indices) in the
    observation's own units.

    Examples:
        >>> import gymnasium as gym, numpy as np
        >>> eps_scale(gym.spaces.Box(0, 255, (84, 84, 4), np.uint8))
        255.0
        >>> eps_scale(gym.spaces.Box(0, 255, (7, 7, 3), np.uint8))
        1.0
    """
    return float(_per_space("scale", space, _pixel_scale))


def _pixel_scale(space: gym.spaces.Box) -> float:
    return 255.0 if is_pixel_image(space) else 1.0


_scale = eps_scale  # the name the noises below use

UNITS = {255.0: "pixel", 1.0: "observation"}
"""``noise_units``' names for ``eps_scale``'s two values."""


def noise_units(space: gym.Space[Any]) -> str:
    """The units eps and alpha are in on ``space``: ``"pixel"`` or ``"observation"``.

    ``"pixel"``: the [0, 1]-scaled pixel of a uint8 image (eps 1 is 255 levels);
    ``"observation"``: the observation's own units. ``evaluate`` records it beside a
    run of a sized noise (``EvalResult.extra["eps_units"]``).

    Examples:
        >>> import gymnasium as gym, numpy as np
        >>> noise_units(gym.spaces.Box(0, 255, (80, 80, 3), np.uint8))
        'pixel'
        >>> noise_units(gym.spaces.Box(-1, 1, (37,)))
        'observation'
    """
    if not isinstance(space, gym.spaces.Box):
        return "observation"
    return UNITS[eps_scale(space)]


def check_rounding(noise: str, eps: float, space: gym.spaces.Box) -> None:
    """``JamrlError`` for an eps that rounds back to the clean reading on an integer Box.

    An integer observation is rounded after the jam: a change under half a unit
    (``eps * eps_scale(space) < 0.5``) is no change at all, and a run of it would
    report a victim unharmed by a noise that never reached it.

    Examples:
        >>> import gymnasium as gym, numpy as np
        >>> check_rounding("fgsm", 1.0, gym.spaces.Box(0, 255, (7, 7, 3), np.uint8))
        >>> check_rounding("fgsm", 0.3, gym.spaces.Box(0, 255, (84, 84), np.uint8))
    """
    if not np.issubdtype(space.dtype, np.integer):
        return
    unit = eps_scale(space)
    if eps * unit >= 0.5:
        return
    if unit == 1.0:
        why, least = (
            "these integer readings are not a pixel image (uint8, image-shaped, both sides "
            ">= 16), so eps is in their own units",
            "1",
        )
    else:
        why, least = "eps is in [0, 1]-scaled pixels (1 = 255 levels)", f"{1 / 255:.4f}"
    raise JamrlError(
        f"{noise}'s eps {eps:g} rounds to no change on {space}: {why}, and each jammed "
        f"entry moves by under half a unit; give eps >= {least}"
    )


FLOAT32_MAX = float(np.finfo(np.float32).max)
"""The largest step a noise takes in observation units: the gradient noises step in float32."""


def box_span(space: gym.spaces.Box) -> float:
    """The widest range one entry of ``space`` spans, in eps's units (pixels': 1).

    An unbounded entry spans what float32 holds (``FLOAT32_MAX``).

    Examples:
        >>> import gymnasium as gym, numpy as np
        >>> box_span(gym.spaces.Box(-1, 1, (3,)))
        2.0
        >>> box_span(gym.spaces.Box(0, 255, (84, 84), np.uint8))
        1.0
        >>> box_span(gym.spaces.Box(0, 255, (7, 7, 3), np.uint8))  # not an image
        255.0
    """
    low = np.asarray(space.low, np.float64)
    high = np.asarray(space.high, np.float64)
    if low.size == 0:
        return 0.0
    with np.errstate(over="ignore", invalid="ignore"):
        span = float(np.nanmax(high - low))
    return min(span, FLOAT32_MAX) / _scale(space)


def check_noise_fits(noise: str | Noise, params: Mapping[str, Any], space: gym.Space[Any]) -> None:
    """``JamrlError``, before a run, for a noise whose size passes the observations' range.

    ``noise`` is a built noise, or a name built here from those of ``params`` it takes
    (a bad value is refused as ``make_noise`` refuses it). See ``Noise.check_space``;
    a space that is not a ``Box`` is not checked.
    """
    if not isinstance(space, gym.spaces.Box):
        return
    if isinstance(noise, str):
        if noise not in NOISES:
            return
        takes = NOISES[noise].parameter_names()
        noise = make_noise(noise, **{k: v for k, v in params.items() if k in takes})
    noise.check_space(space)


def to_space(x: np.ndarray, space: gym.spaces.Box) -> np.ndarray:
    """Clip a float batch into the space's bounds and cast to its dtype."""
    low, high = _per_space("bounds", space, _float_bounds)
    x = np.clip(x, low, high)
    if np.issubdtype(space.dtype, np.integer):
        x = np.rint(x, out=x) if x.dtype.kind == "f" else np.rint(x)
    return x.astype(space.dtype, copy=False)


_SPACE_CACHE: dict[tuple[str, int], tuple[gym.spaces.Box, Any]] = {}


def _per_space(kind: str, space: gym.spaces.Box, compute: Callable[[gym.spaces.Box], Any]) -> Any:
    """``compute(space)``, computed once per space object (the latest 128 are kept)."""
    key = (kind, id(space))
    hit = _SPACE_CACHE.get(key)
    if hit is None or hit[0] is not space:
        hit = _SPACE_CACHE[key] = (space, compute(space))
        if len(_SPACE_CACHE) > 128:
            _SPACE_CACHE.pop(next(iter(_SPACE_CACHE)))
    return hit[1]


def _float_bounds(space: gym.spaces.Box) -> tuple[np.ndarray | np.float64, ...]:
    """The box's bounds as float64, a scalar where a bound is the same everywhere.

    Clipping against the scalar gives what clipping against the uint8 / float32
    arrays gives (every bound is exact in float64), several times faster.
    """

    def one(bound: np.ndarray) -> np.ndarray | np.float64:
        b = np.asarray(bound, dtype=np.float64)
        return np.float64(b.flat[0]) if b.size and bool((b == b.flat[0]).all()) else b

    return one(space.low), one(space.high)


@functools.lru_cache(maxsize=64)
def blur_matrix(n: int, sigma: float) -> np.ndarray:
    """``K`` with ``K @ x == gaussian_filter1d(x, sigma, mode="nearest")``.

    The filter is linear, so its matrix is the filter applied to the identity;
    one small matmul then replaces a scipy call on every attacked frame.
    """
    k = ndimage.gaussian_filter1d(np.eye(n), sigma, axis=0, mode="nearest")
    k.setflags(write=False)
    return k


def _zero_frame(space: gym.spaces.Box) -> np.ndarray:
    """One observation of zeros, clipped into ``space`` and cast to its dtype (cached)."""
    return _per_space("zero", space, lambda sp: to_space(np.zeros(sp.shape, dtype=np.float64), sp))


def _to_back(x: np.ndarray, axes: tuple[int, int]) -> np.ndarray:
    """A batch ``(n, *shape)`` with one sample's spatial ``axes`` moved last: ``(n, ..., H, W)``."""
    return np.moveaxis(x, (1 + axes[0], 1 + axes[1]), (-2, -1))


def _from_back(x: np.ndarray, axes: tuple[int, int]) -> np.ndarray:
    return np.moveaxis(x, (-2, -1), (1 + axes[0], 1 + axes[1]))


class Noise(ABC):
    """A noise pattern: a callable mapping a clean batch to a noisy one.

    A ``spatial`` noise takes ``axes``, the spatial axes of one observation
    (``(0, 1)`` for an (H, W, C) reading, ``(1, 2)`` for a (4, H, W) stack); the
    attacker passes them from the victim's processing. Without them they are
    guessed from the space (``jamrl.victims.processing.spatial_axes``).
    """

    name: ClassVar[str]
    needs_gradient: ClassVar[bool] = False
    uses_rng: ClassVar[bool] = False
    spatial: ClassVar[bool] = False
    sizes: ClassVar[tuple[str, ...]] = ()
    """The parameters in eps's units (``noise_units``: pixels' [0, 1] scale, else the
    observation's own)."""

    @classmethod
    def parameter_names(cls) -> tuple[str, ...]:
        """The keyword parameters the constructor takes."""
        return tuple(f.name for f in dataclasses.fields(cls))  # type: ignore[arg-type]

    def check_space(self, space: gym.spaces.Box) -> None:
        """``JamrlError`` if a size (eps, alpha) is more than ``space``'s widest range.

        Past it every entry lands on its bound, whatever the size: such a value is a
        typo (``1e300``), and on an unbounded entry it overflows float32 into infinities
        the victim would be blamed for.
        """
        if space.shape is not None and len(space.shape) != 1 and "eps" in self.sizes:
            # a flattened Dict (1-D) mixes its keys' units: a vector is checked as it is
            # jammed, each Dict key in its own space (``check_rounding`` in the noise)
            check_rounding(self.name, getattr(self, "eps", 0.5), space)
        limit = box_span(space)
        if limit <= 0:  # every entry fixed: nothing to jam
            return
        unit = " (uint8 pixels, in eps's [0, 1] scale)" if _scale(space) != 1 else ""
        for name in self.sizes:
            value = getattr(self, name)
            if value is not None and value > limit:
                raise JamrlError(
                    f"{self.name}'s {name} {value:g} is more than the observations' widest "
                    f"range, {limit:g}{unit}: give {name} <= {limit:g}"
                )

    def params(self) -> dict[str, Any]:
        """Every parameter in force, defaults included (recorded beside each result)."""
        return {name: getattr(self, name) for name in self.parameter_names()}

    @abstractmethod
    def __call__(
        self,
        obs: np.ndarray,
        space: gym.spaces.Box,
        rng: np.random.Generator,
        victim: Victim | None = None,
    ) -> np.ndarray:
        """Return the noisy version of ``obs``, a batch ``(n, *space.shape)``."""


@dataclass
class ZeroNoise(Noise):
    """T1, pulsed zero-out: the sensor reads 0 (clipped into the space).

    Examples:
        >>> import gymnasium as gym, numpy as np
        >>> space = gym.spaces.Box(-1, 1, (3,))
        >>> ZeroNoise()(np.ones((1, 3), np.float32), space, np.random.default_rng(0))
        array([[0., 0., 0.]], dtype=float32)
    """

    name: ClassVar[str] = "zero"

    def __call__(self, obs, space, rng, victim=None):
        zero = _zero_frame(space)  # the same frame every time: computed once per space
        return np.broadcast_to(zero, obs.shape).copy()


@dataclass
class GaussianNoise(Noise):
    """T2, "sensor fusion": a Gaussian filter of width ``sigma``.

    Images are blurred over their two spatial axes only (``axes``, or guessed:
    H and W of ``(H, W, C)``, the last two of ``(C, H, W)`` or ``(n_stack, H, W)``);
    vectors along their features.

    Examples:
        >>> import gymnasium as gym, numpy as np
        >>> space = gym.spaces.Box(-1, 1, (3,))
        >>> out = GaussianNoise(sigma=1.0)(np.array([[0, 1, 0]], np.float32), space,
        ...                                np.random.default_rng(0))
        >>> bool(out[0, 1] < 1)
        True
    """

    name: ClassVar[str] = "gaussian"
    spatial: ClassVar[bool] = True
    sigma: float = 1.0

    def __post_init__(self) -> None:
        check_size("sigma", self.sigma, MAX_SIGMA)

    def __call__(self, obs, space, rng, victim=None, axes=None):
        x = obs.astype(np.float64)
        axes = spatial_axes(space) if axes is None else tuple(axes)
        if axes is not None:  # (n, ..., H, W): K_h @ X @ K_w^T per image and channel
            h, w = space.shape[axes[0]], space.shape[axes[1]]
            back = np.ascontiguousarray(_to_back(x, axes))  # one copy, not one per matmul
            out = _from_back(blur_matrix(h, self.sigma) @ back @ blur_matrix(w, self.sigma).T, axes)
        else:
            flat = x.reshape(len(x), -1)
            out = (flat @ blur_matrix(flat.shape[1], self.sigma).T).reshape(x.shape)
        return to_space(out, space)


@dataclass
class ShuffleNoise(Noise):
    """Algorithm 1, step 11: ``s_t <- shuffle(s_t)``, a random permutation.

    Vectors have their entries permuted; images their pixels over the spatial
    ``axes`` (channels and stacked frames kept together).
    """

    name: ClassVar[str] = "shuffle"
    uses_rng: ClassVar[bool] = True
    spatial: ClassVar[bool] = True

    def __call__(self, obs, space, rng, victim=None, axes=None):
        n = len(obs)
        axes = spatial_axes(space) if axes is None else tuple(axes)
        if axes is not None:  # pixels first: (n, H*W, rest)
            front = np.moveaxis(obs, (1 + axes[0], 1 + axes[1]), (1, 2))
            h, w = front.shape[1], front.shape[2]
            flat = front.reshape(n, h * w, -1)
            perm = rng.permuted(np.tile(np.arange(h * w), (n, 1)), axis=1)
            out = np.take_along_axis(flat, perm[:, :, None], axis=1).reshape(front.shape)
            out = np.moveaxis(out, (1, 2), (1 + axes[0], 1 + axes[1]))
        else:
            flat = obs.reshape(n, -1)
            out = rng.permuted(flat, axis=1).reshape(obs.shape)
        return to_space(out.astype(np.float64), space)


@dataclass
class UniformNoise(Noise):
    """Bounded random noise: ``s_t + U(-eps, eps)`` per entry, clipped.

    eps in FGSM's units (``eps_scale``): the [0, 1]-scaled pixel on a uint8 image
    (image-shaped, sides >= 16), else the observation's own units.
    """

    name: ClassVar[str] = "uniform"
    uses_rng: ClassVar[bool] = True
    sizes: ClassVar[tuple[str, ...]] = ("eps",)
    eps: float = 0.3

    def __post_init__(self) -> None:
        check_size("eps", self.eps)

    def __call__(self, obs, space, rng, victim=None):
        check_rounding(self.name, self.eps, space)
        e = self.eps * _scale(space)
        return to_space(obs + rng.uniform(-e, e, size=obs.shape), space)


Loss = Callable[[torch.Tensor], torch.Tensor]
"""A gradient noise's objective: the victim's preferences on a batch -> a scalar it raises."""


def _gradient_victim(name: str, victim: Victim | None) -> Victim:
    """``victim``, if it has discrete-action preferences to differentiate; else ``VictimError``."""
    if victim is None or victim.kind == "continuous":
        raise VictimError(f"{name} needs a victim with discrete-action preferences")
    return victim


def _tensor(victim: Victim, x: np.ndarray) -> torch.Tensor:
    """``x`` as the float32 batch the victim's ``torch_preferences`` takes, on its device."""
    device = getattr(victim, "device", torch.device("cpu"))
    return torch.as_tensor(x, dtype=torch.float32, device=device)


def _grad_sign(victim: Victim, x: np.ndarray, loss: Loss) -> np.ndarray:
    """``sign(grad_x loss(victim's preferences at x))``, as float64."""
    t = _tensor(victim, x).requires_grad_(True)
    with torch.enable_grad():
        (grad,) = torch.autograd.grad(loss(victim.torch_preferences(t)), t)
    return grad.sign().cpu().numpy().astype(np.float64)


def _cross_entropy(target: torch.Tensor | None = None) -> Loss:
    """FGSM's J, summed over the batch: the cross-entropy of ``softmax(prefs)`` against
    ``target``, or (None) against the greedy action on the batch itself."""

    def loss(prefs: torch.Tensor) -> torch.Tensor:
        y = prefs.detach().argmax(dim=-1) if target is None else target
        return torch.nn.functional.cross_entropy(prefs, y, reduction="sum")

    return loss


def _kl_from(clean_log_p: torch.Tensor) -> Loss:
    """MAD's objective, summed over the batch: ``KL(p || softmax(prefs))`` with ``p`` the
    clean distribution (given as log-probabilities)."""

    def loss(prefs: torch.Tensor) -> torch.Tensor:
        log_q = torch.log_softmax(prefs, dim=-1)
        return torch.nn.functional.kl_div(log_q, clean_log_p, reduction="sum", log_target=True)

    return loss


def _f32(value: float) -> float:
    """``value`` as float32 holds it: FGSM's step size, and so the gradient noises' radius."""
    return float(np.float32(value))


def _ascend(
    victim: Victim,
    obs: np.ndarray,
    space: gym.spaces.Box,
    rng: np.random.Generator,
    loss: Loss,
    noise: _ProjectedAscent,
    start: float,
) -> np.ndarray:
    """Projected sign-gradient ascent on ``loss``, in sensor units: from ``obs`` plus
    ``U(-start * eps, start * eps)`` (no draw for ``start = 0``), clipped to the box, then
    ``noise.steps`` times ``x <- clip_box(proj_eps(x + alpha * sign(grad_x loss)))``.

    Returns the last iterate cast into the space (uint8 rounded once, at the end, as
    FGSM). eps and alpha are taken as float32 holds them, as FGSM's step is, so that one
    step of size eps from the clean point is FGSM's step exactly.
    """
    check_rounding(noise.name, noise.eps, space)
    unit = _scale(space)
    radius, step = _f32(noise.eps * unit), _f32(noise.step_size * unit)
    clean = obs.astype(np.float64)
    low, high = clean - radius, clean + radius
    x = clean
    if start > 0:
        x = np.clip(
            clean + rng.uniform(-start * radius, start * radius, obs.shape), space.low, space.high
        )
    for _ in range(noise.steps):
        x = np.clip(x + step * _grad_sign(victim, x, loss), low, high)
        x = np.clip(x, space.low, space.high)
    return to_space(x, space)


def _check_ascent(noise: _ProjectedAscent) -> None:
    """PGD's and MAD's shared rules: eps and alpha (if given) > 0 and finite, steps >= 1."""
    check_size("eps", noise.eps)
    noise.steps = check_steps(noise.steps)
    if noise.alpha is not None:
        check_size("alpha", noise.alpha)


def check_steps(value: Any) -> int:
    """``value`` as an int >= 1; ``JamrlError`` naming ``steps`` otherwise."""
    whole = isinstance(value, (int, np.integer)) or (
        isinstance(value, float) and value.is_integer()
    )
    if isinstance(value, bool) or not whole or value < 1:
        raise JamrlError(f"steps must be a whole number >= 1, got {value!r}")
    return int(value)


def check_flag(name: str, value: Any) -> bool:
    """``value`` as a bool (also its label spellings ``True`` / ``False``); else ``JamrlError``."""
    if isinstance(value, (bool, np.bool_)):
        return bool(value)
    if isinstance(value, str) and value.lower() in ("true", "false"):
        return value.lower() == "true"
    raise JamrlError(f"{name} must be True or False, got {value!r}")


@dataclass
class FGSMNoise(Noise):
    """T3, Eq. (2): ``s_t + eps * sign(grad_x J(theta, x, y))`` in the l-inf ball.

    J is the cross-entropy between the victim's action distribution
    (``softmax`` of its Q-values or logits) and y, its own greedy action on the
    clean observation, so the step pushes the victim away from what it would do.
    eps is in the [0, 1]-scaled pixel on a uint8 image (``jamrl.spaces.is_pixel_image``:
    image-shaped, both sides >= 16), else in the observation's own units
    (``eps_scale``); on an integer observation an eps under half a unit is refused.

    Examples:
        >>> import gymnasium as gym, numpy as np, torch
        >>> from jamrl.victims import TorchVictim
        >>> space = gym.spaces.Box(-5, 5, (4,))
        >>> v = TorchVictim(torch.nn.Linear(4, 2), "q", space, gym.spaces.Discrete(2))
        >>> x = np.zeros((2, 4), np.float32)
        >>> d = FGSMNoise(eps=0.3)(x, space, np.random.default_rng(0), v) - x
        >>> bool(np.abs(d).max() <= 0.3 + 1e-6)
        True
    """

    name: ClassVar[str] = "fgsm"
    needs_gradient: ClassVar[bool] = True
    sizes: ClassVar[tuple[str, ...]] = ("eps",)
    eps: float = 0.3

    def __post_init__(self) -> None:
        check_size("eps", self.eps)

    def __call__(self, obs, space, rng, victim=None):
        check_rounding(self.name, self.eps, space)
        sign = _grad_sign(_gradient_victim(self.name, victim), obs, _cross_entropy())
        return to_space(obs.astype(np.float64) + _f32(self.eps * _scale(space)) * sign, space)


@dataclass
class _ProjectedAscent(Noise):
    """What PGD and MAD share: ``steps`` projected sign-gradient steps of size ``alpha``
    (default ``2.5 * eps / steps``) inside the l-inf ball of radius ``eps``."""

    needs_gradient: ClassVar[bool] = True
    uses_rng: ClassVar[bool] = True
    sizes: ClassVar[tuple[str, ...]] = ("eps", "alpha")
    eps: float = 0.3
    steps: int = 10
    alpha: float | None = None

    def __post_init__(self) -> None:
        _check_ascent(self)

    @property
    def step_size(self) -> float:
        """alpha in force: as given, or ``2.5 * eps / steps``."""
        return 2.5 * self.eps / self.steps if self.alpha is None else float(self.alpha)

    def params(self) -> dict[str, Any]:
        return {**super().params(), "alpha": self.step_size}

    def _loss(self, clean: torch.Tensor) -> Loss:
        """The loss to ascend, given the victim's preferences on the clean observations."""
        raise NotImplementedError

    def _start(self) -> float:
        """The random start's size, as a fraction of eps."""
        raise NotImplementedError

    def __call__(
        self,
        obs: np.ndarray,
        space: gym.spaces.Box,
        rng: np.random.Generator,
        victim: Victim | None = None,
    ) -> np.ndarray:
        v = _gradient_victim(self.name, victim)
        with torch.no_grad():
            clean = v.torch_preferences(_tensor(v, obs))
        return _ascend(v, obs, space, rng, self._loss(clean), self, self._start())


@dataclass
class PGDNoise(_ProjectedAscent):
    """l-inf PGD (Madry et al. 2018, arXiv:1706.06083, Sec. 2.1): FGSM's J, k projected steps.

    From a random start ``x + U(-eps, eps)`` (the row's noise stream), ``steps`` times
    ``x <- clip_box(proj_eps(x + alpha * sign(grad_x J(theta, x, y))))``, y the victim's
    greedy action on the clean observation (fixed). ``alpha`` defaults to
    ``2.5 * eps / steps``: the steps travel 2.5 eps, so from a start on the ball's edge
    they still reach its far side. ``steps=1, alpha=eps, random_start=False`` is FGSM
    exactly. eps and alpha are in FGSM's units (``eps_scale``: the [0, 1]-scaled pixel
    on a uint8 image, else the observation's own), and the eps ball's radius is FGSM's
    float32 step.

    Examples:
        >>> import gymnasium as gym, numpy as np, torch
        >>> from jamrl.victims import TorchVictim
        >>> space = gym.spaces.Box(-5, 5, (4,))
        >>> v = TorchVictim(torch.nn.Linear(4, 2), "q", space, gym.spaces.Discrete(2))
        >>> pgd = PGDNoise(eps=0.3)
        >>> pgd.params()
        {'eps': 0.3, 'steps': 10, 'alpha': 0.075, 'random_start': True}
        >>> x = np.zeros((2, 4), np.float32)
        >>> d = pgd(x, space, np.random.default_rng(0), v) - x
        >>> bool(np.abs(d).max() <= 0.3 + 1e-6)
        True
    """

    name: ClassVar[str] = "pgd"
    random_start: bool = True

    def __post_init__(self) -> None:
        super().__post_init__()
        self.random_start = check_flag("random_start", self.random_start)

    def _loss(self, clean: torch.Tensor) -> Loss:
        return _cross_entropy(clean.argmax(dim=-1))  # FGSM's: away from the greedy action

    def _start(self) -> float:
        return 1.0 if self.random_start else 0.0


@dataclass
class MADNoise(_ProjectedAscent):
    """MAD, maximal action difference (Zhang et al. 2020, arXiv:2003.08938, the MAD attack).

    Raises ``KL(pi(.|x) || pi(.|x'))`` over ``||x' - x||_inf <= eps`` (the paper's
    ``L_MAD(x') = -KL``, minimised) by projected sign-gradient steps, as PGD:
    ``x' <- clip_box(proj_eps(x' + alpha * sign(grad_x' KL)))``, ``steps`` times. The
    KL's gradient is zero at ``x' = x``, so the ascent starts at
    ``x + U(-init * eps, init * eps)`` (the row's noise stream). pi is ``softmax`` of
    the victim's preferences: its policy for a policy victim, ``softmax(Q)`` for a
    Q-value victim. ``init = 0.1``: the authors' code starts ``eps / steps`` away (a
    random sign), 0.1 eps at 10 steps; alpha defaults to ``2.5 * eps / steps``, as PGD
    (theirs: ``eps / steps``). Units as FGSM (``eps_scale``: the [0, 1]-scaled pixel on a
    uint8 image, else the observation's own).

    Examples:
        >>> import gymnasium as gym, numpy as np, torch
        >>> from jamrl.victims import TorchVictim
        >>> space = gym.spaces.Box(-5, 5, (4,))
        >>> v = TorchVictim(torch.nn.Linear(4, 3), "policy", space, gym.spaces.Discrete(3))
        >>> x = np.zeros((2, 4), np.float32)
        >>> d = MADNoise(eps=0.3, steps=5)(x, space, np.random.default_rng(0), v) - x
        >>> bool(0 < np.abs(d).max() <= 0.3 + 1e-6)
        True
    """

    name: ClassVar[str] = "mad"
    init: float = 0.1

    def __post_init__(self) -> None:
        super().__post_init__()
        check_size("init", self.init, 1.0)

    def _loss(self, clean: torch.Tensor) -> Loss:
        return _kl_from(torch.log_softmax(clean, dim=-1))

    def _start(self) -> float:
        return self.init


NOISES: dict[str, type[Noise]] = {
    cls.name: cls
    for cls in (
        ZeroNoise,
        GaussianNoise,
        FGSMNoise,
        PGDNoise,
        MADNoise,
        ShuffleNoise,
        UniformNoise,
    )
}


def make_noise(name: str, **params: Any) -> Noise:
    """Build a noise pattern by name; an unknown parameter is a ``TypeError``.

    ``None`` values stand for "the default" and are dropped (after the check).

    Examples:
        >>> make_noise("fgsm", eps=0.1)
        FGSMNoise(eps=0.1)
    """
    if name not in NOISES:
        raise KeyError(f"unknown noise {name!r}; choose one of: {', '.join(NOISES)}")
    cls = NOISES[name]
    unknown = sorted(set(params) - set(cls.parameter_names()))
    if unknown:
        valid = ", ".join(cls.parameter_names()) or "none"
        raise TypeError(
            f"noise {name!r} got unexpected parameter(s) {', '.join(unknown)}; it takes: {valid}"
        )
    return cls(**{k: v for k, v in params.items() if v is not None})
