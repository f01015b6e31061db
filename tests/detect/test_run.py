"""Tests for jamrl.detect.run: attack episodes with detectors watching, seeded as evaluate."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

from jamrl.attack import AttackSpec
from jamrl.detect.run import watch
from jamrl.errors import JamrlError
from jamrl.evaluation import evaluate
from jamrl.victims.base import Victim
from jamrl.victims.load import load_victim

ENV = "jamrl/Banana-v0"
T = 40


@pytest.fixture(scope="module")
def banana() -> Victim:
    return load_victim("zoo:banana-dqn")


class Recorder:
    """A detector that remembers what it was shown and scores the reading's sum."""

    def __init__(self, name: str = "recorder") -> None:
        self.name = name
        self.resets = 0
        self.seen: list[tuple[int, np.ndarray, Any, np.ndarray]] = []

    def reset(self, row: int) -> None:
        self.resets += 1

    def score(self, row: int, reading: np.ndarray, action: Any, preferences: np.ndarray) -> float:
        self.seen.append((row, reading.copy(), action, preferences.copy()))
        return float(np.abs(reading).sum())


@pytest.mark.parametrize(
    "spec", [AttackSpec("random", "zero", budget=10), AttackSpec("lin", "fgsm", rate=0.2)]
)
def test_the_episodes_are_evaluates(banana: Victim, spec: AttackSpec) -> None:
    w = watch(banana, ENV, [Recorder()], spec, episodes=3, seed=7, horizon=T)
    e = evaluate(banana, ENV, spec, episodes=3, seed=7, horizon=T)
    assert w.returns.tolist() == e.returns.tolist()
    assert [int(a.sum()) for a in w.attacked] == e.attacks.tolist()
    assert w.lengths.tolist() == e.lengths.tolist()
    assert w.seeds.tolist() == [7, 8, 9] and w.label == spec.label
    assert w.attack_rate == pytest.approx(e.attacks.sum() / e.lengths.sum())


def test_detectors_see_what_the_victim_sees(banana: Victim) -> None:
    rec = Recorder()
    w = watch(banana, ENV, [rec], AttackSpec("random", "zero", budget=10), episodes=2, horizon=T)
    assert rec.resets == 2 and len(rec.seen) == sum(w.lengths)
    jammed = np.concatenate(w.attacked)
    scores = np.concatenate(w.scores["recorder"])
    assert jammed.sum() == 20 and np.all(scores[jammed] == 0.0)  # zeroed readings
    assert np.all(scores[~jammed] > 0.0)
    for row, reading, action, prefs in rec.seen:
        assert row == 0
        assert prefs == pytest.approx(banana.preferences(reading[None])[0])
        assert action == int(np.argmax(prefs))  # the victim's own (greedy) action


def test_a_clean_run_has_no_jam_and_names_must_differ(banana: Victim) -> None:
    w = watch(banana, ENV, [Recorder("a"), Recorder("b")], None, episodes=1, horizon=T)
    assert w.label == "never" and not np.concatenate(w.attacked).any()
    assert w.scores["a"][0].tolist() == w.scores["b"][0].tolist()
    with pytest.raises(JamrlError, match="share a name"):
        watch(banana, ENV, [Recorder(), Recorder()], episodes=1, horizon=T)


def test_batched_scores_are_the_online_ones(banana: Victim) -> None:
    """A detector scoring whole episodes after the fact gives what it gives frame by frame."""
    from jamrl.detect.train import load_detector

    trained = load_detector("zoo:banana-dqn-detector", "zoo:banana-dqn", ENV)

    class Online:  # the same detector, hiding its batch path
        def __init__(self, d: Any) -> None:
            self.d, self.name = d, d.name

        def reset(self, row: int) -> None:
            self.d.reset(row)

        def score(self, *args: Any) -> float:
            return float(self.d.score(*args))

    spec = AttackSpec("random", "fgsm", budget=8)
    batched = watch(banana, ENV, trained.detectors(banana), spec, episodes=2, seed=3, horizon=T)
    online = watch(banana, ENV, [Online(d) for d in trained.detectors(banana)], spec, 2, 3, T)
    assert all(getattr(d, "batchable", False) for d in trained.detectors(banana))
    for name in batched.scores:
        for a, b in zip(batched.scores[name], online.scores[name], strict=True):
            np.testing.assert_allclose(a, b, rtol=1e-4, atol=1e-6, err_msg=name)
    kept = trained.detectors(banana, keep_predictions=True)  # keeps its predictions: online
    assert not kept[0].batchable
