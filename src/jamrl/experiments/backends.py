"""Backends that run a grid's tasks: in this process, a local process pool, or Ray.

A ``Task`` is a cell's run of consecutive episode seeds; ``run_task`` is a
plain top-level function of it, so every backend runs the same code on the
same seeds and gives the same numbers. Results come back to the driver, which
alone writes the store.

* ``local`` — ``concurrent.futures.ProcessPoolExecutor`` with the spawn start
  method, one worker process per core by default.
* ``ray`` — ``ray.remote`` tasks collected with ``ray.wait``; ``ray.init``
  starts a local Ray when no address is given, or connects to a cluster (whose
  nodes need jamrl and the victims' files installed). A local Ray listens on
  127.0.0.1 only and keeps Ray's own authentication (tokens, unless
  ``RAY_AUTH_MODE=disabled`` is set; with no token anywhere yet, one for the run in
  its temporary folder); a cluster's settings are its own, never changed here.
* ``serial`` — in this process, one task after another (debugging, tests).

Nothing outlives the driver: pool workers watch their parent and exit when it
is gone (``jamrl.lifetime``), SIGTERM during a run unwinds it like an exception
(pools stopped, Ray shut down), and the local Ray's temporary folder
(``/tmp/jamrl-ray-PID-*``) is removed on exit — or, after a SIGKILL, by the next
Ray run, which removes the folders of drivers that are no longer alive. Pool
workers start with SIGINT blocked: a Ctrl-C reaches the driver alone, which stops them.
"""

from __future__ import annotations

import contextlib
import importlib
import multiprocessing
import os
import secrets
import shutil
import socket
import tempfile
import time
from collections.abc import Iterator, Sequence
from concurrent.futures import FIRST_COMPLETED, Future, wait
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from jamrl.attack.spec import AttackSpec
from jamrl.experiments.grid import CALIBRATED_RATE, CALIBRATION, Cell
from jamrl.lifetime import (
    alive,
    guarded_pool,
    sigint_held,
    sigterm_exits,
    start_reaper,
    stop_reaper,
    watch_parent,
)
from jamrl.machine import cores

BACKENDS = ("local", "ray", "serial")


@dataclass(frozen=True)
class Task:
    """Episodes ``seed .. seed + episodes - 1`` of ``cell``, ``n_envs`` at a time."""

    cell: Cell
    seed: int
    episodes: int
    n_envs: int = 10

    @property
    def seeds(self) -> list[int]:
        return list(range(self.seed, self.seed + self.episodes))


@dataclass
class TaskResult:
    """What a worker sends back: per-episode outcomes, or the error that stopped it."""

    task: Task
    returns: list[float] = field(default_factory=list)
    attacks: list[int] = field(default_factory=list)
    lengths: list[int] = field(default_factory=list)
    seconds: float = 0.0
    worker: str = ""
    error: str | None = None
    cpu_seconds: float = 0.0
    build: dict[str, str] = field(default_factory=dict)
    watched: list[Any] = field(default_factory=list)
    """A watched cell's frames, ``store.WatchedRow`` each (``jamrl.experiments.detectors``)."""


_VICTIMS: dict[str, Any] = {}
_THRESHOLDS: dict[tuple[str, str], dict[str, float]] = {}
"""Per worker process: victims loaded and rate cells' calibrated thresholds, each found once."""


def attack_spec_of(cell: Cell, victim: Any = None) -> AttackSpec | None:
    """The cell's ``AttackSpec``; a rate-matched cell's threshold calibrated first.

    ``calibrate_beta`` runs on the calibration seeds (``grid.CALIBRATION``: 900000 + i,
    disjoint from the cell's seeds) the first time a worker asks, and is kept for that
    worker: the calibration is deterministic, so every worker finds the same beta.
    """
    rate = cell.rate
    if rate is None or not cell.attacked:
        return cell.attack_spec()
    ident = (cell.key, cell.victim)
    if ident not in _THRESHOLDS:
        from jamrl.calibration import calibrate_beta
        from jamrl.victims.load import load_victim

        rest = {k: v for k, v in cell.params if k != CALIBRATED_RATE}
        source, env_kwargs = _env_of(cell)
        cal = calibrate_beta(
            victim if victim is not None else load_victim(cell.victim),
            source,
            cell.timing,
            cell.noise,
            rate,
            cell.budget,
            episodes=CALIBRATION["episodes"],
            refine_episodes=CALIBRATION["refine_episodes"],
            seed=CALIBRATION["seed"],
            tol=CALIBRATION["tol"],
            params=rest,
            env_kwargs=env_kwargs,
        )
        _THRESHOLDS[ident] = dict(cal.threshold)
    return cell.attack_spec(_THRESHOLDS[ident])


def _env_of(cell: Cell) -> tuple[Any, dict[str, Any] | None]:
    """The env a cell's episodes play in and ``gym.make``'s keyword arguments beside it: its
    id and ``env_kwargs``, or with ``wrappers`` a factory that applies them (and holds the
    keyword arguments: a factory takes none beside it). Workers rebuild it from the cell."""
    source = cell.env_source()
    return source, (dict(cell.env_kwargs) if isinstance(source, str) else None)


def _worker_init() -> None:
    """Each worker uses one core (torch intra-op threads would fight each other) and ends
    with its parent."""
    if multiprocessing.parent_process() is not None:  # a pool worker, not the driver
        watch_parent()
    import torch

    torch.set_num_threads(1)
    from jamrl.envs import register_scenarios

    register_scenarios()


def run_task(task: Task) -> TaskResult:
    """Run one task; the victim is loaded once per worker process and kept."""
    from jamrl.evaluation import evaluate
    from jamrl.experiments.provenance import build
    from jamrl.victims.load import load_victim

    _worker_init()
    made = build()
    worker = f"{socket.gethostname()}:{os.getpid()}"
    cell = task.cell
    start, cpu = time.perf_counter(), time.process_time()
    try:
        victim = _VICTIMS.get(cell.victim)
        if victim is None:
            victim = _VICTIMS[cell.victim] = load_victim(cell.victim)
        if cell.detectors:  # the same episodes, with its detectors watching
            from jamrl.experiments.detectors import play_watched

            played = play_watched(
                cell, victim, attack_spec_of(cell, victim), task.seed, task.episodes
            )
            return TaskResult(
                task, played.returns, played.attacks, played.lengths,
                time.perf_counter() - start, worker, cpu_seconds=time.process_time() - cpu,
                build=made, watched=played.watched,
            )  # fmt: skip
        source, env_kwargs = _env_of(cell)
        result = evaluate(
            victim,
            source,
            attack_spec_of(cell, victim),
            episodes=task.episodes,
            seed=task.seed,
            n_envs=min(task.n_envs, task.episodes),
            env_kwargs=env_kwargs,
        )
    except Exception as exc:  # reported per task; the rest of the grid goes on
        return TaskResult(
            task,
            seconds=time.perf_counter() - start,
            worker=worker,
            error=f"{type(exc).__name__}: {exc}",
            cpu_seconds=time.process_time() - cpu,
            build=made,
        )
    return TaskResult(
        task,
        [float(r) for r in result.returns],
        [int(a) for a in result.attacks],
        [int(n) for n in result.lengths],
        time.perf_counter() - start,
        worker,
        cpu_seconds=time.process_time() - cpu,
        build=made,
    )


def default_workers() -> int:
    """One worker per core this process may use."""
    return cores()


def check_backend(backend: str, workers: int | None, address: str | None) -> None:
    """Refuse an unknown backend, a worker count < 1, an address without Ray, a missing Ray."""
    if backend not in BACKENDS:
        raise ValueError(f"unknown --backend {backend!r}; choose one of: {', '.join(BACKENDS)}")
    if workers is not None and workers < 1:
        raise ValueError(f"--workers must be >= 1, got {workers}")
    if address is not None and backend != "ray":
        raise ValueError("--address is for the ray backend: add --backend ray")
    if backend == "ray":
        import importlib.util

        if importlib.util.find_spec("ray") is None:
            raise ValueError("--backend ray needs Ray: pip install 'jamrl[ray]'")


def execute(
    tasks: Sequence[Task],
    backend: str = "local",
    workers: int | None = None,
    address: str | None = None,
    info: dict[str, Any] | None = None,
) -> Iterator[TaskResult]:
    """Run ``tasks`` on ``backend`` and yield each result as it arrives.

    Closing the iterator early (or an exception in the consumer) cancels what
    has not started and stops the workers. ``info``, if given, is filled with
    what the backend ran on (workers, Ray version and resources).
    """
    check_backend(backend, workers, address)
    info = info if info is not None else {}
    info["backend"] = backend
    if backend == "serial":
        info["workers"] = 1
        return (run_task(t) for t in tasks)
    n = workers or default_workers()
    if backend == "local":
        info["workers"] = min(n, max(len(tasks), 1))
        return _local(tasks, info["workers"])
    return _ray(tasks, workers, address, info)


def _local(tasks: Sequence[Task], workers: int) -> Iterator[TaskResult]:
    if not tasks:
        return
    # left early (a failure, Ctrl-C, SIGTERM, the generator closed), the pool stops its
    # busy workers at once (lifetime.guarded_pool)
    with sigterm_exits(), guarded_pool(workers, initializer=_worker_init) as pool:
        with sigint_held():  # the workers start now: a Ctrl-C is the driver's alone
            pending: set[Future[TaskResult]] = {pool.submit(run_task, t) for t in tasks}
        while pending:
            done, pending = wait(pending, return_when=FIRST_COMPLETED)
            for fut in done:
                yield fut.result()


RAY_TEMP_PREFIX = "jamrl-ray-"
"""The local Ray's temporary folder: ``/tmp/jamrl-ray-PID-XXXX`` (PID: the driver's)."""
LOOPBACK = "127.0.0.1"
"""The one address a local Ray listens on: its GCS, raylet and workers are not reachable
from other machines."""
TOKEN_FILE = "auth_token"
"""A local Ray's token, in its temporary folder, when Ray's token authentication is on
and no token exists yet (Ray would write ``~/.ray/auth_token``)."""
TOKEN_PATH_ENV = "RAY_AUTH_TOKEN_PATH"


def _ray(
    tasks: Sequence[Task], workers: int | None, address: str | None, info: dict[str, Any]
) -> Iterator[TaskResult]:
    try:
        ray = importlib.import_module("ray")
    except ImportError as exc:
        raise RuntimeError(
            "the ray backend needs Ray: pip install 'jamrl[ray]' (or pip install ray)"
        ) from exc
    info["ray"] = ray.__version__
    started, temp_dir, reaper = False, None, None
    with sigterm_exits(), contextlib.ExitStack() as restore:
        try:
            if not ray.is_initialized():
                kwargs: dict[str, Any] = {
                    "include_dashboard": False,
                    "logging_level": "ERROR",
                    "log_to_driver": False,
                }
                if address is None:  # a local Ray: this machine only, Ray's own authentication
                    kwargs["num_cpus"] = workers or default_workers()
                    remove_orphaned_ray_folders()
                    temp_dir = tempfile.mkdtemp(
                        prefix=f"{RAY_TEMP_PREFIX}{os.getpid()}-", dir="/tmp"
                    )
                    kwargs["_temp_dir"] = temp_dir
                    kwargs["_node_ip_address"] = LOOPBACK
                    reaper = start_reaper(temp_dir)  # if this process is killed
                    restore.enter_context(_token_for_local_ray(temp_dir))
                    with _loopback_node():
                        ray.init(**kwargs)
                else:  # a cluster's: its settings, security included, are its own
                    kwargs["address"] = address
                    ray.init(**kwargs)
                started = True
            info["workers"] = int(ray.cluster_resources().get("CPU", 0))
            info["ray_address"] = address or "local"
            # a task whose worker or node dies is retried elsewhere (it is pure: same seeds,
            # same numbers); one that still fails is reported, and the grid goes on
            remote = ray.remote(num_cpus=1, max_retries=RAY_RETRIES)(run_task)
            by_ref = {remote.remote(t): t for t in tasks}
            pending = list(by_ref)
            try:
                while pending:
                    done, pending = ray.wait(pending, num_returns=1)
                    for ref in done:
                        yield _ray_result(ray, ref, by_ref[ref])
            finally:
                for ref in pending:
                    ray.cancel(ref, force=True)
        finally:
            if started:
                ray.shutdown()
            if temp_dir is not None:
                _remove(temp_dir)
            if reaper is not None:
                stop_reaper(reaper)


@contextlib.contextmanager
def _loopback_node() -> Iterator[None]:
    """Within the block, ``ray.init(_node_ip_address="127.0.0.1")`` keeps that address.

    Ray binds its servers to the node's address, but replaces a loopback one with the
    machine's outside address (so that other nodes could join) unless its single-node
    mode is on (``ray_constants.ENABLE_RAY_CLUSTER`` false, the default on macOS and
    Windows). Once the node is up Ray reads the address from the node itself.
    """
    try:
        constants: Any = importlib.import_module("ray._private.ray_constants")
    except ImportError:  # pragma: no cover - another Ray layout: its default binding
        yield
        return
    before = getattr(constants, "ENABLE_RAY_CLUSTER", None)
    if before is None:  # pragma: no cover
        yield
        return
    constants.ENABLE_RAY_CLUSTER = False
    try:
        yield
    finally:
        constants.ENABLE_RAY_CLUSTER = before


@contextlib.contextmanager
def _token_for_local_ray(folder: str) -> Iterator[None]:
    """With Ray's token authentication on (the default of recent Rays) and no token
    anywhere Ray looks (``RAY_AUTH_TOKEN``, ``RAY_AUTH_TOKEN_PATH``, ``~/.ray/auth_token``),
    a fresh token in ``folder/auth_token`` (mode 0600) for this run, named by
    ``RAY_AUTH_TOKEN_PATH`` until the block ends: Ray would write one to the home folder.
    A token that exists is Ray's to use, and ``RAY_AUTH_MODE=disabled`` needs none.
    """
    raylet: Any = importlib.import_module("ray._raylet")
    if not hasattr(raylet, "AuthenticationTokenLoader"):  # pragma: no cover - an older Ray
        yield
        return
    loader = raylet.AuthenticationTokenLoader.instance()
    token_auth = raylet.get_authentication_mode() == raylet.AuthenticationMode.TOKEN
    if not token_auth or loader.has_token(ignore_auth_mode=True):
        yield
        return
    path = Path(folder) / TOKEN_FILE
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    with os.fdopen(fd, "w") as f:
        f.write(secrets.token_hex(32))
    before = os.environ.get(TOKEN_PATH_ENV)
    os.environ[TOKEN_PATH_ENV] = str(path)
    loader.reset_cache()
    try:
        yield
    finally:
        if before is None:
            os.environ.pop(TOKEN_PATH_ENV, None)
        else:  # pragma: no cover - a path that held no token: Ray refused it already
            os.environ[TOKEN_PATH_ENV] = before
        loader.reset_cache()


RAY_RETRIES = 3
"""How often Ray reruns a task whose worker process or node died (Ray's default)."""


def _ray_result(ray: Any, ref: Any, task: Task) -> TaskResult:
    try:
        result: TaskResult = ray.get(ref)
    except ray.exceptions.RayError as exc:  # the retries ran out: the worker or node is gone
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else ""
        return TaskResult(task, worker="ray", error=f"{type(exc).__name__}: {first}")
    return result


def remove_orphaned_ray_folders(root: str = "/tmp") -> list[str]:
    """Remove the ``jamrl-ray-PID-*`` folders of drivers that are no longer alive."""
    removed = []
    for path in Path(root).glob(f"{RAY_TEMP_PREFIX}*"):
        pid_text = path.name[len(RAY_TEMP_PREFIX) :].split("-", 1)[0]
        if not pid_text.isdigit() or alive(int(pid_text)):
            continue
        shutil.rmtree(path, ignore_errors=True)
        removed.append(str(path))
    return removed


def _remove(folder: str, patience: float = 5.0) -> None:
    """Delete Ray's temp dir; its processes may still write there just after shutdown."""
    deadline = time.monotonic() + patience
    while True:
        shutil.rmtree(folder, ignore_errors=True)
        if not os.path.exists(folder) or time.monotonic() > deadline:
            return
        time.sleep(0.25)
