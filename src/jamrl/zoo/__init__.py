"""The zoo: shipped victims (and later adversaries) as safetensors + a JSON manifest.

Each entry ``NAME`` is two files in this folder: ``NAME.safetensors`` (weights)
and ``NAME.json`` (env, algorithm, architecture, action set, training command,
seed and wall time, clean score over 100 episodes, the weights' SHA-256 and a
few probe observations with the actions the victim took on them). Loading
never unpickles anything. ``--victim zoo:NAME`` works wherever a victim does.
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch

from jamrl.victims import TorchVictim, Victim, VictimError

ZOO_DIR = Path(__file__).parent


def sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def names(kind: str | None = None) -> list[str]:
    """Names of the zoo's entries (optionally only victims or adversaries)."""
    out = []
    for path in sorted(ZOO_DIR.glob("*.json")):
        if kind is None or json.loads(path.read_text()).get("kind", "victim") == kind:
            out.append(path.stem)
    return out


def manifest(name: str, folder: Path | None = None) -> dict[str, Any]:
    """The manifest of entry ``name``; ``VictimError`` if there is none."""
    path = (folder or ZOO_DIR) / f"{name}.json"
    if not path.is_file():
        known = ", ".join(names()) or "none yet"
        raise VictimError(f"no zoo entry {name!r}; the zoo has: {known}")
    return dict(json.loads(path.read_text()))


def _weights(
    name: str, meta: dict[str, Any], folder: Path | None = None
) -> dict[str, torch.Tensor]:
    from safetensors.torch import load_file

    path = (folder or ZOO_DIR) / f"{name}.safetensors"
    if not path.is_file():
        raise VictimError(f"zoo entry {name!r} has no weights file {path.name}")
    if sha256(path) != meta["sha256"]:
        raise VictimError(f"zoo entry {name!r}: {path.name} does not match its recorded hash")
    return load_file(str(path))


def _observation_space(arch: dict[str, Any]) -> gym.spaces.Box:
    shape = tuple(int(d) for d in arch["obs_shape"])
    if len(shape) == 3:
        return gym.spaces.Box(0, 255, shape, np.uint8)
    return gym.spaces.Box(-np.inf, np.inf, shape, np.float32)


def module_from_arch(
    arch: dict[str, Any], state: dict[str, torch.Tensor]
) -> tuple[torch.nn.Module, str]:
    """The victim's network with ``state`` loaded, and its preference kind."""
    if arch["kind"] == "a3c":
        from jamrl.train.a3c import ActorCritic

        model = ActorCritic.from_arch(arch)
        model.load_state_dict(state)
        return model.policy.eval(), "policy"
    from jamrl.zoo.nets import build

    module = build(arch)
    module.load_state_dict(state)
    return module.eval(), "q"


def load_zoo_victim(name: str, folder: Path | None = None) -> Victim:
    """Load victim ``name`` from the zoo, or from ``folder`` (weights checked against their hash).

    ``folder`` holds entries written by ``jamrl train --out FOLDER/NAME``.
    """
    meta = manifest(name, folder)
    arch = meta["arch"]
    module, kind = module_from_arch(arch, _weights(name, meta, folder))
    action_space = gym.spaces.Discrete(int(arch["n_actions"]))
    return TorchVictim(module, kind, _observation_space(arch), action_space)  # type: ignore[arg-type]


def probe(env_id: str, victim: Victim, seeds: list[int]) -> dict[str, Any]:
    """Observations after ``reset(seed)`` and the victim's actions on them."""
    env = gym.make(env_id)
    obs = np.stack([env.reset(seed=s)[0] for s in seeds])
    env.close()
    return {
        "reset_seeds": seeds,
        "obs_sha256": hashlib.sha256(np.ascontiguousarray(obs).tobytes()).hexdigest(),
        "actions": victim.act(obs).tolist(),
    }


def write_entry(
    name: str, module: torch.nn.Module, meta: dict[str, Any], folder: Path = ZOO_DIR
) -> Path:
    """Save ``module``'s weights and ``meta`` (with the weights' hash) as a zoo entry."""
    from safetensors.torch import save_file

    folder.mkdir(parents=True, exist_ok=True)
    weights = folder / f"{name}.safetensors"
    state = {k: v.detach().contiguous() for k, v in module.state_dict().items()}
    save_file(state, str(weights))
    meta = {**meta, "name": name, "sha256": sha256(weights)}
    path = folder / f"{name}.json"
    path.write_text(json.dumps(meta, indent=2) + "\n")
    return path
