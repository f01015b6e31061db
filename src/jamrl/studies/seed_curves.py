"""The damage curves on every training seed (``jamrl reproduce --seeds``, beside Table 1's).

Each zoo victim of Table 1 plays the damage curves' cells (``damage_curves.plan``: random
at H = round(r T), lin and wma at ``rate = r`` in every episode) on each of its training
seeds (``seeds.training_seeds``: ``NAME`` and the zoo's ``NAME-sK``), at the rates and
noises of ``SEED_CURVES`` and on the curves' episode seeds, so seed 0's points are the
committed curves' own cells. Per victim x timing x rate the damage of an episode is its
clean twin's return minus its attacked return (same training seed, same episode seed);
the aggregate over (training seed x episode) is the mean and the interquartile mean with
95% stratified-bootstrap intervals (``seeds.seed_rows``), beside each seed's own
mean damage, its interval and its achieved attack rate. ``seeds_curves.png`` draws each
seed's curve and the aggregate's interval.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from jamrl.atomic import atomic_path
from jamrl.experiments.grid import Cell
from jamrl.experiments.store import Store
from jamrl.studies import damage_curves, paper
from jamrl.studies.seeds import (
    SeedRow,
    paired_damage,
    seed_rows,
    seed_victim,
    survivors,
    table_lines,
    training_seeds,
    write_csv,
)

SEED_CURVES = damage_curves.CurvesJob(noises=("zero",), rates=(0.05, 0.10, 0.25), eps=())
"""What every training seed plays: zero-out at 5%, 10% and 25% of frames, 30 episodes a
point (the full curves' 19 points x 6 noises on 3 seeds would be 3 times their run)."""


@dataclass(frozen=True)
class SeedCurves:
    """One victim's curve cells on one training seed."""

    label: str
    seed: int
    clean: Cell
    points: tuple[damage_curves.CurveCell, ...]


def plan(
    job: damage_curves.CurvesJob, seed: int, names: Sequence[str] | None = None
) -> list[SeedCurves]:
    """Every (victim, training seed)'s curve cells, episode seeds from ``seed``."""
    from jamrl.zoo.manifest import read_manifest

    variants = damage_curves.noise_variants(job.noises, job.eps)
    out = []
    for scenario, algo, _ in paper.ROWS:
        label = f"{scenario}-{algo}"
        if label not in job.victims:
            continue
        for k in training_seeds(scenario, algo, names):
            spec = seed_victim(scenario, algo, k)
            env = str(read_manifest(spec, "victim")["env"])
            clean, points = damage_curves.plan(
                {label: (spec, env)}, variants, job.episodes, seed, job.rates
            )
            rated = tuple(p for p in points if p.timing != "always")
            out.append(SeedCurves(label, k, clean[label], rated))
    return out


def land(
    store_path: Path,
    plans: Sequence[SeedCurves],
    play: Callable[[Sequence[Cell]], object],
    log: Callable[[str], None] | None = None,
) -> list[SeedCurves]:
    """``plans`` with every lin / wma point landed on its target share of the frames played
    (``damage_curves.land_rated``: all seeds' points search together)."""
    flat = [q for p in plans for q in p.points]
    landed = iter(damage_curves.land_rated(store_path, flat, play, log))
    return [replace(p, points=tuple(next(landed) for _ in p.points)) for p in plans]


def cells(plans: Sequence[SeedCurves]) -> list[Cell]:
    return [c for p in plans for c in (p.clean, *(q.cell for q in p.points))]


def aggregate(store: Store, plans: Sequence[SeedCurves]) -> list[SeedRow]:
    """Per victim x noise x timing x rate: the aggregate row over the training seeds that
    played it, then one row per seed (``SeedRow``; ``row`` is ``victim · rate``)."""
    groups: dict[tuple[str, str, str, float], list[tuple[int, np.ndarray, float]]] = {}
    for p in plans:
        for q in p.points:
            damage, rate = paired_damage(store, p.clean, q.cell)
            if damage:
                key = (p.label, q.noise, q.timing, q.target_rate)
                groups.setdefault(key, []).append((p.seed, np.array(list(damage.values())), rate))
    out: list[SeedRow] = []
    for (label, noise, timing, target), per_seed in groups.items():
        out += seed_rows(f"{label} · {100 * target:g}%", timing, noise, per_seed)
    return out


def markdown(rows: Sequence[SeedRow], plans: Sequence[SeedCurves], cpu_seconds: float) -> str:
    """The page's section: the table, the strongest timing seed by seed, the figure."""
    seeds = sorted({p.seed for p in plans})
    episodes = sorted({p.clean.episodes for p in plans})
    rates = sorted({q.target_rate for p in plans for q in p.points})
    return "\n".join([
        "## The damage curves across training seeds",
        "",
        f"Zero-out at {', '.join(f'{100 * r:g}%' for r in rates)} of frames on "
        f"every training seed ({', '.join(map(str, seeds))}), {'/'.join(map(str, episodes))} "
        "episodes a point on the curves' episode seeds: random at H = round(r·T), lin and "
        "wma at `rate = r` in every episode, a point more than a point off r over the frames "
        "its episodes played landed on it (played again at the per-episode rate that lands "
        "it, as the curves are). The attacked episodes of the seeds other than 0 "
        f"took {cpu_seconds:,.0f} s of worker CPU time. Rows: victim · target rate; the rate "
        "column is the one achieved (attacked frames ÷ frames played).",
        "",
        *table_lines(rows),
        "",
        "Which timing does the most damage at each rate, seed by seed:",
        "",
        "| victim · rate · noise | strongest timing |",
        "|---|---|",
        *survivors(rows),
        "",
        "![the damage curves on every training seed](seeds_curves.png)",
        "",
    ])  # fmt: skip


def plot(rows: Sequence[SeedRow], path: Path) -> Path:
    """One panel a victim: each seed's damage against its achieved rate (thin), and the
    aggregate's mean with its stratified-bootstrap interval (thick, with bars)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    victims = list(dict.fromkeys(r.row.split(" · ")[0] for r in rows))
    cols = 3
    fig, axes = plt.subplots(
        -(-len(victims) // cols), cols, figsize=(4.2 * cols, 3.0 * -(-len(victims) // cols)),
        squeeze=False,
    )  # fmt: skip
    colours = {"random": "tab:gray", "lin": "tab:blue", "wma": "tab:orange"}
    for ax, victim in zip(axes.flat, victims, strict=False):
        mine = [r for r in rows if r.row.split(" · ")[0] == victim]
        for timing, colour in colours.items():
            of = [r for r in mine if r.timing == timing]
            for seed in dict.fromkeys(r.seed for r in of):
                pts = sorted((r for r in of if r.seed == seed), key=lambda r: r.attack_rate)
                x = [100 * r.attack_rate for r in pts]
                y = [r.damage for r in pts]
                if seed.startswith("all"):
                    err = [
                        [r.damage - r.damage_low for r in pts],
                        [r.damage_high - r.damage for r in pts],
                    ]
                    ax.errorbar(x, y, yerr=err, color=colour, lw=2, capsize=3,
                                label=f"{timing} (all seeds)")  # fmt: skip
                else:
                    ax.plot(x, y, color=colour, lw=0.8, alpha=0.6, marker=".")
        ax.axhline(0, color="black", lw=0.5)
        seeds = sorted({r.seed for r in mine if not r.seed.startswith("all")}, key=int)
        each = sorted({r.episodes for r in mine if not r.seed.startswith("all")})
        noises = ", ".join(dict.fromkeys(r.noise for r in mine))
        ax.set_title(
            f"{victim} · {noises} · seeds {', '.join(seeds)} · "
            f"{'/'.join(map(str, each))} episodes each",
            fontsize=8,
        )
        ax.set_xlabel("frames jammed (%)", fontsize=8)
        ax.set_ylabel("damage (clean − attacked)", fontsize=8)
        ax.tick_params(labelsize=7)
    for ax in list(axes.flat)[len(victims) :]:
        ax.axis("off")
    handles, labels = axes.flat[0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="lower center", ncol=3, fontsize=8)
    fig.suptitle(
        "Damage against the attack rate achieved (attacked frames ÷ frames played) on every "
        "training seed:\nthin, one seed; thick, the mean over (seed × episode) with its 95% "
        "stratified-bootstrap interval",
        fontsize=9,
    )
    fig.tight_layout(rect=(0, 0.05, 1, 0.95))
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=110, format="png")
    plt.close(fig)
    return path


def write(store: Store, plans: Sequence[SeedCurves], out: Path) -> tuple[dict[str, Path], str]:
    """``seeds_curves.csv`` and ``.png`` from the stored episodes, and the markdown section
    ``seeds.md`` ends with."""
    rows = aggregate(store, plans)
    others = [c for p in plans if p.seed != 0 for c in (q.cell for q in p.points)]
    cpu = sum(e.cpu_seconds for c in others for e in store.episodes(c))
    files = {
        "seeds_curves_csv": write_csv(rows, out / "seeds_curves.csv"),
        "seeds_curves_png": plot(rows, out / "seeds_curves.png"),
    }
    return files, markdown(rows, plans, cpu)
