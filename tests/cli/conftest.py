"""Fixtures the command's tests share: a victim of a third-party env (MiniGrid)."""

from __future__ import annotations

from pathlib import Path

import gymnasium as gym
import pytest

MINIGRID = "minigrid:MiniGrid-Empty-5x5-v0"
"""Gymnasium's MODULE:ID form: importing minigrid registers the id."""


@pytest.fixture(scope="session")
def minigrid_dqn(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """An (untrained) SB3 DQN on MiniGrid's 7x7x3 image, as ImgObsWrapper gives it."""
    pytest.importorskip("minigrid")
    from minigrid.wrappers import ImgObsWrapper
    from stable_baselines3 import DQN

    path = tmp_path_factory.mktemp("minigrid") / "dqn.zip"
    env = ImgObsWrapper(gym.make(MINIGRID))
    DQN("MlpPolicy", env, seed=0, device="cpu", learning_starts=0).save(path)
    return path
