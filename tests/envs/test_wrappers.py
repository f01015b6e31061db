"""jamrl.envs.wrappers: ``MODULE:CLASS[:JSON-KWARGS]`` parsed, checked and applied in order."""

from __future__ import annotations

import pickle
import sys
from pathlib import Path
from typing import Any

import gymnasium as gym
import pytest

from jamrl.envs.wrappers import (
    WrappedEnvFactory,
    WrapperSpec,
    apply_wrappers,
    env_factory,
    parse_wrapper,
)
from jamrl.errors import JamrlError

pytest.importorskip("minigrid")

IMG = "minigrid.wrappers:ImgObsWrapper"
MINIGRID = "minigrid:MiniGrid-Empty-5x5-v0"


def test_a_spec_is_read_and_written_canonically() -> None:
    plain = parse_wrapper(IMG)
    assert plain == WrapperSpec("minigrid.wrappers", "ImgObsWrapper") and str(plain) == IMG
    a = parse_wrapper('gymnasium.wrappers:FilterObservation:{"filter_keys": ["image"]}')
    b = parse_wrapper('gymnasium.wrappers:FilterObservation:{ "filter_keys":["image"] }')
    assert a == b and a.kwargs == {"filter_keys": ["image"]}
    assert str(a) == 'gymnasium.wrappers:FilterObservation:{"filter_keys":["image"]}'
    assert parse_wrapper(str(a)) == a  # the canonical form reads back as itself
    assert str(parse_wrapper("gymnasium.wrappers:TimeAwareObservation:{}")) == (
        "gymnasium.wrappers:TimeAwareObservation"
    )  # no keyword arguments is one spelling


@pytest.mark.parametrize(
    ("spec", "message"),
    [
        ("ImgObsWrapper", "expected MODULE:CLASS or MODULE:CLASS:JSON-KWARGS"),
        (":ImgObsWrapper", "expected MODULE:CLASS"),
        ("minigrid.wrappers:", "expected MODULE:CLASS"),
        ("no_such_module_xyz:Wrap", "cannot import module 'no_such_module_xyz' (ModuleNotFound"),
        ("minigrid.wrappers:NoSuchWrapper", "module 'minigrid.wrappers' has no 'NoSuchWrapper'"),
        ("gymnasium:make", "gymnasium:make is a function, not a gymnasium.Wrapper subclass"),
        ("gymnasium:Env", "gymnasium:Env is a class, not a gymnasium.Wrapper subclass"),
        ("gymnasium:spaces", "is a module, not a gymnasium.Wrapper subclass"),
        ("gymnasium.wrappers:FilterObservation:{bad", "keyword arguments are not valid JSON"),
        ("gymnasium.wrappers:FilterObservation:[1]", "must be a JSON object"),
        ("gymnasium.wrappers:FilterObservation:", "nothing after the second ':'"),
        ("gymnasium.wrappers:FilterObservation", "missing a required argument: 'filter_keys'"),
        (f'{IMG}:{{"size": 3}}', "got an unexpected keyword argument 'size'"),
    ],
)
def test_a_bad_spec_is_one_error_naming_it(spec: str, message: str) -> None:
    with pytest.raises(JamrlError) as exc:
        parse_wrapper(spec, where="--wrapper")
    text = str(exc.value)
    assert text.startswith(f"--wrapper {spec!r}: ") and message in text and "\n" not in text


def test_a_module_that_raises_on_import_is_an_error_naming_it(tmp_path: Path, monkeypatch) -> None:
    (tmp_path / "broken_wrappers_mod.py").write_text("raise RuntimeError('boom at import')\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    with pytest.raises(JamrlError, match=r"cannot import module 'broken_wrappers_mod' \(Runtime"):
        parse_wrapper("broken_wrappers_mod:Wrap")
    sys.modules.pop("broken_wrappers_mod", None)


def test_wrappers_apply_in_order_the_last_outermost() -> None:
    specs = [IMG, 'gymnasium.wrappers:TimeLimit:{"max_episode_steps": 7}']
    env = apply_wrappers(gym.make(MINIGRID), specs)
    assert isinstance(env, gym.wrappers.TimeLimit) and type(env.env).__name__ == "ImgObsWrapper"
    assert env.observation_space.shape == (7, 7, 3)
    assert env.spec is not None and env.spec.max_episode_steps == 7  # a run reads its limit
    env.reset(seed=0)
    steps = 0
    while True:
        steps += 1
        *_, terminated, truncated, _ = env.step(2)
        if terminated or truncated:
            break
    assert steps <= 7
    with pytest.raises(JamrlError):  # the other way round: ImgObsWrapper sees no Dict
        apply_wrappers(gym.make(MINIGRID), [IMG, IMG])


class _Closing(gym.Env[Any, Any]):
    observation_space = gym.spaces.Box(0, 1, (2,))
    action_space = gym.spaces.Discrete(2)
    closed = False

    def close(self) -> None:
        type(self).closed = True


def test_a_wrapper_that_cannot_be_built_names_itself_and_closes_the_env() -> None:
    spec = 'gymnasium.wrappers:FilterObservation:{"filter_keys": ["image"]}'
    with pytest.raises(JamrlError, match=r"^wrapper .*FilterObservation.* cannot wrap _Closing: "):
        apply_wrappers(_Closing(), [spec])  # a Box has no keys to filter
    assert _Closing.closed


def test_the_factory_pickles_and_rebuilds_the_wrapped_env() -> None:
    make = env_factory(MINIGRID, [IMG])
    again = pickle.loads(pickle.dumps(make))  # what a worker process gets
    assert isinstance(again, WrappedEnvFactory) and again == make
    assert again().observation_space.shape == (7, 7, 3)
    assert str(make) == MINIGRID  # the env id: what manifests and provenance compare
    kw = env_factory("CartPole-v1", (), {"max_episode_steps": 9})
    assert kw().spec.max_episode_steps == 9  # type: ignore[union-attr]
