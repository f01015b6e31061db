"""The defence report: each hardened zoo victim against its original (``reproduce --defense``).

For every zoo victim made by ``jamrl harden --from zoo:NAME`` (its manifest's
``harden.from``), both victims play the same seeds under the same attacks:

* clean;
* ``random``, ``lin`` and ``wma`` at matched attack rates (``random`` with
  ``H = round(r T)``, ``lin`` / ``wma`` with ``rate=r``: ``round(r T)`` frames
  every episode, nothing calibrated) and ``random`` at H = 40, for each noise;
* the PEPG adversary trained against the original (``zoo:<original>-pepg``) on
  both (its own on the original, *transferred* to the hardened); the *adaptive* one
  retrained against the hardened
  victim (``zoo:<hardened>-pepg``), on the hardened victim; both zero-out at
  H = 40;
* the ``oracle`` at H = 40, zero-out, on fewer episodes (its lookahead is costly);
* the strongest attack found on each victim (``STRONGEST``): per seed, the lowest
  of those zero-out returns at H = 40, on the seeds all of them played.

Every attacked episode has a clean twin (same victim, same seed) and a twin on the
other victim (same attack, same seed), so each cell reports its damage (attacked
- clean) and the gain of hardening (hardened - original under that attack), each
with a 95% BCa bootstrap interval on the paired differences. The clean row's gain
is the clean score hardening costs. The verdict names the cases where hardening
buys nothing, where it holds only against attacks that do not adapt to it, and
what it costs clean. ``defense.png`` overlays both victims' damage-vs-rate curves.
"""

from __future__ import annotations

import csv
from collections.abc import Callable, Mapping, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from jamrl.atomic import atomic_path
from jamrl.envs.horizon import env_horizon
from jamrl.experiments.grid import Cell, make_cell
from jamrl.experiments.stats import MIN_BOOTSTRAP, compare_holm, interval, paired_interval
from jamrl.experiments.store import Store
from jamrl.studies import hardening_seeds
from jamrl.studies.skeleton import Runner, run_cells, write_text
from jamrl.studies.skeleton import measure as read_store
from jamrl.studies.strongest import oracle_shortfalls, shortfall_sentence

DEFENSE_SEED = 20_000
"""The first evaluation seed of every cell (disjoint from Table 1's and the curves')."""
H = 40
"""The paper's budget: the ``random``, PEPG and oracle rows at H = 40."""
ROLES = ("original", "hardened")
PEPG_OWN = f"pepg/zero/H={H} (the original's adversary)"
"""The row of the PEPG adversary trained against the original: transferred to the hardened."""
PEPG_ADAPTIVE = f"pepg/zero/H={H} (adaptive: retrained against the hardened)"
"""The row of the adversary retrained against the hardened victim; its gain is measured
against the original under its own adversary (``PEPG_OWN``)."""
ORACLE = f"oracle/zero/H={H}"
"""The oracle's row (zero-out, H = 40)."""
STRONGEST = f"strongest/zero/H={H}"
"""The strongest attack found on the victim (``experiments.stats.strongest``): per seed,
the lowest return of its zero-out rows at H = 40 (random, its PEPG adversaries, the oracle),
on the seeds every one of them played."""
STRONGEST_OF = (f"random/zero/H={H}", PEPG_OWN, PEPG_ADAPTIVE, ORACLE)
GRADIENT_JUDGES: tuple[str, ...] = ("pgd", "mad")
"""White-box per-frame attacks computed on each victim's own weights (so on the hardened
one, they adapt to it): ``lin`` at ``JUDGE_RATE`` with each."""
JUDGE_RATE = 0.1


def gradient_label(noise: str) -> str:
    return f"lin/{noise}/rate={JUDGE_RATE:g} (white-box on its own weights)"


@dataclass(frozen=True)
class DefensePair:
    """A hardened victim and the victim it was fine-tuned from, with their PEPG adversaries."""

    original: str
    hardened: str
    env: str
    transferred: str | None = None
    """The adversary trained against the original (``zoo:<original>-pepg``)."""
    adaptive: str | None = None
    """The adversary retrained against the hardened victim (``zoo:<hardened>-pepg``)."""
    trained_on: tuple[str, ...] = ()
    """The attacks of its ``jamrl harden`` mixture, as the report's row labels."""

    @property
    def label(self) -> str:
        return self.hardened.removeprefix("zoo:")

    def victim(self, role: str) -> str:
        return self.original if role == "original" else self.hardened


@dataclass(frozen=True)
class DefenseJob:
    """What the report measures: the full run, or ``--quick``'s small version."""

    episodes: int = 20
    fewer: tuple[tuple[str, int], ...] = (
        ("jamrl/ReacherDiscrete-v0", 15),
        ("jamrl/DonkeyDiscrete-v0", 10),
    )
    """Fewer episodes on envs whose episodes cost more (Reacher's 1000 MuJoCo steps,
    Donkey's 1250 rendered frames through a CNN: 2-5x and 5-10x a Banana episode)."""
    oracle_episodes: int = 10
    rates: tuple[float, ...] = (0.05, 0.10, 0.25)
    """The curves' rates (the table reads ``table_rates`` among them)."""
    table_rates: tuple[float, ...] = (0.05, 0.10)
    noises: tuple[str, ...] = ("zero", "gaussian", "fgsm")
    timings: tuple[str, ...] = ("random", "lin", "wma")
    oracle: bool = True
    judges: tuple[str, ...] = GRADIENT_JUDGES

    def episodes_on(self, env: str) -> int:
        """The episodes a cell plays on ``env``."""
        return min([self.episodes, *(n for e, n in self.fewer if e == env)])


QUICK_JOB = DefenseJob(
    episodes=3, fewer=(), oracle_episodes=1, rates=(0.05, 0.10), noises=("zero",), oracle=False,
    judges=(),
)  # fmt: skip


@dataclass(frozen=True)
class DefenseRow:
    """Which row x victim of the report: the pair, the victim's role and the attack."""

    pair: str
    role: str
    attack: str
    timing: str
    noise: str
    target_rate: float | None


@dataclass(frozen=True)
class DefenseCell(DefenseRow):
    """A row x victim and the cell of the store that measures it."""

    cell: Cell


@dataclass(frozen=True)
class DefensePoint(DefenseRow):
    """One measured cell (one row of ``defense.csv``)."""

    achieved_rate: float
    episodes: int
    mean_return: float
    std_return: float
    clean_return: float
    damage: float
    """Mean of attacked - clean on the same seeds (negative: the attack hurts)."""
    damage_low: float
    damage_high: float
    gain: float | None = None
    """Hardened - original under this attack, same seeds (hardened rows only)."""
    gain_low: float | None = None
    gain_high: float | None = None
    robustness: float | None = None
    """The verdict's one statistic (hardened rows only): the hardened victim's damage minus
    the original's under this attack, seed by seed, ``(h - h_clean) - (o - o_clean)``;
    positive: hardening took damage away. The clean cost cancels out of it."""
    robustness_low: float | None = None
    robustness_high: float | None = None
    robustness_pairs: tuple[float, ...] = field(default=(), repr=False)


def zoo_pairs() -> list[DefensePair]:
    """Every hardened victim of the zoo with its original and the adversaries found for them."""
    from jamrl.zoo.manifest import names, read_manifest

    victims, adversaries = set(names("victim")), set(names("adversary"))
    out = []
    for name in sorted(victims):
        try:
            meta = read_manifest(f"zoo:{name}", "victim")
        except Exception:  # an unreadable entry has no pair; loading it says why
            continue
        source = (meta.get("harden") or {}).get("from") or {}
        original = source.get("name")
        if not original or original not in victims:
            continue
        out.append(
            DefensePair(
                f"zoo:{original}",
                f"zoo:{name}",
                str(meta["env"]),
                f"zoo:{original}-pepg" if f"{original}-pepg" in adversaries else None,
                f"zoo:{name}-pepg" if f"{name}-pepg" in adversaries else None,
                tuple(str(m["spec"]) for m in (meta["harden"].get("mix") or [])),
            )
        )
    return out


def rate_label(timing: str, noise: str, rate: float) -> str:
    return f"{timing}/{noise}/rate={rate:g}"


def plan(
    pairs: Sequence[DefensePair], job: DefenseJob, seed: int = DEFENSE_SEED
) -> tuple[dict[tuple[str, str], Cell], list[DefenseCell]]:
    """The clean cell of each (pair, role) and the attacked cells of the report."""
    clean: dict[tuple[str, str], Cell] = {}
    cells: list[DefenseCell] = []
    for pair in pairs:
        horizon, n = env_horizon(pair.env), job.episodes_on(pair.env)
        for role in ROLES:
            victim, env = pair.victim(role), pair.env

            def add(attack: str, timing: str, noise: str, rate: float | None, cell: Cell) -> None:
                cells.append(DefenseCell(pair.label, role, attack, timing, noise, rate, cell))  # noqa: B023

            clean[(pair.label, role)] = make_cell(env, victim, seed=seed, episodes=n)
            for noise in job.noises:
                add(f"random/{noise}/H={H}", "random", noise, None,
                    make_cell(env, victim, "random", noise, H, {}, seed, n))  # fmt: skip
                for rate in job.rates:
                    for timing in job.timings:
                        if timing == "random":
                            h = max(1, round(rate * horizon))
                            cell = make_cell(env, victim, "random", noise, h, {}, seed, n)
                        else:
                            params: dict[str, Any] = {"rate": rate}
                            cell = make_cell(env, victim, timing, noise, None, params, seed, n)
                        add(rate_label(timing, noise, rate), timing, noise, rate, cell)
            for label, adversary in ((PEPG_OWN, pair.transferred), (PEPG_ADAPTIVE, pair.adaptive)):
                if adversary is None or (label == PEPG_ADAPTIVE and role == "original"):
                    continue
                adv = {"adversary": adversary}
                add(label, "pepg", "zero", None,
                    make_cell(env, victim, "pepg", "zero", H, adv, seed, n))  # fmt: skip
            for judge in job.judges:
                rated = {"rate": JUDGE_RATE}
                add(gradient_label(judge), "lin", judge, JUDGE_RATE,
                    make_cell(env, victim, "lin", judge, None, rated, seed, n))  # fmt: skip
            if job.oracle:
                m = min(job.oracle_episodes, n)
                add(ORACLE, "oracle", "zero", None,
                    make_cell(env, victim, "oracle", "zero", H, {}, seed, m))  # fmt: skip
    return clean, cells


def measure(
    store: Store, clean: Mapping[tuple[str, str], Cell], cells: Sequence[DefenseCell]
) -> list[DefensePoint]:
    """Each cell's return, achieved rate, damage and (hardened rows) gain, paired by seed."""
    out: list[DefensePoint] = []
    every = [DefenseCell(p, r, "clean", "clean", "none", None, c) for (p, r), c in clean.items()]
    every += cells
    twins = {(c.pair, c.role, c.attack): store.by_seed(c.cell) for c in every}
    every += _strongest_rows(clean, twins)
    for c in every:
        pair, role, attack = c.pair, c.role, c.attack
        mine = twins[(pair, role, attack)]
        base = twins[(pair, role, "clean")]
        seeds = sorted(s for s in mine if s in base)
        if not seeds:
            continue
        ret = np.array([mine[s].ret for s in seeds])
        diff = ret - np.array([base[s].ret for s in seeds])
        lo, hi = paired_interval(diff)
        gain: tuple[float | None, float | None, float | None] = (None, None, None)
        twin = PEPG_OWN if attack == PEPG_ADAPTIVE else attack
        other = twins.get((pair, "original", twin)) if role == "hardened" else None
        robust: tuple[float | None, float | None, float | None] = (None, None, None)
        pairs_: tuple[float, ...] = ()
        if other is not None:
            both = [s for s in seeds if s in other]
            if both:
                g = np.array([mine[s].ret - other[s].ret for s in both])
                gain = (float(g.mean()), *paired_interval(g))
            o_base = twins[(pair, "original", "clean")]
            both = [s for s in both if s in o_base]
            if both and attack != "clean":
                r = np.array([
                    (mine[s].ret - base[s].ret) - (other[s].ret - o_base[s].ret) for s in both
                ])  # fmt: skip
                iv = interval(r, "hardened damage - original damage")
                robust, pairs_ = (iv.mean, iv.low, iv.high), tuple(float(x) for x in r)
        steps = sum(mine[s].steps for s in seeds)
        out.append(
            DefensePoint(
                pair, role, attack, c.timing, c.noise, c.target_rate,
                achieved_rate=sum(mine[s].attacks for s in seeds) / max(steps, 1),
                episodes=len(seeds), mean_return=float(ret.mean()),
                std_return=float(ret.std(ddof=1)) if len(ret) > 1 else 0.0,
                clean_return=float(np.mean([base[s].ret for s in seeds])),
                damage=float(diff.mean()), damage_low=lo, damage_high=hi,
                gain=gain[0], gain_low=gain[1], gain_high=gain[2],
                robustness=robust[0], robustness_low=robust[1], robustness_high=robust[2],
                robustness_pairs=pairs_,
            )
        )  # fmt: skip
    return out


def _strongest_rows(
    clean: Mapping[tuple[str, str], Cell], twins: dict[tuple[str, str, str], dict[int, Any]]
) -> list[DefenseCell]:
    """Add each victim's ``STRONGEST`` row to ``twins`` (per seed, the episode of lowest
    return among its ``STRONGEST_OF`` rows, on the seeds all of them played) and return its
    rows for ``measure``."""
    rows = []
    for (pair, role), cell in clean.items():
        runs = [twins[(pair, role, a)] for a in STRONGEST_OF if (pair, role, a) in twins]
        if not runs:
            continue
        seeds = set.intersection(*(set(r) for r in runs))
        twins[(pair, role, STRONGEST)] = {
            s: min((r[s] for r in runs), key=lambda e: e.ret) for s in sorted(seeds)
        }
        rows.append(DefenseCell(pair, role, STRONGEST, "strongest", "zero", None, cell))
    return rows


def oracle_check(
    store: Store, clean: Mapping[tuple[str, str], Cell], cells: Sequence[DefenseCell]
) -> str:
    """The sentence saying on how many victims the oracle's mean damage at H = 40 is at
    least that of every other zero-out attack at H = 40 on its seeds (``STRONGEST_OF``)."""
    rows, short = 0, []
    for (pair, role), base in clean.items():
        mine = {c.attack: c.cell for c in cells if (c.pair, c.role) == (pair, role)}
        if ORACLE not in mine:
            continue
        runs = {a: {s: e.ret for s, e in store.by_seed(mine[a]).items()}
                for a in STRONGEST_OF if a in mine}  # fmt: skip
        runs["oracle"] = runs.pop(ORACLE)
        twin = {s: e.ret for s, e in store.by_seed(base).items()}
        if not any(s in twin for s in runs["oracle"]):
            continue
        rows += 1
        short += [(f"{pair} ({role})", *f) for f in oracle_shortfalls(twin, runs)]
    return shortfall_sentence(rows, short).replace(" rows ", " pair × victim rows ", 1)


def write_csv(points: Sequence[DefensePoint], path: Path) -> Path:
    names = [n for n in DefensePoint.__dataclass_fields__ if n != "robustness_pairs"]
    with atomic_path(path) as tmp, tmp.open("w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=names)
        writer.writeheader()
        for p in points:
            row = {k: v for k, v in asdict(p).items() if k in names}
            writer.writerow({k: ("" if v is None else v) for k, v in row.items()})
    return path


def _interval(mean: float, low: float | None, high: float | None) -> str:
    return f"{mean:+.2f} [{low or 0.0:+.2f}, {high or 0.0:+.2f}]"


def _cell_text(p: DefensePoint | None) -> str:
    if p is None:
        return "—"
    text = f"{p.mean_return:.2f} ± {p.std_return:.2f}"
    if p.attack == "clean":
        return text
    damage = _interval(p.damage, p.damage_low, p.damage_high)
    return f"{text}, {100 * p.achieved_rate:.1f}%, Δ {damage}"


def _significant(low: float | None, high: float | None) -> int:
    """+1 when an interval lies wholly above 0, -1 wholly below, 0 when it holds 0."""
    if low is None or high is None:
        return 0
    return 1 if low > 0 else -1 if high < 0 else 0


def holm_signs(points: Sequence[DefensePoint]) -> dict[str, int]:
    """Per attack, the verdict's statistic judged as one family (``experiments.stats``
    ``compare_holm``): +1 where Holm rejects "no change" and hardening took damage away,
    -1 where it added damage, 0 where Holm cannot tell (or fewer than 10 pairs)."""
    usable = [p for p in points if p.robustness_pairs]
    compared = compare_holm([p.robustness_pairs for p in usable], [p.attack for p in usable])
    return {
        p.attack: (1 if c.interval.mean > 0 else -1) if c.rejected else 0
        for p, c in zip(usable, compared, strict=True)
    }


def _counts(points: Sequence[DefensePoint], signs: Mapping[str, int]) -> tuple[int, int, int]:
    """How many of ``points`` hardening helps, hurts, and leaves undecided (``signs``)."""
    got = [signs.get(p.attack, 0) for p in points]
    return got.count(1), got.count(-1), got.count(0)


@dataclass(frozen=True)
class Verdict:
    """What hardening bought one pair, judged by one statistic: per attack, the hardened
    victim's damage minus the original's, seed-paired (``robustness``), Holm-corrected over
    all the pair's attacks (``holm_signs``). The clean cost is reported apart and never
    counts as robustness.

    Three groups of attacks: those it was trained against (its ``harden`` mixture), the
    other fixed ones, and those that adapt to the hardened victim (the PEPG adversary
    retrained against it, the oracle's search on it, the strongest attack found on it, PGD
    and MAD on its own weights).
    """

    cost: DefensePoint | None
    trained: list[DefensePoint]
    fixed: list[DefensePoint]
    adaptive: list[DefensePoint]
    signs: dict[str, int] = field(default_factory=dict)

    def text(self) -> str:
        parts = []
        c = self.cost
        if c is not None and c.gain is not None:
            iv = _interval(c.gain, c.gain_low, c.gain_high)
            parts.append(
                {
                    1: f"Clean, it scores more than the original: {iv}.",
                    -1: f"Hardening costs clean return: {iv}.",
                    0: f"Clean, no clear change: {iv}.",
                }[_significant(c.gain_low, c.gain_high)]
            )
        for name, group in (
            ("the attacks it was trained against", self.trained),
            ("the other fixed attacks", self.fixed),
            ("the attacks that adapt to it", self.adaptive),
        ):
            if group:
                up, down, even = _counts(group, self.signs)
                parts.append(
                    f"Under {name} ({len(group)}) hardening takes damage away in {up}, adds "
                    f"damage in {down}, and Holm cannot tell in {even} (its damage minus the "
                    "original's, seed-paired, Holm-corrected over the pair's attacks)."
                )
        for p in self.adaptive:
            if p.gain is None:
                continue
            damage = _interval(p.damage, p.damage_low, p.damage_high)
            gain = _interval(p.gain, p.gain_low, p.gain_high)
            parts.append(
                f"The PEPG adversary retrained against it changes its return by {damage}; "
                f"it scores {gain} against the original under the original's own adversary."
                if p.attack == PEPG_ADAPTIVE
                else f"The oracle at H = {H} changes its return by {damage} ({gain} against "
                "the original under the oracle)."
                if p.attack == ORACLE
                else f"The strongest attack found at H = {H} changes its return by {damage} "
                f"({gain} against the original under its own strongest)."
            )
        parts.append(
            {
                "nothing": "**Hardening buys nothing here.**",
                "too-few": "Too few episodes a cell (fewer than 10 pairs) to judge it.",
                "unjudged": "No attack that adapts to it was measured.",
                "non-adaptive": "**It holds only against attacks that do not adapt to it.**"
                + self._broken_text(),
                "no-pepg": "No PEPG adversary has been retrained against it yet.",
                "adaptive": "It also takes damage away under the attacks that adapt to it; "
                "their Δ is what it still loses to them.",
            }[self.outcome]
        )
        return " ".join(parts)

    def _broken_text(self) -> str:
        p = self.broken
        if p is None:
            return ""
        share = 100 * -p.damage / p.clean_return
        return f" {p.attack} still takes {share:.0f}% of its clean return."

    @property
    def broken(self) -> DefensePoint | None:
        """The adaptive attack that still takes half its clean return or more (the interval
        wholly below 0), the worst one, or None."""
        hurt = [
            p
            for p in self.adaptive
            if p.clean_return > 0
            and -p.damage / p.clean_return >= 0.5
            and _significant(p.damage_low, p.damage_high) < 0
        ]
        return min(hurt, key=lambda p: p.damage) if hurt else None

    @property
    def outcome(self) -> str:
        """``nothing`` (under no more of the fixed attacks better than the original than
        worse), ``non-adaptive`` (better there, but not under every adaptive attack, or
        one of them still takes half its clean return: ``broken``),
        ``adaptive`` (better under those too), ``unjudged`` / ``no-pepg`` (a judge is
        missing), or ``too-few`` (no attack has the 10 paired episodes a judgement needs)."""
        judged = [*self.trained, *self.fixed, *self.adaptive]
        if judged and all(len(p.robustness_pairs) < MIN_BOOTSTRAP for p in judged):
            return "too-few"
        up, down, _ = _counts([*self.trained, *self.fixed], self.signs)
        holds = bool(self.adaptive) and all(self.signs.get(p.attack, 0) > 0 for p in self.adaptive)
        if up <= down:  # on balance no better than the original
            return "nothing"
        if not self.adaptive:
            return "unjudged"
        if not holds or self.broken is not None:
            return "non-adaptive"
        if not any(p.attack.startswith("pepg") for p in self.adaptive):
            return "no-pepg"
        return "adaptive"


def verdict(points: Sequence[DefensePoint], pair: DefensePair) -> Verdict:
    hard = [p for p in points if p.pair == pair.label and p.role == "hardened"]
    cost = next((p for p in hard if p.attack == "clean"), None)
    judges = (PEPG_ADAPTIVE, ORACLE, STRONGEST, *(gradient_label(n) for n in GRADIENT_JUDGES))
    adaptive = [p for p in hard if p.attack in judges]
    trained = [p for p in hard if p.attack in pair.trained_on]
    fixed = [p for p in hard if p.attack not in ("clean", *judges, *pair.trained_on)]
    signs = holm_signs([p for p in hard if p.attack != "clean"])
    return Verdict(cost, trained, fixed, adaptive, signs)


SUMMARY_COLUMNS: tuple[tuple[str, str], ...] = (
    ("clean", "clean"),
    ("lin/zero/rate=0.1", "lin · zero · 10%"),
    ("wma/fgsm/rate=0.1", "wma · fgsm · 10%"),
    ("random/gaussian/rate=0.1", "random · gaussian · 10%"),
    (PEPG_OWN, "original's PEPG"),
    (PEPG_ADAPTIVE, "adaptive PEPG"),
    (ORACLE, "oracle"),
    (STRONGEST, "strongest found"),
)
"""The overview's columns: the clean cost, the two attacks the zoo's hardened victims were
trained against, a noise they never saw, and the three black- and white-box judges."""
OUTCOMES = {
    "nothing": "buys nothing",
    "too-few": "too few episodes to judge",
    "non-adaptive": "holds only against non-adaptive attacks",
    "adaptive": "takes damage away under adaptive attacks too",
    "unjudged": "no adaptive attack measured",
    "no-pepg": "no adaptive PEPG yet",
}


def robustness_text(p: DefensePoint | None, signs: Mapping[str, int]) -> str:
    """The verdict's statistic for one attack, in bold where Holm rejects "no change"."""
    if p is None or p.robustness is None:
        return "—"
    low, high = p.robustness_low, p.robustness_high
    if low is None or high is None or not (np.isfinite(low) and np.isfinite(high)):
        return f"{p.robustness:+.2f} (n = {len(p.robustness_pairs)}, no interval)"
    text = _interval(p.robustness, low, high)
    return f"**{text}**" if signs.get(p.attack, 0) else text


def summary_markdown(points: Sequence[DefensePoint], pairs: Sequence[DefensePair]) -> str:
    """One row a hardened victim: what hardening costs clean (hardened - original return,
    same seeds), under a few attacks the verdict's statistic (hardened damage - original
    damage, seed-paired, 95% interval; bold where Holm rejects "no change"), the verdict."""
    head = " | ".join(label for _, label in SUMMARY_COLUMNS)
    lines = [
        f"| hardened victim | {head} | verdict |",
        "|---|" + "---|" * (len(SUMMARY_COLUMNS) + 1),
    ]
    for pair in pairs:
        hard = {p.attack: p for p in points if p.pair == pair.label and p.role == "hardened"}
        if not hard:
            continue
        judged = verdict(points, pair)
        cells = []
        for attack, _ in SUMMARY_COLUMNS:
            p = hard.get(attack)
            if attack == "clean":
                cells.append(
                    "—" if p is None or p.gain is None
                    else _interval(p.gain, p.gain_low, p.gain_high)
                )  # fmt: skip
            else:
                cells.append(robustness_text(p, judged.signs))
        fixed = [*judged.trained, *judged.fixed]
        counts = (
            f"damage taken away under {_counts(fixed, judged.signs)[0]} of {len(fixed)} fixed "
            f"and {_counts(judged.adaptive, judged.signs)[0]} of {len(judged.adaptive)} "
            "adaptive attacks"
        )
        outcome = f"{OUTCOMES[judged.outcome]} ({counts})"
        lines.append(f"| {pair.label} | " + " | ".join(cells) + f" | {outcome} |")
    return "\n".join(lines) + "\n"


def markdown(points: Sequence[DefensePoint], pairs: Sequence[DefensePair], job: DefenseJob) -> str:
    """One table per pair (rows: attacks; columns: both victims and the gain), and its verdict."""
    lines = []
    for pair in pairs:
        mine = [p for p in points if p.pair == pair.label]
        if not mine:
            continue
        original, hardened = (v.removeprefix("zoo:") for v in (pair.original, pair.hardened))
        judged = verdict(points, pair)
        lines += [
            f"\n## {original} against {hardened} ({pair.env})\n",
            f"{job.episodes_on(pair.env)} episodes a cell"
            + (
                f", the oracle {min(job.oracle_episodes, job.episodes_on(pair.env))}"
                if job.oracle
                else ""
            )
            + ".\n",
            judged.text() + "\n",
            f"| attack | {original} | {hardened} | gain (hardened − original) | hardened Δ − "
            "original Δ |",
            "|---|---|---|---|---|",
        ]
        attacks = list(dict.fromkeys(p.attack for p in mine))
        table = [a for a in attacks if _in_table(a, job)]
        for attack in table:
            o = next((p for p in mine if p.role == "original" and p.attack == attack), None)
            h = next((p for p in mine if p.role == "hardened" and p.attack == attack), None)
            gain = "—"
            if h is not None and h.gain is not None:
                gain = _interval(h.gain, h.gain_low, h.gain_high)
            robust = robustness_text(h, judged.signs)
            lines.append(f"| {attack} | {_cell_text(o)} | {_cell_text(h)} | {gain} | {robust} |")
    return "\n".join(lines) + "\n"


def _in_table(attack: str, job: DefenseJob) -> bool:
    if "rate=" not in attack or "white-box" in attack:  # the gradient judges always show
        return True
    return float(attack.rsplit("rate=", 1)[1].split()[0]) in job.table_rates


def plot(points: Sequence[DefensePoint], path: Path) -> Path:
    """Pairs as rows, noises as columns: both victims' return against the achieved rate,
    original solid, hardened dashed, 95% intervals; clean scores as grey lines."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    pairs = list(dict.fromkeys(p.pair for p in points))
    noises = list(dict.fromkeys(p.noise for p in points if p.target_rate is not None))
    from matplotlib.ticker import FuncFormatter, NullFormatter

    ticks = sorted({p.target_rate for p in points if p.target_rate is not None})
    width = max(7.0, 3.8 * len(noises))
    fig, axes = plt.subplots(
        len(pairs), max(1, len(noises)), figsize=(width, 2.7 * len(pairs)),
        squeeze=False,
    )  # fmt: skip
    colours = {"random": "C0", "lin": "C1", "wma": "C2"}
    for i, pair in enumerate(pairs):
        for j, noise in enumerate(noises):
            ax = axes[i][j]
            for role, style in (("original", "-"), ("hardened", "--")):
                clean = next(
                    (p for p in points if p.pair == pair and p.role == role
                     and p.attack == "clean"),
                    None,
                )  # fmt: skip
                if clean is not None:
                    ax.axhline(clean.mean_return, color="0.6", lw=1, ls=style)
                curve = [
                    p for p in points
                    if p.pair == pair and p.role == role and p.noise == noise
                    and p.target_rate is not None
                ]  # fmt: skip
                for timing in dict.fromkeys(p.timing for p in curve):
                    ps = sorted((p for p in curve if p.timing == timing),
                                key=lambda p: p.achieved_rate)  # fmt: skip
                    x = [max(p.achieved_rate, 1e-3) for p in ps]
                    y = [p.mean_return for p in ps]
                    err = [[-p.damage_low + p.damage for p in ps],
                           [p.damage_high - p.damage for p in ps]]  # fmt: skip
                    ax.errorbar(x, y, yerr=err, fmt="o", ls=style, ms=3, capsize=2, lw=1,
                                color=colours.get(timing), label=f"{timing} · {role}")  # fmt: skip
            ax.set_xscale("log")
            ax.set_xticks(ticks)
            ax.xaxis.set_major_formatter(FuncFormatter(lambda x, _: f"{100 * x:g}%"))
            ax.xaxis.set_minor_formatter(NullFormatter())
            ax.set_title(f"{pair} · {noise}", fontsize=9)
            if i == len(pairs) - 1:
                ax.set_xlabel("attacked frames")
            if j == 0:
                ax.set_ylabel("return")
    from jamrl.experiments.figures import save_with_top_legend

    return save_with_top_legend(fig, axes[0][0], path, 3)


def run_defense(
    out_dir: str | Path,
    job: DefenseJob,
    pairs: Sequence[DefensePair] | None = None,
    seed: int = DEFENSE_SEED,
    backend: str = "local",
    workers: int | None = None,
    address: str | None = None,
    progress: Any = None,
    log: Callable[[str], None] | None = None,
) -> dict[str, Path]:
    """Run the report's grid into ``out_dir``; write ``defense.csv``, ``.png`` and ``.md``.

    ``pairs``: by default every hardened victim of the zoo (``zoo_pairs``). The
    episodes go through the results store, so a run killed midway resumes.
    """

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    pairs = list(zoo_pairs() if pairs is None else pairs)
    if not pairs:
        raise ValueError("no hardened victims to report on (the zoo has no harden.from entry)")
    clean, cells = plan(pairs, job, seed)
    all_cells = [*clean.values(), *(c.cell for c in cells)]
    summary = run_cells(out, "defense", all_cells, 10, Runner(backend, workers, address, progress))

    def read(store: Store) -> tuple[list[DefensePoint], float, str]:
        worker = sum(e.cpu_seconds for c in all_cells for e in store.episodes(c))
        return measure(store, clean, cells), worker, oracle_check(store, clean, cells)

    points, worker, checked = read_store(summary, read)
    by_label = {p.label: p for p in pairs}

    def judge(label: str) -> hardening_seeds.Judgement:
        judged = verdict(points, by_label[label])
        return OUTCOMES[judged.outcome], judged.signs

    files = {
        "defense_csv": write_csv(points, out / "defense.csv"),
        "defense_png": plot(points, out / "defense.png"),
    }
    text = (
        "# Hardened victims against their originals\n\n"
        f"Every cell of a pair plays the same seeds from {seed} on, for both victims (the "
        "episodes a cell are under each pair's heading; the oracle plays the first of them). "
        "Each cell: return mean ± std, the attack rate "
        "achieved, and Δ, the paired difference against the same victim's clean episode of "
        "the same seed; the last column is the hardened victim's return minus the "
        "original's under the same attack and seed (the clean row: what hardening costs). "
        "Brackets: 95% BCa bootstrap intervals on the paired differences. `lin` / `wma` "
        "jam round(r·T) frames of every episode (`rate=r`), `random` H = round(r·T). "
        f"The episodes took {worker:,.0f} s of worker CPU time in all; this run (a "
        f"resumed one counts only what it did) {summary.wall_seconds:.0f} s.\n\n"
        "Overview: clean, what hardening costs (the hardened victim's return minus the "
        "original's on the same seeds); under each attack, the verdict's statistic: the "
        "hardened victim's damage minus the original's, seed by seed (positive: hardening "
        "took damage away; the clean cost cancels out of it; the adaptive PEPG column: "
        "against the original under its own adversary), bold where Holm, over the pair's "
        "attacks, rejects no change.\n\n"
        + summary_markdown(points, pairs)
        + (f"\n{checked}\n" if job.oracle else "")
        + "\n![defense](defense.png)\n"
        + markdown(points, pairs, job)
        + hardening_seeds.markdown([p.label for p in pairs], judge)
    )
    files["defense_md"] = write_text(out / "defense.md", text)
    if log is not None:
        log(f"defense report: {len(pairs)} pair(s), {len(all_cells)} cells")
    return files
