"""Tests for jamrl.studies.timing_table: the cells it plans, measures and writes."""

from __future__ import annotations

import json
import threading
from dataclasses import replace
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.envs.classic_control.cartpole import CartPoleEnv

import jamrl
from jamrl.errors import GridError
from jamrl.experiments.store import STORE_NAME, CellStats, Store
from jamrl.studies.timing_table import (
    ORACLE_SKIPPED,
    TableJob,
    TablePoint,
    episode_cap,
    left_out,
    lin_column,
    lin_shares,
    markdown,
    plan,
    run_table,
)
from jamrl.victims.load import load_victim

BANANA = ("zoo:banana-dqn", "jamrl/Banana-v0")


def test_plan_holds_every_timing_at_the_rate_and_the_oracle_where_asked() -> None:
    job = TableJob(*BANANA, episodes=6, oracle_episodes=2, rate=0.1, lin_rates=(0.1, 0.25))
    cells = plan(job, horizon=300, game=250.0)
    by = {(c.noise, c.column): c.cell for c in cells}
    random_c, lin_c, wma_c, oracle_c, always_c = job.columns()
    assert random_c == "random, H = 10% of T" and lin_c == lin_column(0.1)
    for noise in ("zero", "gaussian", "fgsm"):
        assert by[(noise, random_c)].budget == 30  # 10% of T
        assert by[(noise, lin_c)].param("rate") == 0.1 and by[(noise, lin_c)].budget is None
        assert by[(noise, wma_c)].param("rate") == 0.1
        assert by[(noise, always_c)].timing == "always"
        assert by[(noise, lin_column(0.25))].param("rate") == 0.25
        assert all(c.episodes == 6 and c.seed == 0 for (n, k), c in by.items() if k != oracle_c)
    assert (
        by[("zero", oracle_c)].budget == 25 and by[("zero", oracle_c)].episodes == 2
    )  # 10% of 250
    assert ("fgsm", oracle_c) not in by  # not in the default oracle_noises
    assert len(cells) == 3 * 5 + 3 - 1  # 6 columns a noise, the fgsm oracle left out
    assert not [
        c
        for c in plan(TableJob(*BANANA, oracle_episodes=0), 300, 250.0)
        if c.cell.timing == "oracle"
    ]


def point(noise: str, column: str, diff: float, episodes: int = 4) -> TablePoint:
    return TablePoint(noise, column, episodes, 1.0, 0.5, 0.05, diff, diff - 1, diff + 1, 2.0)


def test_lin_shares_divide_lin_damage_by_always_damage() -> None:
    job = TableJob(*BANANA, noises=("zero", "gaussian"), lin_rates=(0.05, 0.25))
    points = [
        point("zero", "always", -8.0),
        point("zero", lin_column(0.05), -2.0),
        point("zero", lin_column(0.25), -6.0),
        point("gaussian", "always", 1.5),  # always-attack helps the victim
        point("gaussian", lin_column(0.05), 0.0),
    ]
    shares = lin_shares(points, job)
    assert shares["zero"] == (8.0, [2.0, 6.0])
    assert shares["gaussian"] == (-1.5, [0.0, None])  # lin at 25% not measured
    text = markdown(points, job, CellStats(4, 3.0, 1.0, 0, 1200, 5.0), "t.png", "footer")
    assert "| zero | +8.00 | 0.25 | 0.75 |" in text
    assert "| gaussian | -1.50 | — (damage +0.00) | not finished yet |" in text
    assert "Clean: 3.00 ± 1.00 over 4 episodes (seeds 0–3), 300 agent steps an episode" in text
    assert text.rstrip().endswith("footer")


def test_markdown_marks_missing_and_skipped_cells() -> None:
    job = TableJob(*BANANA, episodes=4, noises=("zero", "fgsm"))
    random_c, oracle_c = job.columns()[0], job.columns()[3]
    points = [point("zero", random_c, -1.0), point("zero", oracle_c, -3.0, episodes=2)]
    text = markdown(points, job, CellStats(4, 3.0, 1.0, 0, 1200, 5.0), "t.png", "", left_out(job))
    zero = next(line for line in text.splitlines() if line.startswith("| zero |"))
    fgsm = next(line for line in text.splitlines() if line.startswith("| fgsm |"))
    assert "1.00 ± 0.50, 5.0%, Δ -1.00 [-2.00, +0.00] |" in zero
    assert "Δ -3.00 [-4.00, -2.00] (2 episodes)" in zero and "not finished yet" in zero
    assert f"not run ({ORACLE_SKIPPED})" in fgsm


@pytest.fixture(scope="module")
def banana_table(tmp_path_factory: pytest.TempPathFactory) -> tuple[TableJob, Path, Path]:
    folder = tmp_path_factory.mktemp("table")
    job = TableJob(
        *BANANA, episodes=2, oracle_episodes=1, noises=("zero",), lin_rates=(0.05, 0.25), n_envs=2
    )
    run_table(job, folder / "store", folder / "docs" / "banana.md", backend="serial")
    return job, folder / "store", folder / "docs" / "banana.md"


def test_a_table_runs_through_the_engine_and_writes_its_files(
    banana_table: tuple[TableJob, Path, Path],
) -> None:
    job, store_dir, md = banana_table
    assert (store_dir / STORE_NAME).is_file()
    text = md.read_text()
    assert (
        "![damage by timing and noise](banana.png)" in text
        and md.with_suffix(".png").stat().st_size > 10_000
    )
    zero = next(line for line in text.splitlines() if line.startswith("| zero |"))
    assert zero.count("Δ") == 5 and "(1 episode)" in zero  # every column, the oracle on one
    data = json.loads(md.with_suffix(".json").read_text())
    assert data["job"]["victim"] == "zoo:banana-dqn" and data["clean"]["n"] == 2
    assert set(data["cells"]) == {f"zero|{c}" for c in [*job.columns(), lin_column(0.25)]}


def test_the_table_pairs_each_cell_with_the_clean_episode_of_its_seed(
    banana_table: tuple[TableJob, Path, Path],
) -> None:
    job, _, md = banana_table
    victim = load_victim(job.victim)
    clean = jamrl.evaluate(victim, job.env, None, episodes=2, seed=0)
    always = jamrl.evaluate(victim, job.env, jamrl.AttackSpec("always", "zero"), episodes=2, seed=0)
    data = json.loads(md.with_suffix(".json").read_text())
    assert data["clean"]["mean"] == pytest.approx(clean.mean_return)
    cell = data["cells"]["zero|always"]
    assert cell["returns"] == pytest.approx(list(always.returns))
    assert cell["diff"] == pytest.approx(float(np.mean(always.returns - clean.returns)))
    assert cell["rate"] == 1.0 and cell["episodes"] == 2


def test_a_rerun_reuses_the_store(
    banana_table: tuple[TableJob, Path, Path], tmp_path: Path
) -> None:
    job, store_dir, md = banana_table
    units: list[str] = []
    result = run_table(job, store_dir, tmp_path / "again.md", backend="serial",
                       progress=lambda p: units.append(p.unit))  # fmt: skip
    assert units[0] == "clean cells" and units[-1] == "attacked cells"  # each phase named
    with Store(store_dir / STORE_NAME) as store:
        assert [r["episodes"] for r in store.runs()[-2:]] == [0, 0]  # clean, then the rest
    again = json.loads((tmp_path / "again.json").read_text())["cells"]
    assert again == json.loads(md.with_suffix(".json").read_text())["cells"]
    assert "stored by 2 run(s)" in (tmp_path / "again.md").read_text()  # not the empty reruns
    assert not result.failures


def test_a_missing_victim_or_the_wrong_env_is_refused_before_any_work(tmp_path: Path) -> None:
    with pytest.raises(GridError, match="missing zoo:banana-dqnn"):
        run_table(TableJob("zoo:banana-dqnn", BANANA[1]), tmp_path / "a", tmp_path / "a.md")
    with pytest.raises(GridError, match="trained on jamrl/Banana-v0"):
        run_table(
            TableJob(BANANA[0], "jamrl/ReacherDiscrete-v0"), tmp_path / "b", tmp_path / "b.md"
        )
    assert not (tmp_path / "a").exists() and not (tmp_path / "b").exists()


def test_an_env_with_no_step_limit_is_refused_before_any_work(
    tmp_path: Path, dqn_cartpole: tuple[object, Path]
) -> None:
    import gymnasium as gym

    gym.register("jamrl-test/CartPoleNoCap-v0", "gymnasium.envs.classic_control:CartPoleEnv")
    job = TableJob(str(dqn_cartpole[1]), "jamrl-test/CartPoleNoCap-v0", episodes=1)
    with pytest.raises(GridError, match="has no step limit"):
        run_table(job, tmp_path / "s", tmp_path / "t.md", backend="serial")
    assert not (tmp_path / "s").exists()


def test_failed_clean_episodes_stop_the_table(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    import jamrl.evaluation

    def broken(*args: object, **kwargs: object) -> None:
        raise RuntimeError("the env crashed")

    monkeypatch.setattr(jamrl.evaluation, "evaluate", broken)  # the serial backend runs here
    job = TableJob(*BANANA, episodes=1, noises=("zero",))
    with pytest.raises(RuntimeError, match=r"the clean episodes failed: .*the env crashed"):
        run_table(job, tmp_path / "s", tmp_path / "t.md", backend="serial")
    assert not (tmp_path / "t.md").exists()
    with Store(tmp_path / "s" / STORE_NAME) as store:
        assert [r["grid"] for r in store.runs()] == ["timings-clean"]  # the rest never ran


def test_cells_a_continuous_victim_cannot_take_are_not_run_and_say_why(
    tmp_path: Path, ppo_pendulum: tuple[object, Path]
) -> None:
    job = TableJob(str(ppo_pendulum[1]), "Pendulum-v1", episodes=2, oracle_episodes=0,
                   noises=("zero", "fgsm"), lin_rates=(0.05,), n_envs=2)  # fmt: skip
    result = run_table(job, tmp_path / "s", tmp_path / "t.md", backend="serial")
    assert not result.failures  # nothing was tried that could not run
    ran = {(p.noise, p.column) for p in result.points}
    random_c, lin_c, _, _, always_c = job.columns()
    assert ran == {("zero", random_c), ("zero", always_c)}
    assert "reads per-action preferences" in result.not_run[f"zero|{lin_c}"]
    assert "fgsm needs a victim with discrete actions" in result.not_run[f"fgsm|{always_c}"]
    text = (tmp_path / "t.md").read_text()
    assert "not run (n/a: timing 'wma' reads per-action preferences" in text
    assert "| zero | " in text and "not finished yet" not in text


class LockedCartPole(CartPoleEnv):
    """CartPole holding a lock: no snapshot()/restore() of its own, and no deep copy."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        self.lock = threading.Lock()


LOCKED = "jamrl-test/LockedCartPole-v0"


def test_the_oracle_on_an_env_it_cannot_save_is_left_out_before_any_work(
    tmp_path: Path, dqn_cartpole: tuple[object, Path], monkeypatch: pytest.MonkeyPatch
) -> None:
    import jamrl.studies.timing_table as timing_table

    if LOCKED not in gym.registry:
        gym.register(LOCKED, LockedCartPole, max_episode_steps=40)
    given: list[str] = []

    def run_cells(out: Path, name: str, cells: list[Any], *args: Any) -> Any:
        given.extend(c.timing for c in cells)
        return real(out, name, cells, *args)

    real = timing_table.run_cells
    monkeypatch.setattr(timing_table, "run_cells", run_cells)
    job = TableJob(str(dqn_cartpole[1]), LOCKED, episodes=2, oracle_episodes=1,
                   noises=("zero",), lin_rates=(0.05,), n_envs=2)  # fmt: skip
    result = run_table(job, tmp_path / "s", tmp_path / "t.md", backend="serial")
    assert "oracle" not in given and given[0] == "never"  # never handed to the engine
    assert not result.failures  # so nothing failed
    oracle_c = job.columns()[3]
    why = result.not_run[f"zero|{oracle_c}"]
    assert why.startswith("n/a: the oracle timing simulates ahead on the victim's environment")
    assert "LockedCartPole in 'jamrl-test/LockedCartPole-v0' has no snapshot()/restore()" in why
    assert "a deep copy of it fails (TypeError: cannot pickle '_thread.lock' object)" in why
    assert {p.column for p in result.points} == set(job.columns()) - {oracle_c}
    zero = next(x for x in (tmp_path / "t.md").read_text().splitlines() if x.startswith("| zero"))
    assert f"not run ({why})" in zero and "not finished yet" not in zero


def test_a_horizon_sets_every_cells_step_limit_and_t(
    tmp_path: Path, dqn_cartpole: tuple[object, Path]
) -> None:
    if "jamrl-test/CartPoleNoCap-v0" not in gym.registry:
        gym.register("jamrl-test/CartPoleNoCap-v0", "gymnasium.envs.classic_control:CartPoleEnv")
    job = TableJob(str(dqn_cartpole[1]), "jamrl-test/CartPoleNoCap-v0", episodes=2,
                   oracle_episodes=1, rate=0.1, noises=("zero",), lin_rates=(0.1,), n_envs=2,
                   horizon=30)  # fmt: skip
    assert all(c.cell.env_kwargs == (("max_episode_steps", 30),) for c in plan(job, 30, 20.0))
    result = run_table(job, tmp_path / "s", tmp_path / "t.md", backend="serial")
    assert not result.failures and result.clean.steps <= 2 * 30
    data = json.loads((tmp_path / "t.json").read_text())
    assert data["job"]["horizon"] == 30
    assert episode_cap(job.env, 30) == episode_cap("CartPole-v1", 30) == 30  # T, for every H
    assert all(max(p.returns) <= 30 for p in result.points)  # CartPole: 1 a step, capped at T
    with pytest.raises(GridError, match="an atari: game counts in emulator frames"):
        run_table(replace(job, env="atari:PongNoFrameskip-v4"), tmp_path / "a", tmp_path / "a.md")
    assert not (tmp_path / "a").exists()
