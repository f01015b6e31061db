"""jamrl.victims.onnx: ONNX victims, plain exports and ML-Agents' layout.

Every model here is a small MLP this file exports itself with ``torch.onnx.export``
(the TorchScript exporter: quick, and the same graph for an MLP). The ML-Agents ones
copy what ``mlagents.trainers.torch_entities`` computes and ``ModelSerializer`` names:
inputs ``obs_0`` / ``action_masks``, the version / memory / shape constants, a
``Multinomial`` sample and the deterministic argmax.
"""

from __future__ import annotations

import importlib.util
import sys
import warnings
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import torch
from torch import nn

from jamrl.attack import AttackSpec
from jamrl.errors import VictimError
from jamrl.evaluation import evaluate
from jamrl.victims import onnx as jonnx
from jamrl.victims.onnx import OnnxVictim, load_onnx, load_onnx_spec

# onnx and onnxruntime are imported by jamrl when a model is loaded, not here at collection.
pytestmark = [
    pytest.mark.skipif(importlib.util.find_spec("onnx") is None, reason="onnx is not installed"),
    pytest.mark.skipif(
        importlib.util.find_spec("onnxruntime") is None, reason="onnxruntime is not installed"
    ),
]

EPSILON = 1e-7  # ML-Agents' distributions.EPSILON


def export(module, args, path, inputs, outputs, dynamic=True):
    axes = {n: {0: "batch"} for n in inputs} if dynamic else None
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        torch.onnx.export(
            module,
            args,
            str(path),
            input_names=inputs,
            output_names=outputs,
            dynamic_axes=axes,
            dynamo=False,
        )
    return path


def mlp(n_in=4, n_out=2, seed=0):
    torch.manual_seed(seed)
    return nn.Sequential(nn.Linear(n_in, 16), nn.Tanh(), nn.Linear(16, n_out))


class MLAgentsDiscrete(nn.Module):
    """ML-Agents' discrete actor: masked branch, Multinomial sample, deterministic argmax."""

    def __init__(self, n_actions=2, memory=0, branches=None):
        super().__init__()
        self.body = mlp(4, n_actions)
        shape = branches or [n_actions]
        self.version_number = nn.Parameter(torch.tensor([3.0]), requires_grad=False)
        self.memory_size_vector = nn.Parameter(torch.tensor([float(memory)]), requires_grad=False)
        self.discrete_shape = nn.Parameter(torch.tensor(shape, dtype=torch.float32), False)

    def log_probs(self, obs, masks):
        raw = torch.softmax(self.body(obs), dim=-1) * masks
        logits = torch.log(raw / raw.sum(dim=-1, keepdim=True) + EPSILON)
        return logits

    def forward(self, obs_0, action_masks):
        probs = torch.softmax(self.log_probs(obs_0, action_masks), dim=-1)
        sample = torch.cat([torch.multinomial(probs, 1)], dim=1)
        greedy = torch.cat([torch.argmax(probs, dim=1, keepdim=True)], dim=1)
        return (
            self.version_number,
            self.memory_size_vector,
            sample,
            self.discrete_shape,
            greedy,
        )


DISCRETE_NAMES = [
    "version_number",
    "memory_size",
    "discrete_actions",
    "discrete_action_output_shape",
    "deterministic_discrete_actions",
]


class MLAgentsContinuous(nn.Module):
    """ML-Agents' continuous actor: a Gaussian sample and its mean, clipped to 3 and over 3."""

    def __init__(self):
        super().__init__()
        self.body = mlp(4, 2)
        self.version_number = nn.Parameter(torch.tensor([3.0]), requires_grad=False)
        self.memory_size_vector = nn.Parameter(torch.tensor([0.0]), requires_grad=False)
        self.continuous_shape = nn.Parameter(torch.tensor([2.0]), requires_grad=False)

    def forward(self, obs_0):
        mu = self.body(obs_0)
        sample = mu + torch.randn_like(mu) * 0.5
        return (
            self.version_number,
            self.memory_size_vector,
            torch.clamp(sample, -3, 3) / 3,
            self.continuous_shape,
            torch.clamp(mu, -3, 3) / 3,
        )


@pytest.fixture(scope="module")
def models(tmp_path_factory) -> dict[str, Path]:
    d = tmp_path_factory.mktemp("onnx")
    x, m = torch.zeros(1, 4), torch.ones(1, 2)
    out = {
        "q": export(mlp(), (x,), d / "q.onnx", ["obs"], ["q_values"]),
        "plain": export(mlp(), (x,), d / "plain.onnx", ["obs"], ["out"]),
        "fixed": export(mlp(), (x,), d / "fixed.onnx", ["obs"], ["logits"], dynamic=False),
        "ml": export(MLAgentsDiscrete(), (x, m), d / "ml.onnx", ["obs_0", "action_masks"],
                     DISCRETE_NAMES),
        "ml_cont": export(MLAgentsContinuous(), (x,), d / "mlc.onnx", ["obs_0"],
                          ["version_number", "memory_size", "continuous_actions",
                           "continuous_action_output_shape", "deterministic_continuous_actions"]),
        "ml_memory": export(MLAgentsDiscrete(memory=8), (x, m), d / "mem.onnx",
                            ["obs_0", "action_masks"], DISCRETE_NAMES),
    }  # fmt: skip

    class TwoOut(nn.Module):
        def __init__(self):
            super().__init__()
            self.q, self.v = mlp(), mlp(4, 1)

        def forward(self, obs):
            return self.q(obs), self.v(obs)

    out["two"] = export(TwoOut(), (x,), d / "two.onnx", ["obs"], ["q_values", "value"])
    return out


X = np.random.default_rng(1).uniform(-2, 2, (7, 4)).astype(np.float32)


def _torch_grad(fn, x):
    t = torch.tensor(x, requires_grad=True)
    fn(t).logsumexp(-1).sum().backward()
    return t.grad.numpy()


def test_a_plain_q_export_is_read_by_its_output_name_through_ort_and_torch(models):
    net = mlp()  # the same seed: the exported weights
    v = load_onnx(models["q"])
    assert (v.kind, v.layout, v.read, v.white_box) == ("q", "plain", "q_values", True)
    assert v.observation_space.shape == (4,) and v.action_space == gym.spaces.Discrete(2)
    with torch.no_grad():
        want = net(torch.as_tensor(X)).numpy()
    np.testing.assert_allclose(v.preferences(X), want, atol=1e-5)
    np.testing.assert_array_equal(v.act(X), want.argmax(1))
    np.testing.assert_allclose(_torch_grad(v.torch_preferences, X), _torch_grad(net, X), atol=1e-5)


def test_a_plain_export_needs_its_kind_in_one_line_or_from_the_spec(models):
    with pytest.raises(VictimError, match=r"cannot tell what its output 'out' holds") as info:
        load_onnx(models["plain"])
    assert "\n" not in str(info.value)
    v = load_onnx_spec(f"policy:{models['plain']}")
    assert v.kind == "policy"
    np.testing.assert_allclose(np.exp(v.preferences(X)).sum(1), 1.0, atol=1e-5)
    assert load_onnx(models["plain"], kind="q").kind == "q"


def test_several_outputs_are_refused_until_one_is_named(models):
    with pytest.raises(VictimError, match=r"2 outputs \['q_values', 'value'\].*output="):
        load_onnx(models["two"])
    by_name, by_index = (
        load_onnx(models["two"], output="q_values"),
        load_onnx(models["two"], output=0),
    )
    np.testing.assert_allclose(by_name.preferences(X), by_index.preferences(X))
    with pytest.raises(VictimError, match="output=2 is not one of"):
        load_onnx(models["two"], output=2)


def test_a_fixed_batch_of_one_runs_row_by_row(models):
    v = load_onnx(models["fixed"])
    assert v.kind == "policy" and v.preferences(X).shape == (7, 2)
    assert v.torch_preferences(torch.as_tensor(X)).shape == (7, 2)


def test_mlagents_discrete_reads_its_names_constants_and_the_probabilities_behind_argmax(models):
    actor = MLAgentsDiscrete()  # same seed, same weights
    v = load_onnx(models["ml"])
    assert (v.layout, v.kind, v.mlagents_version, v.memory_size) == ("mlagents", "policy", 3, 0)
    assert v.action_space == gym.spaces.Discrete(2) and v.white_box
    masks = torch.ones(len(X), 2)
    with torch.no_grad():
        want = torch.log_softmax(actor.log_probs(torch.as_tensor(X), masks), -1).numpy()
        greedy = actor(torch.as_tensor(X), masks)[4].numpy().ravel()
    np.testing.assert_allclose(v.preferences(X), want, atol=1e-5)
    np.testing.assert_array_equal(v.act(X), greedy)
    got = _torch_grad(v.torch_preferences, X)
    np.testing.assert_allclose(got, _torch_grad(lambda t: actor.log_probs(t, masks), X), atol=1e-4)


def test_mlagents_continuous_acts_with_its_deterministic_output(models):
    actor = MLAgentsContinuous()
    v = load_onnx(models["ml_cont"])
    assert v.kind == "continuous" and v.action_space == gym.spaces.Box(-1, 1, (2,), np.float32)
    with torch.no_grad():
        want = actor(torch.as_tensor(X))[4].numpy()
    np.testing.assert_allclose(v.act(X), want, atol=1e-5)
    np.testing.assert_allclose(v.act(X), v.act(X))  # not the sampled continuous_actions
    with pytest.raises(VictimError, match="no per-action preferences"):
        v.preferences(X)
    with pytest.raises(VictimError, match="continuous"):
        v.torch_preferences(torch.as_tensor(X))


def test_what_mlagents_layout_jamrl_does_not_read_is_one_line(models, tmp_path):
    with pytest.raises(VictimError, match=r"recurrent ML-Agents policy \(memory_size 8\)"):
        load_onnx(models["ml_memory"])
    two = export(MLAgentsDiscrete(branches=[1, 1]), (torch.zeros(1, 4), torch.ones(1, 2)),
                 tmp_path / "b.onnx", ["obs_0", "action_masks"], DISCRETE_NAMES)  # fmt: skip
    with pytest.raises(VictimError, match=r"2 discrete action branches \[1, 1\]"):
        load_onnx(two)
    with pytest.raises(VictimError, match="kind 'policy', not 'q'"):
        load_onnx(models["ml"], kind="q")


def test_a_torch_conversion_that_differs_from_ort_is_refused(models, monkeypatch):
    class Off(nn.Module):
        def __init__(self, inner):
            super().__init__()
            self.inner = inner

        def forward(self, *args):
            return self.inner(*args) + 0.01

    real = jonnx._convert
    monkeypatch.setattr(jonnx, "_convert", lambda o, m: (Off(real(o, m)[0]), ""))
    with pytest.raises(VictimError, match=r"differs from ONNX Runtime by 0\.01") as info:
        load_onnx(models["q"])
    assert "\n" not in str(info.value)


def test_without_a_conversion_the_victim_is_black_box_only(models, monkeypatch):
    monkeypatch.setattr(jonnx, "_convert", lambda o, m: (None, "onnx2torch is not importable"))
    v = load_onnx(models["ml"])
    assert not v.white_box
    result = evaluate(v, "CartPole-v1", AttackSpec("lin", "zero", budget=5), episodes=1, seed=0)
    assert len(result.returns) == 1
    with pytest.raises(VictimError, match=r"black-box only.*onnx2torch is not importable"):
        v.torch_preferences(torch.as_tensor(X))


def test_an_onnx_victim_takes_gradient_attacks_on_cartpole(models):
    pytest.importorskip("onnx2torch")
    v = load_onnx(models["ml"], observation_space=gym.make("CartPole-v1").observation_space)
    for noise in ("fgsm", "pgd"):
        result = evaluate(v, "CartPole-v1", AttackSpec("always", noise, budget=5, eps=0.1),
                          episodes=1, seed=0)  # fmt: skip
        assert len(result.returns) == 1 and result.attacks[0] > 0


def test_files_and_spaces_that_do_not_fit_are_one_line(models, tmp_path):
    bad = tmp_path / "bad.onnx"
    bad.write_bytes(b"not a model")
    with pytest.raises(VictimError, match="is not a valid ONNX model"):
        load_onnx(bad)
    with pytest.raises(VictimError, match="not found"):
        load_onnx(tmp_path / "none.onnx")
    with pytest.raises(VictimError, match=r"observations of shape \(4,\).*shape \(3,\)"):
        load_onnx(models["q"], gym.spaces.Box(-1, 1, (3,), np.float32))
    with pytest.raises(VictimError, match="gives 2 preferences"):
        load_onnx(models["q"], action_space=gym.spaces.Discrete(3))


def test_onnx2torch_imports_without_torchvision_and_leaves_none_behind():
    pytest.importorskip("onnx2torch")
    had = "torchvision" in sys.modules
    with jonnx._torchvision_stand_in():
        import onnx2torch  # noqa: F401
    assert ("torchvision" in sys.modules) == had


def test_an_onnx_victim_is_a_victim(models):
    from jamrl.victims.base import Victim

    v = load_onnx(models["q"])
    assert isinstance(v, OnnxVictim) and isinstance(v, Victim)


def test_the_spec_onnx_path_loads_through_load_victim(models):
    from jamrl.victims.load import entry_env, load_victim, parse_victim, victim_fingerprint

    v = load_victim(f"onnx:{models['q']}")
    np.testing.assert_allclose(v.preferences(X), load_onnx(models["q"]).preferences(X))
    assert parse_victim(f"onnx:policy:{models['plain']}").algo == "policy"
    assert load_victim(f"onnx:policy:{models['plain']}").kind == "policy"
    assert entry_env(f"onnx:{models['q']}") is None and victim_fingerprint(f"onnx:{models['q']}")
