"""The paper's black-box attacker: PEPG-ASA (Section 3.3).

* ``policy`` — the adversary: a small numpy network from what a black-box
  attacker observes to attack / don't, one flat theta; saved without pickles.
* ``optim`` — PEPG (Sehnke et al. 2010) with symmetric sampling.
* ``rollout`` — episodes through the narrow ``BlackBox`` interface (``act``, ``jam``).
* ``channel`` — the thin layer that turns a victim spec and a noise into a ``BlackBox``.
* ``train`` — ``train_adversary``: PEPG over generations, episodes in worker processes.
* ``command`` — ``jamrl train-adversary``.

Use a trained adversary as the ``pepg`` timing:
``AttackSpec("pepg", "zero", 40, params=(("adversary", "runs/adv"),))``.
"""

from __future__ import annotations

from typing import Any

from jamrl.adversary.optim import PEPG, PEPGConfig
from jamrl.adversary.policy import (
    AdversaryArch,
    AdversaryError,
    AdversaryPolicy,
    load_adversary,
    save_adversary,
)
from jamrl.adversary.rollout import BlackBox, Episodes, rollout

_LAZY = {"train_adversary": "jamrl.adversary.train", "AdversaryTrainer": "jamrl.adversary.train"}


def __getattr__(name: str) -> Any:
    """``train_adversary`` and ``AdversaryTrainer`` load on first use (they import the
    attack machinery, which imports the ``pepg`` timing, which imports this package)."""
    if name in _LAZY:
        import importlib

        return getattr(importlib.import_module(_LAZY[name]), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


__all__ = [
    "PEPG",
    "AdversaryArch",
    "AdversaryError",
    "AdversaryPolicy",
    "AdversaryTrainer",
    "BlackBox",
    "Episodes",
    "PEPGConfig",
    "load_adversary",
    "rollout",
    "save_adversary",
    "train_adversary",
]
