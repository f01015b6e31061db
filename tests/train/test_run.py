"""`jamrl train`: a tiny run writes a zoo entry whose weights reproduce its probe."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from safetensors.torch import load_file

from jamrl.cli import main
from jamrl.train.run import reload_check, train_victim


@pytest.mark.parametrize("algo", ["dqn", "a3c"])
def test_tiny_training_writes_a_loadable_entry(tmp_path: Path, algo: str, monkeypatch) -> None:
    monkeypatch.setattr("jamrl.train.run.CLEAN_EPISODES", 3)
    out = tmp_path / f"cartpole-{algo}"
    meta = train_victim("CartPole-v1", algo, out, steps=600, seed=0, log=lambda _: None)
    for suffix in (".json", ".safetensors", ".curve.csv", ".curve.png"):
        assert out.with_suffix(suffix).is_file(), suffix
    saved = json.loads(out.with_suffix(".json").read_text())
    assert saved["train"]["steps"] == 600
    assert saved["train"]["command"].split()[:6] == [
        "jamrl",
        "train",
        "--env",
        "CartPole-v1",
        "--algo",
        algo,
    ]
    assert saved["clean"]["episodes"] == 3
    assert len(saved["probe"]["actions"]) == 5
    assert reload_check(meta, load_file(str(out.with_suffix(".safetensors"))))
    assert out.with_suffix(".curve.csv").read_text().startswith("step,episode_return")


def test_cli_refuses_an_unknown_algorithm(tmp_path: Path, capsys) -> None:
    with pytest.raises(SystemExit) as exc:
        main(["train", "--env", "CartPole-v1", "--algo", "ppo2", "--out", str(tmp_path / "x")])
    assert exc.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error: unknown algorithm")


def test_cli_refuses_an_unknown_env(tmp_path: Path, capsys) -> None:
    with pytest.raises(SystemExit) as exc:
        main(["train", "--env", "Nope-v9", "--out", str(tmp_path / "x")])
    assert exc.value.code == 2
    assert capsys.readouterr().err.startswith("error: unknown environment")
