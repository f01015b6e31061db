"""Env specs to envs: a Gymnasium id, ``atari:ID``, ``atari-preprocessing:ID`` or ``rlzoo:DIR``."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import gymnasium as gym

from jamrl.envs import register_scenarios


def make_env(env_id: str, **kwargs: Any) -> gym.Env[Any, Any]:
    """``gym.make(env_id, **kwargs)`` with jamrl's scenarios registered.

    ``atari:ID`` is ``jamrl.envs.atari.make_atari(ID)`` (an ALE game inside SB3's
    ``AtariWrapper``), ``atari-preprocessing:ID`` the game inside Gymnasium's
    ``AtariPreprocessing``; ``rlzoo:DIR`` the sensor env of an rl-zoo3 experiment folder
    (``jamrl.envs.rlzoo``).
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
    the folder exists."""
    if env_id.startswith("rlzoo:"):
        return Path(env_id.removeprefix("rlzoo:")).is_dir()
    game = env_id.split(":", 1)[1] if env_id.startswith(ATARI_PREFIXES) else env_id
    register_scenarios()
    if env_id == game and game in gym.registry:
        return True
    return _register_ale() and game in gym.registry and gym.spec(game).entry_point == ALE_ENTRY


ATARI_PREFIXES = ("atari:", "atari-preprocessing:")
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
