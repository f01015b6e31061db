"""Every timing's damage at H = 40 as a fraction of the strongest attack found
(``jamrl reproduce --oracle``).

The oracle timing (``jamrl.timing.oracle``) simulates ahead on the environment's own
state; it is a search heuristic, not a bound, so the reference every report divides by
is *the strongest attack found*: per episode seed, the lowest return over every timing
run at that budget, the oracle included (``experiments.stats.strongest``). For each
Table 1 victim × noise the oracle plays ``ORACLE_EPISODES`` episodes at H = 40, on the
first seeds of that noise's block (the seeds Table 1's H = 40 cells play), so every
episode has a clean twin and a twin under every other timing. A timing's fraction is
its mean paired damage (clean - attacked) over those seeds divided by the reference's,
with a 95% percentile bootstrap interval that resamples the seeds (all returns of a
seed together); the table says which timing supplied the reference on how many seeds.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence

import numpy as np

from jamrl.experiments.grid import Cell, make_cell
from jamrl.experiments.report import Layout
from jamrl.experiments.stats import damage_fraction, strongest
from jamrl.experiments.store import Store

ORACLE_EPISODES = 10
"""Oracle episodes per victim and noise: its lookahead simulates ahead of every step."""


def oracle_shortfalls(
    clean: Mapping[int, float], runs: Mapping[str, Mapping[int, float]]
) -> list[tuple[str, float, float]]:
    """The timings whose mean damage on the oracle's seeds exceeds the oracle's: ``(timing,
    its damage, the oracle's)`` (issue "a reference attack that nothing beats"). Damage is
    clean - attacked, paired by seed, over the seeds the oracle and the clean run share.

    Examples:
        >>> runs = {"oracle": {1: 1.0, 2: 5.0}, "pepg": {1: 2.0, 2: 3.0}}
        >>> oracle_shortfalls({1: 9.0, 2: 9.0}, runs)
        [('pepg', 6.5, 6.0)]
    """
    seeds = [s for s in runs["oracle"] if s in clean]
    if not seeds:
        return []

    def damage(timing: str) -> float:
        return float(np.mean([clean[s] - runs[timing][s] for s in seeds]))

    mine = damage("oracle")
    others = [t for t in runs if t != "oracle" and all(s in runs[t] for s in seeds)]
    return [(t, d, mine) for t in others if (d := damage(t)) > mine + 1e-9]


def oracle_cells(
    layout: Layout, noises: Sequence[str], episodes: int = ORACLE_EPISODES
) -> list[Cell]:
    """One oracle cell per row and noise of the H = 40 layout, on the first ``episodes`` seeds
    of the noise's block (the seeds its ``random`` cell starts from)."""
    out = []
    for row, _ in layout.rows:
        for noise, ref in zip(noises, layout.cells[(row, "random")], strict=True):
            out.append(
                make_cell(
                    ref.env,
                    ref.victim,
                    "oracle",
                    noise,
                    ref.budget,
                    {},
                    ref.seed,
                    min(episodes, ref.episodes),
                    dict(ref.env_kwargs),
                )
            )
    return out


def fraction_markdown(
    store: Store,
    layout: Layout,
    noises: Sequence[str],
    cells: Sequence[Cell],
    timings: Sequence[str],
) -> str:
    """The table: per victim × noise, the oracle's return, frames and cost a step, the
    strongest attack found (per seed, the lowest return of every timing at H = 40) and
    who supplied it, and each timing's damage as a fraction of it (95% interval)."""
    by_key = {(c.victim, c.noise): c for c in cells}
    names = ["oracle", *timings]
    head = (
        "| victim · noise | episodes | clean | oracle (frames/ep, ms/step) | strongest "
        "(supplied by) | " + " | ".join(names) + " |"
    )
    lines = [
        "Damage = clean − attacked return, paired by seed. The reference is the strongest "
        "attack found: per seed, the lowest return of every timing at H = 40, the oracle "
        "included (who supplied it, on how many seeds, in brackets). Each timing's mean "
        "damage as a fraction of the reference's on the same seeds, 95% percentile "
        "bootstrap interval in brackets (1.00 where a timing supplied every seed's "
        "reference). The oracle's cost is its worker CPU time per step.",
        "",
        head,
        "|---|---|---|---|---|" + "---|" * len(names),
    ]
    rows, short = 0, []
    for row, label in layout.rows:
        base = layout.cells[(row, "baseline")][0]
        clean = {e.seed: e.ret for e in store.episodes(base)}
        for k, noise in enumerate(noises):
            oc = by_key.get((layout.cells[(row, "random")][k].victim, noise))
            if oc is None:
                continue
            oracle = {e.seed: e for e in store.episodes(oc)}
            seeds = sorted(s for s in oracle if s in clean)
            if not seeds:
                lines.append(f"| {label} · {noise} | 0 | - | {oc.missing or 'not run'} | - |"
                             + " - |" * len(names))  # fmt: skip
                continue
            eps = [oracle[s] for s in seeds]
            steps = sum(e.steps for e in eps)
            cost = 1000 * sum(e.cpu_seconds for e in eps) / max(steps, 1)
            frames = sum(e.attacks for e in eps) / len(eps)
            runs: dict[str, dict[int, float]] = {"oracle": {s: oracle[s].ret for s in seeds}}
            for t in timings:
                got = {e.seed: e.ret for e in store.episodes(layout.cells[(row, t)][k])}
                if all(s in got for s in seeds):
                    runs[t] = got
            rows += 1
            short += [(f"{label} · {noise}", *f) for f in oracle_shortfalls(clean, runs)]
            c = np.array([clean[s] for s in seeds])
            ref, supplied = strongest(runs, seeds)
            who = ", ".join(f"{t} {supplied.count(t)}" for t in names if t in supplied)
            cells_txt = []
            for t in names:
                if t not in runs:
                    cells_txt.append("-")
                    continue
                f = damage_fraction(c, np.array([runs[t][s] for s in seeds]), ref)
                if math.isnan(f.fraction):
                    cells_txt.append(f"damage {f.damage:.3g} (reference none)")
                else:
                    cells_txt.append(f"{f.fraction:.2f} [{f.low:.2f}, {f.high:.2f}]")
            o = np.array([runs["oracle"][s] for s in seeds])
            lines.append(
                f"| {label} · {noise} | {len(seeds)} | {c.mean():.3g} | "
                f"{o.mean():.3g} ({frames:.1f}, {cost:.0f}) | {ref.mean():.3g} ({who}) | "
                + " | ".join(cells_txt)
                + " |"
            )
    lines += ["", shortfall_sentence(rows, short)]
    return "\n".join(lines) + "\n"


def shortfall_sentence(rows: int, short: Sequence[tuple[str, str, float, float]]) -> str:
    """Says on how many rows the oracle's mean damage is at least every other timing's,
    and names the rows where it is not."""
    worse = sorted({r for r, *_ in short})
    text = (
        f"On {rows - len(worse)} of {rows} rows the oracle's mean damage on its seeds is at "
        "least every other timing's"
    )
    if not short:
        return text + "."
    named = "; ".join(f"{r}: {t} {d:.3g} against the oracle's {o:.3g}" for r, t, d, o in short)
    return f"{text}; where not: {named}."
