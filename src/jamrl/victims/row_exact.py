"""A batch of readings through a torch victim, each row bitwise as if it went alone.

A batched forward pass rounds differently from one row at a time: a matrix product
of many rows takes another kernel than a row's vector product, so the Q-values of a
row differ in their last bits (up to 4e-6 on the zoo's victims), and at a near-tie
the greedy action with them. A simulating timing (the oracle) must predict the real
run's actions exactly, and the real run at ``n_envs=1`` feeds one row at a time. So
in :func:`row_exact`, every ``nn.Linear`` multiplies row by row in one batched call
(``torch.baddbmm`` over ``(n, 1, k)`` rows: the one-row kernel, n times), which on
the zoo's MLP victims gives the one-row results to the bit at a fraction of the
calls' cost. Convolutions have no such form (a batched convolution rounds
otherwise), nor do other libraries' layers: :func:`rows_alone` probes a victim on
real readings and answers None where the batch is not bitwise the rows.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from contextlib import contextmanager
from typing import Any

import numpy as np
import torch
from torch import nn

NOT_ROW_EXACT: tuple[type[nn.Module], ...] = (
    nn.modules.conv._ConvNd,
    nn.modules.batchnorm._BatchNorm,
    nn.RNNBase,
    nn.MultiheadAttention,
)
"""Layers whose batch rounds otherwise than its rows (or mixes them): a module that holds
one is not batched."""


def _row_linear(layer: nn.Linear) -> Callable[[torch.Tensor], torch.Tensor]:
    """``layer``'s forward on a ``(n, k)`` batch as n one-row products."""

    def forward(x: torch.Tensor) -> torch.Tensor:
        if x.dim() != 2:
            return nn.functional.linear(x, layer.weight, layer.bias)
        n = x.shape[0]
        weight = layer.weight.t().expand(n, -1, -1)
        if layer.bias is None:
            return torch.bmm(x[:, None, :], weight)[:, 0, :]
        return torch.baddbmm(layer.bias.expand(n, 1, -1), x[:, None, :], weight)[:, 0, :]

    return forward


@contextmanager
def row_exact(module: nn.Module) -> Iterator[None]:
    """Within the block, every ``nn.Linear`` of ``module`` multiplies its batch row by row."""
    linears = [m for m in module.modules() if isinstance(m, nn.Linear)]
    for layer in linears:
        layer.forward = _row_linear(layer)  # type: ignore[method-assign, assignment]
    try:
        yield
    finally:
        for layer in linears:
            del layer.forward


def batchable(module: nn.Module) -> bool:
    """Whether ``module`` holds a linear layer and none of :data:`NOT_ROW_EXACT`."""
    layers = list(module.modules())
    return any(isinstance(m, nn.Linear) for m in layers) and not any(
        isinstance(m, NOT_ROW_EXACT) for m in layers
    )


def rows_alone(victim: Any, probe: np.ndarray) -> Callable[[np.ndarray], np.ndarray] | None:
    """The victim's greedy actions on a batch, each bitwise its one-row action; None if not.

    A ``TorchVictim`` whose module is :func:`batchable` gets a batched ``act`` under
    :func:`row_exact`, kept only if its preferences on ``probe`` (a few readings, two
    at least) equal, bit for bit, those of each row alone. Any other victim: None.
    """
    from jamrl.victims.torch_modules import TorchVictim

    module = getattr(victim, "module", None)
    if type(victim) is not TorchVictim or module is None or len(probe) < 2:
        return None
    if not batchable(module):
        return None

    def preferences(x: np.ndarray) -> np.ndarray:
        with row_exact(module), victim.through_module():
            out: np.ndarray = victim.preferences(x)
        return out

    alone = np.concatenate([victim.preferences(probe[i : i + 1]) for i in range(len(probe))])
    if not np.array_equal(preferences(probe), alone):
        return None
    return lambda x: np.asarray(preferences(x).argmax(axis=-1))
