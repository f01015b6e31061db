"""Env specs: Gymnasium ids, jamrl's scenarios, ``atari:ID`` and ``rlzoo:DIR``."""

from __future__ import annotations

import pytest

from jamrl.envs.make import known_env, make_env
from jamrl.errors import JamrlError


def test_plain_ids_and_scenarios() -> None:
    assert make_env("CartPole-v1").observation_space.shape == (4,)
    assert make_env("jamrl/Banana-v0").observation_space.shape == (37,)


def test_atari_prefix_is_an_ale_game_inside_atari_wrapper() -> None:
    pytest.importorskip("ale_py")
    env = make_env("atari:PongNoFrameskip-v4", max_episode_steps=400)
    assert env.observation_space.shape == (84, 84, 1)
    assert env.spec is not None and env.spec.max_episode_steps == 100


def test_rlzoo_prefix_takes_no_keywords_and_needs_a_folder(tmp_path) -> None:
    with pytest.raises(TypeError, match="from its folder"):
        make_env(f"rlzoo:{tmp_path}", render_mode="rgb_array")
    with pytest.raises(JamrlError, match="not an rl-zoo3 experiment folder"):
        make_env(f"rlzoo:{tmp_path}")


def test_a_plain_ale_id_is_registered_on_demand() -> None:
    pytest.importorskip("ale_py")
    assert make_env("PongNoFrameskip-v4").observation_space.shape == (210, 160, 3)


@pytest.mark.parametrize(
    ("env_id", "known"),
    [
        ("CartPole-v1", True),
        ("jamrl/Banana-v0", True),
        ("NoSuchEnv-v9", False),
        ("PongNoFrameskip-v4", True),  # an ALE id, registered on demand
        ("atari:PongNoFrameskip-v4", True),
        ("atari-preprocessing:ALE/Pong-v5", True),
        ("atari:CartPole-v1", False),  # not an ALE game
        ("atari:NoSuchGame-v4", False),
    ],
)
def test_known_env_tells_without_making_the_env(env_id: str, known: bool) -> None:
    if "Pong" in env_id:
        pytest.importorskip("ale_py")
    assert known_env(env_id) is known


def test_known_env_of_an_rlzoo_folder_is_whether_it_exists(tmp_path) -> None:
    assert known_env(f"rlzoo:{tmp_path}") and not known_env(f"rlzoo:{tmp_path / 'gone'}")


def test_a_module_id_imports_its_module_first() -> None:
    pytest.importorskip("minigrid")
    env = make_env("minigrid:MiniGrid-Empty-5x5-v0")
    assert type(env.unwrapped).__name__ == "EmptyEnv"
    assert known_env("minigrid:MiniGrid-Empty-5x5-v0")
    assert not known_env("minigrid:MiniGrid-NoSuch-v0")


@pytest.mark.parametrize("call", [make_env, known_env], ids=["make_env", "known_env"])
def test_a_module_that_cannot_be_imported_is_one_error_naming_it(call) -> None:
    with pytest.raises(JamrlError) as exc:
        call("no_such_env_module_xyz:Thing-v0")
    assert str(exc.value) == (
        "environment 'no_such_env_module_xyz:Thing-v0': cannot import 'no_such_env_module_xyz', "
        "the module that registers it (ModuleNotFoundError: No module named "
        "'no_such_env_module_xyz')"
    )
