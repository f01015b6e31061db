"""``jamrl detect --mitigate`` / ``--evade`` on the shipped zoo:banana-dqn-detector, and the
command's refusals of a detector trained elsewhere and of out-of-range options."""

from __future__ import annotations

import contextlib
import io
import json
import re
from pathlib import Path

import pytest

from jamrl.cli import main
from jamrl.cli.detect import MITIGATORS as CLI_MITIGATORS
from jamrl.detect.mitigate import MITIGATORS
from jamrl.zoo.manifest import read_entry, write_entry

VICTIM, DETECTOR = "zoo:banana-dqn", "zoo:banana-dqn-detector"
SHORT = ["--horizon", "30", "--episodes", "10"]


def run(args: list[str]) -> tuple[int, str, str]:
    out, err = io.StringIO(), io.StringIO()
    with (
        contextlib.redirect_stdout(out),
        contextlib.redirect_stderr(err),
        pytest.raises(SystemExit) as exc,
    ):
        main(args)
    return exc.value.code, out.getvalue(), err.getvalue()


def refused(args: list[str]) -> str:
    code, out, err = run(args)
    lines = err.strip().splitlines()
    assert code == 2, (out, err)
    assert len(lines) == 1 and lines[0].startswith("error: "), err
    return lines[0]


def test_the_command_line_names_the_librarys_mitigators() -> None:
    assert CLI_MITIGATORS == MITIGATORS


def test_detect_mitigate_reports_recovery_and_clean_cost() -> None:
    args = ["detect", "--victim", VICTIM, "--detector", DETECTOR, *SHORT, "--budget", "10"]
    code, out, err = run([*args, "--mitigate", "residual"])
    assert code == 0, err
    assert "watching 10 attacked episodes defended by residual" in err
    assert re.search(r"mitigated by residual at its trained threshold \(\d", out), out
    band = r"[+-]\d+\.\d\d (\[[+-]\d+\.\d\d, [+-]\d+\.\d\d\]|\(all 10 equal\))"
    assert re.search(rf"attacked: return .* recovered {band} \(seed-paired\)", out), out
    assert re.search(rf"clean: +return .* cost {band} \(seed-paired\)", out), out
    code, out, err = run([*args, "--mitigate", "foresight", "--json"])
    row = json.loads(out)
    m = row["mitigation"]
    assert m["detector"] == "foresight" and set(m) == {"detector", "threshold", "clean", "attacked"}
    assert m["attacked"]["change"]["n"] == 10 and 0 <= m["attacked"]["mitigated_frames"] <= 1


def test_detect_evade_jams_only_where_the_detectors_stay_quiet() -> None:
    args = ["detect", "--victim", VICTIM, "--detector", DETECTOR, *SHORT, "--budget", "10"]
    code, out, err = run([*args, "--evade", "--evade-scales", "1,0.25", "--json", "--deployed"])
    assert code == 0, err
    row = json.loads(out)
    assert row["attack"] == "evasive(random/zero/H=10)"
    assert row["evade"] == {"slack": 1.0, "scales": [1.0, 0.25]}
    for r in row["detectors"].values():  # at each detector's own threshold: nothing caught
        assert r["tpr"]["value"] in (0.0, None)


@pytest.mark.parametrize(
    ("extra", "says"),
    [
        (["--mitigate", "margin"], "--mitigate acts on a predicted frame: choose one of"),
        (["--evade", "--evade-slack", "0"], "--evade-slack must be in (0, 1], got 0"),
        (["--evade", "--evade-slack", "1.5"], "--evade-slack must be in (0, 1], got 1.5"),
        (["--evade", "--evade-scales", "1,2"], "--evade-scales: give noise sizes in (0, 1]"),
        (["--evade", "--evade-scales", "x"], "--evade-scales: give noise sizes in (0, 1]"),
        (["--evade-scales", "0.5"], "--evade-slack and --evade-scales apply with --evade"),
        (["--timing", "wma", "--rate", "0"], "--rate must be a share of frames in (0, 1)"),
        (["--timing", "lin", "--rate", "1"], "--rate must be a share of frames in (0, 1)"),
        (["--fpr", "1"], "--fpr must be a share of clean frames in [0, 1), got 1"),
    ],
)
def test_detect_refuses_bad_options(extra: list[str], says: str) -> None:
    assert says in refused(["detect", "--victim", VICTIM, "--detector", DETECTOR, *extra])


def test_detectors_trained_elsewhere_are_refused(tmp_path: Path) -> None:
    # another victim of the same env
    line = refused(["detect", "--victim", "zoo:banana-a3c", "--detector", DETECTOR])
    assert "trained on victim zoo:banana-dqn" in line and "not zoo:banana-a3c" in line
    # another env: the victim's provenance first, then (allowed) the detector's own
    line = refused(["detect", "--victim", VICTIM, "--detector", "zoo:reacher-dqn-detector"])
    assert "trained on victim zoo:reacher-dqn" in line
    # another observation space, same victim and env
    entry = read_entry(DETECTOR, "detector")
    meta = {**entry.manifest, "observation": {"shape": [36], "dtype": "float32"}}
    write_entry(tmp_path / "squashed", entry.torch_state(), meta)
    line = refused(["detect", "--victim", VICTIM, "--detector", str(tmp_path / "squashed")])
    assert "trained on observations" in line and "36" in line and "37" in line
