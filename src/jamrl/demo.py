"""The demo job: a CartPole DQN (trained once, cached) under every timing x noise."""

from __future__ import annotations

import json
import platform
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from jamrl.attack import AttackSpec
from jamrl.evaluate import evaluate
from jamrl.noise import NOISES
from jamrl.timing import TIMINGS
from jamrl.victims import load_victim

ENV_ID = "CartPole-v1"
TRAIN_SEED = 0


def cartpole_dqn(cache: Path, log: Callable[[str], None] = print) -> Path:
    """Return the cached CartPole DQN, training it first if it is not there.

    A JSON manifest beside the ``.zip`` records how it was made.
    """
    path = cache / "cartpole-dqn.zip"
    if path.is_file():
        return path
    import torch
    from stable_baselines3 import DQN

    from jamrl.train.dqn import DQN_RECIPES

    recipe = DQN_RECIPES[ENV_ID]
    cache.mkdir(parents=True, exist_ok=True)
    log(f"training a CartPole DQN for {recipe.steps} steps (once; cached in {cache})...")
    torch.set_num_threads(1)
    start = time.perf_counter()
    policy_kwargs = {"net_arch": list(recipe.hidden)}
    model = DQN(
        "MlpPolicy",
        ENV_ID,
        seed=TRAIN_SEED,
        device="cpu",
        policy_kwargs=policy_kwargs,
        **recipe.sb3,
    )
    model.learn(recipe.steps)
    seconds = time.perf_counter() - start
    tmp = path.with_suffix(".tmp.zip")
    model.save(tmp)
    tmp.replace(path)
    manifest = {
        "env": ENV_ID,
        "algo": "sb3-dqn",
        "steps": recipe.steps,
        "seed": TRAIN_SEED,
        "hyperparameters": {**recipe.sb3, "net_arch": list(recipe.hidden)},
        "train_seconds": round(seconds, 1),
        "machine": platform.platform(),
    }
    path.with_suffix(".json").write_text(json.dumps(manifest, indent=2))
    return path


def demo_cells() -> list[AttackSpec | None]:
    """The clean baseline, then every attacking timing x every noise."""
    attacking = [t for t in TIMINGS if t not in ("never", "pepg")]  # pepg needs an adversary
    return [None, *(AttackSpec(t, n) for t in attacking for n in NOISES)]


def run_demo(
    cache: Path,
    episodes: int = 10,
    log: Callable[[str], None] = print,
    progress: Callable[[int, int], None] | None = None,
) -> list[dict[str, Any]]:
    """Attack the cached CartPole DQN with every cell; one result dict per cell."""
    victim = load_victim(str(cartpole_dqn(cache, log)))
    cells = demo_cells()
    rows = []
    for i, cell in enumerate(cells):
        result = evaluate(victim, ENV_ID, cell, episodes=episodes, seed=0)
        rows.append(result.to_dict())
        if progress is not None:
            progress(i + 1, len(cells))
    return rows
