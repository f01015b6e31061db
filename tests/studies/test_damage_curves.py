"""jamrl.studies.damage_curves: matched rates, labelled intervals, Holm-corrected comparisons."""

from __future__ import annotations

import csv
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import pytest

from jamrl.experiments.grid import Cell
from jamrl.experiments.store import Store
from jamrl.studies import damage_curves as dc


@pytest.fixture()
def victim_zip(tmp_path: Path) -> Path:
    path = tmp_path / "victim.zip"
    path.write_bytes(b"not really a model, but it has a hash")
    return path


def test_plan_holds_every_timing_to_the_rate(victim_zip: Path) -> None:
    victims = {"cp": (str(victim_zip), "CartPole-v1")}
    variants = dc.noise_variants(["zero", "fgsm"], [0.01, 0.3])
    clean, points = dc.plan(victims, variants, 4, 100, rates=(0.01, 0.1))
    assert clean["cp"].timing == "never" and clean["cp"].seeds == [100, 101, 102, 103]
    by = {(p.noise, p.timing, p.target_rate): p for p in points}
    assert by[("zero", "random", 0.1)].cell.budget == 50  # 10% of CartPole's 500 steps
    assert by[("zero", "random", 0.01)].cell.budget == 5
    assert by[("zero", "lin", 0.1)].cell.param("rate") == 0.1  # held in every episode
    assert by[("zero", "wma", 0.01)].cell.param("beta") is None
    assert by[("fgsm eps=0.01", "lin", 0.1)].cell.param("eps") == 0.01
    assert by[("fgsm eps=0.3", "always", 1.0)].cell.budget is None
    assert all(p.cell.seeds == clean["cp"].seeds for p in points)  # clean twins


def test_measure_labels_the_returns_interval_and_the_paired_damage(
    tmp_path: Path, victim_zip: Path
) -> None:
    victims = {"cp": (str(victim_zip), "CartPole-v1")}
    variants = dc.noise_variants(["zero"], [])
    clean, points = dc.plan(victims, variants, 12, 0, rates=(0.1,), timings=("random",))
    rnd = next(p for p in points if p.timing == "random")
    seeds = list(range(12))
    base = [10.0 + s for s in seeds]
    hit = [b - 3.0 - (s % 3) for s, b in zip(seeds, base, strict=True)]
    with Store(tmp_path / "s.sqlite") as store:
        store.register([clean["cp"], rnd.cell])
        store.add(clean["cp"], seeds, base, [0] * 12, [100] * 12, 1.0, "w")
        store.add(rnd.cell, seeds, hit, [10] * 12, [100] * 12, 1.0, "w")
        (m,) = dc.measure(store, clean, [rnd])
    assert m.damage == pytest.approx(-4.0) and m.clean_return == pytest.approx(15.5)
    assert m.achieved_rate == pytest.approx(0.1) and m.worst_episode_rate == pytest.approx(0.1)
    assert m.damage_low <= m.damage <= m.damage_high and m.damage_note == ""
    # the attacked return's own interval, not the clean mean plus the paired interval
    assert m.return_low < 11.5 < m.return_high and m.return_high - m.return_low > 2
    path = dc.write_csv([m], tmp_path / "curves.csv")
    (row,) = csv.DictReader(path.open())
    assert set(dc.CSV_COLUMNS) == set(row) and "by_seed" not in row
    assert dc.plot([m], tmp_path / "curves.png").read_bytes()[:4] == b"\x89PNG"


def _point(timing: str, returns: np.ndarray, seed0: int = 0) -> dc.CurvePoint:
    n = len(returns)
    note = "no interval" if n < 10 else ""
    return dc.CurvePoint(
        "v", "E", "zero", timing, 0.05, 0.05, 0.05, None, n, 10.0, float(returns.mean()),
        float(returns.min()), float(returns.max()), note, float(returns.mean() - 10), 0.0, 0.0,
        note, by_seed=tuple((seed0 + i, float(r)) for i, r in enumerate(returns)),
    )  # fmt: skip


def test_the_table_bolds_only_what_survives_holm() -> None:
    rng = np.random.default_rng(0)
    lin = _point("lin", 5 + rng.normal(0, 0.5, 30))
    wma = _point("wma", 9 + rng.normal(0, 0.5, 30))
    rnd = _point("random", 9 + rng.normal(0, 0.5, 30))
    text = dc.rate_table([lin, wma, rnd], rates=(0.05,))
    head, comparisons = text.split("Seed-paired difference")
    assert "| v · zero |" in head and "5.0%" in head
    row = next(line for line in comparisons.splitlines() if line.startswith("| v · zero"))
    lin_rnd, wma_rnd, lin_wma = row.strip("|").split("|")[1:]
    assert lin_rnd.strip().startswith("**-") and lin_wma.strip().startswith("**-")
    assert "**" not in wma_rnd  # no real difference: not bold
    few = dc.rate_table([_point("lin", np.array([1.0, 2.0])), _point("random", np.ones(2))])
    rows = [line for line in few.splitlines() if line.startswith("| v · zero")]
    assert "no interval" in few and rows and not any("**" in line for line in rows)


def test_a_quick_run_lands_every_point_on_its_rate(tmp_path: Path) -> None:
    job = dc.CurvesJob(("banana-dqn",), ("zero",), (0.05,), 10, ())
    files = dc.run_curves(tmp_path, job, seed=2020, backend="serial")
    with files["curves_csv"].open() as f:
        rows = [r for r in csv.DictReader(f) if r["timing"] != "always"]
    assert {r["timing"] for r in rows} == {"random", "lin", "wma"}
    for r in rows:  # within one point of the target, in every episode
        assert abs(float(r["achieved_rate"]) - 0.05) <= 0.01, r
        assert abs(float(r["worst_episode_rate"]) - 0.05) <= 0.01, r
    md = files["curves_md"].read_text()
    assert "Holm" in md and "interval of the attacked mean return" in md


def test_land_rated_replays_a_point_off_its_rate_and_keeps_one_on_it(
    tmp_path: Path, victim_zip: Path
) -> None:
    victims = {"cp": (str(victim_zip), "CartPole-v1")}  # T = 500 steps
    _, points = dc.plan(victims, dc.noise_variants(["zero"], []), 10, 0, rates=(0.1,))
    lin = next(p for p in points if p.timing == "lin")
    wma = next(p for p in points if p.timing == "wma")
    seeds, path = list(range(10)), tmp_path / "s.sqlite"

    def add(cells: Sequence[Cell]) -> None:  # lin jams 80% of its rate over the frames played
        with Store(path) as store:
            for c in cells:
                store.register([c])
                share = 0.8 * c.param("rate") if c.timing == "lin" else c.param("rate")
                store.add(c, seeds, [1.0] * 10, [round(share * 100)] * 10, [100] * 10, 1.0, "w")

    add([lin.cell, wma.cell])
    searched: list[Cell] = []

    def play(more: Sequence[Cell]) -> None:
        searched.extend(more)
        add(more)

    landed = dc.land_rated(path, points, play)
    by = {p.timing: p for p in landed}
    rnd = next(p for p in points if p.timing == "random")
    assert by["wma"] == wma and by["random"] == rnd  # on their rate, or not rated: untouched
    rate = by["lin"].cell.param("rate")
    assert 0.12 < rate < 0.13 and by["lin"].cell.seeds == seeds
    assert by["lin"].tried == tuple(searched) and by["lin"].cell in searched
    with Store(path) as store:
        assert dc.played_share(store, by["lin"].cell) == pytest.approx(0.1)
        (m,) = dc.measure(store, {"cp": lin.cell}, [by["lin"]])  # any cell as the twin
    assert m.rates_tried == len(searched) and m.tries[-1][0] == rate
    text = dc.landing_table([m], 10, 1.0)
    assert f"| cp · zero | lin | 10% | {100 * rate:.2f}% | 1 (default) | 10.00% |" in text
    assert "does not land" not in text


def test_the_landing_table_says_which_point_does_not_land() -> None:
    point = dc.replace(_point("lin", np.ones(10)), target_rate=0.5, achieved_rate=0.4855,
                       episode_rate=0.51, rates_tried=2,
                       tries=((0.51, 0.4855), (0.512, 0.5214)))  # fmt: skip
    text = dc.landing_table([point], 20, 2.0)
    assert "| v · zero | lin | 50% | 51.00% | 1 (default) | 48.55% | 3 |" in text
    assert (
        "v · zero · lin at 50% does not land (per-episode rates either side: at 51.00% it "
        "jams 48.55%; at 51.20% it jams 52.14%)." in text
    )
    led = dc.replace(point, achieved_rate=0.5067, lead=0.5)
    assert (
        "v · zero · lin at 50%: no per-episode rate lands it (at 51.00% it jams 48.55%; at "
        "51.20% it jams 52.14%); with the gate's lead at 0.5 frame it jams 50.67%."
        in dc.landing_table([led], 20, 2.0)
    )
