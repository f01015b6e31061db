"""Tests for jamrl.cli.experiments: the reproduce and sweep commands (on a bare typer app)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import pytest
import typer
from typer.testing import CliRunner

from jamrl.cli.common import UsageError as CLIError
from jamrl.cli.experiments import reproduce as reproduce_cmd
from jamrl.cli.experiments import sweep as sweep_cmd

app = typer.Typer()
app.command("reproduce")(reproduce_cmd)
app.command("sweep")(sweep_cmd)


def invoke(*args: str) -> Any:
    return CliRunner().invoke(app, list(args))


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["reproduce", "--backend", "slurm"], "unknown --backend 'slurm'"),
        (["reproduce", "--workers", "0"], "--workers must be >= 1"),
        (["reproduce", "--address", "ray://h:1"], "--address is for the ray backend"),
        (["sweep", "nowhere.toml"], "grid file 'nowhere.toml' not found"),
    ],
)
def test_bad_options_raise_cli_errors(args: list[str], message: str) -> None:
    result = invoke(*args)
    assert isinstance(result.exception, CLIError) and message in str(result.exception)


def test_a_malformed_grid_is_a_cli_error_naming_the_field(tmp_path: Path) -> None:
    grid = tmp_path / "g.toml"
    grid.write_text('victims = ["zoo:x"]\ntimings = ["random"]\nnoises = ["loud"]\n')
    result = invoke("sweep", str(grid), "--out", str(tmp_path / "out"))
    assert isinstance(result.exception, CLIError)
    assert "noises[0]: unknown noise 'loud'" in str(result.exception)
    assert not (tmp_path / "out").exists()


def test_sweep_command_runs_a_grid(tmp_path: Path, dqn_cartpole: tuple[Any, Path]) -> None:
    grid = tmp_path / "g.toml"
    grid.write_text(
        f'envs = ["CartPole-v1"]\nvictims = ["{dqn_cartpole[1]}"]\n'
        'timings = ["never", "random"]\nbudgets = [2]\nepisodes = 2\n'
    )
    result = invoke("sweep", str(grid), "--out", str(tmp_path / "out"), "--backend", "serial")
    assert result.exit_code == 0, result.output
    assert "report:" in result.output and (tmp_path / "out" / "results.csv").is_file()


def test_a_sweep_with_a_path_adversary_runs(tmp_path: Path, dqn_cartpole: tuple[Any, Path]) -> None:
    import gymnasium as gym
    import numpy as np

    from jamrl.adversary import AdversaryArch, AdversaryPolicy, save_adversary
    from jamrl.experiments.grid import load_grid

    env = gym.make("CartPole-v1")
    arch = AdversaryArch.from_spaces(env.observation_space, env.action_space, 3, 0)
    theta = np.zeros(arch.n_params)
    theta[-1] = 1.0  # always wants to attack; the budget caps it
    meta = {"env": "CartPole-v1"}
    save_adversary(AdversaryPolicy(arch, theta), tmp_path / "advs" / "always", meta)
    grid = tmp_path / "g.toml"
    grid.write_text(
        f'envs = ["CartPole-v1"]\nvictims = ["{dqn_cartpole[1]}"]\n'
        'timings = ["pepg"]\nbudgets = [3]\nepisodes = 2\n'
        '[params]\nadversary = "advs/always"\n'  # relative to the grid file
    )
    (cell,) = load_grid(grid).cells
    assert cell.missing is None and dict(cell.fingerprint).keys() == {"victim", "adversary"}
    result = invoke("sweep", str(grid), "--out", str(tmp_path / "out"), "--backend", "serial")
    assert result.exit_code == 0, result.output
    rows = (tmp_path / "out" / "results.csv").read_text().splitlines()
    assert any(",pepg," in r for r in rows[1:]), rows


def test_a_grid_parameter_nothing_takes_is_refused(tmp_path: Path) -> None:
    grid = tmp_path / "g.toml"
    grid.write_text('victims = ["zoo:x"]\ntimings = ["random"]\n[params]\neps = 0.1\n')
    result = invoke("sweep", str(grid), "--out", str(tmp_path / "out"))
    assert isinstance(result.exception, CLIError)
    assert "params.eps: none of the grid's timings or noises takes it" in str(result.exception)


def grid_file(tmp_path: Path, victim: str, env: str = "CartPole-v1", **extra: str) -> Path:
    grid = tmp_path / "g.toml"
    lines = [f'envs = ["{env}"]', f'victims = ["{victim}"]', 'timings = ["never"]', "episodes = 2"]
    grid.write_text("\n".join([*lines, *(f"{k} = {v}" for k, v in extra.items())]) + "\n")
    return grid


@pytest.mark.parametrize("where", ["a file", "under a file", "results.csv a folder"])
def test_an_unwritable_out_is_refused_before_any_work(tmp_path: Path, where: str) -> None:
    (tmp_path / "file").write_text("")
    (tmp_path / "busy" / "results.csv").mkdir(parents=True)
    out = {"a file": "file", "under a file": "file/x", "results.csv a folder": "busy"}[where]
    grid = grid_file(tmp_path, "zoo:banana-dqn", "banana")
    for args in (["sweep", str(grid)], ["reproduce", "--quick"]):
        result = invoke(*args, "--out", str(tmp_path / out), "--backend", "serial")
        assert isinstance(result.exception, CLIError), result.output
        assert f"--out {tmp_path / out}" in str(result.exception)
    assert not (tmp_path / "busy" / "results.sqlite").exists()


def test_a_sweep_where_nothing_can_run_exits_1_naming_why(tmp_path: Path) -> None:
    grid = grid_file(tmp_path, "zoo:banana-dqnn", "banana")
    result = invoke("sweep", str(grid), "--out", str(tmp_path / "out"), "--backend", "serial")
    assert result.exit_code == 1
    assert "error: no cell could run, 0 episodes: zoo:banana-dqnn: missing zoo:banana-dqnn" in (
        result.output
    )


class FailsAtStep2(gym.Env):
    """CartPole's spaces; ``step`` raises on the second step of every episode."""

    def __init__(self) -> None:
        self.observation_space = gym.make("CartPole-v1").observation_space
        self.action_space = gym.spaces.Discrete(2)
        self.t = 0

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.t = 0
        return np.zeros(4, np.float32), {}

    def step(self, action):
        self.t += 1
        if self.t == 2:
            raise ZeroDivisionError("no road")
        return np.zeros(4, np.float32), 1.0, False, False, {}


def test_a_sweep_with_a_failed_task_exits_1_naming_the_cell_and_a_rerun_of_a_done_one_exits_0(
    tmp_path: Path, dqn_cartpole: tuple[Any, Path]
) -> None:
    gym.register("test-sweep/Fails-v0", entry_point=FailsAtStep2, max_episode_steps=10)
    try:
        grid = grid_file(tmp_path, str(dqn_cartpole[1]), "test-sweep/Fails-v0")
        out = str(tmp_path / "bad")
        result = invoke("sweep", str(grid), "--out", out, "--backend", "serial")
    finally:
        gym.registry.pop("test-sweep/Fails-v0")
    assert result.exit_code == 1, result.output
    assert "error: 1 task(s) failed" in result.output
    text = " ".join(result.output.split())
    assert "never on test-sweep/Fails-v0: RolloutError: the environment raised" in text
    assert "ZeroDivisionError: no road" in text
    grid = grid_file(tmp_path, str(dqn_cartpole[1]))
    out = str(tmp_path / "good")
    assert invoke("sweep", str(grid), "--out", out, "--backend", "serial").exit_code == 0
    again = invoke("sweep", str(grid), "--out", out, "--backend", "serial")
    assert again.exit_code == 0 and "nothing to do" in again.output


@pytest.mark.parametrize(
    ("failures", "info", "code", "message"),
    [
        (["lin/zero on jamrl/Banana-v0: RolloutError: boom"], {"cells": 3}, 1, "1 task(s) failed"),
        ([], {"cells": 2, "missing_cells": 2}, 1, "no cell could run, 0 episodes: zoo:x: gone"),
        ([], {"cells": 2, "missing_cells": 0}, 0, "nothing to do"),
    ],
)
def test_reproduce_exits_1_when_a_task_failed_or_nothing_ran(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, failures, info, code, message
) -> None:
    from jamrl.experiments.engine import RunSummary
    from jamrl.experiments.grid import Cell
    from jamrl.experiments.report import Layout
    from jamrl.studies import reproduce as table1
    from jamrl.studies.reproduce import ReproduceResult

    gone = Cell("jamrl/Banana-v0", "zoo:x", missing="gone")
    layout = Layout("t", [], [], {("r", "c"): [gone]})

    def fake(out, *args, **kwargs):
        run = RunSummary(Path(out), 1.0, 0, 0, failures, info)
        return ReproduceResult(run, {}, (layout, layout))

    monkeypatch.setattr(table1, "reproduce", fake)
    result = invoke("reproduce", "--quick", "--out", str(tmp_path / "out"))
    assert result.exit_code == code, result.output
    assert message in result.output


def test_a_rerun_says_it_re_ran_stale_episodes(
    tmp_path: Path, dqn_cartpole: tuple[Any, Path]
) -> None:
    import json
    import sqlite3

    grid = tmp_path / "g.toml"
    grid.write_text(
        f'envs = ["CartPole-v1"]\nvictims = ["{dqn_cartpole[1]}"]\n'
        'timings = ["never"]\nepisodes = 2\n'
    )
    out = tmp_path / "out"
    assert invoke("sweep", str(grid), "--out", str(out), "--backend", "serial").exit_code == 0
    with sqlite3.connect(out / "results.sqlite") as db:  # as if an older numpy made them
        for i, info in list(db.execute("SELECT id, info FROM builds")):
            old = {**json.loads(info), "numpy": "0.9"}
            db.execute("UPDATE builds SET info = ? WHERE id = ?", (json.dumps(old), i))
    result = invoke("sweep", str(grid), "--out", str(out), "--backend", "serial")
    assert result.exit_code == 0, result.output
    assert "re-ran 2 stored episodes made with other versions (numpy 0.9 (now " in result.stderr


def test_the_progress_line_names_what_it_counts() -> None:
    from jamrl.cli.experiments import grid_progress
    from jamrl.experiments.engine import GridProgress

    seen: list[tuple[float, float, str]] = []
    show = grid_progress(lambda done, total, status: seen.append((done, total, status)))
    show(GridProgress(3, 12, 0, 0, 3.0, 12.0, 5.0, "calibrations"))
    show(GridProgress(2, 8, 10, 40, 25.0, 100.0, 5.0))
    assert seen == [(3.0, 12.0, "3/12 calibrations"), (25.0, 100.0, "2/8 cells, 2.0 ep/s")]


def test_reproduce_defense_asks_for_the_defence_report(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    from jamrl.experiments.engine import RunSummary
    from jamrl.experiments.report import Layout
    from jamrl.studies import reproduce as table1
    from jamrl.studies.reproduce import ReproduceResult

    asked = []

    def fake(out, *args, **kwargs):
        asked.append(kwargs.get("defense"))
        layout = Layout("t", [], [], {})
        return ReproduceResult(
            RunSummary(Path(out), 1.0, 1, 1, [], {"cells": 1}), {}, (layout,) * 2
        )

    monkeypatch.setattr(table1, "reproduce", fake)
    for flags in ([], ["--defense"]):
        result = invoke("reproduce", "--quick", *flags, "--out", str(tmp_path / "o"))
        assert result.exit_code == 0, result.output
    assert asked == [False, True]


def test_reproduce_detect_runs_the_detection_study_into_its_folder(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    from jamrl.experiments.engine import RunSummary
    from jamrl.experiments.report import Layout
    from jamrl.studies import detection
    from jamrl.studies import reproduce as table1

    layout = Layout("t", [], [], {})
    summary = RunSummary(tmp_path, 1.0, 1, 1, [], {"cells": 1})
    monkeypatch.setattr(table1, "table1_layouts", lambda *a, **k: [layout, layout])
    monkeypatch.setattr(table1, "run_grid", lambda *a, **k: summary)
    monkeypatch.setattr(table1, "_write_report", lambda *a, **k: tmp_path / "report.md")
    for name in ("write_results_csv", "layout_markdown", "per_noise_markdown"):
        monkeypatch.setattr(f"jamrl.experiments.report.{name}", lambda *a, **k: "")
    monkeypatch.setattr("jamrl.experiments.figures.fig1", lambda *a, **k: tmp_path / "f1")
    monkeypatch.setattr("jamrl.experiments.figures.fig3", lambda *a, **k: tmp_path / "f3")
    studied = []

    def study(out, job, *args, **kwargs):
        studied.append((Path(out), job))
        return {"md": Path(out) / "detection.md"}

    monkeypatch.setattr(detection, "run_detection_study", study)
    (tmp_path / "results.sqlite").touch()
    monkeypatch.setattr(table1, "Store", _NullStore)
    result = table1.reproduce(tmp_path, quick=True, detect=True, curves=False)
    assert studied == [(tmp_path / "detection", detection.QUICK_JOB)]
    assert result.files["detection_md"] == tmp_path / "detection" / "detection.md"


class _NullStore:
    def __init__(self, *args: Any) -> None:
        pass

    def __enter__(self) -> _NullStore:
        return self

    def __exit__(self, *args: Any) -> None:
        pass


JAMRL = Path(__file__).resolve().parents[2] / ".venv" / "bin" / "jamrl"


def _sweep(grid: Path, out: Path, *, pause: float | None = None) -> Any:
    """``jamrl sweep`` in its own process group, SIGINT at its default (as in a terminal)."""
    import os
    import signal
    import subprocess

    from jamrl.experiments.store import PAUSE_ENV

    env = {k: v for k, v in os.environ.items() if k != PAUSE_ENV}
    if pause is not None:
        env[PAUSE_ENV] = str(pause)  # each commit waits: the run is still going when hit
    return subprocess.Popen(
        [str(JAMRL), "sweep", str(grid), "--out", str(out), "--workers", "2"],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        env=env,
        start_new_session=True,
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),
    )


@pytest.mark.skipif(not JAMRL.is_file(), reason=f"no console script at {JAMRL}")
def test_ctrl_c_during_a_sweep_is_one_line_exit_130_and_the_same_command_resumes(
    tmp_path: Path,
) -> None:
    """SIGINT to the sweep's whole process group (what Ctrl-C does: its pool workers get
    it too) once a task is stored: one ``aborted:`` line with the store's count, exit 130,
    no traceback; the same command then runs only what is missing."""
    import os
    import re
    import signal
    import sqlite3
    import time

    from jamrl.experiments.grid import load_grid
    from jamrl.experiments.store import STORE_NAME
    from jamrl.experiments.store import Store as ResultStore

    grid = tmp_path / "g.toml"
    grid.write_text(
        'envs = ["jamrl/Banana-v0"]\nvictims = ["zoo:banana-dqn"]\ntimings = ["never", "random"]\n'
        'noises = ["zero"]\nbudgets = [40]\nseeds = [0, 100, 200, 300]\nepisodes = 2\nn_envs = 2\n'
    )
    total = sum(c.episodes for c in load_grid(grid).cells)
    out = tmp_path / "out"

    def stored() -> int:
        try:
            db = sqlite3.connect(f"file:{out / STORE_NAME}?mode=ro", uri=True, timeout=5)
            try:
                return int(db.execute("SELECT COUNT(*) FROM episodes").fetchone()[0])
            finally:
                db.close()
        except sqlite3.Error:
            return 0

    proc = _sweep(grid, out, pause=1.0)
    try:
        deadline = time.monotonic() + 180
        while stored() < 2 and proc.poll() is None and time.monotonic() < deadline:
            time.sleep(0.05)
        assert proc.poll() is None, proc.communicate()[0]
        os.killpg(proc.pid, signal.SIGINT)
        output = proc.communicate(timeout=60)[0]
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
    assert proc.returncode == 130, output
    assert "Traceback" not in output, output
    lines = [line for line in output.splitlines() if line.startswith("aborted")]
    assert len(lines) == 1, output
    kept = stored()
    assert re.fullmatch(r"aborted: \d+ episodes kept; the same command resumes", lines[0])
    assert lines[0].split()[1] == str(kept) and 2 <= kept < total
    again = _sweep(grid, out)
    output = again.communicate(timeout=300)[0]
    assert again.returncode == 0, output
    with ResultStore(out / STORE_NAME) as store:
        assert len(store.all_episodes()) == total
        assert store.runs()[-1]["episodes"] == total - kept  # only what was missing


def test_ctrl_c_in_a_command_without_a_store_is_one_aborted_line(monkeypatch, capsys) -> None:
    from jamrl.cli import main

    def interrupted(*args: Any, **kwargs: Any) -> None:
        raise KeyboardInterrupt

    monkeypatch.setattr("jamrl.cli.attack.check_flags", interrupted)
    with pytest.raises(SystemExit) as exit_:
        main(["attack", "--victim", "zoo:banana-dqn"])
    assert exit_.value.code == 130
    assert capsys.readouterr().err.strip().splitlines() == ["aborted"]


@pytest.mark.parametrize("command", ["sweep", "reproduce", "timings"])
def test_ctrl_c_in_a_command_with_a_store_says_what_it_kept(
    tmp_path: Path, monkeypatch, capsys, command: str, dqn_cartpole: tuple[Any, Path]
) -> None:
    import importlib

    from jamrl.cli import main

    def interrupted(*args: Any, **kwargs: Any) -> None:
        raise KeyboardInterrupt

    out = str(tmp_path / "out")
    argv = {
        "sweep": ["sweep", str(grid_file(tmp_path, "zoo:banana-dqn", "banana")), "--out", out],
        "reproduce": ["reproduce", "--quick", "--out", out],
        "timings": ["timings", "--victim", str(dqn_cartpole[1]), "--env", "CartPole-v1",
                    "--out", out],
    }[command]  # fmt: skip
    for module, name in [
        ("jamrl.experiments.engine", "sweep"),
        ("jamrl.studies.reproduce", "reproduce"),
        ("jamrl.studies.timing_table", "run_table"),
    ]:  # by module object: jamrl.studies re-exports functions under the modules' names
        monkeypatch.setattr(importlib.import_module(module), name, interrupted)
    with pytest.raises(SystemExit) as exit_:
        main(argv)
    assert exit_.value.code == 130
    err = capsys.readouterr().err.strip().splitlines()
    assert err[-1] == "aborted: 0 episodes kept; the same command resumes"
    assert [line for line in err if "abort" in line] == err[-1:]


def test_a_grids_wrappers_wrap_every_cell_and_its_clean_twin(
    tmp_path: Path, minigrid_dqn: Path
) -> None:
    """``wrappers = [...]``: the checks, the tasks (what workers run) and the clean baseline
    a budget sweep adds all play in the wrapped env; the raw MiniGrid Dict fits no victim."""
    from jamrl.experiments.grid import load_grid
    from jamrl.experiments.store import STORE_NAME, Store

    img = "minigrid.wrappers:ImgObsWrapper"
    limit = 'gymnasium.wrappers:TimeLimit:{"max_episode_steps": 6}'
    grid = tmp_path / "g.toml"
    grid.write_text(
        'envs = ["minigrid:MiniGrid-Empty-5x5-v0"]\n'
        f'victims = ["dqn:{minigrid_dqn}"]\n'
        f"wrappers = ['{img}', '{limit}']\n"
        'timings = ["random"]\nbudgets = [1, 2]\nepisodes = 2\nn_envs = 2\n'
    )
    out = tmp_path / "out"
    result = invoke("sweep", str(grid), "--out", str(out), "--backend", "serial")
    assert result.exit_code == 0, result.output
    from jamrl.experiments.engine import with_baselines

    cells = with_baselines(load_grid(grid)).cells
    assert [c.timing for c in cells] == ["random", "random", "never"]  # the clean twin added
    assert len({c.wrappers for c in cells}) == 1 and len(cells[0].wrappers) == 2
    with Store(out / STORE_NAME) as store:
        for cell in cells:
            assert [e.steps for e in store.episodes(cell)] == [6, 6], cell.label  # TimeLimit
