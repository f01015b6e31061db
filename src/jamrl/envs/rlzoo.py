"""rl-zoo3 experiment folders: the env and the victim's processing, rebuilt by rl_zoo3.

A folder written by ``python -m rl_zoo3.train`` (``logs/ALGO/ENV_1``) holds the
model (``ENV.zip``, ``best_model.zip`` or checkpoints ``rl_model_*_steps.zip``)
and ``ENV/`` with ``config.yml`` (hyperparameters: ``env_wrapper``,
``frame_stack``, ``normalize``...), ``args.yml`` and ``vecnormalize.pkl``. As
``rl_zoo3.enjoy`` does, ``get_saved_hyperparams`` reads them and
``create_test_env`` builds the env (``DummyVecEnv`` of ``Monitor`` + the
``env_wrapper`` around ``gym.make``, then ``VecNormalize`` with its saved
statistics, then ``VecFrameStack``). jamrl keeps the one env inside as the
sensor and hands the ``VecEnv`` wrappers above it to the victim, whose processing
they become (``jamrl.victims.sensor.vec_stages``).

For evaluation an ``AtariWrapper`` in ``env_wrapper`` is built with
``terminal_on_life_loss=False`` and ``clip_reward=False`` (whole games, the
game's score: what ``evaluate_policy`` reports from ``Monitor``), and an ALE game
with no step limit gets one in agent steps (``jamrl.envs.atari``).

Nothing in the folder runs code: ``config.yml`` and ``args.yml`` are parsed by a
safe YAML loader, ``vecnormalize.pkl`` is read as data, and only wrappers of known
packages are built (``jamrl.envs.rlzoo_files``); ``create_test_env`` then builds the
env alone, and jamrl adds ``VecNormalize`` (the saved statistics) and
``VecFrameStack`` on top, as it would. ``read_folder(..., trust_pickle=True)``
(``--trust-pickle``) reads a folder with rl_zoo3's own loaders instead (they unpickle,
and can run code), for this folder in this process from then on (``TRUSTED``).
"""

from __future__ import annotations

import contextlib
import copy
import io
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import gymnasium as gym

from jamrl.envs.rlzoo_files import (
    check_wrappers,
    read_vecnormalize,
    read_yaml,
    saved_hyperparams,
)
from jamrl.errors import VictimError

PREFIX = "rlzoo:"
ATARI_WRAPPER = "stable_baselines3.common.atari_wrappers.AtariWrapper"
EVAL_ATARI = {"terminal_on_life_loss": False, "clip_reward": False}
TRUSTED: set[Path] = set()
"""Folders read with ``trust_pickle=True`` in this process: rl_zoo3's loaders read them
from then on (an ``rlzoo:DIR`` env of a victim loaded so builds as the victim did)."""


@dataclass(frozen=True)
class ZooFolder:
    """One rl-zoo3 experiment folder, read.

    Attributes:
        root: the experiment folder (``logs/ALGO/ENV_1``).
        env_id: the env it trained on (the name of the subfolder with ``config.yml``).
        model: the model file.
        hyperparams: ``config.yml`` as ``get_saved_hyperparams`` gives it, for evaluation.
        env_kwargs: the env's keyword arguments (``config.yml``, then ``args.yml``).
        trusted: read by rl_zoo3's own loaders (``trust_pickle``), and built by them.
    """

    root: Path
    env_id: str
    model: Path
    hyperparams: dict[str, Any]
    env_kwargs: dict[str, Any]
    trusted: bool = False

    @property
    def stats_path(self) -> Path:
        return self.root / self.env_id


def _latest_checkpoint(root: Path) -> Path | None:
    found = [
        (int(m.group(1)), p)
        for p in root.glob("rl_model_*_steps.zip")
        if (m := re.fullmatch(r"rl_model_(\d+)_steps\.zip", p.name))
    ]
    return max(found)[1] if found else None


def _register() -> None:
    from jamrl.envs import register_scenarios

    register_scenarios()
    try:
        import ale_py
    except ImportError:  # pragma: no cover - the atari extra
        return
    gym.register_envs(ale_py)


def eval_wrappers(wrapper: Any) -> Any:
    """``env_wrapper`` with every ``AtariWrapper`` set to whole games and raw scores."""
    if wrapper is None:
        return None
    items = wrapper if isinstance(wrapper, list) else [wrapper]
    out = []
    for item in items:
        name, kwargs = next(iter(item.items())) if isinstance(item, dict) else (item, {})
        if name == ATARI_WRAPPER:
            item = {name: {**(kwargs or {}), **EVAL_ATARI}}
        out.append(item)
    return out


def read_folder(path: str | Path, trust_pickle: bool = False) -> ZooFolder:
    """Read an experiment folder, or a model file inside one (a checkpoint, say).

    Model: the file named, else ``ENV.zip``, else ``best_model.zip``, else the
    latest ``rl_model_*_steps.zip``. Its settings are read as data unless
    ``trust_pickle`` (or the folder was read so before: ``TRUSTED``).
    """
    path = Path(path)
    root, model = (path.parent, path) if path.suffix == ".zip" else (path, None)
    if not root.is_dir():
        raise VictimError(f"rl-zoo3 folder {str(root)!r} not found")
    if model is not None and not model.is_file():
        raise VictimError(f"model file {str(model)!r} not found")
    env_id = folder_env_id(root)
    if model is None:
        for candidate in (root / f"{env_id}.zip", root / "best_model.zip"):
            if candidate.is_file():
                model = candidate
                break
        else:
            model = _latest_checkpoint(root)
    if model is None:
        raise VictimError(
            f"{root} holds no model: {env_id}.zip, best_model.zip or rl_model_*_steps.zip"
        )
    trusted = trust_pickle or root.resolve() in TRUSTED
    if trusted:
        TRUSTED.add(root.resolve())
        hyperparams, env_kwargs = _read_trusted(root / env_id)
    else:
        hyperparams, env_kwargs = _read_safely(root / env_id)
    if "env_wrapper" in hyperparams:
        hyperparams["env_wrapper"] = eval_wrappers(hyperparams["env_wrapper"])
    return ZooFolder(root, env_id, model, hyperparams, env_kwargs, trusted)


def folder_env_id(path: str | Path) -> str:
    """The env an experiment folder trained on: the name of its one ``ENV/config.yml``
    subfolder (``CartPole-v1``, ``PongNoFrameskip-v4``); nothing is read. A ``VictimError``
    for a folder that has none, or several."""
    root = Path(path)
    if not root.is_dir():
        raise VictimError(f"rl-zoo3 folder {str(root)!r} not found")
    envs = sorted(d.name for d in root.iterdir() if (d / "config.yml").is_file())
    if len(envs) != 1:
        raise VictimError(
            f"{root} is not an rl-zoo3 experiment folder: it needs one ENV/config.yml "
            f"subfolder, it has {len(envs)} ({', '.join(envs) or 'none'})"
        )
    return envs[0]


def own_env(folder_env: str, env: str) -> str:
    """The env spec ``env`` means for the victim of the folder ``folder_env`` (``rlzoo:DIR``):
    the folder's own env id (``--env CartPole-v1`` for a folder trained on it) is
    ``rlzoo:DIR``, its env with its wrappers (Atari's ``AtariWrapper``, ``Monitor``...);
    any other ``env`` is itself (a different env, which the provenance check refuses).

    Examples:
        >>> import tempfile
        >>> root = Path(tempfile.mkdtemp())
        >>> (root / "PongNoFrameskip-v4").mkdir()
        >>> _ = (root / "PongNoFrameskip-v4" / "config.yml").write_text("frame_stack: 4")
        >>> own_env(f"rlzoo:{root}", "PongNoFrameskip-v4") == f"rlzoo:{root}"
        True
        >>> own_env(f"rlzoo:{root}", "BreakoutNoFrameskip-v4")
        'BreakoutNoFrameskip-v4'
    """
    if env == folder_env or not folder_env.startswith(PREFIX):
        return env
    try:
        trained_on = folder_env_id(folder_env.removeprefix(PREFIX))
    except VictimError:
        return env  # loading the folder says what is wrong with it
    return folder_env if env == trained_on else env


def _env_kwargs(hyperparams: dict[str, Any], args: Any) -> dict[str, Any]:
    """The env's keyword arguments: ``config.yml``'s, or ``args.yml``'s where it gives some."""
    env_kwargs = dict(hyperparams.pop("env_kwargs", None) or {})
    if isinstance(args, dict) and args.get("env_kwargs"):
        env_kwargs = dict(args["env_kwargs"])
    return env_kwargs


def _read_safely(stats: Path) -> tuple[dict[str, Any], dict[str, Any]]:
    hyperparams = saved_hyperparams(stats)
    args_path = stats / "args.yml"
    args = read_yaml(args_path) if args_path.is_file() else None
    try:
        env_kwargs = _env_kwargs(hyperparams, args)
    except (TypeError, ValueError) as exc:
        raise VictimError(f"{stats}: its env_kwargs are not a mapping ({exc})") from exc
    check_wrappers(hyperparams, str(stats / "config.yml"))
    return hyperparams, env_kwargs


def _read_trusted(stats: Path) -> tuple[dict[str, Any], dict[str, Any]]:
    """As ``rl_zoo3.enjoy`` reads them: ``yaml.UnsafeLoader`` and ``eval`` (trusted only)."""
    import yaml
    from rl_zoo3.utils import get_saved_hyperparams

    try:
        hyperparams, _ = get_saved_hyperparams(str(stats), norm_reward=False, test_mode=True)
        args = None
        if (stats / "args.yml").is_file():
            with open(stats / "args.yml") as f:
                args = yaml.load(f, Loader=yaml.UnsafeLoader)
        return hyperparams, _env_kwargs(hyperparams, args)
    except Exception as exc:  # rl_zoo3, yaml and whatever the file runs raise many kinds
        raise VictimError(f"cannot read {stats}: {type(exc).__name__}: {exc}") from exc


def build(folder: ZooFolder, vec: bool = True) -> tuple[gym.Env[Any, Any], list[Any]]:
    """One sensor env of the folder and its ``VecEnv`` wrappers, innermost first (the
    victim's processing: ``jamrl.victims.sensor.vec_stages`` reads them).

    ``vec=False`` leaves out ``VecNormalize`` and ``VecFrameStack`` (the sensor env is
    the same without them) and does not read ``vecnormalize.pkl``.
    """
    from rl_zoo3.utils import create_test_env
    from stable_baselines3.common.vec_env import (
        DummyVecEnv,
        VecEnvWrapper,
    )

    _register()
    hyperparams = copy.deepcopy(folder.hyperparams)
    stats_path = str(folder.stats_path) if folder.trusted else None
    try:
        with contextlib.redirect_stdout(io.StringIO()):  # rl_zoo3 prints what it loads
            venv = create_test_env(
                folder.env_id,
                n_envs=1,
                stats_path=stats_path,  # None: jamrl adds VecNormalize and VecFrameStack
                seed=0,
                log_dir=None,
                should_render=False,
                hyperparams=hyperparams,
                env_kwargs=copy.deepcopy(folder.env_kwargs),
            )
    except Exception as exc:  # rl_zoo3 and the env raise many kinds
        raise VictimError(
            f"rl_zoo3 cannot build {folder.env_id} from {folder.root}: {type(exc).__name__}: {exc}"
        ) from exc
    if not folder.trusted and vec:
        venv = _vec_wrappers(venv, folder)
    wrappers: list[Any] = []
    while isinstance(venv, VecEnvWrapper):
        wrappers.insert(0, venv)
        venv = venv.venv
    if not isinstance(venv, DummyVecEnv):  # pragma: no cover - n_envs=1 makes a DummyVecEnv
        raise VictimError(f"rl_zoo3 built a {type(venv).__name__}, not one env")
    env = venv.envs[0]
    from jamrl.envs.atari import with_agent_step_limit

    return with_agent_step_limit(env), wrappers


def _vec_wrappers(venv: Any, folder: ZooFolder) -> Any:
    """``create_test_env``'s last steps, the statistics read as data: a frozen
    ``VecNormalize`` if ``normalize``, then ``VecFrameStack`` if ``frame_stack``."""
    from stable_baselines3.common.vec_env import VecFrameStack, VecNormalize

    if folder.hyperparams.get("normalize"):
        path = folder.stats_path / "vecnormalize.pkl"
        if not path.is_file():
            raise VictimError(f"{folder.root}: normalize is set but {path.name} is missing")
        stats = read_vecnormalize(path)
        try:
            norm = VecNormalize(
                venv,
                training=False,
                norm_obs=stats.norm_obs,
                norm_reward=False,
                clip_obs=stats.clip_obs,
                clip_reward=stats.clip_reward,
                gamma=stats.gamma,
                epsilon=stats.epsilon,
                norm_obs_keys=stats.norm_obs_keys,
            )
        except (ValueError, AssertionError, KeyError) as exc:
            raise VictimError(f"{path}: does not fit {folder.env_id} ({exc})") from exc
        saved = stats.obs_rms if isinstance(stats.obs_rms, dict) else {None: stats.obs_rms}
        live = norm.obs_rms if isinstance(norm.obs_rms, dict) else {None: norm.obs_rms}
        if stats.norm_obs and set(saved) != set(live):
            raise VictimError(f"{path}: statistics for {sorted(map(str, saved))}, not the env's")
        for key, rms in live.items():
            if key not in saved:
                continue
            mean, var, count = saved[key]
            if mean.shape != rms.mean.shape:
                raise VictimError(
                    f"{path}: statistics of shape {mean.shape} for observations of shape "
                    f"{rms.mean.shape}"
                )
            rms.mean, rms.var, rms.count = mean, var, count
        venv = norm
    n_stack = int(folder.hyperparams.get("frame_stack", 0) or 0)
    if n_stack > 0:
        venv = VecFrameStack(venv, n_stack)
    return venv


def make_env(path: str | Path) -> gym.Env[Any, Any]:
    """The sensor env of an rl-zoo3 folder (``rlzoo:DIR`` as an env spec)."""
    return build(read_folder(path), vec=False)[0]
