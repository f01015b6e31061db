"""The two bounds every comparison needs: never attack, and attack every frame."""

from __future__ import annotations

from typing import ClassVar

import numpy as np

from jamrl.timing.base import Timing


class Never(Timing):
    """Never attack: the clean baseline, run through the same machinery."""

    name: ClassVar[str] = "never"

    def decide(self, rows, steps, prefs, view=None):
        return np.zeros(len(rows), bool), np.zeros(len(rows))


class Always(Timing):
    """Attack every frame (until the budget, if any, runs out)."""

    name: ClassVar[str] = "always"

    def decide(self, rows, steps, prefs, view=None):
        return np.ones(len(rows), bool), np.ones(len(rows))
