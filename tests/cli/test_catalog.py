"""Tests for ``jamrl list`` / ``envs`` / ``zoo``: the zoo verifies every entry it lists."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest

from jamrl import zoo
from jamrl.cli import main


def run(args: list[str], capsys: pytest.CaptureFixture[str]) -> tuple[int, str, str]:
    with pytest.raises(SystemExit) as exc:
        main(args)
    captured = capsys.readouterr()
    return exc.value.code, captured.out, captured.err


@pytest.fixture()
def small_zoo(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    """A zoo of the Banana DQN and its adversary, copied from the shipped one."""
    for name in ("banana-dqn", "banana-dqn-pepg"):
        for suffix in (".json", ".safetensors"):
            shutil.copy(zoo.ZOO_DIR / f"{name}{suffix}", tmp_path / f"{name}{suffix}")
    monkeypatch.setattr(zoo, "ZOO_DIR", tmp_path)
    return tmp_path


def test_the_shipped_zoo_lists_every_entry_as_good(capsys: pytest.CaptureFixture[str]) -> None:
    code, out, err = run(["zoo", "--json"], capsys)
    entries = json.loads(out)
    assert code == 0 and err == ""
    shipped = len(list(zoo.ZOO_DIR.glob("*.json")))
    seeds = len(list(zoo.ZOO_DIR.glob("*-s[0-9]*.json")))  # more training seeds of a victim
    detectors = [n for n, m in entries.items() if m.get("kind") == "detector"]
    # the scenarios' 12 victims, 12 adversaries and pong-ppo, the extra seeds, the detectors
    assert len(entries) == shipped == 25 + seeds + len(detectors) and seeds >= 1
    assert len(detectors) == 6 and all(n.endswith("-detector") for n in detectors)
    assert not [name for name, m in entries.items() if "error" in m]


@pytest.mark.parametrize(
    ("damage", "reason"),
    [
        (lambda t: t[:200], "not a readable JSON manifest"),
        (lambda t: t.replace('"mean_return": 14.93', '"mean_return": 19.93'), "was edited"),
    ],
    ids=["truncated", "edited-score"],
)
def test_a_damaged_entry_is_flagged_and_the_good_ones_listed(
    small_zoo: Path, capsys: pytest.CaptureFixture[str], damage, reason: str
) -> None:
    path = small_zoo / "banana-dqn.json"
    path.write_text(damage(path.read_text()))
    code, out, err = run(["zoo", "--markdown"], capsys)
    assert code == 1
    assert "| banana-dqn-pepg | pepg/zero/neg-abs vs banana-dqn |" in out
    assert "| banana-dqn | DAMAGED |" in out and reason in out
    (line,) = err.strip().splitlines()
    assert line.startswith("error: zoo entry banana-dqn is damaged: ") and "banana-dqn.json" in line


def test_damaged_weights_are_flagged(small_zoo: Path, capsys: pytest.CaptureFixture[str]) -> None:
    weights = small_zoo / "banana-dqn-pepg.safetensors"
    weights.write_bytes(weights.read_bytes()[:-4] + b"\0\0\0\0")
    code, out, err = run(["zoo", "--json"], capsys)
    entries = json.loads(out)
    assert code == 1 and "does not match the hash" in entries["banana-dqn-pepg"]["error"]
    assert "error" not in entries["banana-dqn"]
    assert err.startswith("error: zoo entry banana-dqn-pepg is damaged")
