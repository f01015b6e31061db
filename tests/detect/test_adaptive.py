"""Tests for jamrl.detect.adaptive: an attacker who jams only where the detector stays quiet."""

from __future__ import annotations

import math

import gymnasium as gym
import numpy as np
import pytest

from jamrl.attack import AttackSpec
from jamrl.detect.adaptive import EvasiveTiming, ScaledNoise, evasive_spec
from jamrl.detect.metrics import detection_report
from jamrl.detect.run import attacked_env, watch
from jamrl.detect.train import load_detector
from jamrl.errors import JamrlError
from jamrl.noise import FGSMNoise, ZeroNoise
from jamrl.timing import make_timing

ENV, VICTIM, T = "jamrl/Banana-v0", "zoo:banana-dqn", 100


@pytest.fixture(scope="module")
def banana():
    from jamrl.victims.load import load_victim

    return load_victim(VICTIM), load_detector("zoo:banana-dqn-detector", VICTIM, ENV)


def copies(trained, victim, names=None):
    dets = trained.detectors(victim, names=names)
    key = lambda n: "foresight" if n.startswith("foresight") else n  # noqa: E731
    return [(d, trained.thresholds[key(d.name)]) for d in dets]


def test_its_jams_stay_under_every_threshold_where_the_naive_ones_alarm(banana) -> None:
    victim, trained = banana
    naive = AttackSpec("random", "zero", budget=20)
    spec = evasive_spec(naive, copies(trained, victim), scales=(1.0, 0.5, 0.25, 0.1))
    watched = lambda s: watch(victim, ENV, trained.detectors(victim), s, 10, 0, T)  # noqa: E731
    plain, evasive = watched(naive), watched(spec)
    jam_p, jam_e = np.concatenate(plain.attacked), np.concatenate(evasive.attacked)
    assert jam_e.sum() > 0 and jam_e.sum() < jam_p.sum()
    for name, per in evasive.scores.items():
        key = "foresight" if name.startswith("foresight") else name
        s = np.concatenate(per)[jam_e]
        assert np.all(np.isnan(s) | (s <= trained.thresholds[key] + 1e-9)), name
    # the naive zero-out is caught on nearly every jam at the residual's own threshold
    thr = trained.thresholds["residual"]
    clean = watch(victim, ENV, trained.detectors(victim), None, 10, 0, T)
    caught = detection_report(plain, clean, "residual", threshold=thr, resamples=0).tpr.value
    missed = detection_report(evasive, clean, "residual", threshold=thr, resamples=0).tpr.value
    assert caught > 0.9 and missed == 0.0
    timing = spec.timing
    assert timing.vetoed > 0 and len(timing.used) == jam_e.sum()
    assert set(timing.used) <= {1.0, 0.5, 0.25, 0.1} and min(timing.used) < 1.0


def test_a_blind_detector_lets_every_jam_through(banana) -> None:
    victim, trained = banana
    naive = AttackSpec("lin", "fgsm", rate=0.1, eps=0.05)
    blind = [(d, math.inf) for d, _ in copies(trained, victim)]
    a = watch(victim, ENV, [], naive, 3, 5, 60)
    b = watch(victim, ENV, [], evasive_spec(naive, blind), 3, 5, 60)
    assert [x.tolist() for x in a.attacked] == [x.tolist() for x in b.attacked]
    assert a.returns.tolist() == b.returns.tolist()


def test_scaled_noise_blends_towards_the_inner_noise() -> None:
    space = gym.spaces.Box(0, 255, (2, 2, 1), np.uint8)
    x = np.full((1, 2, 2, 1), 201, np.uint8)
    rng = np.random.default_rng(0)
    assert ScaledNoise(ZeroNoise(), 0.5)(x, space, rng).ravel().tolist() == [100] * 4  # rint
    assert ScaledNoise(ZeroNoise(), 1.0)(x, space, rng).ravel().tolist() == [0] * 4
    n = ScaledNoise(FGSMNoise(eps=0.1))
    assert (n.needs_gradient, n.uses_rng, n.label) == (True, False, "fgsm")
    with pytest.raises(JamrlError, match="wraps one plain noise"):
        ScaledNoise(n)


def test_bad_evasive_timings_are_refused(banana) -> None:
    victim, _trained = banana
    inner = make_timing("random", budget=3)
    with pytest.raises(JamrlError, match="slack must be in"):
        EvasiveTiming(inner, [], slack=0.0)
    with pytest.raises(JamrlError, match="scales must be in"):
        EvasiveTiming(inner, [], scales=(1.5,))
    with pytest.raises(JamrlError, match="wraps one plain timing"):
        EvasiveTiming(EvasiveTiming(inner, []), [])
    # sized noise needs the ScaledNoise wrapper
    timing = EvasiveTiming(make_timing("random", budget=3), [], scales=(1.0, 0.5))
    with pytest.raises(JamrlError, match="wrap it in ScaledNoise"):
        watch(victim, ENV, [], AttackSpec(timing, "zero", 3), 1, 0, 10)
    # without its attacker it cannot preview the noise
    wrapped, _ = attacked_env(victim, ENV, AttackSpec(EvasiveTiming(inner, []), "zero", 3), 10)
    with pytest.raises(JamrlError, match="bind it to its attacker"):
        wrapped.reset(seed=0)
    wrapped.close()
