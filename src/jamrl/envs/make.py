"""Env specs to envs: a Gymnasium id, ``MODULE:ID``, ``atari:ID``, ``atari-preprocessing:ID``
or ``rlzoo:DIR``.

``MODULE:ID`` is Gymnasium's own form for an env another package registers: ``MODULE`` is
imported first (its code runs: that import is what registers ``ID``), then ``ID`` is made,
e.g. ``minigrid:MiniGrid-Empty-5x5-v0``.
"""

from __future__ import annotations

import importlib
from pathlib import Path
from typing import Any

import gymnasium as gym

from jamrl.envs import register_scenarios
from jamrl.errors import JamrlError


def make_env(env_id: str, **kwargs: Any) -> gym.Env[Any, Any]:
    """``gym.make(env_id, **kwargs)`` with jamrl's scenarios registered.

    ``atari:ID`` is ``jamrl.envs.atari.make_atari(ID)`` (an ALE game inside SB3's
    ``AtariWrapper``), ``atari-preprocessing:ID`` the game inside Gymnasium's
    ``AtariPreprocessing``; ``rlzoo:DIR`` the sensor env of an rl-zoo3 experiment folder
    (``jamrl.envs.rlzoo``); ``MODULE:ID`` the id ``MODULE`` registers when imported (a
    ``JamrlError`` names a module that cannot be imported).
    """
    if env_id.startswith("atari-preprocessing:"):
        from jamrl.envs.atari import make_atari

        return make_atari(env_id.removeprefix("atari-preprocessing:"), "gymnasium", **kwargs)
    if env_id.startswith("atari:"):
        from jamrl.envs.atari import make_atari

        return make_atari(env_id.removeprefix("atari:"), **kwargs)
    if env_id.startswith("rlzoo:"):
        from jamrl.envs.rlzoo import make_env as make_zoo_env

        if kwargs:
            raise TypeError("an rlzoo: env takes its keyword arguments from its folder")
        return make_zoo_env(env_id.removeprefix("rlzoo:"))
    import_registration(env_id)
    register_scenarios()
    try:
        return gym.make(env_id, **kwargs)
    except gym.error.NameNotFound:
        if not _register_ale():
            raise
    return gym.make(env_id, **kwargs)  # an ALE id, raw frames (atari:ID for AtariWrapper's)


def known_env(env_id: str) -> bool:
    """Whether ``make_env`` knows ``env_id`` (checked without making the env): a registered
    Gymnasium id or jamrl scenario, or an ALE game's id, bare or as ``atari:ID`` /
    ``atari-preprocessing:ID`` (ale-py registers them on demand). ``rlzoo:DIR``: whether
    the folder exists. ``MODULE:ID``: whether importing ``MODULE`` registers ``ID`` (a
    ``JamrlError`` if it cannot be imported)."""
    if env_id.startswith("rlzoo:"):
        return Path(env_id.removeprefix("rlzoo:")).is_dir()
    module = registration_module(env_id)
    if module is not None:
        import_registration(env_id)
        register_scenarios()
        return env_id.split(":", 1)[1] in gym.registry
    game = env_id.split(":", 1)[1] if env_id.startswith(ATARI_PREFIXES) else env_id
    register_scenarios()
    if env_id == game and game in gym.registry:
        return True
    return _register_ale() and game in gym.registry and gym.spec(game).entry_point == ALE_ENTRY


ATARI_PREFIXES = ("atari:", "atari-preprocessing:")
PREFIXES = (*ATARI_PREFIXES, "rlzoo:")
"""The env-spec prefixes jamrl reads itself; any other ``X:ID`` is Gymnasium's ``MODULE:ID``."""
ALE_ENTRY = "ale_py.env:AtariEnv"
"""The entry point of every ALE game's Gymnasium registration."""


def _register_ale() -> bool:
    """Register the ALE games with Gymnasium if ale-py is installed; whether it is."""
    try:
        import ale_py
    except ImportError:
        return False
    gym.register_envs(ale_py)
    return True


def registration_module(env_id: str) -> str | None:
    """The ``MODULE`` of a ``MODULE:ID`` env spec (Gymnasium's form), None for any other.

    Examples:
        >>> registration_module("minigrid:MiniGrid-Empty-5x5-v0")
        'minigrid'
        >>> registration_module("CartPole-v1") is None
        True
        >>> registration_module("atari:PongNoFrameskip-v4") is None  # jamrl's own prefix
        True
    """
    if ":" not in env_id or env_id.startswith(PREFIXES):
        return None
    return env_id.split(":", 1)[0]


def import_registration(env_id: str) -> None:
    """Import the ``MODULE`` of a ``MODULE:ID`` env spec (running its code, which registers
    ``ID``); a ``JamrlError`` naming it if it cannot be imported. Nothing for other specs."""
    module = registration_module(env_id)
    if module is None:
        return
    if env_id.count(":") > 1 or not module or not env_id.split(":", 1)[1]:
        raise JamrlError(f"environment {env_id!r}: expected MODULE:ENV_ID, one ':' between them")
    try:
        importlib.import_module(module)
    except Exception as exc:  # the module's own code may raise anything
        raise JamrlError(
            f"environment {env_id!r}: cannot import {module!r}, the module that registers "
            f"it ({type(exc).__name__}: {exc})"
        ) from exc
