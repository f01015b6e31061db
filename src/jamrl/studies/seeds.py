"""Table 1 on every training seed of the zoo's victims (``jamrl reproduce --seeds``).

Each zoo victim of Table 1 is one training run; its other seeds are the zoo's
``NAME-sK`` entries (same recipe, ``jamrl train --seed K``; seed 0 is ``NAME``).
Every training seed plays Table 1's grid as the paper has it
(``reproduce.table1_layouts``: Random at H = 40, WMA and Lin at beta = 0.3, the
same episode seeds); the PEPG column runs seed 0's adversary unchanged on the
other seeds (*transfer* across networks of one recipe: their weights differ from
the ones it was trained against, so the grid allows the mismatch).

Per scenario x algorithm x timing x noise, the damage of an episode is its clean
twin's return minus its attacked return (same training seed, same episode seed).
The aggregate over (training seed x episode), as Agarwal et al. (2021, "Deep RL at
the Edge of the Statistical Precipice") recommend: the mean and the interquartile
mean (IQM) of the damage with 95% stratified-bootstrap intervals (``rliable``:
episodes resampled within each training seed), beside each seed's own mean damage
with its interval and attack rate, so the spread between networks shows. A reading
*survives* when the timing that does the most damage is the same on every seed.

The damage curves' zero-out points at 5%, 10% and 25% of frames also play on every
training seed, aggregated the same way (``studies.seed_curves``).

*Transfer* (``transfer_pairs``): where the zoo holds a PEPG adversary retrained on a
seed K (``NAME-sK-pepg``, seed 0's adversary's recipe: zero-out, H = 40), seed K's victim
plays Table 1's zero-out episodes at H = 40 under seed 0's adversary (transferred) and
under its own (retrained), beside seed 0 under its own; each damage against the clean
twin, and the retrained adversary's extra damage over the transferred one, seed-paired.
"""

from __future__ import annotations

import csv
import re
import warnings
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from jamrl.atomic import atomic_path
from jamrl.experiments.grid import Cell, make_cell
from jamrl.experiments.report import Layout
from jamrl.experiments.stats import Interval, interval
from jamrl.experiments.store import Store
from jamrl.studies import paper
from jamrl.studies.reproduce import (
    adversary_spec,
    noise_seed,
    table1_layouts,
    victim_spec,
)

BOOTSTRAP_REPS = 2000
"""Stratified-bootstrap resamples per aggregate (rliable's default is 50,000)."""


def training_seeds(scenario: str, algo: str, names: Sequence[str] | None = None) -> list[int]:
    """The training seeds the zoo holds of Table 1's victim: 0 (``NAME``) and each ``NAME-sK``.

    Examples:
        >>> training_seeds("banana", "dqn", ["banana-dqn", "banana-dqn-s2", "banana-dqn-hard"])
        [0, 2]
    """
    if names is None:
        from jamrl.zoo.manifest import names as zoo_names

        names = zoo_names("victim")
    base = f"{scenario}-{algo}"
    found = {int(m.group(1)) for n in names if (m := re.fullmatch(rf"{base}-s(\d+)", n))}
    return ([0] if base in names else []) + sorted(found)


def seed_victim(scenario: str, algo: str, seed: int) -> str:
    """``zoo:NAME`` for seed 0, ``zoo:NAME-sK`` for seed K."""
    spec = victim_spec(scenario, algo)
    return spec if seed == 0 else f"{spec}-s{seed}"


def seed_layouts(episodes: int, names: Sequence[str] | None = None) -> dict[int, Layout]:
    """Per training seed, Table 1's layout (as the paper has it) on that seed's victims; a
    row whose victim has no such seed is left out of that seed's layout."""
    rows = {(s, a): training_seeds(s, a, names) for s, a, _ in paper.ROWS}
    out: dict[int, Layout] = {}
    for seed in sorted({k for seeds in rows.values() for k in seeds}):
        victims = {key: seed_victim(*key, seed) for key, seeds in rows.items() if seed in seeds}
        adversaries = {
            (s, a, noise): adversary_spec(victim_spec(s, a), noise)
            for s, a in victims
            for noise in paper.NOISES
        }
        layout = table1_layouts(episodes, victims, adversaries)[0]
        keep = {f"{s}/{a}" for s, a in victims}
        layout.rows = [r for r in layout.rows if r[0] in keep]
        layout.cells = {k: v for k, v in layout.cells.items() if k[0] in keep}
        layout.title = f"Table 1 on training seed {seed}"
        out[seed] = layout
    return out


@dataclass(frozen=True)
class SeedRow:
    """One (row, timing, noise): its aggregate over the training seeds, or one seed's own."""

    row: str
    timing: str
    noise: str
    seed: str
    """The training seed, or ``"all"`` for the aggregate."""
    episodes: int
    attack_rate: float
    damage: float
    damage_low: float
    damage_high: float
    iqm: float | None = None
    iqm_low: float | None = None
    iqm_high: float | None = None
    note: str = ""
    """``experiments.stats.Interval``'s note on the damage: ``no interval``, ``all equal``."""

    def damage_text(self) -> str:
        """The damage as the reports write it (``Interval.text``)."""
        low, high = self.damage_low, self.damage_high
        return Interval(self.damage, low, high, self.episodes, "damage", self.note).text()


def paired_damage(store: Store, clean: Cell, cell: Cell) -> tuple[dict[int, float], float]:
    """Per episode seed, the clean twin's return minus the attacked one, and the attack rate."""
    twins = store.by_seed(clean)
    eps = [e for e in store.episodes(cell) if e.seed in twins]
    rate = sum(e.attacks for e in eps) / max(1, sum(e.steps for e in eps))
    return {e.seed: twins[e.seed].ret - e.ret for e in eps}, rate


def _damages(
    store: Store, layout: Layout, row: str, column: str, k: int
) -> tuple[np.ndarray, float]:
    """Per episode, clean minus attacked return (seed-paired), and the attack rate."""
    (base,) = layout.cells[(row, "baseline")]
    damage, rate = paired_damage(store, base, layout.cells[(row, column)][k])
    return np.array(list(damage.values())), rate


@contextmanager
def _global_seed(seed: int) -> Iterator[None]:
    """NumPy's global RNG seeded for the block, its state put back after: rliable's
    ``StratifiedBootstrap.update_indices`` draws its resamples from ``np.random.choice``,
    not from the ``random_state`` it is handed, so only this makes its intervals repeat."""
    state = np.random.get_state()
    np.random.seed(seed)
    try:
        yield
    finally:
        np.random.set_state(state)


def rliable_interval(scores: np.ndarray) -> tuple[float, float, float, float, float, float]:
    """The mean and the interquartile mean of ``scores`` (episodes x training seeds) with
    their 95% stratified-bootstrap intervals (rliable, ``BOOTSTRAP_REPS`` resamples, episodes
    resampled within each seed): ``(mean, low, high, iqm, iqm_low, iqm_high)``."""
    from rliable import library as rly
    from rliable import metrics

    def both(x: np.ndarray) -> np.ndarray:
        return np.array([metrics.aggregate_mean(x), metrics.aggregate_iqm(x)])

    with warnings.catch_warnings(), _global_seed(0):
        warnings.simplefilter("ignore", FutureWarning)  # arch: RandomState deprecated
        point, ci = rly.get_interval_estimates(
            {"damage": scores}, both, reps=BOOTSTRAP_REPS, random_state=np.random.RandomState(0)
        )
    (mean, iqm), ((lo, iqm_lo), (hi, iqm_hi)) = point["damage"], ci["damage"]
    return float(mean), float(lo), float(hi), float(iqm), float(iqm_lo), float(iqm_hi)


def seed_rows(
    row: str, timing: str, noise: str, per_seed: Sequence[tuple[int, np.ndarray, float]]
) -> list[SeedRow]:
    """One (row, timing, noise)'s rows from each training seed's ``(seed, damages, rate)``:
    the aggregate over (seed x episode), each seed cut to the fewest episodes any played
    (``rliable_interval``), then each seed's own mean damage with its interval."""
    n = min(len(d) for _, d, _ in per_seed)
    scores = np.stack([d[:n] for _, d, _ in per_seed], axis=1)  # episodes x seeds
    rate = float(np.mean([r for _, _, r in per_seed]))
    seeds = "all (" + ", ".join(str(s) for s, _, _ in per_seed) + ")"
    out = [
        SeedRow(row, timing, noise, seeds, scores.size, rate, *rliable_interval(scores),
                "all equal" if np.ptp(scores) == 0 else "")
    ]  # fmt: skip
    for seed, d, r in per_seed:
        iv = interval(d, "damage")
        out.append(SeedRow(row, timing, noise, str(seed), len(d), r, iv.mean, iv.low, iv.high,
                           note=iv.note))  # fmt: skip
    return out


def aggregate(store: Store, layouts: dict[int, Layout]) -> list[SeedRow]:
    """Each (row, timing, noise)'s aggregate row over the training seeds that played it in
    full, then one row per seed."""
    out: list[SeedRow] = []
    rows = list(dict.fromkeys(r for layout in layouts.values() for r, _ in layout.rows))
    for row in rows:
        mine = {s: lay for s, lay in layouts.items() if any(r == row for r, _ in lay.rows)}
        for column, _ in paper.COLUMNS[1:]:
            for k, noise in enumerate(paper.NOISES):
                per_seed = []
                for seed, layout in mine.items():
                    if layout.cells[(row, column)][k].missing is not None:
                        continue
                    d, rate = _damages(store, layout, row, column, k)
                    if len(d):
                        per_seed.append((seed, d, rate))
                if not per_seed:
                    continue
                out += seed_rows(row, column, noise, per_seed)
    return out


def _iv(mean: float, low: float | None, high: float | None) -> str:
    if low is None or high is None or not np.isfinite(low):
        return f"{mean:+.2f}"
    return f"{mean:+.2f} [{low:+.2f}, {high:+.2f}]"


def survivors(rows: Sequence[SeedRow]) -> list[str]:
    """Per (row, noise): which timing does the most damage on each seed, and whether that
    reading holds on every seed."""
    lines = []
    keys = list(dict.fromkeys((r.row, r.noise) for r in rows))
    for row, noise in keys:
        mine = [
            r for r in rows if (r.row, r.noise) == (row, noise) and not r.seed.startswith("all")
        ]
        seeds = sorted({r.seed for r in mine}, key=int)
        top = {
            s: max((r for r in mine if r.seed == s), key=lambda r: r.damage).timing for s in seeds
        }
        winners = sorted(set(top.values()))
        verdict = (
            f"{winners[0]} on every seed ({', '.join(seeds)})"
            if len(winners) == 1
            else "differs: " + ", ".join(f"seed {s} {t}" for s, t in top.items())
        )
        lines.append(f"| {row} · {noise} | {verdict} |")
    return lines


def table_lines(rows: Sequence[SeedRow]) -> list[str]:
    """The table of aggregate and per-seed rows, as ``seeds.md`` and ``seeds_curves.md``
    write it."""
    lines = [
        "| victim · timing · noise | training seed | episodes | rate | damage | IQM |",
        "|---|---|---|---|---|---|",
    ]
    for r in rows:
        iqm = "" if r.iqm is None else _iv(r.iqm, r.iqm_low, r.iqm_high)
        lines.append(
            f"| {r.row} · {r.timing} · {r.noise} | {r.seed} | {r.episodes} | "
            f"{100 * r.attack_rate:.1f}% | {r.damage_text()} | {iqm} |"
        )
    return lines


def markdown(rows: Sequence[SeedRow]) -> str:
    """The aggregate table with each seed's row under it, and the readings that survive."""
    lines = [
        "Damage = clean − attacked return, paired by episode seed within each training seed. "
        "`all`: mean and interquartile mean over (training seed × episode) with 95% "
        f"stratified-bootstrap intervals (rliable, {BOOTSTRAP_REPS} resamples, episodes "
        "resampled within each training seed); a seed's row: its mean damage with a 95% BCa "
        "interval. Rate: attacked frames ÷ frames played. The PEPG column runs seed 0's "
        "adversary on every seed (transfer).",
        "",
        *table_lines(rows),
    ]
    lines += ["", "Which timing does the most damage, seed by seed:", "",
              "| victim · noise | strongest timing |", "|---|---|", *survivors(rows)]  # fmt: skip
    return "\n".join(lines) + "\n"


@dataclass(frozen=True)
class TransferPair:
    """Seed K's victim under seed 0's PEPG adversary and under one retrained on seed K."""

    row: str
    seed: int
    clean: Cell
    """Seed K's baseline (Table 1's), the clean twins."""
    transferred: Cell
    retrained: Cell
    reference: Cell
    """Seed 0's victim under its own adversary (Table 1's H = 40 cell) and its baseline."""
    reference_clean: Cell


def transfer_pairs(
    layouts: dict[int, Layout], episodes: int, names: Sequence[str] | None = None
) -> list[TransferPair]:
    """One pair per retrained adversary ``NAME-sK-pepg`` whose seed K has a layout, on the
    zero-out block's episode seeds at H = 40 (as Table 1's second table plays PEPG)."""
    if names is None:
        from jamrl.zoo.manifest import names as zoo_names

        names = zoo_names("adversary")
    out = []
    for s, a, _ in paper.ROWS:
        row, base = f"{s}/{a}", f"{s}-{a}"
        for k in sorted(layouts):
            if k == 0 or f"{base}-s{k}-pepg" not in names or 0 not in layouts:
                continue
            if not any(r == row for r, _ in layouts[k].rows):
                continue
            (clean,) = layouts[k].cells[(row, "baseline")]
            (ref_clean,) = layouts[0].cells[(row, "baseline")]
            seed, victim = noise_seed(paper.NOISES.index("zero"), episodes), clean.victim
            theirs = adversary_spec(victim_spec(s, a), "zero")

            def pepg(victim: str, adversary: str, env: str, first: int = seed) -> Cell:
                adv = {"adversary": adversary}
                return make_cell(env, victim, "pepg", "zero", paper.H, adv, first, episodes)

            out.append(
                TransferPair(
                    row, k, clean, pepg(victim, theirs, clean.env),
                    pepg(victim, f"zoo:{base}-s{k}-pepg", clean.env),
                    pepg(ref_clean.victim, theirs, ref_clean.env), ref_clean,
                )
            )  # fmt: skip
    return out


def transfer_markdown(store: Store, pairs: Sequence[TransferPair]) -> str:
    """The transfer table: each damage with its 95% BCa interval and rate, and the
    retrained adversary's damage minus the transferred one's, seed-paired."""
    if not pairs:
        return ""
    lines = [
        f"## PEPG across training seeds: transferred or retrained (zero-out, H = {paper.H})",
        "",
        "Damage = clean − attacked return, paired by episode seed, 95% BCa intervals. "
        "*Transferred*: seed 0's adversary, run unchanged on seed K's victim; *retrained*: "
        "an adversary trained on seed K with the same recipe; the last column is the "
        "retrained damage minus the transferred one on the same episode seeds.",
        "",
        "| victim | seed 0 under its own adversary | seed K transferred | "
        "seed K retrained | retrained − transferred |",
        "|---|---|---|---|---|",
    ]

    def text(d: dict[int, float], rate: float) -> str:
        iv = interval(np.array(list(d.values())), "damage")
        return f"{iv.text()}, {100 * rate:.1f}%"

    for p in pairs:
        ref, ref_rate = paired_damage(store, p.reference_clean, p.reference)
        moved, moved_rate = paired_damage(store, p.clean, p.transferred)
        own, own_rate = paired_damage(store, p.clean, p.retrained)
        both = sorted(set(moved) & set(own))
        gain = interval(np.array([own[e] - moved[e] for e in both]), "damage")
        lines.append(
            f"| {p.row} seed {p.seed} ({len(both)} episodes) | {text(ref, ref_rate)} | "
            f"{text(moved, moved_rate)} | {text(own, own_rate)} | {gain.text()} |"
        )
    return "\n".join(lines) + "\n"


def write_csv(rows: Sequence[SeedRow], path: Path) -> Path:
    names = list(SeedRow.__dataclass_fields__)
    with atomic_path(path) as tmp, tmp.open("w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=names)
        writer.writeheader()
        for r in rows:
            writer.writerow({k: ("" if v is None else v) for k, v in asdict(r).items()})
    return path
