"""Tests for jamrl.timing.bounds and the registry: never, always, make_timing."""

from __future__ import annotations

import numpy as np
import pytest

from jamrl.timing import TIMINGS, WMA, Always, Lin, Never, RandomJamming, make_timing


@pytest.mark.parametrize("n", [1, 3, 7])
def test_never_and_always(n):
    rows, steps = np.arange(n), np.arange(n) * 5
    never, always = Never(), Always()
    for t in (never, always):
        t.start(n, 2, "q", horizon=100)
        t.reset(0, seed=0)
        assert not t.needs_preferences
    attack, c = never.decide(rows, steps, None)
    assert attack.dtype == bool and attack.shape == (n,) and not attack.any()
    np.testing.assert_array_equal(c, np.zeros(n))
    attack, c = always.decide(rows, steps, None)
    assert attack.dtype == bool and attack.shape == (n,) and attack.all()
    np.testing.assert_array_equal(c, np.ones(n))


def test_registry_and_make_timing():
    expected = {"never": Never, "always": Always, "random": RandomJamming, "lin": Lin, "wma": WMA}
    for name, cls in expected.items():
        assert TIMINGS[name] is cls
        assert cls.name == name
        assert type(make_timing(name)) is cls
    for name in ("never", "always"):
        with pytest.raises(TypeError, match=f"timing '{name}' got unexpected parameter"):
            make_timing(name, beta=0.4)
        assert make_timing(name).params() == {}
    with pytest.raises(KeyError, match="unknown timing"):
        make_timing("bogus")
