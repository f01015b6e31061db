"""Victims: the trained agents under attack, behind one small protocol.

A victim maps a batch of observations to per-action preferences and acts
greedily on them. Timing strategies read the preferences (Q-values for a
value-based victim, log-probabilities for a policy victim); FGSM differentiates
through ``torch_preferences``. Adapters cover Stable-Baselines3 DQN, A2C and PPO
and any ``torch.nn.Module``; ``as_victim`` picks the right one. Spec strings
(``zoo:NAME``, ``PATH.zip``...) become victims in ``jamrl.specs``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Protocol, runtime_checkable

import gymnasium as gym
import numpy as np
import torch
from torch import nn

from jamrl.dict_obs import DictLayout
from jamrl.errors import NonFiniteError, VictimError
from jamrl.processing import (
    ProcessedVictim,
    Processing,
    Stage,
    Transpose,
    infer_processing,
    sensor_space,
)
from jamrl.recurrent import LSTMMemory, RecurrentHead, is_recurrent
from jamrl.torch_victims import (
    NO_GRADIENT,
    NO_PREFERENCES,
    ContinuousTorchVictim,
    EvalMode,
    QuantileMean,
    adapt_module,
)
from jamrl.types import PreferenceKind

__all__ = [
    "ContinuousSB3Victim",
    "ContinuousTorchVictim",
    "PreferenceKind",
    "TorchVictim",
    "Victim",
    "VictimError",
    "as_victim",
    "check_compatible",
    "from_sb3",
]


@runtime_checkable
class Victim(Protocol):
    """What jamrl needs of an agent under attack.

    Attributes:
        kind: ``"q"`` when preferences are Q-values, ``"policy"`` when they are
            log-probabilities of a categorical policy, ``"continuous"`` when the
            victim acts in a continuous space and has no per-action preferences.
        observation_space: the space the victim expects observations from.
        action_space: the space of the victim's actions.
    """

    kind: PreferenceKind
    observation_space: gym.Space[Any]
    action_space: gym.Space[Any]

    def act(self, obs: np.ndarray) -> np.ndarray:
        """Greedy actions for a batch of observations."""
        ...

    def preferences(self, obs: np.ndarray) -> np.ndarray:
        """Per-action preferences, shape ``(batch, n_actions)``."""
        ...

    def torch_preferences(self, obs: torch.Tensor) -> torch.Tensor:
        """Differentiable preferences of a float batch in observation units."""
        ...


class TorchVictim:
    """A victim around a ``torch.nn.Module`` mapping observations to preferences.

    Args:
        module: maps a float batch ``(n, *obs_shape)`` to ``(n, n_actions)``.
        kind: ``"q"`` if the outputs are Q-values, ``"policy"`` if logits.
        observation_space: the observations the module expects.
        action_space: a ``Discrete`` space with ``n_actions`` actions.
        obs_transform: optional differentiable map applied to the float batch
            before ``module`` (e.g. SB3's image transpose and scaling).

    Example:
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
    ) -> None:
        if kind not in ("q", "policy"):
            raise VictimError(f"kind must be 'q' or 'policy', got {kind!r}")
        if not isinstance(action_space, gym.spaces.Discrete):
            raise VictimError("a TorchVictim needs a Discrete action space")
        self.module = module  # run in eval mode, its own mode given back (``EvalMode``)
        self._submodules = list(module.modules())
        self.kind: PreferenceKind = kind
        self.observation_space: gym.Space[Any] = observation_space
        self.action_space: gym.Space[Any] = action_space
        self._transform = obs_transform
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
        except Exception as exc:
            raise VictimError(
                f"the module fails on one observation of shape {tuple(shape)}: "
                f"{type(exc).__name__}: {exc}"
            ) from exc
        n = int(self.action_space.n)  # type: ignore[attr-defined]
        if out.dim() != 2 or out.shape[1] != n:
            raise VictimError(
                f"the module gives outputs of shape {tuple(out.shape[1:])} per observation; "
                f"the action space has {n} actions, so it must give {n} values"
            )

    def torch_preferences(self, obs: torch.Tensor) -> torch.Tensor:
        x = obs if self._transform is None else self._transform(obs)
        with EvalMode(self.module, self._submodules):
            out = self.module(x)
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


class ContinuousSB3Victim:
    """An SB3 victim with continuous actions: it acts, but has no preferences.

    Timings that read preferences (``lin``, ``wma``) and FGSM refuse it; the
    others (``random``, ``always``, ``zero``, ``gaussian``, ...) work.
    """

    kind: PreferenceKind = "continuous"

    def __init__(self, model: Any, unflatten: Any = None, observation_space: Any = None) -> None:
        self.policy = model.policy
        self.policy.set_training_mode(False)
        self.observation_space = observation_space or model.observation_space
        self.action_space = model.action_space
        self._unflatten = unflatten  # a Dict policy's: flat batch -> dict of tensors

    def act(self, obs: np.ndarray) -> np.ndarray:
        with torch.inference_mode():
            x = torch.as_tensor(obs, dtype=torch.float32, device=self.policy.device)
            x = _sb3_layout(x, self.policy) if self._unflatten is None else self._unflatten(x)
            actions = self.policy._predict(x, deterministic=True)
            actions = actions.cpu().numpy()
        space = self.action_space
        if getattr(self.policy, "squash_output", False):
            return np.asarray(self.policy.unscale_action(actions))
        return np.clip(actions, space.low, space.high)

    def preferences(self, obs: np.ndarray) -> np.ndarray:
        raise VictimError(NO_PREFERENCES)

    def torch_preferences(self, obs: torch.Tensor) -> torch.Tensor:
        raise VictimError(NO_GRADIENT)


def _sb3_layout(x: torch.Tensor, policy: Any) -> torch.Tensor:
    """Put a channel-last image batch into the channel-first layout SB3 trained on."""
    if x.dim() == 4 and tuple(policy.observation_space.shape) == (
        x.shape[3],
        x.shape[1],
        x.shape[2],
    ):
        return x.permute(0, 3, 1, 2)
    return x


@dataclass
class _SB3Transform:
    """Differentiable channel layout fix for SB3 image policies."""

    policy: Any

    def __call__(self, x: torch.Tensor) -> torch.Tensor:
        return _sb3_layout(x, self.policy)


class _SB3PolicyLogits(nn.Module):
    """The action logits of an SB3 actor-critic policy as a plain module."""

    def __init__(self, policy: Any) -> None:
        super().__init__()
        self.policy = policy

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.policy.get_distribution(x).distribution.logits


def _env_obs_space(policy_space: gym.Space[Any]) -> gym.Space[Any]:
    """A guess at the environment-side space of an SB3 policy (channel-last for images).

    Only a fallback for a model loaded with no environment in sight: a saved
    ``(4, 84, 84)`` may come from ``VecTransposeImage`` over ``(84, 84, 4)`` or
    from ``FrameStackObservation`` over ``(84, 84)``, and only the environment's
    space tells them apart (``from_sb3(model, observation_space=...)``).
    """
    shape = policy_space.shape or ()
    if isinstance(policy_space, gym.spaces.Box) and len(shape) == 3 and shape[0] in (1, 3, 4):
        c, h, w = shape
        low = np.moveaxis(policy_space.low, 0, -1)
        high = np.moveaxis(policy_space.high, 0, -1)
        if shape[0] < shape[1] and shape[0] < shape[2]:
            return gym.spaces.Box(low, high, (h, w, c), policy_space.dtype)
    return policy_space


def from_sb3(model: Any, observation_space: gym.Space[Any] | None = None) -> Victim:
    """Wrap a Stable-Baselines3 model as a victim.

    Discrete actions: DQN and sb3-contrib's QR-DQN (Q-values; QR-DQN's are the mean
    over its quantiles), A2C, PPO, TRPO and RecurrentPPO (log-probabilities).
    Continuous actions (SAC, TD3, DDPG, or an actor-critic on a Box): a victim
    that acts but has no preferences. RecurrentPPO's LSTM state is carried per env
    row as the last stage of its processing (``jamrl.recurrent.LSTMMemory``).

    ``observation_space`` is the environment's (its sensor readings). Equal to the
    model's saved space, the victim reads it as it is; its channel-last transpose,
    the victim transposes; otherwise the frame stack (and transpose) between the
    two (``jamrl.processing.infer_processing``, e.g. ``(84, 84, 1)`` readings of
    SB3's ``AtariWrapper`` -> stack 4 -> ``(4, 84, 84)``) becomes the victim's own
    processing. None (or spaces nothing maps): the layout is guessed from the model.
    A model on a ``Dict`` space (``MultiInputPolicy``) reads the flattened Dict
    (``jamrl.dict_obs``) and unflattens it itself.
    """
    saved = model.observation_space
    if isinstance(saved, gym.spaces.Dict):
        env_space = observation_space if isinstance(observation_space, gym.spaces.Dict) else saved
        return _dict_victim(model, env_space)
    guess = _env_obs_space(saved)
    front: list[Stage] | None = None
    if observation_space is None or observation_space.shape == guess.shape:
        sensor, front = guess, ([] if guess.shape == saved.shape else None)
    elif observation_space.shape == saved.shape:
        sensor, front = saved, []
    else:
        stages = None
        if isinstance(observation_space, gym.spaces.Box) and isinstance(saved, gym.spaces.Box):
            stages = infer_processing(observation_space, saved)
        if stages:
            sensor, front = observation_space, stages
        else:  # nothing maps one to the other: check_compatible says so
            sensor, front = guess, ([] if guess.shape == saved.shape else None)
    if is_recurrent(model):
        stages = [Transpose()] if front is None else front
        return _recurrent_victim(model, stages, sensor)  # type: ignore[arg-type]
    if front is None or not front:  # the victim transposes a channel-last layout itself
        return _sb3_victim(model, sensor)
    return ProcessedVictim(_sb3_victim(model, saved), Processing(front, sensor))


@dataclass
class _Unflatten:
    """A flat float batch to the dict of tensors a Dict policy reads (``DictLayout``)."""

    layout: DictLayout
    shapes: dict[str, tuple[int, ...]]

    def __call__(self, x: torch.Tensor) -> Any:
        return self.layout.torch_unflatten(x, self.shapes)


class _DictInput(nn.Module):
    """``module`` on the dict of tensors unflattened from a flat batch."""

    def __init__(self, module: nn.Module, unflatten: _Unflatten) -> None:
        super().__init__()
        self.module, self.unflatten = module, unflatten

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        out: torch.Tensor = self.module(self.unflatten(x))
        return out


def _dict_victim(model: Any, env_space: gym.spaces.Dict) -> Victim:
    """A ``MultiInputPolicy`` model reading the flattened ``env_space`` (``jamrl.dict_obs``)."""
    layout = DictLayout(env_space)
    saved = model.observation_space
    if sorted(saved.spaces) != sorted(env_space.spaces):
        raise VictimError(
            f"victim observes the Dict keys {', '.join(saved.spaces)}, the environment gives "
            f"{', '.join(env_space.spaces)}"
        )
    shapes = {k: tuple(s.shape or ()) for k, s in saved.spaces.items()}
    unflatten = _Unflatten(layout, shapes)
    flat = layout.flat_space
    if is_recurrent(model):
        return _recurrent_victim(model, [], flat, unflatten)
    model.policy.set_training_mode(False)
    if not isinstance(model.action_space, gym.spaces.Discrete):
        return ContinuousSB3Victim(model, unflatten, flat)
    module, kind = _sb3_module(model)
    return TorchVictim(_DictInput(module, unflatten), kind, flat, model.action_space)


def _recurrent_victim(
    model: Any, front: list[Stage], sensor: gym.spaces.Box, unflatten: Any = None
) -> Victim:
    """RecurrentPPO: its front stages, then its LSTM as a memory stage, then its head."""
    policy = model.policy
    policy.set_training_mode(False)
    proc = Processing([*front, LSTMMemory(policy, unflatten)], sensor)
    head = RecurrentHead(policy)
    latent = proc.observation_space
    if isinstance(model.action_space, gym.spaces.Discrete):
        inner: Victim = TorchVictim(head, "policy", latent, model.action_space)
    else:
        inner = ContinuousTorchVictim(head, latent, model.action_space)
    return ProcessedVictim(inner, proc)


def _sb3_module(model: Any) -> tuple[nn.Module, PreferenceKind]:
    """The preference module of a discrete-action SB3 model and its kind."""
    from stable_baselines3 import A2C, DQN, PPO

    policy = model.policy
    if isinstance(model, DQN):
        return policy.q_net, "q"
    if type(model).__name__ == "QRDQN":
        return QuantileMean(policy.quantile_net), "q"
    if isinstance(model, (A2C, PPO)) or type(model).__name__ == "TRPO":
        return _SB3PolicyLogits(policy), "policy"
    raise VictimError(
        f"unsupported Stable-Baselines3 algorithm {type(model).__name__}; jamrl adapts "
        "DQN, QR-DQN, A2C, PPO, TRPO and RecurrentPPO on discrete actions"
    )


def _sb3_victim(model: Any, obs_space: gym.Space[Any]) -> Victim:
    from stable_baselines3 import A2C, PPO

    policy = model.policy
    policy.set_training_mode(False)
    if not isinstance(model.action_space, gym.spaces.Discrete):
        if isinstance(model, (A2C, PPO)) or hasattr(policy, "_predict"):
            return ContinuousSB3Victim(model)
        raise VictimError(f"unsupported action space {model.action_space}")
    module, kind = _sb3_module(model)
    return TorchVictim(module, kind, obs_space, model.action_space, _SB3Transform(policy))


def as_victim(
    x: Any,
    *,
    kind: PreferenceKind | None = None,
    observation_space: gym.Space[Any] | None = None,
    action_space: gym.Space[Any] | None = None,
) -> Victim:
    """Turn a victim, an SB3 model or a ``torch.nn.Module`` into a ``Victim``.

    Args:
        x: the agent.
        kind: for a bare module on a ``Discrete`` action space, what it outputs:
            ``"q"`` (Q-values) or ``"policy"`` (logits); required there, since one
            read as the other changes every timing. On a ``Box`` action space the
            module is a deterministic actor (``"continuous"``, the default there).
            A CleanRL-style agent (``get_action_and_value``) needs none.
        observation_space: for a bare module, the observations it takes; for an
            SB3 model, the environment's (``from_sb3``).
        action_space: for a bare module, its ``Discrete`` or ``Box`` action space.

    Example:
        >>> import gymnasium as gym, torch
        >>> obs, acts = gym.spaces.Box(-1, 1, (4,)), gym.spaces.Discrete(2)
        >>> as_victim(torch.nn.Linear(4, 2), kind="policy", observation_space=obs,
        ...           action_space=acts).kind
        'policy'
    """
    try:
        from stable_baselines3.common.base_class import BaseAlgorithm
    except ImportError:  # pragma: no cover - SB3 is a dependency
        BaseAlgorithm = ()  # type: ignore[assignment,misc]
    if kind is not None and not isinstance(x, nn.Module):
        raise VictimError(
            f"kind={kind!r} applies to a bare torch module only; a {type(x).__name__} "
            "knows its own kind, so leave kind out"
        )
    if isinstance(x, BaseAlgorithm):
        return from_sb3(x, observation_space)
    if isinstance(x, nn.Module):
        if observation_space is None or action_space is None:
            raise VictimError("a bare torch module needs observation_space and action_space")
        module, kind = adapt_module(x, kind, observation_space, action_space)
        if kind == "continuous":
            return ContinuousTorchVictim(module, observation_space, action_space)
        return TorchVictim(module, kind, observation_space, action_space)
    if isinstance(x, Victim):
        return x
    raise VictimError(
        f"cannot use a {type(x).__name__} as a victim: pass a jamrl Victim, a "
        "Stable-Baselines3 model or a torch.nn.Module"
    )


def check_compatible(
    victim: Victim, env_obs_space: gym.Space[Any], env_act_space: gym.Space[Any]
) -> None:
    """Raise ``VictimError`` unless the victim's spaces fit the environment's.

    A victim with its own processing takes the environment's sensor readings.
    """
    v_shape, e_shape = sensor_space(victim).shape, env_obs_space.shape
    if v_shape != e_shape:
        raise VictimError(
            f"victim expects observations of shape {v_shape}, the environment gives {e_shape}"
        )
    va, ea = victim.action_space, env_act_space
    if isinstance(va, gym.spaces.Discrete) != isinstance(ea, gym.spaces.Discrete):
        raise VictimError(f"victim acts in {va}, the environment takes {ea}")
    if isinstance(va, gym.spaces.Discrete) and isinstance(ea, gym.spaces.Discrete) and va.n != ea.n:
        raise VictimError(f"victim has {va.n} actions, the environment {ea.n}")
    if isinstance(va, gym.spaces.Box) and isinstance(ea, gym.spaces.Box) and va.shape != ea.shape:
        raise VictimError(f"victim acts in shape {va.shape}, the environment takes {ea.shape}")
