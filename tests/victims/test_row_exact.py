"""Tests for jamrl.victims.row_exact: batches that are bitwise their rows alone."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from torch import nn

from jamrl.victims.load import load_victim
from jamrl.victims.row_exact import batchable, row_exact, rows_alone


@pytest.mark.parametrize("name", ["banana-dqn", "banana-a3c", "reacher-dqn", "reacher-a3c"])
def test_the_zoos_mlp_victims_batch_bitwise_as_their_rows(name: str) -> None:
    v = load_victim(f"zoo:{name}")
    rng = np.random.default_rng(0)
    x = rng.normal(size=(48, *v.observation_space.shape)).astype(np.float32)
    act = rows_alone(v, x[:4])
    assert act is not None
    alone = np.concatenate([v.act(x[i : i + 1]) for i in range(len(x))])
    np.testing.assert_array_equal(act(x), alone)
    with row_exact(v.module), v.through_module():
        batch = v.preferences(x)
    assert np.array_equal(batch, np.concatenate([v.preferences(r[None]) for r in x]))
    assert not np.array_equal(v.preferences(x), batch)  # what the plain batch rounds to


def test_a_cnn_victim_is_not_batched() -> None:
    v = load_victim("zoo:donkey-dqn")
    assert not batchable(v.module)
    assert rows_alone(v, np.zeros((4, *v.observation_space.shape), np.float32)) is None


def test_row_exact_gives_every_layer_its_own_forward_back() -> None:
    net = nn.Sequential(nn.Linear(3, 5), nn.ReLU(), nn.Linear(5, 2, bias=False))
    x = torch.randn(6, 3)
    with row_exact(net):
        inside = net(x)
        assert all("forward" in vars(m) for m in net if isinstance(m, nn.Linear))
    assert not any("forward" in vars(m) for m in net)
    torch.testing.assert_close(inside, net(x))


def test_a_victim_that_is_not_a_torch_module_is_not_batched() -> None:
    class Table:
        def preferences(self, x: np.ndarray) -> np.ndarray:
            return x

    assert rows_alone(Table(), np.zeros((4, 2))) is None
