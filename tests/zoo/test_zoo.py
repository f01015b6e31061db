"""The zoo: every shipped entry matches its hash, loads without pickle, and acts as recorded."""

from __future__ import annotations

import json
import pickle
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import torch

from jamrl import zoo
from jamrl.victims import TorchVictim, VictimError, load_victim
from jamrl.zoo.nets import mlp

VICTIMS = zoo.names("victim")


@pytest.mark.parametrize("name", VICTIMS)
def test_shipped_victim_matches_hash_and_probe(name: str) -> None:
    meta = zoo.manifest(name)
    weights = zoo.ZOO_DIR / f"{name}.safetensors"
    assert zoo.sha256(weights) == meta["sha256"]
    limit = 8_000_000 if len(meta["arch"]["obs_shape"]) == 3 else 1_000_000  # CNN: a few MB
    assert weights.stat().st_size < limit
    victim = load_victim(f"zoo:{name}")
    env = gym.make(meta["env"])
    obs = np.stack([env.reset(seed=s)[0] for s in meta["probe"]["reset_seeds"]])
    assert victim.act(obs).tolist() == meta["probe"]["actions"]
    for key in ("mean", "std", "episodes"):
        assert key in meta["clean"]
    assert meta["clean"]["episodes"] == 100
    assert meta["train"]["command"].startswith("jamrl train ")


def _entry(folder: Path) -> tuple[torch.nn.Module, dict]:
    torch.manual_seed(0)
    module = mlp(4, [8], 2)
    arch = {"kind": "mlp-q", "obs_shape": [4], "n_actions": 2, "hidden": [8]}
    zoo.write_entry("tiny", module, {"kind": "victim", "arch": arch, "env": "CartPole-v1"}, folder)
    return module, arch


def test_write_and_load_round_trip_without_pickle(tmp_path: Path, monkeypatch) -> None:
    module, _ = _entry(tmp_path)
    monkeypatch.setattr(zoo, "ZOO_DIR", tmp_path)

    def no_pickle(*args, **kwargs):
        raise AssertionError("loading a zoo entry must not unpickle")

    monkeypatch.setattr(pickle, "load", no_pickle)
    monkeypatch.setattr(pickle, "loads", no_pickle)
    monkeypatch.setattr(torch, "load", no_pickle)
    victim = zoo.load_zoo_victim("tiny")
    x = np.random.default_rng(0).normal(size=(6, 4)).astype(np.float32)
    with torch.no_grad():
        expected = module(torch.as_tensor(x)).numpy()
    assert isinstance(victim, TorchVictim)
    np.testing.assert_allclose(victim.preferences(x), expected, rtol=1e-6)


def test_tampered_weights_are_refused(tmp_path: Path, monkeypatch) -> None:
    _entry(tmp_path)
    monkeypatch.setattr(zoo, "ZOO_DIR", tmp_path)
    path = tmp_path / "tiny.safetensors"
    data = bytearray(path.read_bytes())
    data[-1] ^= 0xFF
    path.write_bytes(bytes(data))
    with pytest.raises(VictimError, match="hash"):
        zoo.load_zoo_victim("tiny")


def test_unknown_entry_names_the_known_ones(tmp_path: Path, monkeypatch) -> None:
    _entry(tmp_path)
    monkeypatch.setattr(zoo, "ZOO_DIR", tmp_path)
    with pytest.raises(VictimError, match="tiny"):
        load_victim("zoo:nope")


def test_manifest_lists_written_fields(tmp_path: Path) -> None:
    _entry(tmp_path)
    meta = json.loads((tmp_path / "tiny.json").read_text())
    assert meta["name"] == "tiny"
    assert len(meta["sha256"]) == 64


@pytest.mark.parametrize("name", zoo.names("adversary"))
def test_shipped_adversary_loads_and_names_a_shipped_victim(name: str) -> None:
    from jamrl.timing import make_timing

    meta = zoo.manifest(name)
    assert meta["victim"].removeprefix("zoo:") in VICTIMS
    assert zoo.sha256(zoo.ZOO_DIR / meta["weights"]) == meta["sha256"]
    timing = make_timing("pepg", adversary=f"zoo:{name}")
    assert timing.name == "pepg"
    assert meta["train"]["command"].startswith("jamrl train-adversary ")
    assert meta["reward"]["name"] in ("neg-abs", "neg")


def test_an_entry_outside_the_zoo_loads_from_its_manifest_path(tmp_path: Path) -> None:
    module, _ = _entry(tmp_path)
    victim = load_victim(str(tmp_path / "tiny.json"))
    x = np.zeros((2, 4), np.float32)
    with torch.no_grad():
        np.testing.assert_allclose(victim.preferences(x), module(torch.as_tensor(x)).numpy())
    with pytest.raises(VictimError, match="not found"):
        load_victim(str(tmp_path / "missing.json"))
