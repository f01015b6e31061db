"""Tests for jamrl.victims.direct: forward passes without the module machinery."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from torch import nn

from jamrl.nets import ActorCritic, CnnPolicyLogits, CnnQ
from jamrl.victims.direct import direct_forward
from jamrl.victims.load import load_victim


@pytest.mark.parametrize(
    "net",
    [
        nn.Sequential(nn.Linear(6, 8), nn.ReLU(), nn.Linear(8, 8), nn.Tanh(), nn.Linear(8, 3)),
        nn.Sequential(nn.Flatten(), nn.Identity(), nn.Linear(6, 2, bias=False)),
        ActorCritic((6,), 3, (16, 16), "mlp").policy,
        CnnQ((36, 36, 3), 4, 32),
        CnnPolicyLogits((3, 36, 36), 4, 32),
        ActorCritic((36, 36, 3), 3, (32,), "cnn").policy,
    ],
    ids=["mlp", "flatten", "a3c-policy", "cnn-q", "cnn-policy", "a3c-cnn-policy"],
)
def test_a_known_network_runs_bitwise_as_its_module(net: nn.Module) -> None:
    forward = direct_forward(net)
    assert forward is not None
    images = (
        isinstance(net, CnnQ) or getattr(getattr(net, "model", None), "torso_kind", "") == "cnn"
    )
    x = torch.rand(5, 36, 36, 3) * 255 if images else torch.randn(5, 6)
    if isinstance(net, CnnPolicyLogits):
        x = torch.rand(5, 3, 36, 36) * 255
    assert torch.equal(forward(x), net(x))
    assert torch.equal(forward(x[:1]), net(x[:1]))
    x.requires_grad_(True)  # the gradient attacks differentiate through it
    forward(x).sum().backward()
    g = x.grad.clone()
    x.grad = None
    net(x).sum().backward()
    assert torch.equal(g, x.grad)


def test_it_follows_weights_trained_in_place() -> None:
    net = nn.Sequential(nn.Linear(3, 2))
    forward = direct_forward(net)
    assert forward is not None
    with torch.no_grad():
        net[0].weight.add_(1.0)
    x = torch.randn(4, 3)
    assert torch.equal(forward(x), net(x))


@pytest.mark.parametrize(
    "net",
    [
        nn.Sequential(nn.Linear(3, 3), nn.Dropout(0.5)),  # reads the mode
        nn.Sequential(nn.Conv2d(1, 1, 3, padding=1, padding_mode="circular")),
        nn.Sequential(nn.ReLU(inplace=True)),
        nn.LSTM(3, 3),
    ],
)
def test_any_other_network_keeps_its_module(net: nn.Module) -> None:
    assert direct_forward(net) is None


def test_a_hooked_network_keeps_its_module() -> None:
    net = nn.Sequential(nn.Linear(3, 2))
    net[0].register_forward_hook(lambda m, i, o: o * 2)
    assert direct_forward(net) is None


def test_the_zoos_victims_act_as_their_modules_do() -> None:
    """Every victim of the zoo's three scenarios goes direct, its preferences its module's."""
    for name in (
        "banana-dqn",
        "banana-a3c",
        "reacher-dqn",
        "reacher-a3c",
        "donkey-dqn",
        "donkey-a3c",
    ):
        v = load_victim(f"zoo:{name}")
        assert v._direct is not None
        x = np.random.default_rng(0).normal(size=(7, *v.observation_space.shape))
        x = x.astype(np.float32)
        with v.through_module():
            via_module = v.preferences(x)
        assert np.array_equal(v.preferences(x), via_module)
