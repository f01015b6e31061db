"""jamrl.studies.seeds_study: ``reproduce --seeds`` end to end, resumed."""

from __future__ import annotations

from pathlib import Path

from jamrl.studies.seeds_study import run_seeds


def test_the_study_runs_end_to_end_and_resumes(tmp_path: Path) -> None:
    names = ["banana-dqn", "banana-dqn-s1", "banana-dqn-pepg", "banana-dqn-s1-pepg"]
    files = run_seeds(tmp_path, 1, workers=1, names=names)
    md = files["seeds"].read_text()
    assert "| banana/dqn · random · zero | all (0, 1) | 2 |" in md
    assert "| banana/dqn · pepg · fgsm | 1 | 1 |" in md  # seed 0's adversary, transferred
    assert "| banana/dqn seed 1 (1 episodes) | " in md  # the transfer table's row
    assert "transferred or retrained" in md
    rows = files["seeds_csv"].read_text().splitlines()
    assert len(rows) == 1 + 4 * 3 * 3  # 4 timings x 3 noises: the aggregate and two seeds
    assert "The 17 episodes of the training seeds other than 0" in md  # 3 clean, 12 + 2 attacked
    # the curves' zero-out points at 5%, 10% and 25% on both seeds, 1 episode a point
    assert "## The damage curves across training seeds" in md
    assert "| banana-dqn · 25% · lin · zero | all (0, 1) | 2 |" in md
    assert files["seeds_curves_png"].is_file() and files["seeds_curves_csv"].is_file()
    again = run_seeds(tmp_path, 1, workers=1, names=names)["seeds"].read_text()
    assert "this run (a resumed one counts only what it did) 0 s" in again  # nothing replayed
    assert again.split("\n\n", 2)[2] == md.split("\n\n", 2)[2]  # the same tables
