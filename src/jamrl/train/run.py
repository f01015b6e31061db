"""``jamrl train``: train a victim, evaluate it clean, and write it as a zoo entry."""

from __future__ import annotations

import csv
import platform
import shlex
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch

from jamrl.evaluate import evaluate
from jamrl.victims import TorchVictim, Victim
from jamrl.zoo import module_from_arch, probe, write_entry

ALGOS = ("dqn", "a3c")
CLEAN_EPISODES = 100
EVAL_SEED = 10_000  # clean-score episodes are seeded apart from training's
PROBE_SEEDS = [0, 1, 2, 3, 4]
ACTION_SETS = {
    "jamrl/ReacherDiscrete-v0": "jamrl.envs.discrete.REACHER_ACTIONS: every torque vector in "
    "{-1, 0, 1}^4, 81 actions, row i = base-3 digits of i (most significant joint first)",
    "jamrl/DonkeyDiscrete-v0": "jamrl.envs.discrete.DONKEY_STEERING: 9 steering values "
    "linspace(-1, 1, 9), fixed throttle",
}


# A3C's per-scenario knobs (fields of jamrl.train.a3c.A3CConfig).
A3C_RECIPES: dict[str, dict[str, Any]] = {
    "jamrl/Banana-v0": {
        "total_steps": 500_000,
        "hidden": (128, 128),
        "lr": 7e-4,
        "entropy_coef": 0.01,
        "gamma": 0.99,
    },
    "jamrl/ReacherDiscrete-v0": {
        "total_steps": 2_000_000,
        "hidden": (256, 256),
        "lr": 5e-4,
        "entropy_coef": 0.01,
        "gamma": 0.95,
        "env_kwargs": {"distance_shaping": 0.3},
    },
    "jamrl/DonkeyDiscrete-v0": {
        "total_steps": 150_000,
        "hidden": (256,),
        "lr": 3e-4,
        "entropy_coef": 0.01,
        "gamma": 0.95,
        "env_kwargs": {"reward_scale": 1.0},
    },
}


def _victim(module: torch.nn.Module, kind: str, env_id: str) -> Victim:
    env = gym.make(env_id)
    try:
        space = env.observation_space
        return TorchVictim(module, kind, space, env.action_space)  # type: ignore[arg-type]
    finally:
        env.close()


def _train(
    env_id: str,
    algo: str,
    steps: int | None,
    seed: int,
    progress: Callable[[int, int], None] | None,
) -> tuple[torch.nn.Module, torch.nn.Module, str, dict[str, Any], list[tuple[int, float]], int]:
    """(module to save, module that acts, preference kind, arch, curve, steps)."""
    if algo == "dqn":
        from jamrl.train.dqn import recipe_for, train_dqn

        total = steps if steps is not None else recipe_for(env_id).steps
        module, arch, curve = train_dqn(env_id, total, seed, progress)
        return module, module, "q", arch, curve, total
    from jamrl.train.a3c import A3CConfig, train_a3c

    recipe: dict[str, Any] = dict(A3C_RECIPES.get(env_id, {}))
    if steps is not None:
        recipe["total_steps"] = steps
    config = A3CConfig(env_id=env_id, seed=seed, **recipe)
    model, a3c_curve = train_a3c(config, progress=progress)
    arch = {**model.arch, "kind": "a3c"}
    curve = [(int(e.global_step), float(e.episode_return)) for e in a3c_curve]
    return model, model.policy, "policy", arch, curve, config.total_steps


def _recipe(env_id: str, algo: str) -> dict[str, Any]:
    """The per-scenario knobs the run used, so its command can be read in full."""
    if algo == "dqn":
        from dataclasses import asdict

        from jamrl.train.dqn import recipe_for

        return asdict(recipe_for(env_id))
    return {
        k: list(v) if isinstance(v, tuple) else v for k, v in A3C_RECIPES.get(env_id, {}).items()
    }


def write_curve(curve: list[tuple[int, float]], out: Path, title: str) -> tuple[Path, Path]:
    """The learning curve as CSV (step, return) and PNG (with a 20-episode mean)."""
    csv_path, png_path = out.with_suffix(".curve.csv"), out.with_suffix(".curve.png")
    with csv_path.open("w", newline="") as f:
        writer = csv.writer(f)
        writer.writerow(["step", "episode_return"])
        writer.writerows(curve)
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 3.5))
    if curve:
        steps, returns = np.array(curve).T
        ax.plot(steps, returns, ".", ms=2, alpha=0.4, label="episode")
        k = min(20, len(returns))
        smooth = np.convolve(returns, np.ones(k) / k, mode="valid")
        ax.plot(steps[k - 1 :], smooth, label=f"mean of {k}")
    ax.set_xlabel("environment steps")
    ax.set_ylabel("training episode return")
    ax.set_title(title)
    ax.legend()
    fig.tight_layout()
    fig.savefig(png_path, dpi=100)
    plt.close(fig)
    return csv_path, png_path


def train_victim(
    env_id: str,
    algo: str,
    out: Path,
    steps: int | None = None,
    seed: int = 0,
    eval_env: str | None = None,
    progress: Callable[[int, int], None] | None = None,
    log: Callable[[str], None] = print,
) -> dict[str, Any]:
    """Train, evaluate over 100 clean episodes, and write ``out``'s zoo files.

    ``out`` is a path prefix: ``out.safetensors``, ``out.json``,
    ``out.curve.csv`` and ``out.curve.png`` are written.
    """
    if algo not in ALGOS:
        raise ValueError(f"unknown algorithm {algo!r}; choose one of: {', '.join(ALGOS)}")
    torch.set_num_threads(1)
    start = time.perf_counter()
    saved, acting, kind, arch, curve, total = _train(env_id, algo, steps, seed, progress)
    seconds = time.perf_counter() - start
    scored_on = eval_env or env_id
    victim = _victim(acting, kind, scored_on)
    log(f"trained in {seconds:.0f} s; scoring {CLEAN_EPISODES} clean episodes on {scored_on}...")
    clean = evaluate(victim, scored_on, None, episodes=CLEAN_EPISODES, seed=EVAL_SEED, n_envs=4)
    command = [
        "jamrl",
        "train",
        "--env",
        env_id,
        "--algo",
        algo,
        "--steps",
        str(total),
        "--seed",
        str(seed),
        "--out",
        str(out),
    ]
    meta: dict[str, Any] = {
        "kind": "victim",
        "env": scored_on,
        "train_env": env_id,
        "algo": algo,
        "arch": arch,
        "action_set": ACTION_SETS.get(env_id, "the environment's own discrete actions"),
        "train": {
            "steps": total,
            "seed": seed,
            "seconds": round(seconds, 1),
            "command": shlex.join(command),
            "machine": f"{platform.machine()}, {torch.get_num_threads()} torch thread(s)",
            "episodes": len(curve),
            "last_100_mean": float(np.mean([r for _, r in curve[-100:]])) if curve else None,
            "recipe": _recipe(env_id, algo),
        },
        "clean": {
            "episodes": clean.episodes,
            "seed": EVAL_SEED,
            "mean": clean.mean_return,
            "std": clean.std_return,
        },
        "probe": probe(scored_on, victim, PROBE_SEEDS),
    }
    out.parent.mkdir(parents=True, exist_ok=True)
    write_entry(out.name, saved, meta, out.parent)
    write_curve(curve, out, f"{out.name}: {algo} on {env_id}")
    return meta


def reload_check(meta: dict[str, Any], state: dict[str, torch.Tensor]) -> bool:
    """Whether a saved entry's weights reproduce its recorded probe actions."""
    module, kind = module_from_arch(meta["arch"], state)
    victim = _victim(module, kind, meta["env"])
    return probe(meta["env"], victim, meta["probe"]["reset_seeds"]) == meta["probe"]
