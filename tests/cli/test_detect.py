"""``jamrl train-detector`` and ``jamrl detect`` end to end on zoo:banana-dqn, and their refusals.

One tiny detector (a few 30-step episodes, 50 fitting steps) is trained through the
command once for the module; each ``detect`` run is 10 + 10 episodes of 30 steps.
"""

from __future__ import annotations

import contextlib
import inspect
import io
import json
import re
import shlex
from pathlib import Path

import pytest

from jamrl.cli import main
from jamrl.cli.detect import MITIGATORS as CLI_MITIGATORS
from jamrl.cli.detect import train_detector as train_detector_cmd
from jamrl.detect.mitigate import MITIGATORS
from jamrl.detect.train import DetectorConfig
from jamrl.zoo.manifest import read_entry, write_entry

VICTIM, ENV, T = "zoo:banana-dqn", "jamrl/Banana-v0", 30
TINY = [
    "--episodes", "3", "--calibration-episodes", "3", "--heldout-episodes", "2",
    "--steps", "50", "--hidden", "32", "--horizon", str(T), "--fpr", "0.05",
]  # fmt: skip
ATTACK = ["--horizon", str(T), "--budget", "5", "--episodes", "10"]
FIGURES = ("auc", "tpr", "delay", "detected", "flagged", "clean_flagged", "clean_fpr")


def run(args: list[str]) -> tuple[int, str, str]:
    """``jamrl ARGS`` in-process: (exit code, stdout, stderr)."""
    out, err = io.StringIO(), io.StringIO()
    with (
        contextlib.redirect_stdout(out),
        contextlib.redirect_stderr(err),
        pytest.raises(SystemExit) as exc,
    ):
        main(args)
    return exc.value.code, out.getvalue(), err.getvalue()


def refused(args: list[str]) -> str:
    """The one ``error:`` line of a refused command (exit code 2)."""
    code, out, err = run(args)
    lines = err.strip().splitlines()
    assert code == 2, (out, err)
    assert len(lines) == 1 and lines[0].startswith("error: "), err
    return lines[0]


@pytest.fixture(scope="module")
def trained(tmp_path_factory) -> tuple[Path, str, str]:
    """A detector for zoo:banana-dqn, trained through the command (its env from the manifest)."""
    prefix = tmp_path_factory.mktemp("detector") / "banana-dqn-det"
    code, out, err = run(["train-detector", "--victim", VICTIM, "--out", str(prefix), *TINY])
    assert code == 0, err
    return prefix, out, err


def test_train_detector_writes_an_entry_with_its_command(trained):
    prefix, out, err = trained
    meta = json.loads(prefix.with_suffix(".json").read_text())
    assert prefix.with_suffix(".safetensors").is_file()
    assert (meta["kind"], meta["victim"], meta["env"]) == ("detector", VICTIM, ENV)  # env: V's
    assert set(meta["detectors"]) == {"residual", "foresight", "margin", "entropy"}
    assert meta["fpr"] == 0.05 and meta["data"]["horizon"] == T
    assert meta["arch"]["hidden"] == [32] and meta["train"]["steps"] <= 50
    words = shlex.split(meta["train"]["command"])
    assert words[:2] == ["jamrl", "train-detector"]
    assert " ".join(words[words.index("--env") : words.index("--env") + 2]) == f"--env {ENV}"
    assert (
        f"--horizon {T}" in meta["train"]["command"] and "--hidden 32" in meta["train"]["command"]
    )
    assert "collecting 3 + 3 + 2 clean episodes" in err and f"wrote {prefix}.json" in err
    for name in meta["detectors"]:
        assert re.search(rf"^  {name}: \d+\.\d\d% of \d+ frames", out, re.M), out


def test_detect_prints_each_figure_with_its_interval(trained):
    prefix = trained[0]
    code, out, err = run(["detect", "--victim", VICTIM, "--detector", str(prefix), *ATTACK])
    assert code == 0, err
    assert "watching 10 clean episodes" in err and "watching 10 random/zero/H=5 episodes" in err
    head = out.splitlines()[0]
    assert re.search(r"attack rate \d+\.\d% of frames, 10 episodes \(seeds 0-9\)", head), head
    assert "random/zero/H=5" in head and "0.05 FPR" in out  # the detector's own fpr by default
    for name in ("residual", "foresight-tv", "margin", "entropy"):
        assert re.search(rf"^{name} \(threshold ", out, re.M), out
    interval = r"\d\.\d{3} \[\d\.\d{3}, \d\.\d{3}\]"
    assert len(re.findall(rf"frame ROC-AUC\s+{interval}", out)) == 4, out
    assert len(re.findall(r"TPR at 0\.05 FPR\s+\d+\.\d% \[\d+\.\d%, \d+\.\d%\]", out)) == 4


def test_detect_json_at_the_trained_thresholds(trained):
    prefix = trained[0]
    meta = json.loads(prefix.with_suffix(".json").read_text())
    args = ["detect", "--victim", VICTIM, "--detector", str(prefix), *ATTACK]
    code, out, err = run([*args, "--json", "--deployed", "--fpr", "0.1"])
    assert code == 0, err
    row = json.loads(out, parse_constant=lambda c: pytest.fail(f"not strict JSON: {c}"))
    assert set(row) >= {
        "env", "victim", "detector", "attack", "episodes", "seed", "fpr", "threshold",
        "attack_rate", "clean_return", "attacked_return", "detectors",
    }  # fmt: skip
    assert (row["env"], row["victim"], row["episodes"], row["fpr"]) == (ENV, VICTIM, 10, 0.1)
    assert row["attack"] == "random/zero/H=5" and row["threshold"] == "trained"
    assert 0 < row["attack_rate"] <= 5 / T
    assert set(row["detectors"]) == {"residual", "foresight-tv", "margin", "entropy"}
    for name, r in row["detectors"].items():
        key = "foresight" if name.startswith("foresight") else name
        assert r["threshold"] == pytest.approx(meta["detectors"][key]["threshold"])
        assert r["attack_rate"] == row["attack_rate"] and r["fpr"] == 0.1
        for fig in FIGURES:
            assert set(r[fig]) == {"value", "low", "high", "n", "of"} and r[fig]["n"] == 10


def test_a_detector_for_another_victim_is_refused(trained):
    line = refused(["detect", "--victim", "zoo:banana-a3c", "--detector", str(trained[0])])
    assert "trained on victim zoo:banana-dqn" in line and "not zoo:banana-a3c" in line


def test_a_detector_for_another_env_is_refused(trained):
    args = ["detect", "--victim", VICTIM, "--detector", str(trained[0]), "--env", "CartPole-v1"]
    assert "trained on jamrl/Banana-v0, not CartPole-v1" in refused(args)  # the victim's
    line = refused([*args, "--allow-env-mismatch"])
    assert "trained on env 'jamrl/Banana-v0', not 'CartPole-v1'" in line  # the detector's


@pytest.mark.parametrize(
    ("extra", "says"),
    [
        (["--fpr", "1.5"], "--fpr must be a share of clean frames in [0, 1), got 1.5"),
        (["--fpr", "-0.1"], "--fpr must be a share"),
        (["--timing", "lin", "--rate", "1.5"], "--rate must be a share of frames in (0, 1)"),
        (["--timing", "lin", "--beta", "2"], "--beta must be in [0, 1], got 2"),
        (["--eps", "0.1"], "--eps does not apply to timing 'random' with noise 'zero'"),
        (["--episodes", "0"], "--episodes must be in [1,"),
        (["--timing", "pepg"], "--timing pepg needs --adversary"),
    ],
)
def test_detect_refuses_bad_input(tmp_path, extra, says):
    assert says in refused(["detect", "--victim", VICTIM, "--detector", str(tmp_path), *extra])


def test_detect_refuses_a_missing_detector(tmp_path):
    line = refused(["detect", "--victim", VICTIM, "--detector", str(tmp_path / "none")])
    assert f"no detector manifest {tmp_path / 'none'}.json" in line and "train-detector" in line


@pytest.mark.parametrize(
    ("extra", "says"),
    [
        (["--fpr", "1"], "--fpr must be a share of clean frames in [0, 1), got 1"),
        (["--hidden", "64,x"], "--hidden: give positive layer widths"),
        (["--hidden", "0"], "--hidden: give positive layer widths"),
        (["--detectors", "residual,psychic"], "--detectors: unknown psychic; choose among"),
        (["--episodes", "0"], "--episodes must be >= 1, got 0"),
        (["--max-seconds", "0"], "--max-seconds must be > 0, got 0"),
        (["--env", "Nope-v9"], "unknown environment 'Nope-v9'"),
    ],
)
def test_train_detector_refuses_bad_input(tmp_path, extra, says):
    args = ["train-detector", "--victim", VICTIM, "--out", str(tmp_path / "d"), *extra]
    assert says in refused(args)
    assert list(tmp_path.iterdir()) == []


def test_train_detector_refuses_an_existing_prefix_unless_overwrite(tmp_path):
    prefix = tmp_path / "d"
    prefix.with_suffix(".json").write_text("{}")
    args = ["train-detector", "--victim", VICTIM, "--out", str(prefix)]
    assert "a previous run's entry is there (d.json); pass --overwrite" in refused([*args, *TINY])
    small = ["--episodes", "2", "--calibration-episodes", "2", "--heldout-episodes", "2",
             "--steps", "5", "--horizon", "10", "--detectors", "residual"]  # fmt: skip
    code, _, err = run([*args, *small, "--overwrite"])
    assert code == 0, err
    meta = json.loads(prefix.with_suffix(".json").read_text())
    assert meta["kind"] == "detector" and set(meta["detectors"]) == {"residual"}


def test_train_detector_defaults_are_the_librarys():
    params = inspect.signature(train_detector_cmd).parameters
    config = DetectorConfig(ENV, VICTIM)
    for name in ("episodes", "calibration_episodes", "heldout_episodes", "steps", "fpr", "seed"):
        assert params[name].default == getattr(config, name), name
    assert params["hidden"].default == ",".join(map(str, config.hidden))
    assert params["detectors"].default == ",".join(config.detectors)
    assert params["horizon"].default is config.horizon is None


# --mitigate / --evade on the shipped zoo:banana-dqn-detector, and refusals of a detector
# trained elsewhere and of out-of-range options

DETECTOR = "zoo:banana-dqn-detector"
SHORT = ["--horizon", "30", "--episodes", "10"]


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
