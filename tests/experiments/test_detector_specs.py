"""Tests for jamrl.experiments.detector_specs: a grid's ``detectors`` read, verified, matched."""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest

from jamrl import zoo
from jamrl.experiments.grid import DETECTOR_ROLE, GridError, load_grid

DETECTOR = "zoo:banana-dqn-detector"
GRID = """
name = "watched"
victims = ["zoo:banana-dqn"]
timings = ["never", "lin"]
noises = ["zero"]
rates = [0.05]
episodes = 3
"""


def copy_entry(folder: Path) -> Path:
    """The shipped detector entry copied into ``folder/dets``; its path prefix."""
    (folder / "dets").mkdir()
    for suffix in (".json", ".safetensors"):
        shutil.copy(zoo.ZOO_DIR / f"banana-dqn-detector{suffix}", folder / "dets")
    return folder / "dets" / "banana-dqn-detector"


def write(folder: Path, text: str) -> Path:
    path = folder / "grid.toml"
    path.write_text(text)
    return path


def test_a_watched_cell_has_its_detectors_in_its_key_and_others_keep_theirs(
    tmp_path: Path,
) -> None:
    plain = load_grid(write(tmp_path, GRID)).cells
    watched = load_grid(write(tmp_path, GRID + f'detectors = ["{DETECTOR}"]\n')).cells
    assert [c.detectors for c in plain] == [(), ()]
    assert all("detectors" not in c.config() for c in plain)
    assert all(dict(c.fingerprint).keys() == {"victim"} for c in plain)
    for p, w in zip(plain, watched, strict=True):
        assert w.detectors == (DETECTOR,) and w.config()["detectors"] == [DETECTOR]
        assert dict(w.fingerprint)[DETECTOR_ROLE + DETECTOR]  # the manifest's hash
        assert w.key != p.key and (w.timing, w.seeds) == (p.timing, p.seeds)


def test_a_detector_path_is_taken_from_the_grid_file(tmp_path: Path) -> None:
    prefix = copy_entry(tmp_path)
    given = 'detectors = ["dets/banana-dqn-detector", "dets/banana-dqn-detector.json"]\n'
    cells = load_grid(write(tmp_path, GRID + given)).cells
    assert {c.detectors for c in cells} == {(str(prefix),)}  # resolved, once


@pytest.mark.parametrize(
    ("value", "message"),
    [
        ('["zoo:no-such-detector"]', "detectors[0]: no zoo detector 'no-such-detector'"),
        ('["zoo:banana-dqn"]', "banana-dqn.json is a victim, not a detector"),
        ('["nowhere/det"]', "detectors[0]: detector manifest"),
        ("[]", "detectors: must not be empty"),
        ('"zoo:banana-dqn-detector"', "detectors: must be a list"),
        ("[3]", "detectors[0]: must be a non-empty string"),
        (f'["{DETECTOR}", "zoo:reacher-dqn-detector"]', "detectors[1]: zoo:reacher-dqn-detector"),
    ],
)
def test_a_bad_detector_is_refused_naming_it(tmp_path: Path, value: str, message: str) -> None:
    with pytest.raises(GridError) as info:
        load_grid(write(tmp_path, GRID + f"detectors = {value}\n"))
    assert message in str(info.value)


def test_a_victim_that_no_detector_watches_is_refused(tmp_path: Path) -> None:
    text = GRID.replace('["zoo:banana-dqn"]', '["zoo:banana-dqn", "zoo:banana-a3c"]')
    with pytest.raises(GridError, match="none watches zoo:banana-a3c on jamrl/Banana-v0"):
        load_grid(write(tmp_path, text + f'detectors = ["{DETECTOR}"]\n'))
    both = f'detectors = ["{DETECTOR}", "zoo:banana-a3c-detector"]\n'
    cells = load_grid(write(tmp_path, text + both)).cells
    assert {(c.victim, c.detectors) for c in cells} == {
        ("zoo:banana-dqn", (DETECTOR,)),
        ("zoo:banana-a3c", ("zoo:banana-a3c-detector",)),
    }


def test_a_detector_entry_that_was_edited_is_refused(tmp_path: Path) -> None:
    manifest = copy_entry(tmp_path).with_suffix(".json")
    manifest.write_text(manifest.read_text().replace('"fpr": 0.01', '"fpr": 0.5'))
    with pytest.raises(GridError, match=r"detectors\[0\]: .*edited"):
        load_grid(write(tmp_path, GRID + 'detectors = ["dets/banana-dqn-detector"]\n'))
