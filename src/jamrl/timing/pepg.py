"""The paper's black-box timing: a trained PEPG adversarial strategy agent (Section 3.3)."""

from __future__ import annotations

from pathlib import Path
from typing import ClassVar

import numpy as np

from jamrl.adversary.policy import AdversaryError, AdversaryPolicy, load_adversary
from jamrl.timing.base import BlackBoxView, Timing
from jamrl.victims import PreferenceKind


class PEPGTiming(Timing):
    """Strike when a PEPG-trained adversary says so: ``c = pi_adv(view)``, attack iff ``c > 0``.

    The adversary reads only the ``BlackBoxView`` — the clean observation, the
    victim's previous action, the budget left and the elapsed fraction of the
    episode — never the victim's preferences (``needs_preferences`` is False).
    Its policy is deterministic and keeps no per-episode state, so rows are
    independent and a batch decides as its rows would one by one. Train one
    with ``jamrl train-adversary`` (``jamrl.adversary.train_adversary``).

    Args:
        adversary: an ``AdversaryPolicy``, the path of a saved one (its prefix,
            ``.json`` or ``.safetensors``) or ``zoo:NAME``. Required: without
            one the constructor raises ``AdversaryError`` saying what to pass.

    Example:
        >>> import gymnasium as gym, numpy as np
        >>> from jamrl.adversary import AdversaryArch, AdversaryPolicy
        >>> from jamrl.timing import BlackBoxView
        >>> env = gym.make("CartPole-v1")
        >>> arch = AdversaryArch.from_spaces(env.observation_space, env.action_space, 40, 0)
        >>> theta = np.zeros(arch.n_params); theta[-2] = 1.0; theta[-1] = -0.5
        >>> t = PEPGTiming(AdversaryPolicy(arch, theta))  # attack in the episode's 2nd half
        >>> t.start(1, 2, "q", horizon=500)
        >>> view = BlackBoxView(np.zeros((1, 4)), np.array([1]), np.array([40]), np.array([0.6]))
        >>> t.decide(np.array([0]), np.array([300]), None, view)[0]
        array([ True])
    """

    name: ClassVar[str] = "pepg"
    needs_preferences: ClassVar[bool] = False
    needs_view: ClassVar[bool] = True

    def __init__(self, adversary: str | Path | AdversaryPolicy | None = None) -> None:
        if adversary is None:  # make_timing("pepg") without one: say what to pass
            raise AdversaryError(
                "the pepg timing needs a trained adversary: pass adversary=PATH or zoo:NAME "
                "(`jamrl attack --timing pepg --adversary PATH`); train one with "
                "`jamrl train-adversary`"
            )
        if isinstance(adversary, AdversaryPolicy):
            self.policy = adversary
        else:
            self.policy = load_adversary(adversary)

    def start(self, n_envs: int, n_actions: int | None, kind: PreferenceKind, horizon: int) -> None:
        super().start(n_envs, n_actions, kind, horizon)
        trained = self.policy.arch.n_actions
        if trained != n_actions:
            what = "continuous" if trained is None else f"{trained} discrete"
            has = "continuous" if n_actions is None else f"{n_actions} discrete"
            raise AdversaryError(
                f"the adversary was trained against {what} actions, this victim has {has}"
            )

    def decide(
        self,
        rows: np.ndarray,
        steps: np.ndarray,
        prefs: np.ndarray | None,
        view: BlackBoxView | None = None,
    ) -> tuple[np.ndarray, np.ndarray]:
        if view is None:
            raise ValueError("pepg decides from a BlackBoxView; the Attacker passes one")
        attack, c = self.policy.decide(view.obs, view.last_actions, view.remaining, view.elapsed)
        return np.asarray(attack, bool), np.asarray(c, float)
