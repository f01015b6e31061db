"""Tests for jamrl.studies.detection: the quick job's files, intervals, seed pairing, resuming.

The quick job (one victim, 30-step episodes, the shipped zoo:banana-dqn-detector) runs
once for the module; a second run must read every cell back and play none.
"""

from __future__ import annotations

import csv
import json
import re
from pathlib import Path

import numpy as np
import pytest

from jamrl.experiments.stats import interval
from jamrl.studies.detection import (
    MITIGATION_COLUMNS,
    QUICK_JOB,
    ROW_COLUMNS,
    DetectionJob,
    plan,
    run_detection_study,
)


@pytest.fixture(scope="module")
def study(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict[str, Path], list[str]]:
    out = tmp_path_factory.mktemp("detection")
    said: list[str] = []
    files = run_detection_study(out, QUICK_JOB, log=said.append)
    return out, files, said


def rows(path: Path) -> list[dict[str, str]]:
    with path.open() as f:
        return list(csv.DictReader(f))


def test_the_quick_job_writes_every_file(study) -> None:
    _out, files, _ = study
    assert set(files) == {
        "detection_csv", "mitigation_csv", "frontier_banana-dqn", "detection_md", "findings_md",
        "detectors_md",
    }  # fmt: skip
    for path in files.values():
        assert path.is_file() and path.stat().st_size > 0
    assert files["frontier_banana-dqn"].read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    det = rows(files["detection_csv"])
    assert tuple(det[0]) == ROW_COLUMNS
    assert tuple(rows(files["mitigation_csv"])[0]) == MITIGATION_COLUMNS
    # every cell is seen through each of the entry's four detectors
    labels = {r["label"] for r in det}
    assert labels == {
        "random/zero/H=2", "lin/zero/rate=0.05", "oracle/zero/H=3", "evasive(lin)/zero/rate=0.1",
    }  # fmt: skip
    for label in labels:
        assert {r["detector"] for r in det if r["label"] == label} == {
            "residual", "foresight", "margin", "entropy",
        }  # fmt: skip
    md = files["detection_md"].read_text()
    assert "## banana-dqn" in md and "![frontier](frontier-banana-dqn.png)" in md
    assert "### Mitigation (residual" in md
    findings = files["findings_md"].read_text()
    assert "n = 10" in findings and "Mitigation (residual)" in findings
    shipped = files["detectors_md"].read_text()
    assert "| banana-dqn-detector | 40 / 30 / 30 |" in shipped and "worst" in shipped


def test_no_interval_below_ten_episodes(study) -> None:
    _, files, _ = study
    det = rows(files["detection_csv"])
    oracle = [r for r in det if r["group"] == "oracle"]
    assert oracle and all(r["episodes"] == "2" for r in oracle)
    for r in oracle:
        assert r["damage_note"] == "no interval" and r["damage_low"] == r["damage_high"] == ""
        assert r["auc_low"] == r["auc_high"] == "" and r["tpr_low"] == ""
    naive = [r for r in det if r["group"] == "naive" and r["detector"] == "residual"]
    assert naive and all(r["episodes"] == "10" for r in naive)
    for r in naive:
        assert r["auc_low"] != "" and float(r["auc_low"]) <= float(r["auc"]) <= float(r["auc_high"])
    assert "(n = 2, no interval)" in files["detection_md"].read_text()


def test_damage_pairs_by_seed(study) -> None:
    out, files, _ = study
    cells = out / "cells" / "banana-dqn"
    (path,) = (p for p in cells.glob("clean-*.json") if re.fullmatch(r"clean-[0-9a-f]{16}", p.stem))
    clean = json.loads(path.read_text())["run"]
    base = dict(zip(clean["seeds"], clean["returns"], strict=True))
    det = {(r["label"], r["detector"]): r for r in rows(files["detection_csv"])}
    checked = 0
    for path in cells.glob("*.json"):
        got = json.loads(path.read_text())
        if path.name.startswith("clean"):
            continue
        run = got["run"]
        assert run["seeds"] == list(range(len(run["seeds"])))  # the clean run's seeds, 0..
        diff = np.array([r - base[s] for s, r in zip(run["seeds"], run["returns"], strict=True)])
        expected = interval(diff, "damage")
        label = got["config"]["cell"]
        row = det[(_label(label), "residual")]
        assert float(row["damage"]) == pytest.approx(expected.mean)
        if expected.note == "":
            assert float(row["damage_low"]) == pytest.approx(expected.low)
            assert float(row["damage_high"]) == pytest.approx(expected.high)
        # paired, not the difference of means over different episodes
        assert row["damage_note"] == expected.note
        checked += 1
    assert checked == 4


def _label(cell: dict) -> str:
    from jamrl.studies.detection import CellPlan

    cell = {**cell, "params": tuple(tuple(p) for p in cell["params"])}
    return CellPlan(**cell).label


def test_mitigation_is_seed_paired_and_costed_on_clean_play(study) -> None:
    _, files, _ = study
    mit = rows(files["mitigation_csv"])
    assert {m["label"] for m in mit} == {
        "random/zero/H=2", "lin/zero/rate=0.05", "evasive(lin)/zero/rate=0.1",
    }  # fmt: skip
    for m in mit:
        rec = float(m["defended_return"]) - float(m["attacked_return"])
        assert float(m["recovered"]) == pytest.approx(rec, abs=1e-6)
        assert m["mitigator"] == "residual" and m["clean_cost_note"] in ("", "all equal")
        assert 0.0 <= float(m["mitigation_rate"]) <= 1.0


def test_a_rerun_resumes_from_the_cell_files(study, tmp_path: Path) -> None:
    out, files, said = study
    assert sum(s.startswith("banana-dqn ") for s in said) == 4  # four cells played
    before = files["detection_csv"].read_text()
    again: list[str] = []
    run_detection_study(out, QUICK_JOB, log=again.append)
    assert again == ["detection: 4 cells (0 played now), " + again[-1].split(", ")[-1]]
    assert files["detection_csv"].read_text() == before
    # a torn cell file is played again, not trusted
    cell = next(p for p in (out / "cells" / "banana-dqn").glob("lin*.json"))
    cell.write_text("{ not json")
    third: list[str] = []
    run_detection_study(out, QUICK_JOB, log=third.append)
    assert any(s.startswith("banana-dqn lin/zero/rate=0.05:") for s in third)


def test_the_plan_holds_every_timing_noise_and_rate() -> None:
    job = DetectionJob(victims=("v",), adaptive=("lin",), adaptive_noises=("zero",))
    cells = plan(job, {"v": 300}, {"v": ("zoo:v-pepg", 40)})
    naive = [c for c in cells if c.group == "naive"]
    assert len(naive) == 3 * 5 * 3
    random = {c.target_rate: c.budget for c in naive if c.timing == "random"}
    assert random == {0.01: 3, 0.05: 15, 0.10: 30}  # H = round(r T)
    assert all(dict(c.params)["rate"] == c.target_rate for c in naive if c.timing != "random")
    groups = [c.group for c in cells if c.group != "naive"]
    assert groups == ["pepg", "oracle", "adaptive", "adaptive"]
    oracle = next(c for c in cells if c.group == "oracle")
    assert (oracle.budget, oracle.episodes, oracle.noise) == (40, 3, "zero")
