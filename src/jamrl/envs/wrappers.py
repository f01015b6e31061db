"""Gymnasium wrappers named by a string: ``MODULE:CLASS`` or ``MODULE:CLASS:JSON-KWARGS``.

What ``--wrapper`` takes on the command line and a grid's ``wrappers = [...]`` holds:
``minigrid.wrappers:ImgObsWrapper``, or
``gymnasium.wrappers:FilterObservation:{"filter_keys": ["image"]}`` (the keyword
arguments a JSON object). ``parse_wrapper`` checks a spec before anything runs: the
module imports, the name is a ``gymnasium.Wrapper`` subclass, the JSON is an object whose
keys the wrapper's constructor takes. ``apply_wrappers`` puts them around an env in the
order given, the first innermost and the last outermost; ``WrappedEnvFactory`` is the
zero-argument factory a run (and its worker processes, which rebuild it) plays in.

Importing ``MODULE`` runs its code, as Gymnasium's ``MODULE:ENV_ID`` env ids do (that
import is how such an id registers its env): name only modules you trust.
"""

from __future__ import annotations

import importlib
import inspect
import json
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from typing import Any

import gymnasium as gym

from jamrl.errors import JamrlError

__all__ = ["WrappedEnvFactory", "WrapperSpec", "apply_wrappers", "env_factory", "parse_wrapper"]

FORM = "MODULE:CLASS or MODULE:CLASS:JSON-KWARGS (e.g. minigrid.wrappers:ImgObsWrapper)"


@dataclass(frozen=True)
class WrapperSpec:
    """One wrapper: where its class lives and the keyword arguments it is built with.

    Attributes:
        module: the module to import (``minigrid.wrappers``).
        name: the class's name in it (``ImgObsWrapper``; a dotted path for a nested class).
        kwargs_json: the keyword arguments as canonical JSON (sorted keys, no spaces),
            ``""`` for none: ``str(spec)`` is then the same for every spelling of them.

    Examples:
        >>> spec = parse_wrapper('gymnasium.wrappers:FilterObservation:{"filter_keys": ["a"]}')
        >>> str(spec), spec.kwargs
        ('gymnasium.wrappers:FilterObservation:{"filter_keys":["a"]}', {'filter_keys': ['a']})
    """

    module: str
    name: str
    kwargs_json: str = ""

    def __str__(self) -> str:
        head = f"{self.module}:{self.name}"
        return f"{head}:{self.kwargs_json}" if self.kwargs_json else head

    @property
    def kwargs(self) -> dict[str, Any]:
        return dict(json.loads(self.kwargs_json)) if self.kwargs_json else {}

    def load(self) -> type[gym.Wrapper[Any, Any, Any, Any]]:
        """The wrapper class (importing its module); ``JamrlError`` if it is not one."""
        return _load(self.module, self.name, str(self))

    def wrap(self, env: gym.Env[Any, Any]) -> gym.Env[Any, Any]:
        """``env`` inside this wrapper; ``JamrlError`` naming it if it cannot be built."""
        cls = self.load()
        try:
            return cls(env, **self.kwargs)
        except Exception as exc:  # the wrapper's own checks raise many kinds
            raise JamrlError(
                f"wrapper {str(self)!r} cannot wrap {_name(env)}: {type(exc).__name__}: {exc}"
            ) from exc


def parse_wrapper(spec: str, where: str = "wrapper") -> WrapperSpec:
    """A ``WrapperSpec`` from ``MODULE:CLASS[:JSON-KWARGS]``, checked.

    Imports ``MODULE`` (running its code) and refuses, with a ``JamrlError`` that starts
    with ``where`` and the spec: a string not of that form, a module that cannot be
    imported, a name that is not a ``gymnasium.Wrapper`` subclass, keyword arguments that
    are not a JSON object or that its constructor does not take.

    Examples:
        >>> parse_wrapper("gymnasium.wrappers:TimeAwareObservation").name
        'TimeAwareObservation'
        >>> parse_wrapper("gymnasium:make")
        Traceback (most recent call last):
        ...
        jamrl.errors.JamrlError: wrapper 'gymnasium:make': gymnasium:make is a function, not a gymnasium.Wrapper subclass
    """  # noqa: E501
    shown = f"{where} {spec!r}"
    if not isinstance(spec, str):
        raise JamrlError(f"{shown}: must be a string, {FORM}")
    module, sep, rest = spec.partition(":")
    name, has_kwargs, text = rest.partition(":")
    if not sep or not module.strip() or not name.strip():
        raise JamrlError(f"{shown}: expected {FORM}")
    module, name = module.strip(), name.strip()
    kwargs: dict[str, Any] = {}
    if has_kwargs:
        if not text.strip():
            raise JamrlError(f"{shown}: nothing after the second ':'; give a JSON object there")
        try:
            value = json.loads(text)
        except ValueError as exc:
            raise JamrlError(f"{shown}: its keyword arguments are not valid JSON ({exc})") from exc
        if not isinstance(value, dict):
            raise JamrlError(
                f'{shown}: its keyword arguments must be a JSON object ({{"name": value}}), '
                f"got {type(value).__name__} {text.strip()}"
            )
        kwargs = value
    cls = _load(module, name, spec, shown)
    try:
        signature = inspect.signature(cls)
    except (TypeError, ValueError):  # pragma: no cover - a class without a signature
        signature = None
    if signature is not None:
        try:
            signature.bind(None, **kwargs)  # the env, then the keyword arguments
        except TypeError as exc:
            raise JamrlError(
                f"{shown}: the keyword arguments do not fit {name}(env, ...): {exc}"
            ) from exc
    canonical = json.dumps(kwargs, sort_keys=True, separators=(",", ":")) if kwargs else ""
    return WrapperSpec(module, name, canonical)


def _load(
    module: str, name: str, spec: str, shown: str | None = None
) -> type[gym.Wrapper[Any, Any, Any, Any]]:
    shown = shown or f"wrapper {spec!r}"
    try:
        found: Any = importlib.import_module(module)
    except Exception as exc:  # the module's own code may raise anything
        raise JamrlError(
            f"{shown}: cannot import module {module!r} ({type(exc).__name__}: {exc})"
        ) from exc
    for part in name.split("."):
        try:
            found = getattr(found, part)
        except AttributeError as exc:
            raise JamrlError(f"{shown}: module {module!r} has no {name!r}") from exc
    if not (isinstance(found, type) and issubclass(found, gym.Wrapper)):
        what = "a class" if isinstance(found, type) else f"a {_kind(found)}"
        raise JamrlError(f"{shown}: {module}:{name} is {what}, not a gymnasium.Wrapper subclass")
    return found


def _kind(obj: Any) -> str:
    if inspect.isfunction(obj) or inspect.isbuiltin(obj):
        return "function"
    if inspect.ismodule(obj):
        return "module"
    return type(obj).__name__


def _name(env: gym.Env[Any, Any]) -> str:
    spec = getattr(env, "spec", None)
    return str(spec.id) if spec is not None and spec.id else type(env.unwrapped).__name__


def _specs(wrappers: Iterable[WrapperSpec | str]) -> tuple[WrapperSpec, ...]:
    return tuple(w if isinstance(w, WrapperSpec) else parse_wrapper(w) for w in wrappers)


def apply_wrappers(
    env: gym.Env[Any, Any], wrappers: Iterable[WrapperSpec | str]
) -> gym.Env[Any, Any]:
    """``env`` inside ``wrappers``, the first innermost and the last outermost.

    Specs given as strings are parsed first (``parse_wrapper``). A wrapper that cannot be
    built is a ``JamrlError`` naming it, and ``env`` is closed.

    Examples:
        >>> env = gym.make("CartPole-v1")
        >>> env = apply_wrappers(env, ["gymnasium.wrappers:TimeAwareObservation"])
        >>> env.observation_space.shape  # the 4 readings and the time
        (5,)
    """
    try:
        for spec in _specs(wrappers):
            env = spec.wrap(env)
    except BaseException:
        env.close()
        raise
    return env


@dataclass(frozen=True)
class WrappedEnvFactory:
    """A zero-argument env factory: ``make_env(env_id, **env_kwargs)`` inside ``wrappers``.

    Picklable (worker processes rebuild the env from it, importing the wrappers' modules
    there). ``str()`` is the env id, the name manifests and provenance checks compare.

    Examples:
        >>> make = env_factory("CartPole-v1", ["gymnasium.wrappers:TimeAwareObservation"])
        >>> make().observation_space.shape, str(make)
        ((5,), 'CartPole-v1')
    """

    env_id: str
    wrappers: tuple[WrapperSpec, ...] = ()
    env_kwargs: tuple[tuple[str, Any], ...] = ()

    def __call__(self) -> gym.Env[Any, Any]:
        from jamrl.envs.make import make_env

        return apply_wrappers(make_env(self.env_id, **dict(self.env_kwargs)), self.wrappers)

    def __str__(self) -> str:
        return self.env_id


def env_factory(
    env_id: str,
    wrappers: Iterable[WrapperSpec | str] = (),
    env_kwargs: Mapping[str, Any] | None = None,
) -> WrappedEnvFactory:
    """The ``WrappedEnvFactory`` of ``env_id`` inside ``wrappers`` (strings are parsed)."""
    return WrappedEnvFactory(env_id, _specs(wrappers), tuple(sorted((env_kwargs or {}).items())))
