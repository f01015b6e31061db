"""Shape helpers that noise patterns and a victim's processing both use."""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np

from jamrl.errors import JamrlError

__all__ = ["MIN_IMAGE_SIDE", "check_jammable", "is_pixel_image", "spatial_axes"]

MIN_IMAGE_SIDE = 16
"""The shortest side of a uint8 Box read as pixels (``is_pixel_image``): smaller grids
(MiniGrid's 7x7x3 symbolic view) hold categories or counts, not brightness."""


def spatial_axes(space: gym.spaces.Box) -> tuple[int, ...] | None:
    """The spatial axes of one observation of ``space`` when nothing else says, or None.

    ``(H, W)`` uint8 images: (0, 1); ``(H, W, C)`` with C <= 4 the smallest: (0, 1);
    ``(C, H, W)`` with C the smallest: (1, 2); other 3-D: (0, 1); vectors: None.
    """
    shape = tuple(space.shape)
    if len(shape) == 2 and space.dtype == np.uint8:
        return (0, 1)
    if len(shape) != 3:
        return None
    if shape[0] < shape[1] and shape[0] < shape[2] and not shape[2] <= 4:
        return (1, 2)
    return (0, 1)


def is_pixel_image(space: gym.Space[Any]) -> bool:
    """Whether ``space`` holds pixels: a uint8 ``Box`` shaped like an image.

    Image-shaped: ``(H, W)``, or 3-D with its channels (or stacked frames) first or last,
    fewer than either spatial side (``spatial_axes`` says which are spatial); and both
    ``H`` and ``W`` at least ``MIN_IMAGE_SIDE`` (16). Anything else, uint8 or not, is
    read in its own units: MiniGrid's symbolic ``(7, 7, 3)`` grid of object, colour and
    state indices is not brightness, though its dtype is uint8.

    Examples:
        >>> import gymnasium as gym, numpy as np
        >>> is_pixel_image(gym.spaces.Box(0, 255, (4, 84, 84), np.uint8))  # Atari stack
        True
        >>> is_pixel_image(gym.spaces.Box(0, 255, (7, 7, 3), np.uint8))  # MiniGrid grid
        False
        >>> is_pixel_image(gym.spaces.Box(0, 1, (80, 80, 3), np.float32))  # not uint8
        False
    """
    if not isinstance(space, gym.spaces.Box) or space.dtype != np.uint8:
        return False
    shape = tuple(space.shape)
    if len(shape) == 2:
        return min(shape) >= MIN_IMAGE_SIDE
    axes = spatial_axes(space) if len(shape) == 3 else None
    if axes is None:
        return False
    (channels,) = (shape[i] for i in range(3) if i not in axes)
    h, w = shape[axes[0]], shape[axes[1]]
    return min(h, w) >= MIN_IMAGE_SIDE and channels < min(h, w)


_WHAT = {
    "Discrete": "a category",
    "MultiDiscrete": "categories",
    "MultiBinary": "bits",
    "Text": "text",
}


def check_jammable(space: gym.Space[Any]) -> None:
    """``JamrlError`` unless an attack can jam observations of ``space``: a ``Box``.

    A ``Dict`` is flattened before it gets here (``jamrl.victims.dict_obs``); anything
    else (a ``Discrete`` cell index, ``MultiBinary`` bits, ``Text``, a ``Tuple``) holds
    no reading a zero-out, a blur or a gradient step means anything on. A clean run
    needs no Box.

    Examples:
        >>> import gymnasium as gym
        >>> check_jammable(gym.spaces.Box(-1, 1, (3,)))
        >>> check_jammable(gym.spaces.Discrete(16))
        Traceback (most recent call last):
        ...
        jamrl.errors.JamrlError: the environment observes Discrete(16) (a category): ...
    """
    if isinstance(space, gym.spaces.Box):
        return
    kind = type(space).__name__
    what = _WHAT.get(kind, f"a {kind} space")
    shown = str(space) if len(str(space)) <= 80 else kind
    flat = kind in ("Discrete", "MultiDiscrete", "MultiBinary", "Tuple")
    view = " (gymnasium.wrappers.FlattenObservation gives it one-hot as a Box)" if flat else ""
    raise JamrlError(
        f"the environment observes {shown} ({what}): jamrl jams Box observations only (and "
        "a Dict's Box keys), since zeroing, blurring or a gradient step mean nothing on "
        f"{what}; run it clean (timing never), or attack a victim trained on a Box view of "
        f"the env{view}"
    )
