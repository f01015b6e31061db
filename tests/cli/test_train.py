"""Tests for jamrl.cli.train: ``jamrl train-adversary`` end to end, and its errors."""

from __future__ import annotations

import csv
import json
import os
import shlex
from pathlib import Path
from typing import Any

import pytest
import typer
from typer.testing import CliRunner

from jamrl.adversary.train import CurvePoint, curve_summary
from jamrl.cli.train import train_adversary as train_adversary_cmd
from jamrl.errors import JamrlError
from jamrl.timing import PEPGTiming
from jamrl.zoo.manifest import sha256


def app() -> typer.Typer:
    """The command as ``jamrl`` registers it (with a sibling, so typer keeps its name)."""
    a = typer.Typer()
    a.command("train-adversary")(train_adversary_cmd)
    a.command("other")(lambda: None)
    return a


@pytest.fixture(scope="module")
def dqn_zip(dqn_cartpole) -> Path:
    return dqn_cartpole[1]


def test_smoke_run_writes_a_zoo_style_entry(tmp_path, dqn_zip):
    out = tmp_path / "runs" / "adv"
    args = [
        "train-adversary", "--env", "CartPole-v1", "--victim", str(dqn_zip), "--noise", "zero",
        "--budget", "5", "--generations", "2", "--population", "2", "--seed", "3",
        "--episodes-per-eval", "3", "--out", str(out), "--workers", "1",
    ]  # fmt: skip
    result = CliRunner().invoke(app(), args)
    assert result.exit_code == 0, result.output
    assert "adv: victim return" in result.output
    for suffix in (".json", ".safetensors", ".curve.csv", ".curve.png"):
        assert (out.parent / f"adv{suffix}").is_file(), suffix
    meta = json.loads((out.parent / "adv.json").read_text())
    assert meta["kind"] == "adversary" and meta["timing"] == "pepg"
    assert (meta["env"], meta["victim"], meta["noise"], meta["budget"]) == (
        "CartPole-v1", str(dqn_zip), "zero", 5,
    )  # fmt: skip
    assert meta["reward"]["name"] == "neg-abs" and "|R_env|" in meta["reward"]["definition"]
    t = meta["train"]
    assert (t["generations"], t["population"], t["seed"]) == (2, 2, 3) and t["seconds"] >= 0
    assert t["episodes_per_eval"] == 3 and "--episodes-per-eval 3" in t["command"]
    assert shlex.split(t["command"])[:2] == ["jamrl", "train-adversary"]
    assert "--population 2" in t["command"] and f"--out {out}" in t["command"]
    assert meta["curve"]["last"]["generation"] == 2
    assert meta["sha256"] == sha256(out.parent / "adv.safetensors")
    assert set(meta["eval"]) >= {"clean", "random", "pepg"}
    assert meta["eval"]["pepg"]["episodes"] == 10
    rows = list(csv.DictReader((out.parent / "adv.curve.csv").open()))
    assert len(rows) == 2
    assert int(rows[0]["episodes"]) == 2 * 2 * 3  # 2 pairs x 2 signs x 3 episodes
    timing = PEPGTiming(str(out.parent / "adv.json"))
    assert timing.policy.arch.budget == 5


def call(**overrides: Any) -> None:
    kwargs: dict[str, Any] = {
        "env": "CartPole-v1", "victim": "dqn.zip", "noise": "zero", "budget": 40,
        "generations": 1, "population": 1, "episodes_per_eval": 2, "reward": "neg-abs",
        "seed": 0, "out": Path("unused"), "workers": 1,
    }  # fmt: skip
    train_adversary_cmd(**{**kwargs, **overrides})


@pytest.mark.parametrize(
    ("overrides", "match"),
    [
        ({"noise": "loud"}, "unknown noise 'loud'; choose one of: zero"),
        ({"budget": -1}, "budget must be a whole number >= 1"),
        ({"budget": 0}, "budget must be a whole number >= 1"),
        ({"population": 0}, "population must be a whole number >= 1"),
        ({"generations": 0}, "generations must be a whole number >= 1"),
        ({"episodes_per_eval": 0}, "episodes_per_eval must be a whole number >= 1"),
        ({"reward": "abs"}, "unknown reward 'abs'; choose one of: neg-abs, neg"),
        ({"workers": 0}, "workers must be a whole number >= 1"),
        ({"env": "NoSuchEnv-v9"}, "unknown environment 'NoSuchEnv-v9'"),
        ({"victim": "missing.zip"}, "victim file 'missing.zip' not found"),
        ({"seed": -1}, "seed must be a whole number >= 0"),
        ({"seed": 2**63}, "seed must be <= "),
        ({"population": 10**9}, "population must be <= 10_000"),
        ({"budget": 10**12}, "budget must be <= "),
    ],
)
def test_bad_input_is_a_cli_error(overrides, match, tmp_path):
    with pytest.raises(JamrlError, match=match.replace("(", r"\(")):
        call(out=tmp_path / "adv", **overrides)
    assert not list(tmp_path.iterdir())  # nothing written


def test_a_victim_that_does_not_fit_is_a_cli_error(tmp_path, dqn_zip):
    with pytest.raises(JamrlError, match="shape"):
        call(env="Acrobot-v1", victim=str(dqn_zip), out=tmp_path / "adv")


def test_curve_summary_picks_the_most_damaging_generation():
    points = [CurvePoint(g, -r, r, 0.1, -r, 0.5, 4, g) for g, r in ((1, 50.0), (2, 9.0), (3, 20.0))]
    s = curve_summary(points)
    assert (s["first"]["generation"], s["last"]["generation"], s["best"]["generation"]) == (1, 3, 2)


@pytest.mark.parametrize("where", ["under a file", "a folder in the way"])
def test_an_unwritable_out_is_refused_before_training(where, tmp_path, dqn_zip):
    from jamrl.cli.train import train as train_cmd

    (tmp_path / "file").write_text("")
    (tmp_path / "adv.json").mkdir()
    out = tmp_path / "file" / "adv" if where == "under a file" else tmp_path / "adv"
    with pytest.raises(JamrlError, match=f"--out {out}"):
        call(victim=str(dqn_zip), out=out, generations=10**6)  # would take days
    with pytest.raises(JamrlError, match=f"--out {out}"):
        train_cmd(env="CartPole-v1", out=out, algo="dqn", steps=10**9, seed=0)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["adv.json", "file"]


def test_a_read_only_out_is_refused_before_training(tmp_path, dqn_zip):
    import os

    folder = tmp_path / "ro"
    folder.mkdir()
    folder.chmod(0o555)
    try:
        if os.access(folder, os.W_OK):  # root writes anywhere: /proc then stands in
            folder = Path("/proc/jamrl-test")
        with pytest.raises(JamrlError, match="cannot write in"):
            call(victim=str(dqn_zip), out=folder / "adv", generations=10**6)
    finally:
        (tmp_path / "ro").chmod(0o755)


def previous_run(prefix: Path) -> dict[str, bytes]:
    """A previous run's entry files at ``prefix`` (stand-ins), name -> bytes."""
    prefix.parent.mkdir(parents=True, exist_ok=True)
    files = {}
    for suffix in (".json", ".safetensors", ".curve.csv", ".curve.png"):
        path = prefix.parent / (prefix.name + suffix)
        path.write_bytes(f"previous {suffix}".encode())
        files[path.name] = path.read_bytes()
    return files


def contents(folder: Path) -> dict[str, bytes]:
    return {p.name: p.read_bytes() for p in sorted(folder.iterdir())}


def test_train_onto_an_existing_entry_is_refused_without_overwrite(tmp_path: Path, capsys) -> None:
    from jamrl.cli import main

    out = tmp_path / "v"
    before = previous_run(out)
    with pytest.raises(SystemExit) as exc:
        main(["train", "--env", "CartPole-v1", "--out", str(out), "--steps", "10000000"])
    assert exc.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == [
        f"error: --out {out}: a previous run's entry is there (v.json, v.safetensors, "
        "v.curve.csv, v.curve.png); pass --overwrite to replace it, or choose another --out"
    ]
    assert contents(tmp_path) == before  # refused before any training: nothing written


def test_train_refuses_an_entry_file_that_is_a_symbolic_link(tmp_path: Path, capsys) -> None:
    from jamrl.cli import main

    outside = tmp_path / "precious.png"
    outside.write_bytes(b"not jamrl's")
    out = tmp_path / "runs" / "v"
    out.parent.mkdir()
    (out.parent / "v.curve.png").symlink_to(outside)
    args = ["train", "--env", "CartPole-v1", "--out", str(out), "--steps", "10000000"]
    with pytest.raises(SystemExit) as exc:
        main([*args, "--overwrite"])
    assert exc.value.code == 2
    assert "v.curve.png is a symbolic link" in capsys.readouterr().err
    assert outside.read_bytes() == b"not jamrl's" and os.listdir(out.parent) == ["v.curve.png"]


def test_train_with_overwrite_replaces_the_entry_and_removes_what_it_leaves(
    tmp_path: Path, monkeypatch
) -> None:
    from jamrl.cli import main

    monkeypatch.setattr("jamrl.train.run.CLEAN_EPISODES", 3)
    before = previous_run(tmp_path / "v")
    # --out v.json writes v.json and v.safetensors but v.json.curve.*: the previous
    # run's v.curve.csv and v.curve.png would stay beside weights they do not describe.
    with pytest.raises(SystemExit) as exc:
        main(["train", "--env", "CartPole-v1", "--out", str(tmp_path / "v.json"), "--steps", "600",
              "--overwrite"])  # fmt: skip
    assert exc.value.code == 0
    after = contents(tmp_path)
    assert sorted(after) == ["v.json", "v.json.curve.csv", "v.json.curve.png", "v.safetensors"]
    assert after["v.json"] != before["v.json"] and after["v.safetensors"] != before["v.safetensors"]
    assert json.loads(after["v.json"])["sha256"] == sha256(tmp_path / "v.safetensors")


def test_leftovers_go_only_once_the_new_run_has_rewritten_part_of_the_entry(
    tmp_path: Path,
) -> None:
    from jamrl.atomic import write_text
    from jamrl.cli.train import previous_entry, remove_leftovers

    previous_run(tmp_path / "v")
    previous = previous_entry(tmp_path / "v", overwrite=True)
    assert remove_leftovers(previous) == []  # the run failed before writing: all stays
    assert len(os.listdir(tmp_path)) == 4
    write_text(tmp_path / "v.json", "{}")  # the run wrote its manifest, then failed
    write_text(tmp_path / "v.safetensors", "new")
    assert remove_leftovers(previous) == [tmp_path / "v.curve.csv", tmp_path / "v.curve.png"]
    assert sorted(os.listdir(tmp_path)) == ["v.json", "v.safetensors"]


def test_train_adversary_takes_wrappers_and_trains_in_this_process(tmp_path, minigrid_dqn):
    out = tmp_path / "adv"
    args = [
        "train-adversary", "--env", "minigrid:MiniGrid-Empty-5x5-v0",
        "--wrapper", "minigrid.wrappers:ImgObsWrapper",
        "--wrapper", 'gymnasium.wrappers:TimeLimit:{"max_episode_steps": 5}',
        "--victim", f"dqn:{minigrid_dqn}", "--noise", "zero", "--budget", "2",
        "--generations", "1", "--population", "1", "--episodes-per-eval", "1", "--out", str(out),
    ]  # fmt: skip
    result = CliRunner().invoke(app(), args)
    assert result.exit_code == 0, result.output
    meta = json.loads((tmp_path / "adv.json").read_text())
    assert meta["env"] == "minigrid:MiniGrid-Empty-5x5-v0" and meta["train"]["workers"] == 1
    assert PEPGTiming(str(tmp_path / "adv.json")).policy.arch.budget == 2
    result = CliRunner().invoke(app(), [*args, "--workers", "2"])
    assert isinstance(result.exception, JamrlError)
    assert "--wrapper trains in this process: give --workers 1, not 2" in str(result.exception)


def test_a_bad_wrapper_is_refused_before_training(tmp_path, dqn_zip):
    with pytest.raises(JamrlError, match=r"^--wrapper 'gymnasium:make': .* not a gymnasium\.Wr"):
        call(victim=str(dqn_zip), out=tmp_path / "adv", wrapper=["gymnasium:make"])
    assert not list(tmp_path.iterdir())
