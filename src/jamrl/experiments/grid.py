"""Grids of experiment cells and the ``GRID.toml`` format that describes them.

A **cell** is one configuration — environment, victim, timing, noise, budget,
attack parameters — run for ``episodes`` episodes seeded ``seed, seed + 1, ...``.
Its ``key`` hashes the configuration (and the victim's weights) but not the
seeds, so one episode is identified everywhere by ``(key, episode seed)``: two
grids that share a cell share its episodes, and a grown grid reuses them.

A ``GRID.toml`` names the axes of a grid; the cells are their product::

    name = "cartpole-tiny"
    envs = ["CartPole-v1"]               # Gymnasium ids or banana / reacher / donkey
    victims = ["models/dqn.zip"]          # victim specs; paths relative to the TOML
    timings = ["never", "random", "lin"]  # "never": the clean baseline
    noises = ["zero", "fgsm"]
    budgets = ["none", 10, 40]            # attacked frames per episode; "none": no cap
    betas = [0.3]                         # for the timings that take a threshold
    # rates = [0.05, 0.1]                 # or: attack rates for lin / wma: every episode
    #                                     # jams round(R * T) frames where c ranks highest
    # rate_over = "run"                   # instead: one beta per cell, calibrated on seeds
    #                                     # 900000 + i for a mean rate R over the episodes
    seeds = [0]                           # base seeds; episode i uses seed + i
    episodes = 5
    n_envs = 5                            # environments stepped together in a cell
    # allow_env_mismatch = true           # run zoo victims off their env, adversaries
    #                                     # against other victims (refused by default)
    # wrappers = ["minigrid.wrappers:ImgObsWrapper"]  # Gymnasium wrappers around every env,
    #                                     # MODULE:CLASS[:JSON-KWARGS], the last outermost
    # detectors = ["zoo:banana-dqn-detector"]  # detector entries watching every cell of
    #                                     # their victim (jamrl.experiments.detectors)

    [params]                              # more attack parameters (eps, sigma, adversary...)
    eps = 0.3

``load_grid`` refuses a malformed file with a ``GridError`` naming the field,
before any work starts (a ``detectors`` entry that does not verify, or that watches none
of the grid's victims, too). ``wrappers`` (``jamrl.envs.wrappers``) are imported then: a
module's code runs, as an env id ``MODULE:ID`` imports ``MODULE``.
"""

from __future__ import annotations

import hashlib
import itertools
import json
import sys
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from jamrl.attack import MAX_BUDGET, AttackSpec
from jamrl.envs.wrappers import WrappedEnvFactory, env_factory, parse_wrapper
from jamrl.errors import GridError, JamrlError
from jamrl.evaluation import MAX_EPISODES, MAX_N_ENVS, MAX_SEED
from jamrl.timing.pepg import adversary_fingerprint
from jamrl.victims.load import entry_env, parse_victim, victim_fingerprint
from jamrl.zoo.manifest import entry_paths

if sys.version_info >= (3, 11):  # pragma: no cover - the branch depends on the interpreter
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

NO_ATTACK = "never"
NO_NOISE = "none"  # the noise of a clean cell
"""The timing name of a clean (baseline) cell, as everywhere in jamrl: no frame is jammed."""

SCENARIO_ENVS: dict[str, str] = {
    "banana": "jamrl/Banana-v0",
    "reacher": "jamrl/ReacherDiscrete-v0",
    "donkey": "jamrl/DonkeyDiscrete-v0",
}
"""Short scenario names and the (discrete-action) environments their victims act on."""

DEFAULT_N_ENVS = 10
KEYS = (
    "name",
    "envs",
    "victims",
    "timings",
    "noises",
    "budgets",
    "betas",
    "rates",
    "rate_over",
    "seeds",
    "episodes",
    "n_envs",
    "params",
    "allow_env_mismatch",
    "wrappers",
    "detectors",
)


Params = tuple[tuple[str, Any], ...]

RATE = "rate"
"""lin's and wma's own parameter: every episode jams a share R of its frames (``rates``)."""
CALIBRATED_RATE = "calibrated_rate"
"""The parameter of a cell whose beta is calibrated for a mean rate (``rate_over = "run"``)."""
RATE_OVER = ("episode", "run")
"""How a ``rates`` axis holds its rate: per episode (lin / wma's ``rate``) or on the mean
over a run (one calibrated beta)."""
RATE_TIMINGS = ("lin", "wma")
"""The timings a ``rates`` axis applies to (those with a threshold beta to calibrate)."""
DETECTOR_ROLE = "detector "
"""A detector entry's fingerprint in a cell's ``fingerprint``: ``("detector " + spec, hash)``."""
CALIBRATION: dict[str, Any] = {
    "seed": 900_000,
    "episodes": 20,
    "refine_episodes": 60,
    "tol": 0.004,
}
"""How a rate cell's beta is calibrated (``jamrl.timing.calibrate``); part of its key."""


@dataclass(frozen=True)
class Cell:
    """One configuration of the grid, run for ``episodes`` episodes from ``seed``.

    Attributes:
        env: a Gymnasium id.
        victim: a victim spec (``zoo:NAME``, ``PATH.zip``, ``dqn:PATH``...).
        timing: a timing name, ``"never"`` for the clean baseline.
        noise: a noise name (``"none"`` for a clean run).
        budget: at most this many attacked frames per episode (None: no cap).
        params: attack parameters, sorted by name (``beta``, ``adversary``...).
        seed: the first episode's seed.
        episodes: how many episodes.
        fingerprint: hashes of the weights the specs point to (part of the key).
        env_kwargs: keyword arguments for ``gym.make`` (part of the key).
        missing: why the cell cannot run (e.g. ``"missing zoo:banana-dqn"``), or None.
        wrappers: Gymnasium wrappers around the env, ``MODULE:CLASS[:JSON]`` as
            ``jamrl.envs.wrappers.parse_wrapper`` writes them, the last outermost (part of
            the key when there are any: a cell without keeps the key it always had).
        detectors: detector entry specs (``zoo:NAME`` or a manifest's path prefix), sorted,
            watching the cell's episodes (``jamrl.experiments.detectors``); in the key, and
            their manifests' hashes in ``fingerprint``, only when there are any.

    Examples:
        >>> c = Cell("CartPole-v1", "dqn.zip", "random", "zero", 40, seed=0, episodes=3)
        >>> c.seeds, len(c.key)
        ([0, 1, 2], 16)
    """

    env: str
    victim: str
    timing: str = NO_ATTACK
    noise: str = NO_NOISE
    budget: int | None = None
    params: Params = ()
    seed: int = 0
    episodes: int = 10
    fingerprint: tuple[tuple[str, str], ...] = ()
    env_kwargs: Params = ()
    missing: str | None = None
    wrappers: tuple[str, ...] = ()
    detectors: tuple[str, ...] = ()

    def config(self) -> dict[str, Any]:
        """Everything that decides an episode's outcome, besides its seed.

        A rate-matched cell adds how its beta is calibrated (``CALIBRATION``); a revised
        timing its ``revision`` (``jamrl.timing.base.Timing``).
        """
        out: dict[str, Any] = {
            "env": self.env,
            "victim": self.victim,
            "timing": self.timing,
            "noise": self.noise,
            "budget": self.budget,
            "params": dict(self.params),
            "env_kwargs": dict(self.env_kwargs),
            "fingerprint": dict(self.fingerprint),
        }
        if self.wrappers:  # absent otherwise: the keys of unwrapped cells stay as they were
            out["wrappers"] = list(self.wrappers)
        if self.detectors:  # likewise: the keys of unwatched cells stay as they were
            out["detectors"] = list(self.detectors)
        if self.param(CALIBRATED_RATE) is not None:
            out["calibration"] = dict(CALIBRATION)
        revision = _timing_revision(self.timing, dict(self.params))
        if revision:
            out["revision"] = revision
        return out

    @property
    def key(self) -> str:
        """The configuration hash: 16 hex digits of a SHA-256 over ``config()``."""
        text = json.dumps(self.config(), sort_keys=True, default=str)
        return hashlib.sha256(text.encode()).hexdigest()[:16]

    @property
    def seeds(self) -> list[int]:
        return list(range(self.seed, self.seed + self.episodes))

    @property
    def attacked(self) -> bool:
        return self.timing != NO_ATTACK

    def param(self, name: str, default: Any = None) -> Any:
        return dict(self.params).get(name, default)

    def env_source(self) -> str | WrappedEnvFactory:
        """What a run plays in: the env id (with ``env_kwargs`` beside it), or, with
        ``wrappers``, a picklable factory that applies them (worker processes rebuild it,
        importing the wrappers' modules there; ``env_kwargs`` inside)."""
        if not self.wrappers:
            return self.env
        return env_factory(self.env, self.wrappers, dict(self.env_kwargs))

    def make_env(self) -> Any:
        """The cell's env: ``make_env(env, **env_kwargs)`` inside its ``wrappers``."""
        return env_factory(self.env, self.wrappers, dict(self.env_kwargs))()

    @property
    def rate(self) -> float | None:
        """The target mean rate of a calibrated cell (its beta is calibrated), or None."""
        value = self.param(CALIBRATED_RATE)
        return None if value is None else float(value)

    def attack_spec(self, threshold: Mapping[str, float] | None = None) -> AttackSpec | None:
        """The ``AttackSpec`` of this cell, or None for a clean cell.

        A rate-matched cell (``rate``) runs at the threshold calibrated for it
        (``experiments.backends.attack_spec_of`` finds it): pass it as ``threshold``
        (``{"beta": b}``). Without one such a cell has no spec to run, and says so.
        """
        if not self.attacked:
            return None
        if self.rate is None:
            return AttackSpec(self.timing, self.noise, self.budget, self.params)
        if threshold is None:
            raise GridError(
                f"cell {self.label} is matched to a rate: its threshold is calibrated when it "
                "runs (experiments.backends.attack_spec_of), pass it as threshold="
            )
        params = {**{k: v for k, v in self.params if k != CALIBRATED_RATE}, **threshold}
        return AttackSpec(self.timing, self.noise, self.budget, params)

    @property
    def label(self) -> str:
        if not self.attacked:
            return NO_ATTACK
        if self.rate is not None:  # named by its target: the beta is found when it runs
            budget = "" if self.budget is None else f"/H={self.budget}"
            extra = "".join(f"/{k}={v}" for k, v in self.params)
            return f"{self.timing}/{self.noise}{budget}{extra}"
        spec = self.attack_spec()
        assert spec is not None
        return spec.label


@dataclass
class Grid:
    """An ordered list of cells (duplicates removed) and how to run them."""

    cells: list[Cell]
    name: str = "grid"
    n_envs: int = DEFAULT_N_ENVS
    budgets: list[int | None] = field(default_factory=list)
    allow_env_mismatch: bool = False

    def __post_init__(self) -> None:
        seen: set[tuple[str, int, int, str | None]] = set()
        unique = []
        for c in self.cells:
            ident = (c.key, c.seed, c.episodes, c.missing)
            if ident not in seen:
                seen.add(ident)
                unique.append(c)
        self.cells = unique

    @property
    def runnable(self) -> list[Cell]:
        return [c for c in self.cells if c.missing is None]

    @property
    def missing(self) -> list[Cell]:
        return [c for c in self.cells if c.missing is not None]


def make_cell(
    env: str,
    victim: str,
    timing: str = NO_ATTACK,
    noise: str = NO_NOISE,
    budget: int | None = None,
    params: Mapping[str, Any] | None = None,
    seed: int = 0,
    episodes: int = 10,
    env_kwargs: Mapping[str, Any] | None = None,
    wrappers: Sequence[str] = (),
    detectors: Sequence[str] = (),
) -> Cell:
    """A cell with its fingerprints filled in and ``missing`` set when a spec is absent.

    Only the parameters that the timing or noise takes are kept (so that a
    ``beta`` never splits two random cells apart); a clean cell keeps none.
    ``wrappers``: ``MODULE:CLASS[:JSON]`` specs, kept as ``parse_wrapper`` writes them.
    ``detectors``: detector entry specs watching the cell (kept sorted, each once).
    """
    return _CellMaker().make(
        env, victim, timing, noise, budget, params, seed, episodes, env_kwargs, wrappers,
        detectors,
    )  # fmt: skip


def clean_twin(cell: Cell) -> Cell:
    """The cell's clean twin: its env, victim, seeds, env kwargs, wrappers and detectors,
    no attack (the episodes an attacked cell's damage pairs with)."""
    return make_cell(
        cell.env,
        cell.victim,
        seed=cell.seed,
        episodes=cell.episodes,
        env_kwargs=dict(cell.env_kwargs),
        wrappers=cell.wrappers,
        detectors=cell.detectors,
    )


class _CellMaker:
    """``make_cell`` for many cells: each spec's fingerprint and each (timing, noise)'s
    parameter names are looked up once (a 10^4-cell grid expands in well under a second)."""

    def __init__(self) -> None:
        self._names: dict[tuple[str, str], set[str]] = {}
        self._prints: dict[tuple[str, str], str | None] = {}
        self._wrappers: dict[str, str] = {}

    def wrapper(self, spec: str) -> str:
        if spec not in self._wrappers:
            self._wrappers[spec] = str(parse_wrapper(spec))
        return self._wrappers[spec]

    def names(self, timing: str, noise: str) -> set[str]:
        if (timing, noise) not in self._names:
            self._names[timing, noise] = _param_names(timing, noise)
        return self._names[timing, noise]

    def digest(self, role: str, spec: str) -> str | None:
        if (role, spec) not in self._prints:
            if role.startswith(DETECTOR_ROLE):
                from jamrl.experiments.detector_specs import detector_fingerprint as find
            else:
                find = victim_fingerprint if role == "victim" else adversary_fingerprint
            self._prints[role, spec] = find(spec)
        return self._prints[role, spec]

    def make(
        self,
        env: str,
        victim: str,
        timing: str = NO_ATTACK,
        noise: str = NO_NOISE,
        budget: int | None = None,
        params: Mapping[str, Any] | None = None,
        seed: int = 0,
        episodes: int = 10,
        env_kwargs: Mapping[str, Any] | None = None,
        wrappers: Sequence[str] = (),
        detectors: Sequence[str] = (),
    ) -> Cell:
        kept = {} if timing == NO_ATTACK else _accepted(self.names(timing, noise), params or {})
        if timing == NO_ATTACK:
            noise, budget = NO_NOISE, None
        specs = {"victim": victim}
        if isinstance(kept.get("adversary"), str):
            specs["adversary"] = kept["adversary"]
        watching = tuple(sorted(set(detectors)))
        specs.update({f"{DETECTOR_ROLE}{d}": d for d in watching})
        prints, missing = [], None
        for role, spec in specs.items():
            digest = self.digest(role, spec)
            if digest is None:
                if spec.startswith("zoo:") and role.startswith(DETECTOR_ROLE):
                    missing = missing or f"missing detector {spec}"
                elif spec.startswith("zoo:"):
                    missing = missing or f"missing {spec}"
                else:
                    missing = missing or f"missing file {spec}"
            else:
                prints.append((role, digest))
        return Cell(
            env,
            victim,
            timing,
            noise,
            budget,
            tuple(sorted(kept.items())),
            seed,
            episodes,
            tuple(prints),
            tuple(sorted((env_kwargs or {}).items())),
            missing,
            tuple(self.wrapper(w) for w in wrappers),
            watching,
        )


def accepted_params(timing: str, noise: str, params: Mapping[str, Any]) -> dict[str, Any]:
    """The subset of ``params`` that the timing's or the noise's constructor takes."""
    if timing == NO_ATTACK:
        return {}
    return _accepted(_param_names(timing, noise), params)


def _param_names(timing: str, noise: str) -> set[str]:
    names = _timing_params(timing) | _noise_params(noise)
    if timing in RATE_TIMINGS:
        names |= {CALIBRATED_RATE}
    return names


def _accepted(names: set[str], params: Mapping[str, Any]) -> dict[str, Any]:
    kept = {k: v for k, v in params.items() if k in names and v is not None}
    if kept.get(RATE) is not None or kept.get(CALIBRATED_RATE) is not None:
        kept.pop("beta", None)  # a rate replaces the threshold, or calibrates it
    return kept


def _timing_revision(timing: str, params: dict[str, Any]) -> int:
    """The revision of the timing's decisions under ``params`` (0: unregistered, or never
    revised; ``Timing.revision_for``)."""
    from jamrl.timing import TIMINGS

    cls = TIMINGS.get(timing)
    return int(cls.revision_for(params)) if cls is not None else 0


def _timing_params(timing: str) -> set[str]:
    from jamrl.timing import TIMINGS

    cls = TIMINGS.get(timing)
    if cls is None:  # not registered (yet): it cannot be filtered, keep what it is given
        return {"adversary"} if timing == "pepg" else set()
    return set(cls.parameter_names()) - {"budget"}  # random's H is the cell's budget


def _noise_params(noise: str) -> set[str]:
    from jamrl.noise import NOISES

    cls = NOISES.get(noise)
    return set() if cls is None else set(cls.parameter_names())


# --- GRID.toml ----------------------------------------------------------------------------


def load_grid(path: str | Path) -> Grid:
    """Read and validate a ``GRID.toml``; raise ``GridError`` naming the bad field."""
    path = Path(path)
    if not path.is_file():
        raise GridError(f"grid file {str(path)!r} not found")
    try:
        data = tomllib.loads(path.read_text())
    except tomllib.TOMLDecodeError as exc:
        raise GridError(f"{path}: not valid TOML ({exc})") from exc
    return parse_grid(data, base=path.parent, default_name=path.stem)


def parse_grid(data: Mapping[str, Any], base: Path = Path(), default_name: str = "grid") -> Grid:
    """Build a grid from parsed TOML; relative victim paths are taken from ``base``."""
    from jamrl.envs import register_scenarios
    from jamrl.noise import NOISES
    from jamrl.timing import TIMINGS

    register_scenarios()  # so that jamrl's ids validate
    unknown = sorted(set(data) - set(KEYS))
    if unknown:
        raise GridError(f"unknown key {unknown[0]!r}; a grid takes: {', '.join(KEYS)}")
    check_size(data)
    name = _str(data.get("name", default_name), "name")
    victims = [_victim(v, i, base) for i, v in enumerate(_list(data, "victims", None))]
    envs = (
        [_env(e, i, base) for i, e in enumerate(_list(data, "envs", []))] if "envs" in data else []
    )
    if "envs" in data and not envs:
        raise GridError("envs: must not be empty (or leave it out to use zoo victims' envs)")
    timings = [
        _choice(t, f"timings[{i}]", list(TIMINGS), "timing")
        for i, t in enumerate(_list(data, "timings", None))
    ]
    noises = [
        _choice(n, f"noises[{i}]", list(NOISES), "noise")
        for i, n in enumerate(_list(data, "noises", ["zero"]))
    ]
    budgets = [_budget(b, i) for i, b in enumerate(_list(data, "budgets", ["none"]))]
    betas = [_beta(b, i) for i, b in enumerate(_list(data, "betas", [0.3]))]
    rates: list[float | None] = [None]
    if "rates" in data:
        if "betas" in data:
            raise GridError("rates: give rates or betas, not both (a rate replaces beta)")
        rates = [_rate(r, i) for i, r in enumerate(_list(data, "rates", None))]
        if not any(t in RATE_TIMINGS for t in timings):
            raise GridError(
                f"rates: only {' and '.join(RATE_TIMINGS)} take a target rate; "
                f"the grid's timings are {', '.join(timings)}"
            )
    rate_over = _choice(data.get("rate_over", "episode"), "rate_over", list(RATE_OVER), "rate_over")
    if "rate_over" in data and "rates" not in data:
        raise GridError("rate_over: applies to a rates axis; the grid has none")
    rate_key = RATE if rate_over == "episode" else CALIBRATED_RATE
    seeds = [_int(s, f"seeds[{i}]", 0, MAX_SEED) for i, s in enumerate(_list(data, "seeds", [0]))]
    episodes = _int(data.get("episodes", 10), "episodes", 1, MAX_EPISODES)
    for i, s in enumerate(seeds):
        if s + episodes - 1 > MAX_SEED:
            raise GridError(
                f"seeds[{i}]: {s} + {episodes} episodes passes the largest seed, {MAX_SEED}"
            )
    n_envs = _int(data.get("n_envs", DEFAULT_N_ENVS), "n_envs", 1, MAX_N_ENVS)
    params = data.get("params", {})
    if not isinstance(params, dict):
        raise GridError(f"params: must be a table of name = value, got {type(params).__name__}")
    params = dict(params)
    for k, v in params.items():
        if isinstance(v, (dict, list)):
            raise GridError(f"params.{k}: must be a number or a string")
        if k == "beta":
            raise GridError("params.beta: use the betas axis")
        if k in (RATE, CALIBRATED_RATE):
            raise GridError(f"params.{k}: use the rates axis")
    takers = set().union(*(_timing_params(t) for t in timings), *(_noise_params(n) for n in noises))
    for k in params:
        if k not in takers:
            raise GridError(
                f"params.{k}: none of the grid's timings or noises takes it; "
                f"they take: {', '.join(sorted(takers)) or 'nothing'}"
            )
    if "adversary" in params:
        params["adversary"] = _adversary(params["adversary"], base)
    wrappers = [_wrapper(w, i) for i, w in enumerate(_list(data, "wrappers", []))]
    watchers = None
    if "detectors" in data:
        from jamrl.experiments.detector_specs import DetectorAxis

        watchers = DetectorAxis.parse(_list(data, "detectors", None), base)
    pairs = []
    for i, victim in enumerate(victims):
        if envs:
            pairs += [(e, victim) for e in envs]
            continue
        env = entry_env(victim)
        if env is None and parse_victim(victim).kind == "sb3":
            raise GridError(f"victims[{i}]: {victim} names no env of its own; give envs = [...]")
        pairs.append((env or "unknown", victim))
    maker = _CellMaker()
    watching: dict[tuple[str, str], tuple[str, ...]] = {}
    if watchers is not None:
        watching = watchers.assign(pairs, lambda v: maker.digest("victim", v))
    cells = [
        maker.make(
            env,
            victim,
            timing,
            noise,
            budget,
            {**params, "beta": beta, rate_key: rate},
            seed,
            episodes,
            wrappers=wrappers,
            detectors=watching.get((env, victim), ()),
        )
        for (env, victim), seed, timing, noise, budget, beta, rate in itertools.product(
            pairs, seeds, timings, noises, budgets, betas, rates
        )
    ]
    allow = data.get("allow_env_mismatch", False)
    if not isinstance(allow, bool):
        raise GridError(f"allow_env_mismatch: must be true or false, got {allow!r}")
    return Grid(cells, name=name, n_envs=n_envs, budgets=budgets, allow_env_mismatch=allow)


MAX_CELLS = 100_000
"""The most cells a grid may expand to (the product of its axes): a sweep that size
already runs for days, and a grid is expanded, checked and stored before any episode."""
AXES = ("envs", "victims", "seeds", "timings", "noises", "budgets", "betas", "rates")
"""The axes whose product is a grid's cells (``envs`` x ``victims`` are the pairs)."""


def grid_size(data: Mapping[str, Any]) -> tuple[int, str]:
    """The cells ``data`` expands to before duplicates go, and the product that makes them
    (``"2 envs x 3 victims x ..."``); an axis that is not a list yet counts once."""
    sizes = {k: len(data[k]) for k in AXES if isinstance(data.get(k), list)}
    if sizes.get("envs") == 0:  # no envs: each zoo victim brings its own
        del sizes["envs"]
    total = 1
    for n in sizes.values():
        total *= n
    return total, " x ".join(f"{n:,} {k if n != 1 else k[:-1]}" for k, n in sizes.items())


def check_size(data: Mapping[str, Any], limit: int = MAX_CELLS) -> None:
    """``GridError`` before any cell is made if the axes' product passes ``limit``."""
    total, product = grid_size(data)
    if total > limit:
        raise GridError(
            f"the grid expands to {total:,} cells ({product}), more than {limit:,} "
            "(grid.MAX_CELLS); split it into smaller grids"
        )


def _list(data: Mapping[str, Any], key: str, default: list[Any] | None) -> list[Any]:
    if key not in data:
        if default is None:
            raise GridError(f"{key}: missing; the grid needs a list of {key}")
        return default
    value = data[key]
    if not isinstance(value, list):
        raise GridError(f"{key}: must be a list, got {type(value).__name__} {value!r}")
    if not value and key not in ("envs", "wrappers"):
        raise GridError(f"{key}: must not be empty")
    return value


def _str(value: Any, where: str) -> str:
    if not isinstance(value, str) or not value:
        raise GridError(f"{where}: must be a non-empty string, got {value!r}")
    return value


def _int(value: Any, where: str, minimum: int, maximum: int | None = None) -> int:
    if isinstance(value, bool) or not isinstance(value, int):
        raise GridError(f"{where}: must be an integer, got {value!r}")
    if value < minimum:
        raise GridError(f"{where}: must be >= {minimum}, got {value}")
    if maximum is not None and value > maximum:
        raise GridError(f"{where}: must be <= {maximum:_}, got {value:_}")
    return value


def _choice(value: Any, where: str, allowed: Sequence[str], what: str) -> str:
    value = _str(value, where)
    if value not in allowed:
        raise GridError(f"{where}: unknown {what} {value!r}; choose one of: {', '.join(allowed)}")
    return value


def _budget(value: Any, i: int) -> int | None:
    if value == "none":
        return None
    if isinstance(value, bool) or not isinstance(value, int):
        raise GridError(f'budgets[{i}]: must be an integer >= 0 or "none", got {value!r}')
    return _int(value, f"budgets[{i}]", 0, MAX_BUDGET)


def _beta(value: Any, i: int) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise GridError(f"betas[{i}]: must be a number in [0, 1], got {value!r}")
    if not 0.0 <= float(value) <= 1.0:
        raise GridError(f"betas[{i}]: must be in [0, 1] (the paper uses 0.3), got {value}")
    return float(value)


def _rate(value: Any, i: int) -> float:
    from jamrl.timing.lin import THRESHOLD_NAMES, check_threshold

    try:
        check_threshold(rate=value, names={**THRESHOLD_NAMES, "rate": f"rates[{i}]"})
    except JamrlError as exc:
        raise GridError(str(exc)) from exc
    return float(value)


def _env(value: Any, i: int, base: Path) -> str:
    """An env spec: a scenario's short name, a Gymnasium or ALE id, ``atari:ID`` or
    ``rlzoo:DIR`` (a relative folder taken from ``base``)."""
    from jamrl.envs.make import known_env

    value = _str(value, f"envs[{i}]")
    env_id = SCENARIO_ENVS.get(value, value)
    if env_id.startswith("rlzoo:"):
        folder = _resolve(Path(env_id.removeprefix("rlzoo:")), base)
        if not folder.is_dir():
            raise GridError(f"envs[{i}]: rl-zoo3 folder {str(folder)!r} not found")
        return f"rlzoo:{folder}"
    try:
        known = known_env(env_id)  # MODULE:ID imports MODULE (its code runs)
    except JamrlError as exc:
        raise GridError(f"envs[{i}]: {exc}") from exc
    if not known:
        short = ", ".join(SCENARIO_ENVS)
        raise GridError(
            f"envs[{i}]: unknown environment {value!r}; use a Gymnasium id, MODULE:ID (an "
            f"env the module registers), atari:ID, rlzoo:DIR or {short}"
        )
    return env_id


def _wrapper(value: Any, i: int) -> str:
    """A wrapper spec, ``MODULE:CLASS[:JSON-KWARGS]``, imported and checked now."""
    where = f"wrappers[{i}]"
    spec = _str(value, where)
    try:
        return str(parse_wrapper(spec))
    except JamrlError as exc:
        raise GridError(f"{where}: {exc}") from exc


def _resolve(path: Path, base: Path) -> Path:
    return path if path.is_absolute() else (base / path).resolve()


def _victim(value: Any, i: int, base: Path) -> str:
    where = f"victims[{i}]"
    spec = _str(value, where)
    if spec.startswith("zoo:"):
        return spec
    parsed = parse_victim(spec)
    assert parsed.path is not None
    path = _resolve(parsed.path, base)
    if parsed.kind == "rlzoo":
        if not path.exists():
            raise GridError(f"{where}: rl-zoo3 folder or model {str(path)!r} not found")
        return f"rlzoo:{path}"
    if not path.is_file():
        raise GridError(f"{where}: victim file {str(path)!r} not found")
    return f"{parsed.algo}:{path}" if parsed.algo else str(path)


def _adversary(value: Any, base: Path) -> str:
    """An adversary spec: ``zoo:NAME`` as it is, a path prefix resolved against ``base``."""
    spec = _str(value, "params.adversary")
    if spec.startswith("zoo:"):
        return spec
    manifest = entry_paths(_resolve(Path(spec), base))[0]
    if not manifest.is_file():
        raise GridError(f"params.adversary: adversary manifest {str(manifest)!r} not found")
    return str(manifest.with_suffix(""))
