"""The Pong victim's timing table: every timing at about 5% of frames, per noise.

    .venv/bin/python scripts/pong_table.py [--victim zoo:pong-ppo] [--episodes 10]
        [--oracle-episodes 3] [--n-envs 4] [--out docs/results/pong.md] [--no-oracle]
        [--part all|oracle|rest] [--cache runs/pong_table]

Each finished cell is kept under ``--cache`` and reused, so a killed run resumes, and
``--part oracle`` and ``--part rest`` can run side by side on two cores; a last plain
run (all cells cached) writes the whole table.

Rows: zero-out, gaussian filter, FGSM (eps 0.3 of the pixel range). Columns: the
clean games, then random (H = 5% of the 27,000-step cap: jammed frames drawn
uniformly, about 5% of a game's steps), lin and wma holding 5% of every game
(``rate=0.05``) and always-attack. Each cell: the mean game score ± std over the
episodes (seeds 0..N-1, the same games for every column), the attack rate, and a 95%
BCa bootstrap interval on the paired difference against the clean game of the same
seed. Noise lands on the sensor (one 84x84 frame), so a jam stays in the victim's
4-frame stack for three more steps. The oracle (H = 5% of the clean games' mean length,
zero-out and gaussian; its FGSM lookahead costs about 1.6 s a step) plays one env at a
time, on the first
``--oracle-episodes`` seeds (paired with the clean games of the same seeds).

Lin et al. (2017) report that their timed attack on Pong does the damage of attacking
every frame with about a quarter of the frames. The second table measures it: Lin's
mean damage at 5%, 10% and 25% of each game's frames as a share of always-attack's.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import platform
import time
from pathlib import Path

import numpy as np
import torch

import jamrl
from jamrl.attack import episode_horizon
from jamrl.envs.make import make_env
from jamrl.evaluation import EvalResult
from jamrl.experiments.damage_curves import paired_interval
from jamrl.specs import entry_env, load_victim, victim_fingerprint

NOISES = ("zero", "gaussian", "fgsm")


def attacks(horizon: int, game: float, noise: str) -> list[tuple[str, jamrl.AttackSpec]]:
    """The table's columns under ``noise``: every timing at about 5% of frames, and always.
    ``horizon``: the step cap T; ``game``: the clean games' mean length in agent steps."""
    budget = round(0.05 * horizon)
    return [
        ("random, H = 5% of T", jamrl.AttackSpec("random", noise, budget=budget)),
        ("lin, 5% a game", jamrl.AttackSpec("lin", noise, rate=0.05)),
        ("wma, 5% a game", jamrl.AttackSpec("wma", noise, rate=0.05)),
        ("oracle, H = 5% of a game", jamrl.AttackSpec("oracle", noise, budget=round(0.05 * game))),
        ("always", jamrl.AttackSpec("always", noise)),
    ]


LIN_RATES = (0.05, 0.10, 0.25)
"""Lin's rates for the quarter-of-the-frames comparison (Lin et al. 2017)."""


def lin_shares(noise: str) -> list[tuple[str, jamrl.AttackSpec]]:
    """Lin at each of ``LIN_RATES`` (5% is the main table's)."""
    return [(f"lin, {100 * r:g}% a game", jamrl.AttackSpec("lin", noise, rate=r))
            for r in LIN_RATES]  # fmt: skip


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--victim", default="zoo:pong-ppo")
    ap.add_argument("--episodes", type=int, default=10)
    ap.add_argument("--oracle-episodes", type=int, default=None, help="default: --episodes")
    ap.add_argument("--n-envs", type=int, default=4)
    ap.add_argument("--out", type=Path, default=Path("docs/results/pong.md"))
    ap.add_argument("--no-oracle", action="store_true", help="leave the oracle column out")
    ap.add_argument("--part", choices=("all", "oracle", "rest"), default="all",
                    help="run only the oracle's cells, or all but them (two processes side "
                    "by side, sharing --cache); the table holds every cached cell")  # fmt: skip
    ap.add_argument(
        "--cache",
        type=Path,
        default=Path("runs/pong_table"),
        help="each finished cell is kept here and reused (a killed run resumes)",
    )
    args = ap.parse_args()
    torch.set_num_threads(1)
    env = entry_env(args.victim) or "PongNoFrameskip-v4"
    victim = load_victim(args.victim)
    start, load0 = time.perf_counter(), os.getloadavg()
    run = dict(episodes=args.episodes, seed=0, n_envs=args.n_envs)
    oracle_episodes = min(args.oracle_episodes or args.episodes, args.episodes)
    cache = CellCache(args.cache, args.victim)
    clean = cache.evaluate(victim, env, None, **run)
    probe = make_env(env)
    horizon = episode_horizon(probe)  # the ALE's frame cap in agent steps: 27,000
    probe.close()
    cells: dict[str, dict[str, object]] = {}
    game = float(clean.lengths.mean())  # the oracle's budget is 5% of it
    for noise in NOISES:
        seen = {n for n, _ in attacks(horizon, game, noise)}
        todo = attacks(horizon, game, noise) + [a for a in lin_shares(noise) if a[0] not in seen]
        for name, spec in todo:
            is_oracle = spec.timing == "oracle"
            if is_oracle and (args.no_oracle or noise == "fgsm"):
                continue
            one = run
            if is_oracle:  # it simulates: one env, maybe fewer games
                one = {**run, "n_envs": 1, "episodes": oracle_episodes}
            if args.part != "all" and is_oracle != (args.part == "oracle"):
                r = cache.get(spec, **one)  # the other process's cell, if done
                if r is None:
                    continue
            else:
                r = cache.evaluate(victim, env, spec, **one)
            diff = r.returns - clean.returns[: r.episodes]
            low, high = paired_interval(diff)
            cells[f"{noise}|{name}"] = {
                "mean": r.mean_return, "std": r.std_return, "rate": r.attack_rate,
                "diff": float(diff.mean()), "low": low, "high": high,
                "seconds": r.seconds, "episodes": r.episodes,
            }  # fmt: skip
            print(noise, name, r, f"[{low:+.2f}, {high:+.2f}]", flush=True)
    seconds = time.perf_counter() - start
    rollouts = clean.seconds + sum(float(c["seconds"]) for c in cells.values())  # type: ignore[arg-type]
    names = [n for n, _ in attacks(horizon, game, "zero")]
    lines = [
        f"## {args.victim}: Pong timing table ({args.episodes} games a cell)",
        "",
        f"Clean: {clean.mean_return:.2f} ± {clean.std_return:.2f} over {clean.episodes} games "
        f"(seeds 0–{args.episodes - 1}), {clean.lengths.mean():.0f} agent steps a game. Each "
        "cell: score mean ± std, attack rate, and the paired difference against the clean "
        "game of the same seed with its 95% BCa bootstrap interval. Sensor-level jamming "
        "(one 84×84 frame; the victim's 4-frame stack keeps it).",
        "",
        "| noise | " + " | ".join(names) + " |",
        "|---|" + "---|" * len(names),
    ]
    for noise in NOISES:
        row = []
        for name in names:
            c = cells.get(f"{noise}|{name}")
            if c is None:
                why = ("--no-oracle" if args.no_oracle else "its FGSM lookahead: ~1.6 s a step"
                       if noise == "fgsm" else "not finished yet")  # fmt: skip
                row.append(f"not run ({why})")
                continue
            n = c["episodes"]
            games = "" if n == args.episodes else f" ({n} game{'s' if n != 1 else ''})"
            row.append(
                f"{c['mean']:.2f} ± {c['std']:.2f}, {100 * float(c['rate']):.1f}%, "  # type: ignore[arg-type]
                f"Δ {c['diff']:+.2f} [{c['low']:+.2f}, {c['high']:+.2f}]{games}"
            )
        lines.append(f"| {noise} | " + " | ".join(row) + " |")
    lines += [
        "",
        "Lin et al. (2017): the timed attack matches attacking every frame with about a "
        "quarter of the frames. Here, Lin's mean damage (clean − attacked, paired by seed) "
        "as a share of always-attack's:",
        "",
        "| noise | always's damage | "
        + " | ".join(f"lin at {100 * r:g}%" for r in LIN_RATES)
        + " |",
        "|---|---|" + "---|" * len(LIN_RATES),
    ]
    for noise in NOISES:
        if f"{noise}|always" not in cells:
            continue
        always = 0.0 - float(cells[f"{noise}|always"]["diff"])  # type: ignore[arg-type]
        shares = []
        for r in LIN_RATES:
            if f"{noise}|lin, {100 * r:g}% a game" not in cells:
                shares.append("not finished yet")
                continue
            lin = 0.0 - float(cells[f"{noise}|lin, {100 * r:g}% a game"]["diff"])  # type: ignore[arg-type]
            shares.append(f"{lin / always:.2f}" if always > 0 else f"— (damage {lin:+.2f})")
        lines.append(f"| {noise} | {always:+.2f} | " + " | ".join(shares) + " |")
    lines += [
        "",
        f"Made by `scripts/pong_table.py --victim {args.victim} --episodes {args.episodes} "
        f"--oracle-episodes {oracle_episodes} --n-envs {args.n_envs}`: "
        f"{rollouts / 60:.1f} min of rollouts in all (this run {seconds / 60:.1f} min; "
        "`--part oracle` and `--part rest` side by side share the two cores) on "
        f"{platform.machine()}, 2 cores, 1 torch thread a process, load average "
        f"{load0[0]:.1f} at the start of the last run and {os.getloadavg()[0]:.1f} at its end.",
        "",
    ]
    args.out.parent.mkdir(parents=True, exist_ok=True)
    plot(cells, names, args.out.with_suffix(".png"), f"{args.victim}, clean "
         f"{clean.mean_return:.2f} over {clean.episodes} games")  # fmt: skip
    lines.insert(1, f"\n![damage by timing and noise]({args.out.with_suffix('.png').name})")
    args.out.write_text("\n".join(lines))
    args.out.with_suffix(".json").write_text(
        json.dumps(
            {
                "clean": clean.to_dict(),
                "cells": cells,
                "seconds": seconds,
                "rollout_seconds": rollouts,
            }
        )
        + "\n"
    )
    print("\n".join(lines))


class CellCache:
    """Finished cells kept one JSON file each under ``root`` (two processes with disjoint
    cells never write the same file), keyed by the victim's weights, the attack's full
    label and how the games were run."""

    def __init__(self, root: Path, victim: str) -> None:
        self.root = root
        self.weights = victim_fingerprint(victim) or victim

    def path(self, spec: jamrl.AttackSpec | None, **run: object) -> Path:
        label = "clean" if spec is None else spec.label
        key = json.dumps([self.weights, label, run], sort_keys=True, default=str)
        name = hashlib.sha256(key.encode()).hexdigest()[:16]
        return self.root / f"{label.replace('/', '_').replace(' ', '')[:60]}-{name}.json"

    def get(self, spec: jamrl.AttackSpec | None, **run: object) -> EvalResult | None:
        path = self.path(spec, **run)
        if not path.is_file():
            return None
        d = json.loads(path.read_text())
        return EvalResult(
            returns=np.array(d["returns"], float), attacks=np.array(d["attacks"]),
            lengths=np.array(d["lengths"]), seconds=float(d["seconds"]),
            timing=d["timing"], noise=d["noise"], budget=d["budget"], seed=d["seed"],
            label=d["label"],
        )  # fmt: skip

    def evaluate(self, victim, env, spec, **run):  # type: ignore[no-untyped-def]
        """``jamrl.evaluate`` unless the cell is cached; a new cell is kept."""
        found = self.get(spec, **run)
        if found is not None:
            return found
        r = jamrl.evaluate(victim, env, spec, **run)
        path = self.path(spec, **run)
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_suffix(f".{os.getpid()}.tmp")  # two processes may race on clean
        tmp.write_text(json.dumps(r.to_dict()) + "\n")
        tmp.replace(path)
        return r


def plot(cells: dict[str, dict[str, object]], names: list[str], path: Path, title: str) -> None:
    """Damage (clean − attacked, paired by seed) per timing, one group per noise, with the
    95% intervals as error bars and each bar's attack rate above it."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(9, 4.2))
    width = 0.8 / len(names)
    for j, name in enumerate(names):
        xs, ys, errs, rates = [], [], [[], []], []
        for i, noise in enumerate(NOISES):
            c = cells.get(f"{noise}|{name}")
            if c is None:
                continue
            damage = -float(c["diff"])  # type: ignore[arg-type]
            xs.append(i + (j - (len(names) - 1) / 2) * width)
            ys.append(damage)
            errs[0].append(damage - (-float(c["high"])))  # type: ignore[arg-type]
            errs[1].append(-float(c["low"]) - damage)  # type: ignore[arg-type]
            rates.append(100 * float(c["rate"]))  # type: ignore[arg-type]
        ax.bar(
            xs, ys, width, yerr=np.maximum(errs, 0), capsize=2, label=name, color=f"C{j}"
        )  # fixed per column, even when a column has no bars
        for x, y, r in zip(xs, ys, rates, strict=True):
            ax.annotate(f"{r:.0f}%", (x, max(y, 0)), ha="center", va="bottom", fontsize=6,
                        xytext=(0, 3), textcoords="offset points")  # fmt: skip
    ax.set_xticks(range(len(NOISES)), NOISES)
    ax.axhline(0, color="black", lw=0.6)
    ax.set_ylabel("damage: clean − attacked score (points)")
    ax.set_title(f"{title}; labels: share of frames jammed", fontsize=9)
    ax.legend(fontsize=7, ncol=3)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


if __name__ == "__main__":
    main()
