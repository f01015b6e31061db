"""Tests for jamrl.detect.metrics: rank AUC against brute force, TPR, delay, intervals."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from jamrl.detect.metrics import MIN_EPISODES, detection_delays, detection_report, roc_auc
from jamrl.detect.run import Watched
from jamrl.errors import JamrlError


def brute_auc(pos: np.ndarray, neg: np.ndarray) -> float:
    """Every (positive, negative) pair: 1 when the positive scores higher, 1/2 on a tie."""
    wins = sum(1.0 if p > n else 0.5 if p == n else 0.0 for p in pos for n in neg)
    return wins / (len(pos) * len(neg))


scores = st.lists(st.integers(-5, 5).map(float), min_size=1, max_size=40)  # ties galore


@given(scores, scores)
def test_the_rank_auc_is_the_pairwise_count(pos: list[float], neg: list[float]) -> None:
    assert roc_auc(pos, neg) == pytest.approx(brute_auc(np.array(pos), np.array(neg)))


@given(scores, scores, st.data())
def test_weights_count_as_repeats(pos: list[float], neg: list[float], data: st.DataObject) -> None:
    wp = data.draw(st.lists(st.integers(0, 3), min_size=len(pos), max_size=len(pos)))
    wn = data.draw(st.lists(st.integers(0, 3), min_size=len(neg), max_size=len(neg)))
    rp, rn = np.repeat(pos, wp), np.repeat(neg, wn)
    expected = brute_auc(rp, rn) if len(rp) and len(rn) else math.nan
    assert roc_auc(pos, neg, wp, wn) == pytest.approx(expected, nan_ok=True)


def test_auc_edge_cases() -> None:
    assert roc_auc([1.0, math.nan], [0.0]) == 1.0  # unscored frames left out
    assert math.isnan(roc_auc([], [1.0])) and math.isnan(roc_auc([math.nan], [1.0]))
    assert roc_auc([0.0], [1.0]) == 0.0


def test_delays_run_from_the_first_jam_to_the_first_alarm() -> None:
    s = [np.array([5.0, 0, 0, 0, 2, 0]), np.array([0.0, 3, 0]), np.array([0.0, 0]), np.zeros(3)]
    a = [
        np.array([0, 0, 1, 1, 0, 0], bool),  # alarm at 0 is before the jam: delay 4 - 2 = 2
        np.array([0, 1, 0], bool),  # caught on the spot
        np.array([0, 1], bool),  # never caught
        np.zeros(3, bool),  # no jam
    ]
    d = detection_delays(s, a, threshold=1.0)
    assert d[:3].tolist() == [2.0, 0.0, math.inf] and math.isnan(d[3])


def synthetic(
    n: int, blind: bool, seed: int = 0, frames: int = 200, rate: float = 0.2
) -> tuple[Watched, Watched]:
    """An attacked run and its clean twin; a blind detector's scores ignore the jams."""
    rng = np.random.default_rng(seed)
    seeds = np.arange(n)
    att = [rng.random(frames) < rate for _ in range(n)]
    for a in att:
        a[0] = False  # a jam there would go unscored (see below)
    clean_scores = [rng.normal(size=frames) for _ in range(n)]
    att_scores = [rng.normal(size=frames) + (0.0 if blind else 6.0 * a) for a in att]
    for s in (*clean_scores, *att_scores):
        s[0] = math.nan  # a predictor has no score on an episode's first frame
    attacked = Watched("random/zero", seeds, np.zeros(n), att, {"d": att_scores})
    clean = Watched("clean", seeds, np.zeros(n), [np.zeros(frames, bool)] * n, {"d": clean_scores})
    return attacked, clean


def test_a_detector_that_cannot_see_jams_scores_chance() -> None:
    attacked, clean = synthetic(20, blind=True, seed=1, frames=400)
    r = detection_report(attacked, clean, "d", fpr=0.05, resamples=300)
    assert r.auc.value == pytest.approx(0.5, abs=0.03)
    assert r.auc.low < 0.5 < r.auc.high
    assert r.tpr.value == pytest.approx(0.05, abs=0.02)
    assert r.clean_fpr.value <= 0.05 and r.clean_fpr.value == pytest.approx(0.05, abs=0.005)
    assert r.attack_rate == pytest.approx(0.2, abs=0.02)


def test_a_detector_that_sees_every_jam() -> None:
    attacked, clean = synthetic(12, blind=False)
    r = detection_report(attacked, clean, "d", fpr=0.01, resamples=200)
    assert r.auc.value > 0.99 and r.tpr.value > 0.95
    assert r.delay.value == 0.0 and r.detected.value == 1.0
    assert r.flagged.value == 1.0
    assert 0.0 < r.clean_flagged.value <= 1.0  # 200 frames at 1%: most clean episodes alarm once
    for e in (r.auc, r.tpr, r.clean_fpr):
        assert e.low <= e.value <= e.high and e.n == 12
    d = r.to_dict()
    assert d["auc"]["of"].startswith("frame ROC-AUC") and d["detector"] == "d"


def test_a_threshold_set_elsewhere_is_used_as_given() -> None:
    attacked, clean = synthetic(12, blind=False)
    r = detection_report(attacked, clean, "d", threshold=100.0, resamples=0)
    assert r.threshold == 100.0 and r.detected.value == 0.0 and r.clean_fpr.value == 0.0
    assert math.isnan(r.delay.value)  # no episode caught: no delay to average
    assert math.isnan(r.auc.low)  # no resamples asked for


def test_fewer_episodes_give_no_interval() -> None:
    attacked, clean = synthetic(MIN_EPISODES - 1, blind=False)
    r = detection_report(attacked, clean, "d")
    assert math.isnan(r.auc.low) and "no interval" in r.auc.text()
    attacked, clean = synthetic(MIN_EPISODES, blind=False)
    assert "[" in detection_report(attacked, clean, "d", resamples=50).auc.text()


def test_resampling_is_seeded() -> None:
    attacked, clean = synthetic(10, blind=True)
    a = detection_report(attacked, clean, "d", resamples=100, seed=3)
    b = detection_report(attacked, clean, "d", resamples=100, seed=3)
    assert a == b


def test_an_unknown_detector_is_refused() -> None:
    attacked, clean = synthetic(2, blind=True)
    with pytest.raises(JamrlError, match="no detector 'x'"):
        detection_report(attacked, clean, "x")


def test_the_fast_figures_are_the_reference_ones() -> None:
    """The bootstrap's precomputed figures equal the plain ones under any weighting."""
    from jamrl.detect.metrics import _Fast, _figures, _Pooled

    rng = np.random.default_rng(3)
    for trial in range(20):
        n, t = 6, int(rng.integers(2, 30))
        jams = [rng.random(t) < 0.2 for _ in range(n)]
        jams[0][:] = False  # an episode without a jam
        noisy = [np.round(rng.normal(size=t) + 2 * j, 1) for j in jams]  # ties, too
        for s in noisy:
            s[0] = np.nan
        clean_scores = [np.round(rng.normal(size=t), 1) for _ in range(n)]
        att = Watched("a", np.arange(n), np.zeros(n), jams, {"d": noisy})
        clean = Watched(
            "c", np.arange(n), np.zeros(n), [np.zeros(t, bool)] * n, {"d": clean_scores}
        )
        pa, pc = _Pooled.of(att, "d"), _Pooled.of(clean, "d")
        for threshold in (None, 0.5):
            fast = _Fast(pa, pc, 0.1, threshold)
            for _ in range(5):
                wa = np.bincount(rng.integers(0, n, n), minlength=n).astype(float)
                wc = wa if trial % 2 else np.bincount(rng.integers(0, n, n), minlength=n) * 1.0
                ref = _figures(pa, pc, wa, wc, 0.1, threshold)
                got = fast.figures(wa, wc)
                for k, v in ref.items():
                    assert got[k] == pytest.approx(v, nan_ok=True), (k, trial)


def test_the_batched_figures_are_the_single_ones() -> None:
    from jamrl.detect.metrics import _Fast, _Pooled

    rng = np.random.default_rng(5)
    n, t = 7, 25
    jams = [rng.random(t) < 0.2 for _ in range(n)]
    jams[1][:] = False
    noisy = [np.round(rng.normal(size=t) + 2 * j, 1) for j in jams]
    clean_scores = [np.round(rng.normal(size=t), 1) for _ in range(n)]
    for s in (*noisy, *clean_scores):
        s[0] = np.nan
    att = Watched("a", np.arange(n), np.zeros(n), jams, {"d": noisy})
    clean = Watched("c", np.arange(n), np.zeros(n), [np.zeros(t, bool)] * n, {"d": clean_scores})
    for threshold in (None, 0.3):
        fast = _Fast(_Pooled.of(att, "d"), _Pooled.of(clean, "d"), 0.05, threshold)
        wa = np.array([np.bincount(rng.integers(0, n, n), minlength=n) for _ in range(9)], float)
        wc = np.array([np.bincount(rng.integers(0, n, n), minlength=n) for _ in range(9)], float)
        many = fast.many(wa, wc)
        for i in range(9):
            one = fast.figures(wa[i], wc[i])
            for k, v in one.items():
                assert many[k][i] == pytest.approx(v, nan_ok=True), k
