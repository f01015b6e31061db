"""jamrl's plain networks take SB3 Q-network weights unchanged and compute the same Q."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import torch
from stable_baselines3 import DQN

from jamrl.nets import CnnQ
from jamrl.nets import build_q as build
from jamrl.train.dqn import export_q_network


class _ImageEnv(gym.Env):
    observation_space = gym.spaces.Box(0, 255, (40, 40, 3), np.uint8)
    action_space = gym.spaces.Discrete(3)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        return self.observation_space.sample(), {}

    def step(self, action):
        return self.observation_space.sample(), 0.0, False, False, {}


def test_mlp_export_matches_sb3_q_values() -> None:
    model = DQN(
        "MlpPolicy", "CartPole-v1", policy_kwargs={"net_arch": [16, 8]}, seed=0, device="cpu"
    )
    module, arch = export_q_network(model)
    assert arch == {"kind": "mlp-q", "obs_shape": [4], "n_actions": 2, "hidden": [16, 8]}
    rebuilt = build(arch)
    rebuilt.load_state_dict(module.state_dict())
    x = torch.as_tensor(np.random.default_rng(0).normal(size=(5, 4)), dtype=torch.float32)
    with torch.no_grad():
        np.testing.assert_allclose(rebuilt(x).numpy(), model.q_net(x).numpy(), rtol=1e-5)


def test_cnn_export_matches_sb3_on_channel_last_images() -> None:
    kwargs = {"net_arch": [], "features_extractor_kwargs": {"features_dim": 32}}
    model = DQN(
        "CnnPolicy", _ImageEnv(), policy_kwargs=kwargs, buffer_size=100, seed=0, device="cpu"
    )
    module, arch = export_q_network(model)
    assert arch["kind"] == "cnn-q" and arch["obs_shape"] == [40, 40, 3]
    assert isinstance(module, CnnQ)
    img = np.random.default_rng(1).integers(0, 256, (4, 40, 40, 3)).astype(np.float32)
    with torch.no_grad():
        ours = module(torch.as_tensor(img)).numpy()
        theirs = model.q_net(torch.as_tensor(img).permute(0, 3, 1, 2)).numpy()
    np.testing.assert_allclose(ours, theirs, rtol=1e-4, atol=1e-6)
