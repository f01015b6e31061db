"""Damage against attack rate: every timing at matched rates, with labelled intervals.

A threshold (beta) means different attack rates on different victims, so Table 1's
fixed beta compares 0% of frames against 100%. Here each timing is held to the same
*rates* instead (DESIGN.md, "Comparing timings fairly"):

* ``random`` at rate r jams ``H = round(r T)`` frames an episode (T the step limit);
* ``lin`` and ``wma`` jam ``round(r T)`` frames of *every* episode (their ``rate``
  parameter, ``rate_over = "episode"``): the frames whose potential ranks highest so
  far, so each point lands on its target in every full-length episode;
* ``always`` is the 100% end point.

A lin / wma point whose episodes jam a share of the frames they played more than a
point off its target (an episode the jamming ends early leaves saved frames unspent)
is played again at the per-episode rate that lands it (``rate_landing``; the csv's
``episode_rate``).

Each point is plotted at the rate its episodes achieved. FGSM's eps is an axis
(``FGSM_EPS``): at eps = 0.3 it flips most actions on any frame, so timing matters
only at smaller eps. Every point plays the clean baseline's episodes (the same seeds),
so each attacked episode has a clean twin. Two intervals, each said for what it is
(``experiments.stats.interval``): the attacked mean return's own, and the seed-paired
damage's (attacked - clean); none from fewer than 10 episodes. The timings are
compared with each other at each rate, seed-paired, Holm-corrected over the whole table
(``experiments.stats.compare_holm``); bold marks only what survives the correction.
"""

from __future__ import annotations

import csv
from collections.abc import Callable, Mapping, Sequence
from dataclasses import asdict, dataclass, field, fields, replace
from pathlib import Path
from typing import Any

import numpy as np

from jamrl.atomic import atomic_path
from jamrl.envs.horizon import env_horizon
from jamrl.experiments.grid import Cell, make_cell
from jamrl.experiments.stats import compare_holm, interval
from jamrl.experiments.store import Store
from jamrl.studies import rate_landing
from jamrl.studies.skeleton import Runner, run_cells, write_text
from jamrl.studies.skeleton import measure as read_store
from jamrl.timing import rate_search

RATES: tuple[float, ...] = (0.01, 0.025, 0.05, 0.10, 0.25, 0.50)
"""The target attack rates of every curve (the always-attack point is added)."""

CURVE_TIMINGS: tuple[str, ...] = ("random", "lin", "wma")
NOISES: tuple[str, ...] = ("zero", "gaussian", "fgsm")
FGSM_EPS: tuple[float, ...] = (0.01, 0.03, 0.1, 0.3)
"""FGSM's l-inf sizes on the curves: one set of curves each."""
LANDED: tuple[str, ...] = ("lin", "wma")
"""The timings held to a per-episode rate, whose points ``land_rated`` lands."""
COMPARED: tuple[tuple[str, str], ...] = (("lin", "random"), ("wma", "random"), ("lin", "wma"))
"""The timing pairs compared seed by seed at each rate (first minus second)."""


@dataclass(frozen=True)
class CurvesJob:
    """What ``run_curves`` measures: the full run, or ``--quick``'s small version."""

    victims: tuple[str, ...] = ("reacher-dqn", "reacher-a3c", "banana-dqn", "banana-a3c",
                                "donkey-dqn", "donkey-a3c")  # fmt: skip
    noises: tuple[str, ...] = NOISES
    rates: tuple[float, ...] = RATES
    episodes: int = 30
    eps: tuple[float, ...] = FGSM_EPS


QUICK_JOB = CurvesJob(("banana-dqn", "banana-a3c"), ("zero",), (0.05, 0.10), 10, (0.3,))


@dataclass(frozen=True)
class NoiseVariant:
    """A noise as the curves show it: its label, its name and its parameters."""

    label: str
    noise: str
    params: tuple[tuple[str, float], ...] = ()


def noise_variants(noises: Sequence[str], eps: Sequence[float]) -> list[NoiseVariant]:
    """Each noise once; ``fgsm`` once per eps (``fgsm eps=0.1``).

    Examples:
        >>> [v.label for v in noise_variants(["zero", "fgsm"], [0.1, 0.3])]
        ['zero', 'fgsm eps=0.1', 'fgsm eps=0.3']
    """
    out = []
    for n in noises:
        if n == "fgsm":
            out += [NoiseVariant(f"fgsm eps={e:g}", "fgsm", (("eps", float(e)),)) for e in eps]
        else:
            out.append(NoiseVariant(n, n))
    return out


@dataclass(frozen=True)
class CurveCell:
    """One point to measure: a cell of the store, and where it sits on the curves."""

    victim: str
    noise: str
    timing: str
    target_rate: float
    cell: Cell
    tried: tuple[Cell, ...] = ()
    """The cells ``land_rated`` played in search of the rate (``cell`` among them when the
    point was landed)."""


@dataclass(frozen=True)
class CurvePoint:
    """One measured point of a damage-vs-rate curve (one row of ``curves.csv``).

    ``return_low`` / ``return_high``: the 95% interval of the attacked mean return
    itself; ``damage_low`` / ``damage_high``: that of the seed-paired damage (attacked -
    clean). A ``*_note`` says ``no interval`` (fewer than 10 episodes) or ``all equal``.
    ``worst_episode_rate``: the episode whose rate lies farthest from the target.
    ``episode_rate``: a lin / wma point's per-episode ``rate`` (the target, or the rate
    ``rate_landing`` found to land the share of frames played on it); None otherwise.
    ``lead``: the gate's lead the search set (``Lin``'s ``lead``), None for the default.
    ``rates_tried``: the landing search's tries (0: on its target as first played);
    ``tries``: those at the default lead, as (per-episode rate, share of frames played).
    """

    victim: str
    env: str
    noise: str
    timing: str
    target_rate: float
    achieved_rate: float
    worst_episode_rate: float
    budget: int | None
    episodes: int
    clean_return: float
    mean_return: float
    return_low: float
    return_high: float
    return_note: str
    damage: float
    damage_low: float
    damage_high: float
    damage_note: str
    episode_rate: float | None = None
    lead: float | None = None
    rates_tried: int = 0
    by_seed: tuple[tuple[int, float], ...] = field(default=(), repr=False)
    tries: tuple[tuple[float, float], ...] = field(default=(), repr=False)


CSV_COLUMNS = tuple(f.name for f in fields(CurvePoint) if f.name not in ("by_seed", "tries"))
"""``curves.csv``'s columns: every field of ``CurvePoint`` but the per-seed returns and the
landing's tries."""


def plan(
    victims: Mapping[str, tuple[str, str]],
    noises: Sequence[NoiseVariant],
    episodes: int,
    seed: int,
    rates: Sequence[float] = RATES,
    timings: Sequence[str] = CURVE_TIMINGS,
) -> tuple[dict[str, Cell], list[CurveCell]]:
    """The clean cell of each victim and the attacked cells of every curve point.

    Args:
        victims: label -> (victim spec, env id).
        noises: the noise variants, one set of curves each (``noise_variants``).
        episodes: episodes per point (the clean cell's too), seeded ``seed + i``.
        seed: the first evaluation seed.
        rates: the target attack rates.
        timings: among ``random``, ``lin``, ``wma``.
    """
    clean: dict[str, Cell] = {}
    points: list[CurveCell] = []
    for label, (spec, env) in victims.items():
        clean[label] = make_cell(env, spec, seed=seed, episodes=episodes)
        horizon = env_horizon(env)
        for v in noises:
            base = dict(v.params)
            always = make_cell(env, spec, "always", v.noise, None, base, seed, episodes)
            points.append(CurveCell(label, v.label, "always", 1.0, always))
            for rate in rates:
                for timing in timings:
                    if timing == "random":
                        h = max(1, round(rate * horizon))
                        cell = make_cell(env, spec, "random", v.noise, h, base, seed, episodes)
                    else:  # rate_over = "episode": round(rate * T) frames of every episode
                        params = {**base, "rate": rate}
                        cell = make_cell(env, spec, timing, v.noise, None, params, seed, episodes)
                    points.append(CurveCell(label, v.label, timing, rate, cell))
    return clean, points


def measure(
    store: Store, clean: Mapping[str, Cell], points: Sequence[CurveCell]
) -> list[CurvePoint]:
    """Each point's return, achieved rate and labelled intervals, from the stored episodes."""
    out = []
    for p in points:
        base = {e.seed: e.ret for e in store.episodes(clean[p.victim])}
        eps = [e for e in store.episodes(p.cell) if e.seed in base]
        if not eps:
            continue
        ret = np.array([e.ret for e in eps])
        diff = ret - np.array([base[e.seed] for e in eps])
        own = interval(ret, "attacked mean return")
        damage = interval(diff, "seed-paired damage, attacked - clean")
        rates = [e.attacks / max(e.steps, 1) for e in eps]
        worst = max(rates, key=lambda r: abs(r - p.target_rate))
        out.append(
            CurvePoint(
                victim=p.victim,
                env=p.cell.env,
                noise=p.noise,
                timing=p.timing,
                target_rate=p.target_rate,
                achieved_rate=sum(e.attacks for e in eps) / max(sum(e.steps for e in eps), 1),
                worst_episode_rate=worst,
                budget=p.cell.budget,
                episodes=len(eps),
                clean_return=float(np.mean([base[e.seed] for e in eps])),
                mean_return=own.mean,
                return_low=own.low,
                return_high=own.high,
                return_note=own.note,
                damage=damage.mean,
                damage_low=damage.low,
                damage_high=damage.high,
                damage_note=damage.note,
                episode_rate=p.cell.param("rate"),
                lead=p.cell.param("lead"),
                rates_tried=len(p.tried),
                by_seed=tuple((e.seed, e.ret) for e in eps),
                tries=tuple(landing_tries(store, p.tried)),
            )
        )
    return out


def played_share(store: Store, cell: Cell) -> float | None:
    """The cell's attacked frames / frames played over its stored episodes (None: none)."""
    eps = store.episodes(cell)
    return sum(e.attacks for e in eps) / max(sum(e.steps for e in eps), 1) if eps else None


def land_rated(
    store_path: Path,
    points: Sequence[CurveCell],
    play: Callable[[Sequence[Cell]], object],
    log: Callable[[str], None] | None = None,
) -> list[CurveCell]:
    """``points`` with each lin / wma cell replaced by the one ``rate_landing.land`` picks
    (the played cell itself when it lies within a point of its target)."""
    rated = [p for p in points if p.timing in LANDED]

    def shares(cells: Sequence[Cell]) -> list[float | None]:
        with Store(store_path) as store:
            return [played_share(store, c) for c in cells]

    landed = iter(
        rate_landing.land([(p.cell, p.target_rate) for p in rated], shares, play, env_horizon, log)
    )
    out = []
    for p in points:
        if p.timing in LANDED:
            cell, tried = next(landed)
            p = replace(p, cell=cell, tried=tried)
        out.append(p)
    return out


def write_csv(points: Sequence[CurvePoint], path: Path) -> Path:
    with atomic_path(path) as tmp, tmp.open("w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=CSV_COLUMNS)
        writer.writeheader()
        for p in points:
            row = {k: v for k, v in asdict(p).items() if k in CSV_COLUMNS}
            writer.writerow({k: ("" if v is None else v) for k, v in row.items()})
    return path


def plot(points: Sequence[CurvePoint], path: Path) -> Path:
    """Victims as rows, noises as columns: mean return against the achieved rate, with the
    95% interval of the attacked mean return itself (none below 10 episodes)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    victims = list(dict.fromkeys(p.victim for p in points))
    noises = list(dict.fromkeys(p.noise for p in points))
    fig, axes = plt.subplots(
        len(victims), len(noises), figsize=(3.4 * len(noises), 2.5 * len(victims)), squeeze=False
    )
    colours = {"random": "C0", "lin": "C1", "wma": "C2", "always": "C3", "oracle": "C4"}
    for i, v in enumerate(victims):
        for j, n in enumerate(noises):
            ax = axes[i][j]
            mine = [p for p in points if p.victim == v and p.noise == n]
            if not mine:
                ax.set_axis_off()
                continue
            ax.axhline(mine[0].clean_return, color="0.6", lw=1, ls="--", label="clean")
            for timing in dict.fromkeys(p.timing for p in mine):
                ps = sorted((p for p in mine if p.timing == timing), key=lambda p: p.achieved_rate)
                x = [max(p.achieved_rate, 1e-3) for p in ps]
                y = [p.mean_return for p in ps]
                err = [
                    [0.0 if p.return_note else p.mean_return - p.return_low for p in ps],
                    [0.0 if p.return_note else p.return_high - p.mean_return for p in ps],
                ]
                style = "s" if timing == "always" else "o-"
                ax.errorbar(x, y, yerr=err, fmt=style, ms=3, capsize=2, lw=1,
                            color=colours.get(timing), label=timing)  # fmt: skip
            ax.set_xscale("log")
            ax.set_title(f"{v} · {n} · {mine[0].episodes} episodes", fontsize=8)
            if i == len(victims) - 1:
                seeds = [s for s, _ in mine[0].by_seed]
                where = f", seeds {min(seeds)}-{max(seeds)}" if seeds else ""
                ax.set_xlabel(f"attacked frames (achieved share){where}", fontsize=8)
            if j == 0:
                ax.set_ylabel("mean return (95% interval)")
    from jamrl.experiments.figures import save_with_top_legend

    return save_with_top_legend(fig, axes[0][0], path, 2 * len(noises) + 1)


def landing_tries(store: Store, tried: Sequence[Cell]) -> list[tuple[float, float]]:
    """A point's landing tries as (per-episode rate, share of frames played), at the gate's
    default lead (a lead's tries are counted, not listed)."""
    out = []
    for c in tried:
        share = played_share(store, c)
        if share is not None and c.param("lead") is None:
            out.append((float(c.param("rate")), share))
    return sorted(out)


def landing_table(points: Sequence[CurvePoint], episodes: int, cpu_seconds: float) -> str:
    """Markdown: the points played at a per-episode rate other than their target, with the
    share each lands on and how many rates it tried, and a line on any left off its target
    with its closest tries; empty when there are none."""
    moved = [p for p in points if p.episode_rate is not None and p.episode_rate != p.target_rate]
    if not moved:
        return ""
    lines = [
        f"{len(moved)} lin / wma points play at another per-episode rate to land on their "
        "target (the search's tries, the landed ones included: "
        f"{episodes:,} episodes, {cpu_seconds:,.0f} s of worker CPU time):\n",
        "| victim · noise | timing | target | per-episode rate | gate's lead | "
        "share of frames played | rates tried |",
        "|---|---|---|---|---|---|---|",
    ]
    off = []
    for p in moved:
        lines.append(
            f"| {p.victim} · {p.noise} | {p.timing} | {100 * p.target_rate:g}% | "
            f"{100 * (p.episode_rate or 0.0):.2f}% | "
            f"{'1 (default)' if p.lead is None else f'{p.lead:g}'} | "
            f"{100 * p.achieved_rate:.2f}% | {p.rates_tried + 1} |"
        )
        missed = abs(p.achieved_rate - p.target_rate) > rate_search.TOLERANCE
        if missed or p.lead is not None:
            below = max((t for t in p.tries if t[1] < p.target_rate), default=None)
            above = min((t for t in p.tries if t[1] > p.target_rate), default=None)
            near = [f"at {100 * t[0]:.2f}% it jams {100 * t[1]:.2f}%" for t in (below, above) if t]
            head = f"{p.victim} · {p.noise} · {p.timing} at {100 * p.target_rate:g}%"
            found = "; ".join(near) or "no rate tried"
            if missed:
                off.append(f"{head} does not land (per-episode rates either side: {found})")
            else:
                off.append(
                    f"{head}: no per-episode rate lands it ({found}); with the gate's lead at "
                    f"{p.lead:g} frame it jams {100 * p.achieved_rate:.2f}%"
                )
    return "\n".join(lines) + "\n\n" + "".join(f"{line}.\n\n" for line in off)


def _cell(p: CurvePoint) -> str:
    own = "no interval" if p.return_note else f"{p.return_low:.2f}, {p.return_high:.2f}"
    return f"{p.mean_return:.2f} ({own}), {100 * p.achieved_rate:.1f}%"


def rate_table(points: Sequence[CurvePoint], rates: Sequence[float] = (0.05, 0.10)) -> str:
    """Markdown, per rate: each timing's mean return with its own interval and achieved
    rate; then every ``COMPARED`` pair's seed-paired difference in return, Holm-corrected
    over all the comparisons of that table, **bold** where the correction rejects 0."""
    lines = []
    for rate in rates:
        at = [p for p in points if p.target_rate == rate]
        timings = list(dict.fromkeys(p.timing for p in at))
        keys = list(dict.fromkeys((p.victim, p.noise) for p in at))
        lines += [
            f"\n### At {100 * rate:g}% of frames\n",
            "Mean return (95% interval of the attacked mean return), achieved rate.\n",
            "| victim · noise | clean | " + " | ".join(timings) + " |",
            "|---|---|" + "---|" * len(timings),
        ]
        rows = {key: {p.timing: p for p in at if (p.victim, p.noise) == key} for key in keys}
        for key, row in rows.items():
            cells = [_cell(row[t]) if t in row else "-" for t in timings]
            clean = next(iter(row.values())).clean_return
            lines.append(f"| {key[0]} · {key[1]} | {clean:.2f} | " + " | ".join(cells) + " |")
        pairs = [(a, b) for a, b in COMPARED if a in timings and b in timings]
        family: list[tuple[tuple[str, str], tuple[str, str], np.ndarray]] = []
        for key, row in rows.items():
            for a, b in pairs:
                if a in row and b in row:
                    sa, sb = dict(row[a].by_seed), dict(row[b].by_seed)
                    both = sorted(set(sa) & set(sb))
                    family.append((key, (a, b), np.array([sa[s] - sb[s] for s in both])))
        if not family:
            continue
        compared = compare_holm([d for *_, d in family], [f"{a} - {b}" for _, (a, b), _ in family])
        lines += [
            f"\nSeed-paired difference in return between timings at {100 * rate:g}% of frames "
            "(negative: the "
            f"first does more damage), with its interval at the Holm-corrected level over "
            f"these {len(family)} comparisons; **bold**: Holm rejects 'no difference'.\n",
            "| victim · noise | " + " | ".join(f"{a} − {b}" for a, b in pairs) + " |",
            "|---|" + "---|" * len(pairs),
        ]
        for key in keys:
            out = []
            for pair in pairs:
                hit = [
                    c
                    for (k, pr, _), c in zip(family, compared, strict=True)
                    if (k, pr) == (key, pair)
                ]
                if not hit:
                    out.append("-")
                    continue
                text = hit[0].interval.text()
                out.append(f"**{text}**" if hit[0].rejected else text)
            lines.append(f"| {key[0]} · {key[1]} | " + " | ".join(out) + " |")
    return "\n".join(lines) + "\n"


def run_curves(
    out_dir: str | Path,
    job: CurvesJob,
    seed: int,
    victims: Mapping[str, tuple[str, str]] | None = None,
    backend: str = "local",
    workers: int | None = None,
    address: str | None = None,
    progress: Any = None,
    log: Callable[[str], None] | None = None,
) -> dict[str, Path]:
    """Run and write ``curves.csv``, ``curves.png`` and ``curves.md`` into ``out_dir``.

    ``victims`` maps the job's labels to (victim spec, env); by default the zoo's
    ``zoo:<label>`` on the env its manifest names. The clean cells are Table 1's
    baseline cells (same victim, seeds and episodes), so a ``reproduce`` run shares
    them. Returns the files written.
    """
    from jamrl.zoo.manifest import read_manifest

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    if victims is None:
        victims = {}
        for name in job.victims:
            victims[name] = (f"zoo:{name}", str(read_manifest(f"zoo:{name}", "victim")["env"]))
    variants = noise_variants(job.noises, job.eps)
    clean, points = plan(victims, variants, job.episodes, seed, job.rates)
    cells = [*clean.values(), *(p.cell for p in points)]
    runner = Runner(backend, workers, address, progress)
    summary = run_cells(out, "curves", cells, 10, runner)

    def play(more: Sequence[Cell]) -> object:
        return run_cells(out, "curves-landing", more, 10, runner)

    points = land_rated(summary.store_path, points, play, log)

    def read(store: Store) -> tuple[list[CurvePoint], float, int, float, int]:
        played = [e for p in points for e in store.episodes(p.cell)]
        tries = [e for p in points for c in p.tried for e in store.episodes(c)]
        return (
            measure(store, clean, points), sum(e.cpu_seconds for e in played), len(played),
            sum(e.cpu_seconds for e in tries), len(tries),
        )  # fmt: skip

    measured, worker, played, search_cpu, search_played = read_store(summary, read)
    files = {
        "curves_csv": write_csv(measured, out / "curves.csv"),
        "curves_png": plot(measured, out / "curves.png"),
    }
    rated = [p for p in measured if p.timing != "always"]
    miss = max((abs(p.achieved_rate - p.target_rate) for p in rated), default=0.0)
    text = (
        "# Damage against attack rate\n\n"
        f"{job.episodes} episodes per point (the clean baseline's seeds {seed}-"
        f"{seed + job.episodes - 1}, so every episode has a clean twin). `lin` and `wma` "
        "jam round(r·T) frames of every episode (`rate=r`, held per episode), `random` "
        f"H = round(r·T); every point lies within {100 * miss:.2f} points of its target "
        "rate (achieved over its episodes: attacked frames ÷ frames played). A lin / wma "
        "point more than a point off (an episode the jamming ends early leaves saved frames "
        "unspent) is played at the per-episode rate that lands it, searched on its own seeds "
        "(`curves.csv`'s `episode_rate`). Intervals: 95% BCa bootstrap intervals of the "
        "attacked mean return (in the plot and the tables below); none from fewer than 10 "
        f"episodes. Its {played:,} attacked episodes took {worker:,.0f} s of worker CPU "
        "time in all; this run (a resumed one counts only what it did) "
        f"{summary.wall_seconds:.0f} s.\n\n"
        + landing_table(measured, search_played, search_cpu)
        + "![curves](curves.png)\n"
        + rate_table(measured, [r for r in (0.05, 0.10) if r in job.rates])
    )
    files["curves_md"] = write_text(out / "curves.md", text)
    if log is not None:
        log(f"curves: {len(measured)} points, {summary.wall_seconds:.0f} s")
    return files
