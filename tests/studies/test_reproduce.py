"""Tests for ``reproduce``: Table 1's grid, n/a cells, and a small end-to-end run."""

from __future__ import annotations

import csv
import importlib
import warnings
from pathlib import Path

import pytest

from jamrl.experiments.grid import NO_ATTACK
from jamrl.studies import paper
from jamrl.studies.reproduce import SEED, reproduce, table1_layouts

table1 = importlib.import_module("jamrl.studies.reproduce")

MISSING = "zoo:no-such-victim-for-tests"


def test_table1_layout_has_the_papers_grid() -> None:
    paper_layout, budget_layout = table1_layouts(episodes=10)
    assert len(paper_layout.rows) == 6 and [c for c, _ in paper_layout.columns] == [
        "baseline",
        "random",
        "wma",
        "pepg",
        "lin",
    ]
    for row, _ in paper_layout.rows:
        (baseline,) = paper_layout.cells[(row, "baseline")]
        assert baseline.timing == NO_ATTACK and baseline.episodes == 30 and baseline.seed == SEED
        for col in ("random", "wma", "pepg", "lin"):
            cells = paper_layout.cells[(row, col)]
            assert [c.noise for c in cells] == ["zero", "gaussian", "fgsm"]
            assert all(c.episodes == 10 for c in cells)
            # the three noises replay the baseline's 30 seeds, 10 each
            assert [c.seed for c in cells] == [SEED, SEED + 10, SEED + 20]
            capped = budget_layout.cells[(row, col)]
            assert all(c.budget == paper.H for c in capped)
        assert {c.budget for c in paper_layout.cells[(row, "random")]} == {40}
        assert {c.budget for c in paper_layout.cells[(row, "wma")]} == {None}
        assert {c.param("beta") for c in paper_layout.cells[(row, "lin")]} == {0.3}
        assert paper_layout.cells[(row, "random")] == budget_layout.cells[(row, "random")]
    assert paper_layout.paper[("banana/dqn", "wma")] == (3.2, 2.3)
    assert not budget_layout.paper


def test_missing_zoo_victims_become_na_cells() -> None:
    """The one test that looks at the real zoo: absent victims are n/a, not dropped."""
    from jamrl.zoo import manifest

    present = set(manifest.names())
    paper_layout, _ = table1_layouts(episodes=1)
    for (row, col), cells in paper_layout.cells.items():
        name = f"{row.replace('/', '-')}"
        for c in cells:
            if name not in present:
                assert c.missing == f"missing zoo:{name}"
            elif col == "pepg" and str(c.param("adversary"))[4:] not in present:
                assert c.missing == f"missing {c.param('adversary')}"


@pytest.fixture(scope="module")
def banana_victims(tmp_path_factory: pytest.TempPathFactory) -> dict[tuple[str, str], str]:
    """Untrained SB3 stand-ins for Banana's DQN and A3C; the other rows missing."""
    import gymnasium as gym
    from stable_baselines3 import A2C, DQN

    import jamrl  # noqa: F401

    folder = tmp_path_factory.mktemp("standins")
    env = gym.make("jamrl/Banana-v0")
    kwargs = {"seed": 0, "device": "cpu", "policy_kwargs": {"net_arch": [16]}}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        DQN("MlpPolicy", env, buffer_size=10, **kwargs).save(folder / "dqn.zip")
        A2C("MlpPolicy", env, **kwargs).save(folder / "a2c.zip")
    victims = {(s, a): MISSING for s, a, _ in paper.ROWS}
    victims[("banana", "dqn")] = str(folder / "dqn.zip")
    victims[("banana", "a3c")] = str(folder / "a2c.zip")
    return victims


def test_reproduce_writes_every_file_with_every_row_and_column(
    tmp_path: Path, banana_victims: dict[tuple[str, str], str], monkeypatch: pytest.MonkeyPatch
) -> None:
    from jamrl.studies import damage_curves

    monkeypatch.setattr(table1, "QUICK_EPISODES", 1)
    tiny = damage_curves.CurvesJob(("banana-dqn",), ("zero",), (0.05,), 3)
    monkeypatch.setattr(damage_curves, "QUICK_JOB", tiny)
    adversaries = {
        (s, a, n): "zoo:no-pepg-for-tests" for s, a, _ in paper.ROWS for n in paper.NOISES
    }
    result = reproduce(
        tmp_path, quick=True, backend="serial", victims=banana_victims, adversaries=adversaries
    )
    curves = (tmp_path / "curves.csv").read_text().splitlines()
    assert len(curves) == 1 + 1 + 3  # header, always, random / lin / wma at 5%
    for name in ("table1.md", "results.csv", "fig1.png", "fig3.png", "report.md", "curves.png"):
        assert (tmp_path / name).is_file(), name
    text = (tmp_path / "table1.md").read_text()
    for _, heading in paper.COLUMNS:
        assert heading in text
    for label in ("Reacher · DQN", "Reacher · A3C", "Banana · DQN", "Banana · A3C", "Donkey · A3C"):
        assert text.count(f"| {label} |") >= 2  # both tables (and the per-noise breakdowns)
    assert "paper 12.1 ± 2.1" in text and "paper 0.3 ± 0.2" in text
    assert f"n/a (missing {MISSING})" in text and "n/a (missing zoo:no-pepg-for-tests)" in text
    assert "% attacked" in text and "| Banana · DQN | fgsm |" in text
    banana = next(line for line in text.splitlines() if line.startswith("| Banana · DQN |"))
    assert banana.count("n/a") == 1  # only PEPG-ASA
    report = (tmp_path / "report.md").read_text()
    assert "![fig1](fig1.png)" in report and "Where the time went" in report
    assert "jamrl reproduce --quick" in report and "stable-baselines3" in report
    with (tmp_path / "results.csv").open() as f:
        table = list(csv.DictReader(f))
    ok = [r for r in table if r["status"] == "ok"]
    # Banana rows: 3 clean + (4 columns x 3 noises + 3 capped columns x 3 noises) - PEPG's 6
    assert len(ok) == 2 * (3 + 12 + 9 - 6)
    assert {r["timing"] for r in ok} == {"never", "random", "wma", "lin"}
    assert any(r["status"].startswith("n/a") for r in table)
    assert result.run.episodes == len(ok) and not result.run.failures
    again = reproduce(tmp_path, quick=True, backend="serial", victims=banana_victims)
    assert again.run.episodes == 0  # resumed: nothing left to run


def test_reproduce_oracle_sets_every_timing_beside_the_oracle(
    tmp_path: Path, banana_victims: dict[tuple[str, str], str], monkeypatch: pytest.MonkeyPatch
) -> None:
    from jamrl.studies import damage_curves

    monkeypatch.setattr(table1, "QUICK_EPISODES", 1)
    tiny = damage_curves.CurvesJob(("banana-dqn",), ("zero",), (0.05,), 1)
    monkeypatch.setattr(damage_curves, "QUICK_JOB", tiny)
    result = reproduce(
        tmp_path, quick=True, backend="serial", victims=banana_victims, oracle=True,
        env_kwargs={"banana": {"max_episode_steps": 30}},
    )  # fmt: skip
    text = (tmp_path / "oracle.md").read_text()
    assert result.files["oracle"] == tmp_path / "oracle.md"
    for noise in paper.NOISES:
        line = next(row for row in text.splitlines() if row.startswith(f"| Banana · DQN · {noise}"))
        assert line.split("|")[2].strip() == "1"  # one oracle episode, paired by seed
    assert "Each timing against the strongest attack found" in (tmp_path / "report.md").read_text()
    ran = {c.timing for c in result.layouts[1].all_cells()}
    assert "oracle" not in ran  # the oracle's cells sit beside Table 1, not in it
