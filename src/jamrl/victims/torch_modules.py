"""Torch modules as victims: which kind a module is, CleanRL agents, deterministic actors.

``as_victim(module, kind=..., observation_space=..., action_space=...)`` comes
here first. On a ``Box`` action space a module is a deterministic actor (kind
``"continuous"``: it maps observations to actions). On a ``Discrete`` space a
plain module's outputs could be Q-values or logits, and reading one as the
other changes every timing, so ``kind`` must be given; a CleanRL-style agent
(``get_action_and_value``) is a policy and needs no kind. Inference runs in
eval mode without changing the user's module (``EvalMode``). A module whose
``forward`` returns several things (Tianshou's ``Net`` gives ``(q, state)``) is read
through the one named by ``output=`` (an index or a key: ``pick_output``).
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any

import gymnasium as gym
import numpy as np
import torch
from torch import nn

from jamrl.errors import NonFiniteError, VictimError
from jamrl.preferences import PreferenceKind
from jamrl.victims.direct import direct_forward

__all__ = [
    "CleanRLLogits",
    "ContinuousTorchVictim",
    "EvalMode",
    "QuantileMean",
    "TorchVictim",
    "adapt_module",
    "fails_on",
    "is_cleanrl_agent",
    "pick_output",
]

NO_PREFERENCES = (
    "this victim has continuous actions and no per-action preferences; "
    "use a timing that does not read them (random, always, never, pepg)"
)
NO_GRADIENT = "FGSM needs discrete-action preferences; this victim is continuous"


class EvalMode:
    """Run a block with every given module in eval mode, then give each its own mode back.

    It sets and restores each submodule's ``training`` flag (what dropout and
    batch norm read) without calling ``train``, so a module already in eval mode
    is not touched at all. ``submodules`` defaults to ``module.modules()``; pass
    the list once computed to save walking the tree on every call.

    Examples:
        >>> import torch
        >>> net = torch.nn.Sequential(torch.nn.Dropout(0.5), torch.nn.Linear(2, 1)).train()
        >>> with EvalMode(net):
        ...     net[0].training
        False
        >>> net[0].training
        True
    """

    __slots__ = ("_modules", "_training")

    def __init__(self, module: nn.Module, submodules: list[nn.Module] | None = None) -> None:
        self._modules = list(module.modules()) if submodules is None else submodules
        self._training: list[nn.Module] = []

    def __enter__(self) -> None:
        self._training = [m for m in self._modules if m.training]
        for m in self._training:
            object.__setattr__(m, "training", False)

    def __exit__(self, *exc: object) -> None:
        for m in self._training:
            object.__setattr__(m, "training", True)
        self._training = []


class QuantileMean(nn.Module):
    """QR-DQN's Q-values: its quantile network's output averaged over the quantiles."""

    def __init__(self, quantile_net: nn.Module) -> None:
        super().__init__()
        self.quantile_net = quantile_net

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.quantile_net(x).mean(dim=1)


OutputKey = int | str
"""Which item of a module's tuple / list (an index) or dict (a key) holds its output."""


def _what(out: Any) -> str:
    if isinstance(out, dict):
        return f"a dict with keys {sorted(map(str, out))}"
    if isinstance(out, tuple | list):
        return f"a {type(out).__name__} of {len(out)} items"
    return f"a {type(out).__name__}"


def pick_output(out: Any, output: OutputKey | None) -> torch.Tensor:
    """The tensor in what a module's ``forward`` returned: ``out`` itself (``output=None``),
    or item ``output`` of a tuple, list or dict; ``VictimError`` (one line) otherwise.

    Examples:
        >>> import torch
        >>> q, state = torch.zeros(1, 2), None
        >>> pick_output((q, state), 0).shape  # Tianshou's Net: (q, state)
        torch.Size([1, 2])
    """
    if output is None:
        if isinstance(out, torch.Tensor):
            return out
        hint = "output=0" if isinstance(out, tuple | list) else "output='KEY'"
        raise VictimError(
            f"the module returns {_what(out)}, not one tensor (Tianshou's Net returns "
            f"(q, state)); name the one that holds the outputs with {hint}"
        )
    if isinstance(out, torch.Tensor):
        raise VictimError(
            f"output={output!r} names an item of a tuple or dict, but the module returns one "
            "tensor; leave output out"
        )
    try:
        item = out[output]
    except (KeyError, IndexError, TypeError):
        raise VictimError(
            f"output={output!r} is not in what the module returns ({_what(out)})"
        ) from None
    if not isinstance(item, torch.Tensor):
        raise VictimError(
            f"output={output!r} of the module's {_what(out)} is a {type(item).__name__}, "
            "not a tensor"
        )
    return item


def fails_on(
    what: str, shape: tuple[int, ...], exc: BaseException, probe: str = "one observation"
) -> VictimError:
    """The one-line ``VictimError`` for a module that raised on a probe observation.

    Only the first line of the module's error is kept (a shape mismatch deep in torch
    can run to many), and it says what to check.

    Examples:
        >>> str(fails_on("the module", (4,), RuntimeError("mat1 and mat2")))[:64]
        'the module fails on one observation of shape (4,): RuntimeError:'
    """
    text = str(exc).strip().splitlines()
    first = text[0].strip() if text else "(no message)"
    return VictimError(
        f"{what} fails on {probe} of shape {shape}: {type(exc).__name__}: {first}; "
        f"it must take a float32 batch (n, {', '.join(map(str, shape))}) of the environment's "
        "observations: check that it was built for this environment's observation space"
    )


def is_cleanrl_agent(module: nn.Module) -> bool:
    """A CleanRL-style PPO agent: no ``forward``, a ``get_action_and_value(x, action)``."""
    return callable(getattr(module, "get_action_and_value", None))


def _probe(space: gym.Space[Any], n: int) -> np.ndarray:
    """``n`` seeded observations from ``space`` (normal draws on unbounded axes)."""
    rng = np.random.default_rng(0)
    shape = space.shape or ()
    if not isinstance(space, gym.spaces.Box):
        return np.zeros((n, *shape), np.float32)
    low = np.broadcast_to(space.low, shape).astype(np.float64)
    high = np.broadcast_to(space.high, shape).astype(np.float64)
    bounded = np.isfinite(low) & np.isfinite(high)
    width = np.where(bounded, high - low, 0.0)
    uniform = np.where(bounded, low, 0.0) + width * rng.uniform(size=(n, *shape))
    x = np.clip(np.where(bounded, uniform, rng.normal(size=(n, *shape))), low, high)
    if np.issubdtype(space.dtype, np.integer):
        x = np.floor(x)
    return x.astype(np.float32)


class CleanRLLogits(nn.Module):
    """The action log-probabilities of a CleanRL-style discrete PPO agent, as a module.

    The exact reading asks the agent itself: ``get_action_and_value(x, a)`` for
    every action ``a`` in one batched call, keeping the log-probabilities. When
    ``actor(x)`` (CleanRL's ``ppo.py``) or ``actor(network(x / 255.0))``
    (``ppo_atari.py``) gives the same distribution on probe observations, that
    one forward pass is used instead.

    Args:
        agent: a module with ``get_action_and_value(x, action=None)`` returning
            ``(action, log_prob, entropy, value)``.
        observation_space: the observations it takes.
        n_actions: the size of its ``Discrete`` action space.
    """

    def __init__(self, agent: nn.Module, observation_space: gym.Space[Any], n_actions: int) -> None:
        super().__init__()
        self.agent = agent
        self.n_actions = n_actions
        self.path = "get_action_and_value"
        self._fast: Any = None
        with EvalMode(agent):
            self._pick_path(observation_space)

    def _candidates(self) -> dict[str, Any]:
        actor = getattr(self.agent, "actor", None)
        network = getattr(self.agent, "network", None)
        if not callable(actor):
            return {}
        if not callable(network):
            return {"actor(x)": actor}
        return {
            "actor(network(x / 255.0))": lambda x: actor(network(x / 255.0)),
            "actor(network(x))": lambda x: actor(network(x)),
        }

    def _pick_path(self, space: gym.Space[Any]) -> None:
        x = torch.as_tensor(_probe(space, 8), device=_device(self.agent))
        try:
            with torch.inference_mode():
                exact = self._exact(x)
        except Exception as exc:
            what = "the agent's get_action_and_value(x, action)"
            raise fails_on(what, tuple(space.shape or ()), exc, "observations") from exc
        for name, fn in self._candidates().items():
            try:
                with torch.inference_mode():
                    out = torch.log_softmax(fn(x), dim=-1)
            except Exception:
                continue
            if out.shape == exact.shape and torch.allclose(out, exact, atol=1e-6):
                self.path, self._fast = name, fn
                return

    def _exact(self, x: torch.Tensor) -> torch.Tensor:
        n, d = x.shape[0], self.n_actions
        actions = torch.arange(d, device=x.device).repeat(n)
        get_action_and_value: Any = self.agent.get_action_and_value
        _, log_prob, *_ = get_action_and_value(x.repeat_interleave(d, 0), actions)
        return log_prob.reshape(n, d)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if self.path == "get_action_and_value":
            return self._exact(x)
        return self._fast(x)


def _device(module: nn.Module) -> torch.device:
    return next(iter(module.parameters()), torch.zeros(0)).device


class ContinuousTorchVictim:
    """A deterministic actor (a module mapping observations to actions in a ``Box``).

    It acts, its actions clipped to the action space, and has no per-action
    preferences: timings that read them (``lin``, ``wma``) and FGSM refuse it.

    Examples:
        >>> import gymnasium as gym, numpy as np, torch
        >>> obs, acts = gym.spaces.Box(-1, 1, (3,)), gym.spaces.Box(-2, 2, (1,))
        >>> v = ContinuousTorchVictim(torch.nn.Linear(3, 1), obs, acts)
        >>> v.act(np.zeros((5, 3), np.float32)).shape
        (5, 1)
    """

    kind: PreferenceKind = "continuous"

    def __init__(
        self,
        module: nn.Module,
        observation_space: gym.Space[Any],
        action_space: gym.Space[Any],
        output: OutputKey | None = None,
    ) -> None:
        if not isinstance(action_space, gym.spaces.Box):
            raise VictimError(f"a continuous victim needs a Box action space, got {action_space}")
        self.module = module
        self.output = output
        self._submodules = list(module.modules())
        self.observation_space: gym.Space[Any] = observation_space
        self.action_space: gym.Space[Any] = action_space
        self._box = action_space
        self.device = _device(module)
        self._check_shape()

    def _check_shape(self) -> None:
        """One forward pass on a zero observation: the module gives one action per row."""
        shape = tuple(self.observation_space.shape or ())
        probe = np.zeros((1, *shape), np.float32)
        if isinstance(self.observation_space, gym.spaces.Box):
            probe = np.clip(probe, self.observation_space.low, self.observation_space.high)
        try:
            out = self._forward(probe.astype(np.float32))
        except VictimError:
            raise
        except Exception as exc:
            raise fails_on("the actor", shape, exc) from exc
        want = self._box.shape
        if out.size != int(np.prod(want)):
            raise VictimError(
                f"the actor gives actions of shape {out.shape[1:]} per observation; the "
                f"action space is {self._box}, so it must give shape {want}"
            )

    def _forward(self, obs: np.ndarray) -> np.ndarray:
        with torch.inference_mode(), EvalMode(self.module, self._submodules):
            x = torch.as_tensor(obs, dtype=torch.float32, device=self.device)
            return np.asarray(pick_output(self.module(x), self.output).cpu().numpy())

    def act(self, obs: np.ndarray) -> np.ndarray:
        """The actions of a batch, clipped to the action space; ``NonFiniteError`` on NaN."""
        out = self._forward(obs).reshape(len(obs), *self._box.shape)
        if not np.isfinite(out).all():
            raise NonFiniteError("non-finite actions from the victim: NaN or infinity")
        return np.clip(out, self._box.low, self._box.high)

    def preferences(self, obs: np.ndarray) -> np.ndarray:
        raise VictimError(NO_PREFERENCES)

    def torch_preferences(self, obs: torch.Tensor) -> torch.Tensor:
        raise VictimError(NO_GRADIENT)


def adapt_module(
    module: nn.Module,
    kind: PreferenceKind | None,
    observation_space: gym.Space[Any],
    action_space: gym.Space[Any],
) -> tuple[nn.Module, PreferenceKind]:
    """The module to run and its kind: ``kind`` checked, or read from the action space.

    Box actions: kind ``"continuous"`` (a CleanRL agent's ``actor_mean``).
    Discrete actions: a CleanRL agent is ``"policy"``; a plain module needs ``kind``.
    """
    if kind is not None and kind not in ("q", "policy", "continuous"):
        raise VictimError(f"kind must be 'q', 'policy' or 'continuous', got {kind!r}")
    cleanrl = is_cleanrl_agent(module)
    if isinstance(action_space, gym.spaces.Box):
        if kind not in (None, "continuous"):
            raise VictimError(
                f"kind {kind!r} needs a Discrete action space, the module acts in "
                f"{action_space}; leave kind out (or pass kind='continuous') for an actor"
            )
        if not cleanrl:
            return module, "continuous"
        actor = getattr(module, "actor_mean", None)
        if not isinstance(actor, nn.Module):
            raise VictimError(
                "a CleanRL-style agent on a Box action space needs an actor_mean module "
                "(its deterministic action); pass that actor itself instead"
            )
        return actor, "continuous"
    if not isinstance(action_space, gym.spaces.Discrete):
        raise VictimError(
            f"a torch module victim needs a Discrete or Box action space, got {action_space}"
        )
    if kind == "continuous":
        raise VictimError(
            f"kind 'continuous' needs a Box action space, the module acts in {action_space}; "
            "pass kind='q' (Q-values) or kind='policy' (logits)"
        )
    if cleanrl:
        if kind == "q":
            raise VictimError(
                "a CleanRL-style agent (get_action_and_value) is a policy, not Q-values; "
                "leave kind out or pass kind='policy'"
            )
        return CleanRLLogits(module, observation_space, int(action_space.n)), "policy"
    if kind is None:
        raise VictimError(
            f"a torch module on {action_space} needs its kind: wrap it as "
            "jamrl.as_victim(module, kind='q', observation_space=..., action_space=...) "
            "if it outputs Q-values, or kind='policy' if it outputs logits"
        )
    return module, kind


class TorchVictim:
    """A victim around a ``torch.nn.Module`` mapping observations to preferences.

    Args:
        module: maps a float batch ``(n, *obs_shape)`` to ``(n, n_actions)``.
        kind: ``"q"`` if the outputs are Q-values, ``"policy"`` if logits.
        observation_space: the observations the module expects.
        action_space: a ``Discrete`` space with ``n_actions`` actions.
        obs_transform: optional differentiable map applied to the float batch
            before ``module`` (e.g. SB3's image transpose and scaling).
        output: for a module returning a tuple or dict, the index or key of the
            preferences (``0`` for Tianshou's ``Net``, which returns ``(q, state)``).

    Examples:
        >>> import gymnasium as gym, numpy as np, torch
        >>> net = torch.nn.Linear(4, 2)
        >>> v = TorchVictim(net, "q", gym.spaces.Box(-1, 1, (4,)), gym.spaces.Discrete(2))
        >>> v.act(np.zeros((3, 4), np.float32)).shape
        (3,)
    """

    def __init__(
        self,
        module: nn.Module,
        kind: PreferenceKind,
        observation_space: gym.Space[Any],
        action_space: gym.Space[Any],
        obs_transform: Any = None,
        output: OutputKey | None = None,
    ) -> None:
        if kind not in ("q", "policy"):
            raise VictimError(f"kind must be 'q' or 'policy', got {kind!r}")
        if not isinstance(action_space, gym.spaces.Discrete):
            raise VictimError("a TorchVictim needs a Discrete action space")
        self.module = module  # run in eval mode, its own mode given back (``EvalMode``)
        self._submodules = list(module.modules())
        self._direct = direct_forward(module)  # bitwise the module's, without its machinery
        self.kind: PreferenceKind = kind
        self.observation_space: gym.Space[Any] = observation_space
        self.action_space: gym.Space[Any] = action_space
        self._transform = obs_transform
        self.output = output
        self.device = next(iter(module.parameters()), torch.zeros(0)).device
        self._check_width()

    def _check_width(self) -> None:
        """One forward pass on a zero observation: the module gives one value per action."""
        shape = self.observation_space.shape
        if shape is None:
            return
        probe = np.zeros((1, *shape), np.float32)
        space = self.observation_space
        if isinstance(space, gym.spaces.Box):
            probe = np.clip(probe, space.low, space.high).astype(np.float32)
        try:
            with torch.inference_mode():
                x = torch.as_tensor(probe, dtype=torch.float32, device=self.device)
                out = self.torch_preferences(x)
        except VictimError:
            raise
        except Exception as exc:
            raise fails_on("the module", tuple(shape), exc) from exc
        n = int(self.action_space.n)  # type: ignore[attr-defined]
        if out.dim() != 2 or out.shape[1] != n:
            raise VictimError(
                f"the module gives outputs of shape {tuple(out.shape[1:])} per observation; "
                f"the action space has {n} actions, so it must give {n} values"
            )

    def torch_preferences(self, obs: torch.Tensor) -> torch.Tensor:
        x = obs if self._transform is None else self._transform(obs)
        if self._direct is not None:  # no layer that reads the mode: no EvalMode needed
            out = pick_output(self._direct(x), self.output)
        else:
            with EvalMode(self.module, self._submodules):
                out = pick_output(self.module(x), self.output)
        if self.kind == "policy":
            out = torch.log_softmax(out, dim=-1)
        return out

    def preferences(self, obs: np.ndarray) -> np.ndarray:
        """Preferences of a batch; ``NonFiniteError`` if one is NaN or infinite."""
        with torch.inference_mode():
            x = torch.as_tensor(obs, dtype=torch.float32, device=self.device)
            out = self.torch_preferences(x).cpu().numpy()
        if not np.isfinite(out).all():
            what = "Q-values" if self.kind == "q" else "action logits"
            raise NonFiniteError(f"non-finite {what} from the victim: NaN or infinity")
        return out

    def act(self, obs: np.ndarray) -> np.ndarray:
        return np.asarray(self.preferences(obs).argmax(axis=-1))

    @contextmanager
    def through_module(self) -> Iterator[None]:
        """Within the block, the forward pass goes through ``module`` itself (its layers'
        ``forward``, hooks registered since, as ``jamrl.victims.row_exact`` needs)."""
        direct, self._direct = self._direct, None
        try:
            yield
        finally:
            self._direct = direct
