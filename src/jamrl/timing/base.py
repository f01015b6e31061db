"""The timing-strategy interface: *when* to strike, batched over environments."""

from __future__ import annotations

import inspect
import math
from abc import ABC, abstractmethod
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, ClassVar, Protocol

import numpy as np

from jamrl.preferences import PreferenceKind

if TYPE_CHECKING:
    import gymnasium as gym

    from jamrl.victims.base import Victim

# One row of at most this many actions goes through Python floats: numpy's
# per-call overhead (about 1 us) dwarfs the arithmetic on a handful of numbers.
SCALAR_ROW_MAX = 16


def _one_small_row(x: np.ndarray) -> bool:
    return x.ndim == 2 and x.shape[0] == 1 and x.shape[1] <= SCALAR_ROW_MAX


def log_softmax(x: np.ndarray) -> np.ndarray:
    """Row-wise log-softmax; plain numpy, several times faster than scipy's on tiny rows."""
    if _one_small_row(x):
        row = x[0].tolist()
        m = max(row)
        lse = m + math.log(sum(math.exp(v - m) for v in row))
        return np.array([[v - lse for v in row]])
    z = x - x.max(axis=-1, keepdims=True)
    return np.asarray(z - np.log(np.exp(z).sum(axis=-1, keepdims=True)))


def softmax_spread(z: np.ndarray) -> np.ndarray:
    """Row-wise ``max_a softmax(z)_a - min_a softmax(z)_a``, without the softmax.

    With ``m = max z``: ``(1 - exp(min z - m)) / sum_a exp(z_a - m)``; stable for
    any scale of z and a few numpy calls cheaper than the softmax itself.
    """
    if _one_small_row(z):
        row = z[0].tolist()
        m = max(row)
        return np.array([(1.0 - math.exp(min(row) - m)) / sum(math.exp(v - m) for v in row)])
    m = z.max(axis=-1)
    return np.asarray((1.0 - np.exp(z.min(axis=-1) - m)) / np.exp(z - m[..., None]).sum(axis=-1))


def spread_log_gap(z: np.ndarray) -> np.ndarray:
    """Row-wise ``log(1 - softmax_spread(z))``, exact where the spread rounds to 1.

    ``1 - c = (sum_{a != top} e^(z_a - m) + e^(min z - m)) / sum_a e^(z_a - m)``, all in
    log space: a potential whose runner-up actions weigh less than 1e-16 of the top
    one is exactly 1.0 in float64, and its log-gap still tells such frames apart
    (rate calibration on a confident policy, ``jamrl.timing.calibrate``).
    """
    d = np.asarray(z, np.float64)
    d = d - d.max(axis=-1, keepdims=True)
    others = d.copy()
    np.put_along_axis(others, d.argmax(axis=-1)[..., None], -np.inf, axis=-1)
    with np.errstate(divide="ignore"):
        log_rest = np.logaddexp.reduce(others, axis=-1)  # log(S - 1)
    return np.asarray(np.logaddexp(log_rest, d.min(axis=-1)) - np.logaddexp(0.0, log_rest))


def softmax(x: np.ndarray) -> np.ndarray:
    """Row-wise softmax, computed stably (max-shifted)."""
    z = np.exp(x - x.max(axis=-1, keepdims=True))
    return np.asarray(z / z.sum(axis=-1, keepdims=True))


@dataclass(frozen=True)
class BlackBoxView:
    """What a black-box attacker sees at a step, and nothing of the victim's insides.

    Attributes:
        obs: the clean observations, ``(n, *obs_shape)``.
        last_actions: the victim's previous actions, ``(n,)`` for discrete
            actions (-1 at an episode's first step) or ``(n, k)`` for continuous.
        remaining: attacked frames left in each row's budget (the horizon if none).
        elapsed: each row's step divided by the horizon T.
    """

    obs: np.ndarray
    last_actions: np.ndarray
    remaining: np.ndarray
    elapsed: np.ndarray


class LookaheadPlayer(Protocol):
    """The victim as a simulating timing plays it on one row: readings in, actions out.

    ``begin(row)`` starts from the row's real state (its processing's frame stack,
    normalisation, recurrent memory); ``act(reading, jam)`` delivers one reading
    (jammed by the attack's noise, or clean) and returns the victim's greedy
    action; ``save`` / ``load`` copy the simulated state, so a branch can be
    resumed. ``persistence``: how many steps a jammed reading stays in the
    victim's state after it arrives (0 without processing, ``n - 1`` for a frame
    stack of n, None for a recurrent memory, which may never forget it): a jam
    that changes no action while it stays changes nothing after. ``draws``: the
    noise draws from the row's stream, so a simulated jam may not be the real one
    (the stream moves on with each real jam). ``act_many`` is ``act`` on many
    readings of the row, in order.
    """

    persistence: int | None
    draws: bool

    def begin(self, row: int) -> None: ...

    def act(self, reading: np.ndarray, jam: bool) -> Any: ...

    def act_many(self, readings: Sequence[np.ndarray], jams: Sequence[bool]) -> list[Any]: ...

    def save(self) -> Any: ...

    def load(self, state: Any) -> None: ...


@dataclass
class StatelessPlayer:
    """A victim without processing in the lookahead: each action from its reading alone."""

    victim: Victim
    jam: Callable[[np.ndarray, int], np.ndarray]
    """``jam(obs, row)``: the noisy observation the attack would deliver on ``row``."""
    persistence: int | None = 0
    row: int = 0
    draws: bool = True
    _rows: Any = field(default=None, init=False, repr=False)  # batched act, False: none

    def begin(self, row: int) -> None:
        self.row = row

    def act(self, reading: np.ndarray, jam: bool) -> Any:
        x = self.jam(reading, self.row) if jam else reading
        return self.victim.act(x[None])[0]

    def act_many(self, readings: Sequence[np.ndarray], jams: Sequence[bool]) -> list[Any]:
        """``act`` on each reading, as one batch where the victim's batch is bitwise its rows
        (``jamrl.victims.row_exact``; probed on the first batch of four or more)."""
        xs = [self.jam(r, self.row) if j else r for r, j in zip(readings, jams, strict=True)]
        if self._rows is None and len(xs) >= PROBE_ROWS:
            from jamrl.victims.row_exact import rows_alone

            self._rows = rows_alone(self.victim, np.stack(xs)) or False
        if self._rows and len(xs) > 1:
            return list(self._rows(np.stack(xs)))
        return [self.victim.act(x[None])[0] for x in xs]

    def save(self) -> None:
        return None

    def load(self, state: Any) -> None:
        pass


PROBE_ROWS = 4
"""The smallest batch on which :meth:`StatelessPlayer.act_many` probes the victim."""


@dataclass(frozen=True)
class EnvAccess:
    """What a simulating timing (``needs_envs``) is handed: the rows' envs and the victim.

    Attributes:
        envs: row ``i``'s environment, the very wrapper chain the victim plays
            on, positioned where its current reading came from.
        player: the victim and the attack's noise as the lookahead plays them
            (readings in, actions out, the row's noise stream not advanced).
    """

    envs: Sequence[gym.Env[Any, Any]]
    player: LookaheadPlayer


class Timing(ABC):
    """Decides, step by step, which environments to attack.

    A timing keeps per-environment state (one row per parallel environment).
    ``start`` sizes it, ``reset`` begins a new episode on one row, and
    ``decide`` answers a batch of rows at once with the attack mask and the
    potential ``c`` behind each decision (reported in ``info`` and logs).
    """

    name: ClassVar[str]
    needs_preferences: ClassVar[bool] = False
    needs_view: bool = False
    """Reads the ``BlackBoxView``; a class default that an instance may set (lin / wma
    need it only with ``spend="quantile"``)."""
    needs_envs: ClassVar[bool] = False
    """True for a timing that simulates on the environments (``bind_envs`` hands them over)."""
    revision: ClassVar[int] = 0
    """Bumped when the timing's decisions change for the same parameters: part of a results
    store's cell key when above 0 (``experiments.grid.Cell.config``), so a rerun plays the
    new decisions instead of reusing the old episodes."""

    @classmethod
    def revision_for(cls, params: Mapping[str, Any]) -> int:
        """The revision of the decisions these parameters give: ``revision``, unless a
        subclass revised only some of its parameters' decisions (``lin``'s ``rate``)."""
        return cls.revision

    @classmethod
    def parameter_names(cls) -> tuple[str, ...]:
        """The keyword parameters the constructor takes."""
        if cls.__init__ is object.__init__:
            return ()
        kinds = (inspect.Parameter.POSITIONAL_OR_KEYWORD, inspect.Parameter.KEYWORD_ONLY)
        params = inspect.signature(cls.__init__).parameters.values()
        return tuple(p.name for p in params if p.name != "self" and p.kind in kinds)

    def params(self) -> dict[str, Any]:
        """Every parameter in force, defaults included (recorded beside each result)."""
        return {name: getattr(self, name) for name in self.parameter_names()}

    def __repr__(self) -> str:
        args = ", ".join(f"{k}={v!r}" for k, v in self.params().items())
        return f"{type(self).__name__}({args})"

    def start(self, n_envs: int, n_actions: int | None, kind: PreferenceKind, horizon: int) -> None:
        """Allocate state for ``n_envs`` rows; ``horizon`` is the episode length T."""
        self.n_envs, self.n_actions, self.kind, self.horizon = n_envs, n_actions, kind, horizon

    def bind_envs(self, access: EnvAccess) -> None:  # noqa: B027 - optional hook
        """Receive the rows' environments, the victim and the jam (only if ``needs_envs``).

        ``Attacker.bind_envs`` calls it; ``run_episodes`` and ``TimedAttack`` do
        that before the first step.
        """

    def reset(self, row: int, seed: int) -> None:  # noqa: B027 - optional hook
        """Begin a new episode on ``row``; ``seed`` seeds any randomness it uses."""

    @abstractmethod
    def decide(
        self,
        rows: np.ndarray,
        steps: np.ndarray,
        prefs: np.ndarray | None,
        view: BlackBoxView | None = None,
    ) -> tuple[np.ndarray, np.ndarray]:
        """Attack mask and potential for ``rows`` at episode steps ``steps``.

        Args:
            rows: environment indices, shape ``(n,)``.
            steps: each row's step within its episode, shape ``(n,)``.
            prefs: the victim's preferences on the clean observations
                ``(n, n_actions)``, or None when ``needs_preferences`` is False.
            view: what a black-box attacker observes, or None when
                ``needs_view`` is False.

        Returns:
            ``(attack, c)``: a bool mask and a float potential, both ``(n,)``.
        """
