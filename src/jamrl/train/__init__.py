"""Victim training: the agents jamrl attacks.

* :mod:`jamrl.train.a3c` — asynchronous advantage actor-critic (Mnih et al. 2016)
  with Hogwild worker processes, a shared optimiser and safetensors checkpoints.

Submodules are imported on demand (``from jamrl.train.a3c import train_a3c``), so
importing :mod:`jamrl.train` costs nothing.
"""

from __future__ import annotations
