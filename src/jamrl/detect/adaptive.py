"""An attacker who knows the detector: jam only where it would not alarm.

A detector judged only against attackers that ignore it may look better than it is.
``EvasiveTiming`` wraps any timing (``random``, ``lin``, ``wma``, ``pepg``, ``oracle``)
and a copy of the detectors watching the victim (the same weights and thresholds: a
white-box attacker of the defence). At each frame the inner timing proposes; where it
would jam, the wrapper previews the jammed reading (``Attacker.preview``: the very noise
the attack would inject), asks each detector what it would score that reading, from the
past it has followed (``peek``: the readings the victim saw, jammed ones included, and
the actions it took), and jams only if every score stays at or under ``slack`` times
that detector's threshold. ``slack`` < 1 is the penalised variant, keeping headroom
under the threshold (a detector whose threshold is re-set on fresh clean frames, or a
score that varies from the attacker's copy, still stays quiet).

With ``scales`` (and the attack's noise wrapped in ``ScaledNoise``) it is stronger: it
tries the noise at each scale in turn, largest first (a scale s delivers
``x + s (noise(x) - x)``: a dimmed zero-out, a shorter FGSM step), and jams with the
first that stays quiet: damage traded for stealth frame by frame.

The copies see the frame delivered (jammed or not, read off the attacker's count) and
the action the victim took (``BlackBoxView.last_actions``) one step later, so they
follow the watchers exactly: with a detector that keeps no prediction (the default),
a jam this timing lets through scores under the threshold at the watcher too.

It reads the attacker's noise, so it needs the ``Attacker`` (``bind_attacker``;
``jamrl.detect.run.watch`` does it) and a victim without processing of its own.

Examples:
    >>> from jamrl.timing import make_timing
    >>> EvasiveTiming(make_timing("random", budget=5), []).name
    'evasive'
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import TYPE_CHECKING, Any, ClassVar

import gymnasium as gym
import numpy as np

from jamrl.errors import JamrlError
from jamrl.noise import Noise
from jamrl.preferences import PreferenceKind
from jamrl.timing.base import BlackBoxView, EnvAccess, Timing

if TYPE_CHECKING:
    from jamrl.attack import AttackSpec
    from jamrl.attack.attacker import Attacker
    from jamrl.detect.base import Detector

__all__ = ["EvasiveTiming", "ScaledNoise", "evasive_spec"]


class ScaledNoise(Noise):
    """``inner``'s noise at a fraction ``scale`` of its size: ``clip(x + scale (inner(x) - x))``.

    ``scale`` is set frame by frame by an ``EvasiveTiming`` (1: ``inner`` itself).

    Examples:
        >>> import gymnasium as gym
        >>> from jamrl.noise import ZeroNoise
        >>> n = ScaledNoise(ZeroNoise(), 0.25)
        >>> n(np.ones((1, 2), np.float32), gym.spaces.Box(-1, 1, (2,)), np.random.default_rng(0))
        array([[0.75, 0.75]], dtype=float32)
    """

    name: ClassVar[str] = "scaled"

    def __init__(self, inner: Noise, scale: float = 1.0) -> None:
        if isinstance(inner, ScaledNoise) or not isinstance(inner, Noise):
            raise JamrlError("a scaled noise wraps one plain noise object")
        self.inner, self.scale = inner, float(scale)
        for flag in ("needs_gradient", "uses_rng", "spatial", "sizes"):
            setattr(self, flag, getattr(inner, flag))

    @property
    def label(self) -> str:
        return self.inner.name

    def params(self) -> dict[str, Any]:
        return {**self.inner.params(), "scaled": True}

    def check_space(self, space: gym.spaces.Box) -> None:
        self.inner.check_space(space)

    def __call__(
        self,
        obs: np.ndarray,
        space: gym.spaces.Box,
        rng: np.random.Generator,
        victim: Any = None,
        **kw: Any,
    ) -> np.ndarray:
        noisy = self.inner(obs, space, rng, victim, **kw)
        if self.scale >= 1.0:
            return noisy
        x = np.asarray(obs, np.float32)
        out = x + self.scale * (np.asarray(noisy, np.float32) - x)
        out = np.clip(out, space.low, space.high)
        if np.issubdtype(space.dtype, np.integer):
            out = np.rint(out)
        return out.astype(space.dtype)


class EvasiveTiming(Timing):
    """``inner``'s jams, kept only where every detector in ``detectors`` would stay quiet.

    Args:
        inner: the timing proposing jams.
        detectors: ``(detector, threshold)`` pairs: fresh copies of the watchers (each
            must offer ``peek``), and the threshold each alarms over.
        slack: jam only where each score is at most ``slack * threshold`` (in (0, 1]: 1
            evades exactly; smaller keeps headroom).
    """

    name: ClassVar[str] = "evasive"
    needs_preferences: ClassVar[bool] = True
    needs_envs: ClassVar[bool] = True  # forwarded to an inner timing that simulates

    def __init__(
        self,
        inner: Timing,
        detectors: Sequence[tuple[Detector, float]],
        slack: float = 1.0,
        scales: Sequence[float] = (1.0,),
    ) -> None:
        if not isinstance(inner, Timing) or isinstance(inner, EvasiveTiming):
            raise JamrlError("an evasive timing wraps one plain timing object")
        if isinstance(slack, bool) or not isinstance(slack, int | float) or not 0 < slack <= 1:
            raise JamrlError(f"slack must be in (0, 1], got {slack!r}")
        for d, thr in detectors:
            if not hasattr(d, "peek"):
                raise JamrlError(f"detector {d.name!r} cannot say what it would score (no peek)")
            if not isinstance(thr, int | float) or math.isnan(thr):
                raise JamrlError(
                    f"detector {d.name!r}: its threshold must be a number, got {thr!r}"
                )
        sizes = tuple(sorted((float(x) for x in scales), reverse=True))
        if not sizes or any(not 0 < x <= 1 for x in sizes):
            raise JamrlError(f"scales must be in (0, 1], at least one, got {tuple(scales)!r}")
        self.inner, self.detectors, self.slack = inner, list(detectors), float(slack)
        self.scales = sizes
        self.used: list[float] = []
        """The scale of every jam let through, since the start."""
        self.needs_view = True
        self.attacker: Attacker | None = None
        self.vetoed = 0
        """Jams the inner timing proposed and this one held back, since the start."""

    def params(self) -> dict[str, Any]:
        return {
            "inner": self.inner.name,
            **{f"inner_{k}": v for k, v in self.inner.params().items()},
            "detectors": [d.name for d, _ in self.detectors],
            "slack": self.slack,
            "scales": list(self.scales),
        }

    def start(self, n_envs: int, n_actions: int | None, kind: PreferenceKind, horizon: int) -> None:
        if n_envs > 1 and self.scales != (1.0,):
            raise JamrlError("an evasive timing that sizes the noise plays one env (n_envs = 1)")
        super().start(n_envs, n_actions, kind, horizon)
        self.inner.start(n_envs, n_actions, kind, horizon)
        self._pending: list[Any] = [None] * n_envs
        self._count = np.zeros(n_envs, int)

    def bind_envs(self, access: EnvAccess) -> None:
        if self.inner.needs_envs:
            self.inner.bind_envs(access)

    def bind_attacker(self, attacker: Attacker) -> None:
        """The attacker whose noise this timing previews (and whose count it reads)."""
        if attacker.processing is not None:
            raise JamrlError(
                "the evasive timing previews jammed readings as the victim's policy reads them; "
                "this victim has its own processing"
            )
        if self.scales != (1.0,) and not isinstance(attacker.noise, ScaledNoise):
            raise JamrlError(
                "an evasive timing with scales sizes the noise: wrap it in ScaledNoise"
            )
        self.attacker = attacker

    def reset(self, row: int, seed: int) -> None:
        self.inner.reset(row, seed)
        for d, _ in self.detectors:
            d.reset(row)
        self._pending[row] = None
        self._count[row] = 0

    def decide(
        self,
        rows: np.ndarray,
        steps: np.ndarray,
        prefs: np.ndarray | None,
        view: BlackBoxView | None = None,
    ) -> tuple[np.ndarray, np.ndarray]:
        a = self.attacker
        if a is None or view is None or prefs is None:
            raise JamrlError(
                "the evasive timing previews the attack's noise: bind it to its attacker "
                "(jamrl.detect.watch does)"
            )
        attack, c = self.inner.decide(
            rows,
            steps,
            prefs if self.inner.needs_preferences else None,
            view if self.inner.needs_view else None,
        )
        attack = np.array(attack, bool)
        for j, row in enumerate(int(r) for r in rows):
            self._follow(row, a, view.last_actions[j])
            clean, clean_prefs = np.array(view.obs[j]), np.asarray(prefs[j])
            jammed = None
            if attack[j]:
                noise = a.noise if isinstance(a.noise, ScaledNoise) else None
                for scale in self.scales:
                    if noise is not None:
                        noise.scale = scale  # the attacker jams right after, at this scale
                    x = a.preview(clean, row)
                    jam_prefs = np.asarray(a.victim.preferences(x[None]))[0]
                    if self._quiet(row, x, jam_prefs):
                        jammed = (x, jam_prefs)
                        self.used.append(scale)
                        break
                if jammed is None:
                    attack[j] = False
                    self.vetoed += 1
            self._pending[row] = ((clean, clean_prefs), jammed)
        return attack, np.asarray(c, float)

    def _follow(self, row: int, a: Attacker, last_action: Any) -> None:
        """Show the detector copies the frame the victim saw last step (jammed if the
        attacker's count rose), with the action it took on it."""
        pending = self._pending[row]
        count = int(a.counts[row])
        if pending is not None:
            clean, jammed = pending
            reading, p = jammed if jammed is not None and count > self._count[row] else clean
            for d, _ in self.detectors:
                d.score(row, reading, last_action, p)
        self._count[row] = count

    def _quiet(self, row: int, jammed: np.ndarray, prefs: np.ndarray) -> bool:
        for d, thr in self.detectors:
            s = d.peek(row, jammed, prefs)  # type: ignore[attr-defined]
            if not math.isnan(s) and s > self.slack * thr:
                return False
        return True


def evasive_spec(
    spec: AttackSpec,
    detectors: Sequence[tuple[Detector, float]],
    slack: float = 1.0,
    scales: Sequence[float] = (1.0,),
) -> AttackSpec:
    """``spec``'s attack made evasive: its timing (built from its name and parameters)
    wrapped in an ``EvasiveTiming`` over ``detectors``, its noise in a ``ScaledNoise``.

    Examples:
        >>> from jamrl.attack import AttackSpec
        >>> s = evasive_spec(AttackSpec("lin", "fgsm", rate=0.1, eps=0.05), [])
        >>> s.timing.name, s.timing.inner.rate, s.noise.inner.eps
        ('evasive', 0.1, 0.05)
    """
    from jamrl.attack import AttackSpec
    from jamrl.attack.rules import split_params
    from jamrl.noise import make_noise
    from jamrl.timing import make_timing

    if not isinstance(spec.timing, str) or not isinstance(spec.noise, str):
        raise JamrlError("an evasive attack is built from a timing and a noise given by name")
    tp, np_ = split_params(spec.timing, spec.noise, dict(spec.params))
    if spec.timing == "random" and spec.budget is not None:
        tp["budget"] = spec.budget
    inner = make_timing(spec.timing, **tp)
    timing = EvasiveTiming(inner, detectors, slack, scales)
    return AttackSpec(timing, ScaledNoise(make_noise(spec.noise, **np_)), spec.budget)
