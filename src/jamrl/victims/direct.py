"""A network's forward pass as a plain chain of torch calls, without ``nn.Module.__call__``.

At one observation a step, a small MLP victim spends more time in PyTorch's module
machinery (hooks, ``__call__``, ``__getattr__``, one call per layer) than in its
arithmetic: about 100 µs against 45 µs for its three linear layers called directly
(zoo:banana-dqn, this 2-core machine). :func:`direct_forward` builds, for a network made
of layers it knows, the same torch calls on the same tensors (``F.linear`` and ``F.conv2d`` with the
layer's own weights, ``torch.relu``, ...): the outputs are bitwise the
module's. A network with any other layer, a forward or backward hook, or a layer
whose output depends on its mode (dropout, batch norm) gets None, and keeps its module.
"""

from __future__ import annotations

from collections.abc import Callable

import torch
from torch import nn
from torch.nn import functional as F

Forward = Callable[[torch.Tensor], torch.Tensor]


def _hooked(module: nn.Module) -> bool:
    """Whether a hook is registered on ``module`` or globally (a chain would skip it)."""
    own = any(
        getattr(module, name, None)
        for name in (
            "_forward_hooks",
            "_forward_pre_hooks",
            "_backward_hooks",
            "_backward_pre_hooks",
        )
    )
    from torch.nn.modules import module as module_globals

    shared = any(
        getattr(module_globals, name, None)
        for name in (
            "_global_forward_hooks",
            "_global_forward_pre_hooks",
            "_global_backward_hooks",
            "_global_backward_pre_hooks",
        )
    )
    return own or shared


def _layer(module: nn.Module) -> Forward | None:
    """One known layer's forward as a direct call, or None."""
    if type(module) is nn.Linear:
        weight, bias = module.weight, module.bias
        return lambda x: F.linear(x, weight, bias)
    if type(module) is nn.ReLU and not module.inplace:
        return torch.relu
    if type(module) is nn.Tanh:
        return torch.tanh
    if type(module) is nn.Conv2d and module.padding_mode == "zeros":
        conv = module
        kernel, shift = conv.weight, conv.bias
        stride, padding, dilation, groups = conv.stride, conv.padding, conv.dilation, conv.groups
        return lambda x: F.conv2d(x, kernel, shift, stride, padding, dilation, groups)
    if type(module) is nn.Identity:
        return lambda x: x
    if type(module) is nn.Flatten:
        start, end = module.start_dim, module.end_dim
        return lambda x: x.flatten(start, end)
    if type(module) is nn.Sequential:
        steps = [_direct(m) for m in module]
        if any(s is None for s in steps):
            return None
        chain = [s for s in steps if s is not None]

        def run(x: torch.Tensor) -> torch.Tensor:
            for step in chain:
                x = step(x)
            return x

        return run
    return _jamrl_net(module)


def _jamrl_net(module: nn.Module) -> Forward | None:
    """jamrl's own networks (``jamrl.nets``): the A3C policy head, the image Q-network, the
    SB3 image policy's acting half and their Nature CNN, each as its ``forward`` reads."""
    from jamrl import nets

    kind = type(module)
    if kind is nets._NatureCNN:
        cnn, linear = _direct(module.cnn), _direct(module.linear)  # type: ignore[arg-type]
        if cnn is None or linear is None:
            return None
        return lambda x: linear(cnn(x))
    if kind is nets.CnnQ:
        features = _direct(module.features_extractor)  # type: ignore[arg-type]
        q = _direct(module.q_net)  # type: ignore[arg-type]
        if features is None or q is None:
            return None
        return lambda x: q(features(x.permute(0, 3, 1, 2) / 255.0))
    if kind is nets.CnnPolicyLogits:
        extract = _direct(module.features_extractor)  # type: ignore[arg-type]
        action = _direct(module.action_net)  # type: ignore[arg-type]
        if extract is None or action is None:
            return None
        return lambda x: torch.log_softmax(action(extract(x.float() / 255.0)), dim=-1)
    if kind is not nets.PolicyLogits or type(module.model) is not nets.ActorCritic:
        return None
    model: nets.ActorCritic = module.model
    torso, head = _direct(model.torso), _direct(model.policy_head)
    if torso is None or head is None:
        return None
    if model.torso_kind == "cnn":
        return lambda x: head(torso(x.float().permute(0, 3, 1, 2) / 255.0))
    return lambda x: head(torso(x.float()))


def _direct(module: nn.Module) -> Forward | None:
    return None if _hooked(module) else _layer(module)


def direct_forward(module: nn.Module) -> Forward | None:
    """``module``'s forward as direct torch calls, bitwise its own; None where not known.

    Examples:
        >>> import torch
        >>> net = torch.nn.Sequential(torch.nn.Linear(3, 4), torch.nn.ReLU())
        >>> x = torch.randn(2, 3)
        >>> torch.equal(direct_forward(net)(x), net(x))
        True
        >>> direct_forward(torch.nn.Dropout(0.5)) is None
        True
    """
    return _direct(module)
