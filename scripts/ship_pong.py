"""Ship a Pong victim: an rl-zoo3 folder trained by ``python -m rl_zoo3.train``.

    .venv/bin/python scripts/ship_pong.py RUN_DIR [--model rl_model_N_steps.zip]
        [--episodes 30] [--seconds S] [--load TEXT] [--resumes PREVIOUS_DIR]

``--resumes``: the run went on from an earlier shipped model (``rl_zoo3.train -i``);
PREVIOUS_DIR holds that entry's ``jamrl.json`` and ``curve.csv``, whose steps, wall
time and curve this one carries on from.

Copies the run's model (the optimizer state dropped: inference needs none) and its
``PongNoFrameskip-v4/`` hyperparameters into ``src/jamrl/zoo/pong-a2c/``, writes the
learning curve from the run's Monitor files, scores the victim clean through jamrl
(``zoo:pong-a2c``: SB3's AtariWrapper per env, whole games, frame stack 4 as the
victim's own processing) and checks the first seeds against SB3's ``evaluate_policy``
on rl_zoo3's own env, then writes ``jamrl.json``: how it was made and its score.
"""

from __future__ import annotations

import argparse
import csv
import hashlib
import json
import platform
import re
import shutil
from pathlib import Path

import numpy as np
import torch

OUT = Path(__file__).resolve().parents[1] / "src" / "jamrl" / "zoo" / "pong-a2c"
ENV_ID = "PongNoFrameskip-v4"
SEED = 10_000
"""Clean episodes are seeded 10000 + i, as jamrl train's victims are."""


def monitor_curve(run: Path) -> list[tuple[int, float, float]]:
    """(agent steps so far, episode return, wall seconds) over the run's Monitor files."""
    rows = []
    for f in run.glob("*.monitor.csv"):
        with open(f) as fh:
            next(fh)
            rows += [(float(r["t"]), float(r["r"]), int(r["l"])) for r in csv.DictReader(fh)]
    rows.sort()
    frames, out = 0, []
    for t, r, frames_ep in rows:
        frames += frames_ep
        out.append((frames // 4, r, t))  # Monitor counts emulator frames; 4 a step
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("run", type=Path)
    ap.add_argument("--model", default=None)
    ap.add_argument("--episodes", type=int, default=30)
    ap.add_argument("--seconds", type=float, required=True, help="training wall time")
    ap.add_argument("--load", required=True, help="how loaded the machine was while training")
    ap.add_argument("--resumes", type=Path, default=None, help="the earlier entry's folder")
    ap.add_argument("--algo", default="a2c", help="the run's algorithm: ships zoo:pong-ALGO")
    args = ap.parse_args()
    torch.set_num_threads(1)
    from rl_zoo3.utils import ALGOS

    global OUT
    OUT = OUT.with_name(f"pong-{args.algo}")

    model_path = (
        args.run / args.model
        if args.model
        else max(
            args.run.glob("rl_model_*_steps.zip"),
            key=lambda p: int(re.findall(r"\d+", p.name)[0]),
        )
    )
    steps = int(re.findall(r"\d+", model_path.name)[0])
    OUT.mkdir(parents=True, exist_ok=True)
    model = ALGOS[args.algo].load(str(model_path), device="cpu")
    policy = model.policy
    policy.optimizer = policy.optimizer_class(policy.parameters(), lr=7e-4)  # no state
    model.save(str(OUT / f"{ENV_ID}.zip"))
    shutil.copytree(args.run / ENV_ID, OUT / ENV_ID, dirs_exist_ok=True)
    curve = monitor_curve(args.run)
    stages: list[dict[str, object]] = []
    command = (args.run / ENV_ID / "command.txt").read_text().strip()
    seconds, s0 = args.seconds, 0
    if args.resumes is not None:
        before = json.loads((args.resumes / "jamrl.json").read_text())["train"]
        with open(args.resumes / "curve.csv") as fh:
            earlier = [(int(r["agent_steps"]), float(r["episode_return"]),
                        float(r["wall_seconds"])) for r in csv.DictReader(fh)]  # fmt: skip
        s0, t0 = int(before["steps"]), float(before["seconds"])
        curve = earlier + [(s0 + a, r, t0 + t) for a, r, t in curve]
        stages = [*before.get("stages", [{k: before[k] for k in
                  ("command", "steps", "seconds", "load") if k in before}])]  # fmt: skip
        stages.append({"command": command, "steps": steps, "seconds": args.seconds,
                       "load": args.load})  # fmt: skip
        steps, seconds = s0 + steps, t0 + args.seconds
        command = " ; then ".join(str(st["command"]) for st in stages)
    with open(OUT / "curve.csv", "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["agent_steps", "episode_return", "wall_seconds"])
        w.writerows(curve)
    plot(curve, [s0] if args.resumes is not None else [])

    import jamrl
    from jamrl.specs import entry_env, load_victim

    spec = f"rlzoo:{OUT}"
    victim = load_victim(spec)
    clean = jamrl.evaluate(victim, entry_env(spec), None, episodes=args.episodes, seed=SEED,
                           n_envs=4)  # fmt: skip
    parity = [
        [s, evaluate_policy_once(model, s), float(clean.returns[s - SEED])]
        for s in (SEED, SEED + 1)
    ]
    meta = {
        "kind": "victim",
        "format": "rl-zoo3 folder",
        "name": OUT.name,
        "algo": args.algo,
        "env": ENV_ID,
        "model": f"{ENV_ID}.zip",
        "sha256": hashlib.sha256((OUT / f"{ENV_ID}.zip").read_bytes()).hexdigest(),
        "train": {
            "command": command,
            "steps": steps,
            "checkpoint": model_path.name,
            "seconds": seconds,
            "machine": f"{platform.machine()}, 2 cores, {torch_threads(command)} torch "
            "thread(s), no GPU",
            "load": args.load if not stages else "; ".join(str(s["load"]) for s in stages),
            **({"stages": stages} if stages else {}),
            "hyperparameters": f"rl_zoo3's {args.algo}.yml 'atari' entry, as saved in the "
            f"run's {ENV_ID}/config.yml",
            "episodes": len(curve),
            "last_100_mean": float(np.mean([r for _, r, _ in curve[-100:]])) if curve else None,
        },
        "clean": {
            "episodes": clean.episodes,
            "seed": SEED,
            "mean_return": clean.mean_return,
            "std_return": clean.std_return,
            "mean_length": float(clean.lengths.mean()),
            "how": "jamrl.evaluate on rlzoo:<this folder>: whole games, raw score",
        },
        "evaluate_policy_parity": [
            {"seed": s, "evaluate_policy": a, "jamrl": b} for s, a, b in parity
        ],
    }
    (OUT / "jamrl.json").write_text(json.dumps(meta, indent=2) + "\n")
    print(json.dumps(meta["clean"]), json.dumps(meta["evaluate_policy_parity"]))


def torch_threads(command: str) -> str:
    """The ``--num-threads`` of each stage's command, e.g. ``1, then 2``."""
    found = re.findall(r"--num-threads (\d+)", command)
    return ", then ".join(found) if found else "1"


def evaluate_policy_once(model, seed: int) -> float:  # type: ignore[no-untyped-def]
    """SB3's ``evaluate_policy``, one episode on rl_zoo3's own test env for the folder."""
    import contextlib
    import copy
    import io

    from rl_zoo3.utils import create_test_env, get_saved_hyperparams
    from stable_baselines3.common.evaluation import evaluate_policy

    hp, stats = get_saved_hyperparams(str(OUT / ENV_ID), norm_reward=False, test_mode=True)
    with contextlib.redirect_stdout(io.StringIO()):
        venv = create_test_env(ENV_ID, n_envs=1, stats_path=stats, seed=seed, log_dir=None,
                               should_render=False, hyperparams=copy.deepcopy(hp))  # fmt: skip
    returns, _ = evaluate_policy(model, venv, n_eval_episodes=1, deterministic=True,
                                 return_episode_rewards=True)  # fmt: skip
    venv.close()
    return float(returns[0])


def plot(curve: list[tuple[int, float, float]], resumed: list[int]) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    steps = np.array([c[0] for c in curve])
    ret = np.array([c[1] for c in curve])
    k = 20
    smooth = np.convolve(ret, np.ones(k) / k, mode="valid") if len(ret) >= k else ret
    fig, ax = plt.subplots(figsize=(6, 3.2))
    ax.plot(steps, ret, ".", ms=2, alpha=0.3, label="training episode")
    ax.plot(steps[len(steps) - len(smooth) :], smooth, label=f"mean of {k}")
    for at in resumed:
        ax.axvline(at, color="0.5", lw=1, ls="--", label="resumed (rl_zoo3.train -i)")
    ax.set_xlabel("agent steps (4 frames each)")
    ax.set_ylabel("game score")
    ax.set_title(f"{OUT.name}: PongNoFrameskip-v4 (rl_zoo3.train)")
    ax.legend(loc="lower right")
    fig.tight_layout()
    fig.savefig(OUT / "curve.png", dpi=110)


if __name__ == "__main__":
    main()
