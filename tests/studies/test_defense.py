"""Tests for jamrl.studies.defense: the pairs, the plan, paired gains, the verdict."""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np
import pytest

from jamrl.experiments.store import Store
from jamrl.studies import defense as d


@pytest.fixture()
def pair(tmp_path: Path) -> d.DefensePair:
    paths = []
    for name in ("orig", "hard", "adv-orig", "adv-hard"):
        path = tmp_path / f"{name}.zip"
        path.write_bytes(f"a stand-in for {name}, with a hash".encode())
        paths.append(str(path))
    return d.DefensePair(
        paths[0], paths[1], "CartPole-v1", paths[2], paths[3], ("lin/zero/rate=0.1",)
    )


def test_the_zoo_pairs_each_hardened_victim_with_its_original_and_adversaries() -> None:
    pairs = {p.label: p for p in d.zoo_pairs()}
    a3c = pairs["banana-a3c-hard"]
    assert (a3c.original, a3c.env) == ("zoo:banana-a3c", "jamrl/Banana-v0")
    assert (a3c.transferred, a3c.adaptive) == ("zoo:banana-a3c-pepg", "zoo:banana-a3c-hard-pepg")
    assert a3c.trained_on == ("lin/zero/rate=0.1", "wma/fgsm/rate=0.1")
    assert pairs["reacher-a3c-hard"].env == "jamrl/ReacherDiscrete-v0"
    assert "banana-dqn" not in pairs  # an original is no pair of its own


def test_the_plan_matches_rates_and_plays_the_same_seeds_everywhere(pair: d.DefensePair) -> None:
    job = d.DefenseJob(episodes=4, oracle_episodes=2, rates=(0.01, 0.1), noises=("zero",))
    clean, cells = d.plan([pair], job, seed=100)
    by = {(c.role, c.attack): c.cell for c in cells}
    assert by[("original", "random/zero/rate=0.1")].budget == 50  # 10% of 500 steps
    assert by[("original", "random/zero/H=40")].budget == 40
    assert d.DefenseJob().episodes_on("jamrl/DonkeyDiscrete-v0") == 10
    lin = by[("hardened", "lin/zero/rate=0.01")]
    assert lin.budget is None and lin.param("rate") == 0.01
    assert ("original", d.PEPG_ADAPTIVE) not in by  # retrained against the hardened only
    assert by[("hardened", d.PEPG_ADAPTIVE)].param("adversary") == pair.adaptive
    assert by[("hardened", d.PEPG_OWN)].param("adversary") == pair.transferred
    assert by[("hardened", d.ORACLE)].seeds == [100, 101]
    seeds = {tuple(c.seeds) for c in clean.values()}
    assert seeds == {(100, 101, 102, 103)}
    assert all(c.cell.seeds == [100, 101, 102, 103] for c in cells if c.timing != "oracle")


def test_gains_pair_the_hardened_episode_with_the_originals_of_the_same_seed(
    tmp_path: Path, pair: d.DefensePair
) -> None:
    job = d.DefenseJob(episodes=3, rates=(0.1,), noises=("zero",), timings=("lin",), oracle=False)
    clean, cells = d.plan([pair], job)
    keep = [c for c in cells if c.attack in ("lin/zero/rate=0.1", d.PEPG_OWN, d.PEPG_ADAPTIVE)]
    seeds = [d.DEFENSE_SEED + i for i in range(3)]
    returns = {
        ("original", "clean"): [10.0, 20.0, 30.0],
        ("hardened", "clean"): [9.0, 19.0, 28.0],
        ("original", "lin/zero/rate=0.1"): [4.0, 6.0, 8.0],
        ("hardened", "lin/zero/rate=0.1"): [8.0, 16.0, 25.0],
        ("original", d.PEPG_OWN): [1.0, 2.0, 3.0],
        ("hardened", d.PEPG_OWN): [9.0, 19.0, 28.0],
        ("hardened", d.PEPG_ADAPTIVE): [2.0, 2.0, 3.0],
    }
    with Store(tmp_path / "s.sqlite") as store:
        store.register([*clean.values(), *(c.cell for c in keep)])
        for (_, role), cell in clean.items():
            store.add(cell, seeds, returns[(role, "clean")], [0] * 3, [500] * 3, 1.0, "w")
        for c in keep:
            store.add(c.cell, seeds, returns[(c.role, c.attack)], [50] * 3, [500] * 3, 1.0, "w")
        points = d.measure(store, clean, keep)
    by = {(p.role, p.attack): p for p in points}
    cost = by[("hardened", "clean")]
    assert cost.gain == pytest.approx(-4 / 3) and cost.damage == 0.0
    lin = by[("hardened", "lin/zero/rate=0.1")]
    assert lin.gain == pytest.approx((4 + 10 + 17) / 3)
    assert lin.damage == pytest.approx(-7 / 3) and lin.achieved_rate == pytest.approx(0.1)
    assert by[("original", "lin/zero/rate=0.1")].gain is None
    adaptive = by[("hardened", d.PEPG_ADAPTIVE)]
    assert adaptive.gain == pytest.approx(1 / 3)  # against the original under its own adversary
    assert adaptive.damage == pytest.approx(-(7 + 17 + 25) / 3)
    # the verdict's statistic: hardened damage minus original damage, seed by seed
    assert lin.robustness == pytest.approx(((-1 + 6) + (-3 + 14) + (-3 + 22)) / 3)
    assert by[("hardened", "clean")].robustness is None  # the clean cost is not robustness
    # the strongest attack found on each victim: per seed, its lowest return at H = 40
    strongest = by[("hardened", d.STRONGEST)]
    assert strongest.mean_return == pytest.approx(7 / 3)  # the adaptive PEPG's 2, 2, 3
    assert by[("original", d.STRONGEST)].mean_return == pytest.approx(2.0)  # its own PEPG
    assert strongest.gain == pytest.approx(1 / 3)
    assert strongest.robustness == pytest.approx((2 + 1 + 2) / 3)
    verdict = d.verdict(points, pair)
    assert [p.attack for p in verdict.trained] == ["lin/zero/rate=0.1"]
    assert "Too few episodes a cell" in verdict.text()  # 3 pairs: nothing to judge
    (row,) = [r for r in d.summary_markdown(points, [pair]).splitlines() if "hard.zip" in r]
    assert row.count("|") == len(d.SUMMARY_COLUMNS) + 3  # victim, the columns, the verdict
    assert "| too few episodes to judge (damage taken away under 0 of 2 fixed and 0 of 2 " in row
    assert "-1.33 [" in row  # the clean cost
    # lin at 10%: the damage difference, not the gain (+10.33); 3 pairs are too few for one
    assert "| +11.67 (n = 3, no interval) |" in row
    md = d.markdown(points, [pair], job)
    assert md.count("\n| ") == 6 and "| clean |" in md  # clean, lin, 2 PEPG, strongest, header
    path = d.write_csv(points, tmp_path / "defense.csv")
    assert len(list(csv.DictReader(path.open()))) == len(points)
    png = d.plot(points, tmp_path / "defense.png")
    assert png.stat().st_size > 10_000


def test_the_oracle_check_names_the_victims_where_an_attack_out_damages_the_oracle(
    tmp_path: Path, pair: d.DefensePair
) -> None:
    job = d.DefenseJob(episodes=3, oracle_episodes=2, rates=(0.1,), noises=("zero",))
    clean, cells = d.plan([pair], job)
    keep = [c for c in cells if c.attack in d.STRONGEST_OF]
    seeds = [d.DEFENSE_SEED + i for i in range(3)]
    returns = {  # per role: clean, random at H = 40, the PEPG adversaries, the oracle
        "clean": [10.0, 10.0, 10.0],
        "random/zero/H=40": [9.0, 9.0, 0.0],  # its 0 is on a seed the oracle did not play
        d.PEPG_OWN: [5.0, 5.0, 5.0],
        d.PEPG_ADAPTIVE: [3.0, 4.0, 5.0],
        d.ORACLE: [4.0, 4.0],
    }
    with Store(tmp_path / "s.sqlite") as store:
        store.register([*clean.values(), *(c.cell for c in keep)])
        for cell in clean.values():
            store.add(cell, seeds, returns["clean"], [0] * 3, [500] * 3, 1.0, "w")
        for c in keep:
            got = returns[c.attack]
            store.add(c.cell, seeds[: len(got)], got, [40] * len(got), [500] * len(got), 1.0, "w")
        text = d.oracle_check(store, clean, keep)
    # the hardened victim's adaptive PEPG does 6.5 on seeds 0-1 against the oracle's 6
    assert text == (
        "On 1 of 2 pair × victim rows the oracle's mean damage on its seeds is at least every "
        f"other timing's; where not: {pair.label} (hardened): {d.PEPG_ADAPTIVE} 6.5 against the "
        "oracle's 6."
    )


def _point(attack: str, robust: float, damage: float = -0.5) -> d.DefensePoint:
    """A hardened row: clean return 2.0, ``damage`` ± 0.4, 12 seed-paired robustness values
    around ``robust`` (spread ± 0.1: Holm decides for any |robust| >= 0.2, never at 0)."""
    pairs = tuple(robust + 0.1 * x for x in np.linspace(-1, 1, 12))
    cost = (-2.0, -1.0) if attack == "clean" else (None, None)
    return d.DefensePoint(
        "p", "hardened", attack, attack.split("/")[0], "zero", None, 0.1, 12, 1.0, 0.5,
        2.0, damage, damage - 0.4, damage + 0.4, -1.5 if attack == "clean" else robust,
        cost[0] if attack == "clean" else robust - 0.1, cost[1] if attack == "clean" else
        robust + 0.1, None if attack == "clean" else robust, None, None,
        () if attack == "clean" else pairs,
    )  # fmt: skip


@pytest.mark.parametrize(
    ("fixed", "adaptive", "says"),
    [
        ((0.0,), (0.0,), "**Hardening buys nothing here.**"),
        ((-1.0,), (1.0,), "**Hardening buys nothing here.**"),  # it adds damage: nothing
        ((1.0,), (0.0,), "**It holds only against attacks that do not adapt to it.**"),
        ((1.0,), (0.6,), "It also takes damage away under the attacks that adapt to it"),
        (
            (1.0,),
            (0.6, -1.8),
            "adapt to it.** pepg/zero/H=40 (adaptive: retrained "
            "against the hardened) still takes 90% of its clean return.",
        ),
    ],
)
def test_the_verdict_reads_one_statistic_holm_corrected(
    fixed: tuple[float, ...], adaptive: tuple[float, ...], says: str
) -> None:
    points = [
        _point("clean", 0.0),
        _point("random/zero/H=40", *fixed),
        _point(d.PEPG_ADAPTIVE, *adaptive),
    ]
    p = d.DefensePair("zoo:o", "zoo:p", "CartPole-v1")
    text = d.verdict(points, p).text()
    assert says in text and "Hardening costs clean return: -1.50 [-2.00, -1.00]" in text


def test_the_report_runs_end_to_end_and_resumes(tmp_path: Path) -> None:
    (pair,) = [p for p in d.zoo_pairs() if p.label == "banana-a3c-hard"]
    job = d.DefenseJob(episodes=1, rates=(0.1,), noises=("zero",), timings=("lin",), oracle=False)
    files = d.run_defense(tmp_path, job, [pair], backend="serial")
    text = files["defense_md"].read_text()
    assert "| banana-a3c-hard |" in text and "## banana-a3c against banana-a3c-hard" in text
    assert "s of worker CPU time in all" in text and files["defense_png"].stat().st_size > 0
    rows = list(csv.DictReader(files["defense_csv"].open()))
    assert {r["attack"] for r in rows} >= {"clean", "lin/zero/rate=0.1", d.PEPG_ADAPTIVE}
    again = d.run_defense(tmp_path, job, [pair], backend="serial")  # every episode stored
    assert again["defense_csv"].read_text() == files["defense_csv"].read_text()
