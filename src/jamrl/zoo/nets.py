"""Plain torch networks of the shipped victims, rebuilt from an architecture dict.

Their parameter names match Stable-Baselines3's Q-networks, so an SB3 DQN's
weights load into them directly, and loading needs only safetensors.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import torch
from torch import nn


def mlp(obs_dim: int, hidden: Sequence[int], n_out: int) -> nn.Sequential:
    """``Linear-ReLU`` layers then a linear head: SB3's ``q_net`` layout."""
    layers: list[nn.Module] = []
    last = obs_dim
    for h in hidden:
        layers += [nn.Linear(last, h), nn.ReLU()]
        last = h
    layers.append(nn.Linear(last, n_out))
    return nn.Sequential(*layers)


class _NatureCNN(nn.Module):
    """SB3's Nature CNN (Mnih et al. 2015) torso, same parameter names."""

    def __init__(self, channels: int, height: int, width: int, features_dim: int) -> None:
        super().__init__()
        self.cnn = nn.Sequential(
            nn.Conv2d(channels, 32, kernel_size=8, stride=4),
            nn.ReLU(),
            nn.Conv2d(32, 64, kernel_size=4, stride=2),
            nn.ReLU(),
            nn.Conv2d(64, 64, kernel_size=3, stride=1),
            nn.ReLU(),
            nn.Flatten(),
        )
        with torch.no_grad():
            n_flat = self.cnn(torch.zeros(1, channels, height, width)).shape[1]
        self.linear = nn.Sequential(nn.Linear(n_flat, features_dim), nn.ReLU())

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.linear(self.cnn(x))


class CnnQ(nn.Module):
    """Q-values of a channel-last uint8-valued image batch (pixels in 0..255).

    Scales by 1/255 and moves channels first inside, as SB3's ``CnnPolicy`` does.
    """

    def __init__(self, obs_shape: Sequence[int], n_actions: int, features_dim: int) -> None:
        super().__init__()
        h, w, c = obs_shape
        self.features_extractor = _NatureCNN(c, h, w, features_dim)
        self.q_net = nn.Sequential(nn.Linear(features_dim, n_actions))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        x = x.permute(0, 3, 1, 2) / 255.0
        return self.q_net(self.features_extractor(x))


def build(arch: dict[str, Any]) -> nn.Module:
    """An untrained module of the architecture ``arch`` (a zoo manifest's ``arch``)."""
    kind = arch["kind"]
    if kind == "mlp-q":
        obs_dim = 1
        for d in arch["obs_shape"]:
            obs_dim *= int(d)
        return mlp(obs_dim, arch["hidden"], arch["n_actions"])
    if kind == "cnn-q":
        return CnnQ(arch["obs_shape"], arch["n_actions"], arch["features_dim"])
    raise ValueError(f"unknown architecture kind {kind!r}")
