"""Dict observation spaces: one flat Box per row, attacked key by key.

An env whose observations are a ``gymnasium.spaces.Dict`` runs inside
Gymnasium's ``FlattenObservation`` (``gymnasium.spaces.flatten``: the keys'
entries concatenated in the space's order, a Discrete key one-hot), so every
row's reading is one flat vector, as everywhere else in jamrl. ``DictLayout``
says where each key lies in it: the noise is applied per key, in that key's own
space (its bounds, dtype and spatial axes: the gaussian filter never crosses
keys), and FGSM's gradient flows into the attacked keys only. A victim on the
Dict (an SB3 ``MultiInputPolicy``) unflattens the vector in torch
(``DictLayout.torch_unflatten``) before its policy reads it.

Which keys are jammed: every Box key by default, or the one named ``obs_key``.
Discrete and MultiBinary keys are never jammed (zero-out, blur or a gradient step
mean nothing on a category or a bit): a default attack leaves them untouched,
and naming one is refused. A key of any other kind (``Text``, MiniGrid's ``mission``; a
nested ``Dict`` or ``Tuple``) cannot be flattened: it is refused with the
``FilterObservation`` that drops it (``check_flattenable``).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import gymnasium as gym
import numpy as np
import torch
from gymnasium.wrappers import FlattenObservation

from jamrl.errors import JamrlError
from jamrl.spaces import spatial_axes

__all__ = ["DictLayout", "Key", "flatten_env", "layout_of"]


@dataclass(frozen=True)
class Key:
    """One key of a flattened Dict: its entries ``start:stop`` of the flat vector."""

    name: str
    space: gym.Space[Any]
    start: int
    stop: int

    @property
    def box(self) -> bool:
        return isinstance(self.space, gym.spaces.Box)

    @property
    def shape(self) -> tuple[int, ...]:
        return tuple(self.space.shape or ())

    @property
    def axes(self) -> tuple[int, ...] | None:
        """The key's own spatial axes (None for a vector): the gaussian filter's."""
        return spatial_axes(self.space) if isinstance(self.space, gym.spaces.Box) else None

    def take(self, flat: np.ndarray) -> np.ndarray:
        """The key's readings ``(n, *shape)`` in its own dtype, from a flat batch."""
        return flat[:, self.start : self.stop].reshape(len(flat), *self.shape)


class DictLayout:
    """Where each key of a ``Dict`` space lies in its flattened Box.

    Examples:
        >>> import gymnasium as gym
        >>> space = gym.spaces.Dict({"a": gym.spaces.Box(0, 1, (2,)),
        ...                          "b": gym.spaces.Box(0, 1, (2, 2, 1))})
        >>> [(k.name, k.start, k.stop) for k in DictLayout(space).keys]
        [('a', 0, 2), ('b', 2, 6)]
    """

    def __init__(self, space: gym.spaces.Dict) -> None:
        self.space = space
        check_flattenable(space)  # before flatten_space, which fails on text with no message
        self.flat_space: gym.spaces.Box = gym.spaces.flatten_space(space)  # type: ignore[assignment]
        self.keys: list[Key] = []
        start = 0
        for name, sub in space.spaces.items():
            stop = start + gym.spaces.flatdim(sub)
            self.keys.append(Key(str(name), sub, start, stop))
            start = stop

    @property
    def names(self) -> list[str]:
        return [k.name for k in self.keys]

    def targets(self, obs_key: str | None) -> list[Key]:
        """The keys an attack jams: ``obs_key``, or every Box key; ``JamrlError`` if none."""
        if obs_key is None:
            boxes = [k for k in self.keys if k.box]
            if not boxes:
                raise JamrlError(
                    f"the Dict observation has no Box key to jam (keys: {', '.join(self.names)})"
                )
            return boxes
        by_name = {k.name: k for k in self.keys}
        if obs_key not in by_name:
            raise JamrlError(f"unknown obs key {obs_key!r}; the keys are: {', '.join(self.names)}")
        key = by_name[obs_key]
        if not key.box:
            box_names = [k.name for k in self.keys if k.box]
            what = (
                f"name one of the Box keys ({', '.join(box_names)}), or leave obs_key out to jam "
                "them all"
                if box_names
                else "this Dict has no Box key to jam"
            )
            raise JamrlError(
                f"obs key {obs_key!r} is {key.space}: only Box keys can be jammed "
                f"(zeroing or a gradient step mean nothing on a category or a bit); {what}"
            )
        return [key]

    def torch_unflatten(self, x: torch.Tensor, shapes: dict[str, tuple[int, ...]] | None = None):
        """A flat float batch as the dict of tensors an SB3 policy reads.

        Box and MultiBinary keys are reshaped (to ``shapes[name]`` when it is their
        channel-first transpose, as SB3's ``VecTransposeImage`` saved it); a
        Discrete key becomes its index (SB3 one-hot encodes it again).
        """
        out: dict[str, torch.Tensor] = {}
        for k in self.keys:
            part = x[:, k.start : k.stop]
            if isinstance(k.space, gym.spaces.Discrete):
                out[k.name] = part.argmax(dim=1) + int(k.space.start)
                continue
            part = part.reshape(len(x), *k.shape)
            want = (shapes or {}).get(k.name, k.shape)
            if len(want) == 3 and want != k.shape and want == (k.shape[2], *k.shape[:2]):
                part = part.permute(0, 3, 1, 2)
            out[k.name] = part
        return out


FLAT_KEYS = (gym.spaces.Box, gym.spaces.Discrete, gym.spaces.MultiBinary)
"""The kinds of Dict key jamrl flattens (and jams, the Box keys)."""


def check_flattenable(space: gym.spaces.Dict) -> None:
    """``JamrlError`` naming the first key that is not a Box, Discrete or MultiBinary.

    A text key (``Text``, MiniGrid's ``mission``) cannot be one flat vector, nor can a
    nested ``Dict`` or ``Tuple`` be jammed key by key; the message names the wrapper
    that drops it, with the keys to keep.

    Examples:
        >>> import gymnasium as gym
        >>> check_flattenable(gym.spaces.Dict({"x": gym.spaces.Box(0, 1, (2,)),
        ...                                    "note": gym.spaces.Text(8)}))
        Traceback (most recent call last):
        ...
        jamrl.errors.JamrlError: Dict key 'note' is a Text space: jamrl flattens ...
    """
    bad = [str(k) for k, sub in space.spaces.items() if not isinstance(sub, FLAT_KEYS)]
    if not bad:
        return
    name = bad[0]
    sub = space.spaces[name]
    keep = [str(k) for k in space.spaces if str(k) not in bad]
    kind = type(sub).__name__
    if not kind.endswith("Space"):
        kind += " space"
    if not keep:
        raise JamrlError(
            f"Dict key {name!r} is a {kind}, and so is every other key ({', '.join(bad)}): "
            "jamrl flattens Dict observations of Box, Discrete and MultiBinary keys only; "
            "wrap the env so that it observes a Box"
        )
    listed = ", ".join(f'"{k}"' for k in keep)
    hint = (
        " (MiniGrid's minigrid.wrappers.ImgObsWrapper keeps the image alone)"
        if "image" in keep and type(sub).__name__ == "MissionSpace"
        else ""
    )
    drop = "it" if len(bad) == 1 else "the keys " + ", ".join(map(repr, bad))
    raise JamrlError(
        f"Dict key {name!r} is a {kind}: jamrl flattens Dict observations of Box, Discrete "
        f"and MultiBinary keys only; drop {drop} "
        f"with gymnasium.wrappers.FilterObservation(env, [{listed}]) (jamrl attack --wrapper "
        f"'gymnasium.wrappers:FilterObservation:{{\"filter_keys\": [{listed}]}}'){hint}"
    )


def layout_of(env: Any) -> DictLayout | None:
    """The layout of the flattened Dict ``env`` observes through, or None.

    Found at the outermost ``FlattenObservation`` over a Dict space whose flat
    space is what ``env`` observes (wrappers above it that change no space are fine).
    """
    top = env.observation_space
    while isinstance(env, gym.Wrapper):
        if env.observation_space != top:
            return None
        inner = env.env.observation_space
        if isinstance(env, FlattenObservation) and isinstance(inner, gym.spaces.Dict):
            return DictLayout(inner)
        env = env.env
    return None


def flatten_env(env: gym.Env[Any, Any]) -> gym.Env[Any, Any]:
    """``env`` inside ``FlattenObservation`` when it observes a Dict, else ``env``."""
    if isinstance(env.observation_space, gym.spaces.Dict):
        DictLayout(env.observation_space)  # refuses a key it cannot flatten
        return FlattenObservation(env)
    return env
