"""Timing strategies — *when* to strike — and their registry.

``never`` and ``always`` bound every comparison; ``random`` is the paper's
baseline (H = 40); ``lin`` is Lin et al. (2017); ``wma`` is the paper's
Algorithm 1. ``make_timing(name, **params)`` builds one by name.
"""

from __future__ import annotations

import inspect
from typing import Any

from jamrl.timing.base import BlackBoxView, Timing
from jamrl.timing.bounds import Always, Never
from jamrl.timing.lin import Lin, lin_potential
from jamrl.timing.pepg import PEPGTiming
from jamrl.timing.random_jamming import RandomJamming
from jamrl.timing.wma import WMA, wma_potential, wma_update

TIMINGS: dict[str, type[Timing]] = {
    cls.name: cls for cls in (Never, Always, RandomJamming, Lin, WMA, PEPGTiming)
}


def make_timing(name: str, **params: Any) -> Timing:
    """Build a timing by name; parameters it does not take are ignored.

    ``None`` values are dropped, so a CLI can pass every option it has. For
    ``random``, ``budget`` sets H, the number of frames jammed per episode.
    """
    if name not in TIMINGS:
        raise KeyError(f"unknown timing {name!r}; choose one of: {', '.join(TIMINGS)}")
    cls = TIMINGS[name]
    if cls is RandomJamming and params.get("budget") is not None and params.get("frames") is None:
        params = {**params, "frames": params["budget"]}
    accepted = set(inspect.signature(cls.__init__).parameters) - {"self"}
    return cls(**{k: v for k, v in params.items() if k in accepted and v is not None})


__all__ = [
    "TIMINGS",
    "WMA",
    "Always",
    "BlackBoxView",
    "Lin",
    "Never",
    "PEPGTiming",
    "RandomJamming",
    "Timing",
    "lin_potential",
    "make_timing",
    "wma_potential",
    "wma_update",
]
