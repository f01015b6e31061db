"""``jamrl train-adversary``: train a PEPG-ASA adversary and write it as a zoo-style entry.

Writes ``OUT.safetensors`` (theta), ``OUT.json`` (the manifest: kind
``adversary``, victim, env, noise, budget, reward, PEPG settings, seed, wall
time, the command, a curve summary, a held-out comparison with Random at the
same budget, the weights' SHA-256), ``OUT.curve.csv`` and ``OUT.curve.png``.
Use the result with ``--timing pepg --adversary OUT``.
"""

from __future__ import annotations

import os
import platform
import shlex
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import asdict
from pathlib import Path
from typing import Annotated, Any

import typer

from jamrl.adversary.policy import AdversaryError, AdversaryPolicy
from jamrl.adversary.train import REWARDS, CurvePoint, train_adversary, write_curve
from jamrl.noise import NOISES

EVAL_EPISODES = 10
EVAL_SEED = 10_000  # held-out episodes: training draws its own seeds
DEFAULT_WORKERS = min(4, os.cpu_count() or 1)


def compare_with_random(
    env: str,
    victim: str,
    noise: str,
    adversary: AdversaryPolicy,
    budget: int,
    episodes: int = EVAL_EPISODES,
    seed: int = EVAL_SEED,
    n_envs: int = 1,
) -> dict[str, dict[str, Any]]:
    """The victim clean, under Random (H = budget) and under the adversary, same seeds.

    Each entry has ``mean_return``, ``std_return``, ``attack_rate``,
    ``mean_attacks`` and ``episodes``.
    """
    from jamrl.attack import AttackSpec
    from jamrl.evaluate import evaluate
    from jamrl.victims import load_victim

    agent = load_victim(victim)
    specs = {
        "clean": None,
        "random": AttackSpec("random", noise, budget),
        "pepg": AttackSpec("pepg", noise, budget, (("adversary", adversary),)),
    }
    keys = ("mean_return", "std_return", "attack_rate", "mean_attacks", "episodes")
    out = {}
    for name, spec in specs.items():
        r = evaluate(agent, env, spec, episodes=episodes, seed=seed, n_envs=n_envs).to_dict()
        out[name] = {k: r[k] for k in keys}
    return out


def curve_summary(curve: list[CurvePoint]) -> dict[str, Any]:
    """First, last and best (lowest victim return) generation of a learning curve."""
    best = min(curve, key=lambda p: p.env_return)
    return {"first": asdict(curve[0]), "last": asdict(curve[-1]), "best": asdict(best)}


def train_adversary_cmd(
    *,
    env: Annotated[str, typer.Option(help="Gymnasium id, e.g. CartPole-v1 or jamrl/Banana-v0.")],
    victim: Annotated[
        str, typer.Option(help="Victim spec: zoo:NAME, PATH.zip (SB3) or dqn:/ppo:/a2c:PATH.")
    ],
    noise: Annotated[str, typer.Option(help="What to inject: " + ", ".join(NOISES))],
    budget: Annotated[int, typer.Option(help="H: max attacked frames per episode.")] = 40,
    generations: Annotated[int, typer.Option(help="PEPG generations.")] = 30,
    population: Annotated[
        int, typer.Option(help="Symmetric pairs per generation (2x that many adversaries).")
    ] = 16,
    episodes_per_eval: Annotated[
        int,
        typer.Option(help="Episodes each adversary plays per generation (more: less noisy)."),
    ] = 2,
    reward: Annotated[
        str, typer.Option(help="neg-abs: R_adv = -|R_env| (the paper); neg: R_adv = -R_env.")
    ] = "neg-abs",
    seed: Annotated[int, typer.Option(help="Seeds PEPG and the training episodes.")] = 0,
    out: Annotated[
        Path, typer.Option(help="Path prefix: writes OUT.json, .safetensors, .curve.csv/.png.")
    ],
    workers: Annotated[
        int, typer.Option(help="Processes playing each generation's episodes.")
    ] = DEFAULT_WORKERS,
) -> None:
    """Train a black-box PEPG adversary (PEPG-ASA) that times the jamming of a victim."""
    import gymnasium as gym
    from rich.console import Console

    from jamrl.cli import CLIError
    from jamrl.victims import VictimError

    if noise not in NOISES:
        raise CLIError(f"unknown noise {noise!r}; choose one of: {', '.join(NOISES)}")
    checks = (
        (budget >= 1, f"--budget must be >= 1 attacked frame per episode, got {budget}"),
        (generations >= 1, f"--generations must be >= 1, got {generations}"),
        (population >= 1, f"--population must be >= 1 symmetric pair, got {population}"),
        (episodes_per_eval >= 1, f"--episodes-per-eval must be >= 1, got {episodes_per_eval}"),
        (reward in REWARDS, f"unknown --reward {reward!r}; choose one of: {', '.join(REWARDS)}"),
        (workers >= 1, f"--workers must be >= 1, got {workers}"),
    )
    for ok, message in checks:
        if not ok:
            raise CLIError(message)
    try:
        gym.make(env).close()
    except gym.error.Error as exc:
        raise CLIError(f"unknown environment {env!r} ({exc}); `jamrl list` shows jamrl's") from exc
    command = [
        "jamrl", "train-adversary", "--env", env, "--victim", victim, "--noise", noise,
        "--budget", str(budget), "--generations", str(generations),
        "--population", str(population), "--episodes-per-eval", str(episodes_per_eval),
        "--reward", reward, "--seed", str(seed),
        "--out", str(out), "--workers", str(workers),
    ]  # fmt: skip
    err = Console(stderr=True)
    start = time.perf_counter()
    try:
        with _generation_bar(err, generations) as update:
            policy, curve = train_adversary(
                env, victim, noise, budget, generations, population, reward, seed,
                episodes_per_eval=episodes_per_eval, workers=workers, progress=update,
            )  # fmt: skip
    except (VictimError, AdversaryError, ValueError) as exc:
        raise CLIError(str(exc)) from exc
    seconds = time.perf_counter() - start
    err.print(f"trained in {seconds:.0f} s; scoring {EVAL_EPISODES} held-out episodes...")
    scores = compare_with_random(env, victim, noise, policy, budget)
    meta = {
        "kind": "adversary",
        "timing": "pepg",
        "env": env,
        "victim": victim,
        "noise": noise,
        "budget": budget,
        "reward": {"name": reward, "definition": REWARDS[reward]},
        "train": {
            "algorithm": "PEPG, symmetric sampling (Sehnke et al. 2010)",
            "generations": generations,
            "population": population,
            "episodes_per_eval": episodes_per_eval,
            "seed": seed,
            "workers": workers,
            "seconds": round(seconds, 1),
            "command": shlex.join(command),
            "machine": f"{platform.machine()}, {os.cpu_count()} CPU(s)",
        },
        "curve": {**curve_summary(curve), "csv": f"{out.name}.curve.csv"},
        "eval": {"seed": EVAL_SEED, **scores},
    }
    policy.save(out, meta)
    write_curve(curve, out, f"{out.name}: PEPG-ASA vs {victim} on {env}, {noise}, H={budget}")
    p, r = scores["pepg"], scores["random"]
    Console().print(
        f"{out.name}: victim return {p['mean_return']:.2f} ± {p['std_return']:.2f} at "
        f"{100 * p['attack_rate']:.1f}% attacked frames (Random H={budget}: "
        f"{r['mean_return']:.2f} ± {r['std_return']:.2f} at {100 * r['attack_rate']:.1f}%), "
        f"{EVAL_EPISODES} episodes; {generations} generations in {seconds:.0f} s"
    )


@contextmanager
def _generation_bar(console: Any, total: int) -> Iterator[Callable[[CurvePoint], None]]:
    """A rich progress bar on stderr: generations, with the victim's return and attack rate."""
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

    columns = (
        TextColumn("PEPG"),
        BarColumn(),
        MofNCompleteColumn(),
        TextColumn("{task.fields[status]}"),
        TimeElapsedColumn(),
    )
    bar = Progress(*columns, console=console, transient=True)
    task = bar.add_task("generations", total=total, status="")

    def update(p: CurvePoint) -> None:
        status = f"return {p.env_return:.1f}, attacks {100 * p.attack_rate:.1f}%"
        bar.update(task, completed=p.generation, status=status)

    bar.start()
    try:
        yield update
    finally:
        bar.stop()
