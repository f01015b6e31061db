"""jamrl: strategically-timed sensor-jamming attacks against deep-RL agents.

Implements Yang et al., "Enhanced Adversarial Strategically-Timed Attacks against
Deep Reinforcement Learning" (ICASSP 2020). Importing jamrl registers its
scenarios (``jamrl/Reacher-v0``, ``jamrl/Banana-v0``, ``jamrl/Donkey-v0``) with
Gymnasium; heavy optional dependencies are imported lazily.
"""

from __future__ import annotations

__version__ = "0.1.0"

from jamrl.envs import register_scenarios as _register_scenarios

_register_scenarios()

__all__ = ["__version__"]
