"""Nothing left behind: worker processes that end with their parent, SIGTERM that cleans up.

``watch_parent`` runs in a worker's initializer: a daemon thread polls
``os.getppid()`` and ends the worker (``os._exit``) once the process that
started it is gone, however it went (SIGKILL included). With its workers gone,
multiprocessing's resource tracker sees its pipe close and exits too.
``sigterm_exits`` turns SIGTERM into ``SystemExit`` for a block, so the
``finally`` clauses that stop pools and remove Ray's temporary folder run.
Every process pool jamrl starts comes from ``guarded_pool`` and every bare worker
process from ``guarded_process``: both run ``watch_parent`` in the worker first.

A local Ray's processes do not all end with the driver (its dashboard and
runtime-env agents outlive a SIGKILLed one), so ``start_reaper`` starts a small
process (``python -m jamrl.lifetime DRIVER_PID FOLDER``) that waits for the
driver to die, then kills every process holding a file under Ray's temporary
``FOLDER`` and removes the folder. A driver that cleans up itself stops it.

Ctrl-C is the driver's alone: workers and the reaper start inside ``sigint_held``,
so the SIGINT a terminal sends its whole process group reaches only the driver,
which stops them as it unwinds (no traceback from each worker).
"""

from __future__ import annotations

import contextlib
import multiprocessing
import os
import shutil
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterable, Iterator
from contextlib import contextmanager
from pathlib import Path
from types import FrameType
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from concurrent.futures import ProcessPoolExecutor

POLL_SECONDS = 0.5
"""How often a worker checks that its parent is alive."""

_WATCHING: list[int] = []


def watch_parent(poll: float = POLL_SECONDS) -> None:
    """End this process within ``poll`` seconds of its parent's death (once per process).

    The parent is the process that spawned this one (``multiprocessing.parent_process``),
    not whoever ``getppid`` names now: a parent killed while this worker was still
    starting up (importing torch takes seconds) has already been replaced by init.
    """
    import multiprocessing

    if _WATCHING:
        return
    spawner = multiprocessing.parent_process()
    parent = spawner.pid if spawner is not None and spawner.pid else os.getppid()
    _WATCHING.append(parent)
    if os.getppid() != parent:
        os._exit(1)  # orphaned before the watch began

    def watch() -> None:
        while os.getppid() == parent:
            time.sleep(poll)
        os._exit(1)  # orphaned: reparented to init or a subreaper

    threading.Thread(target=watch, name="jamrl-watch-parent", daemon=True).start()


def _guarded_init(initializer: Callable[..., object] | None, initargs: tuple[Any, ...]) -> None:
    if multiprocessing.parent_process() is not None:  # a worker, not the driver
        watch_parent()
    if initializer is not None:
        initializer(*initargs)


def guarded_pool(
    workers: int,
    initializer: Callable[..., object] | None = None,
    initargs: tuple[Any, ...] = (),
) -> ProcessPoolExecutor:
    """A spawn-context process pool whose workers end with their parent (``watch_parent``),
    and that, left by an exception (``SystemExit`` from ``sigterm_exits`` included), stops
    its busy workers at once instead of waiting for their tasks.

    Examples:
        >>> with guarded_pool(1) as pool:
        ...     pool.submit(abs, -3).result()
        3
    """
    from concurrent.futures import ProcessPoolExecutor

    class GuardedPool(ProcessPoolExecutor):
        def __exit__(self, exc_type: Any, *rest: Any) -> bool | None:
            if exc_type is not None:
                stop_workers(self)
            return super().__exit__(exc_type, *rest)

    return GuardedPool(
        max_workers=workers,
        mp_context=multiprocessing.get_context("spawn"),
        initializer=_guarded_init,
        initargs=(initializer, tuple(initargs)),
    )


def stop_workers(pool: ProcessPoolExecutor) -> None:
    """Drop a pool's queued tasks and terminate its workers now (a stopped run)."""
    for proc in list((getattr(pool, "_processes", None) or {}).values()):
        with contextlib.suppress(OSError, AttributeError):
            proc.terminate()
    pool.shutdown(wait=True, cancel_futures=True)


def _guarded_target(target: Callable[..., object], *args: Any) -> None:
    watch_parent()
    target(*args)


def guarded_process(
    ctx: Any, target: Callable[..., object], args: tuple[Any, ...], name: str
) -> multiprocessing.process.BaseProcess:
    """A daemon ``ctx.Process`` running ``target(*args)`` that ends with its parent."""
    proc: multiprocessing.process.BaseProcess = ctx.Process(
        target=_guarded_target, args=(target, *args), name=name, daemon=True
    )
    return proc


@contextmanager
def sigterm_exits(code: int = 128 + signal.SIGTERM) -> Iterator[None]:
    """Within the block, SIGTERM raises ``SystemExit(code)`` (main thread, default handler only)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = signal.getsignal(signal.SIGTERM)
    if previous not in (signal.SIG_DFL, None):
        yield  # someone else handles SIGTERM: leave it to them
        return

    def handler(signum: int, frame: FrameType | None) -> None:
        raise SystemExit(code)

    signal.signal(signal.SIGTERM, handler)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)


@contextmanager
def sigint_held() -> Iterator[None]:
    """Processes started within the block never get SIGINT; this one gets its own after it.

    Ctrl-C signals the terminal's whole process group: workers would each print a
    ``KeyboardInterrupt`` traceback (from wherever their start-up was) while the driver
    stops them anyway. SIGINT is blocked in this thread for the block; a process
    started then inherits the mask and keeps it (Python never unblocks it), and a
    Ctrl-C that came meanwhile reaches this process when the block ends.

    The mask is this thread's only: the process's other threads (OpenBLAS's and
    torch's pools, which no Python code can mask) still take a SIGINT sent to the
    process, and Python then runs its handler in the main thread, ``KeyboardInterrupt``
    and all, in the middle of the block: in ``Process.start`` between spawning a worker
    and writing its pickled start-up data, the worker reads EOF and prints an
    ``EOFError`` traceback. So in the main thread the block also holds the Python
    handler: a SIGINT is noted, and raised again once the handler is back.
    """
    if not hasattr(signal, "pthread_sigmask"):  # pragma: no cover - not on POSIX
        yield
        return
    handler = None
    if threading.current_thread() is threading.main_thread():
        handler = signal.getsignal(signal.SIGINT)  # None: not installed from Python
    held = handler not in (None, signal.SIG_IGN)
    came: list[int] = []
    if held:
        signal.signal(signal.SIGINT, lambda signum, frame: came.append(signum))
    previous = signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT})
    try:
        yield
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, previous)  # one pending lands in came
        if held:
            signal.signal(signal.SIGINT, handler)
            if came:
                signal.raise_signal(signal.SIGINT)  # the handler's turn now (or SIG_DFL's)


def start_reaper(
    folder: str | Path | None = None, pids: Iterable[int] = ()
) -> subprocess.Popen[bytes]:
    """A process that cleans up after this one if it dies: it kills what holds ``folder``
    (see the module docstring) and the processes ``pids`` (workers that may die still
    starting up, before their own watch begins)."""
    args = [str(os.getpid()), str(folder) if folder is not None else "-", *map(str, pids)]
    with sigint_held():  # a Ctrl-C is the driver's to handle; the reaper stays for a SIGKILL
        return subprocess.Popen(
            [sys.executable, "-m", "jamrl.lifetime", *args],
            stdin=subprocess.DEVNULL,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
        )


def stop_reaper(reaper: subprocess.Popen[bytes]) -> None:
    """Stop a reaper whose driver cleaned up itself."""
    reaper.kill()
    reaper.wait()


def holders(folder: Path) -> list[int]:
    """PIDs (other than this one) with an open file, or their working folder, under ``folder``."""
    inside = str(folder.resolve())
    found = []
    for proc in Path("/proc").iterdir():
        mine = not proc.name.isdigit() or int(proc.name) == os.getpid()
        if not mine and any(t.startswith(inside) for t in _targets(proc)):
            found.append(int(proc.name))
    return found


def _targets(proc: Path) -> Iterator[str]:
    links = [proc / "cwd"]
    with contextlib.suppress(OSError):
        links += list((proc / "fd").iterdir())
    for link in links:
        with contextlib.suppress(OSError):
            yield os.readlink(link)


def _started(pid: int) -> str | None:
    """A process's start time (``/proc/PID/stat`` field 22): tells a reused PID apart."""
    with contextlib.suppress(OSError, IndexError):
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[19]
    return None


def reap(
    driver: int, folder: Path | None, patience: float = 10.0, pids: Iterable[int] = ()
) -> None:
    """Wait for ``driver`` to end, then kill ``pids`` and what holds ``folder``, and remove it."""
    known = {pid: _started(pid) for pid in pids}
    while alive(driver):
        time.sleep(POLL_SECONDS)
    for pid, started in known.items():
        if started is not None and _started(pid) == started:  # the same process, not a reuse
            with contextlib.suppress(OSError):
                os.kill(pid, signal.SIGKILL)
    if folder is None:
        return
    deadline = time.monotonic() + patience
    while time.monotonic() < deadline:
        holding = holders(folder)
        for pid in holding:
            with contextlib.suppress(OSError):
                os.kill(pid, signal.SIGKILL)
        shutil.rmtree(folder, ignore_errors=True)
        if not holding and not folder.exists():
            return
        time.sleep(0.2)


def descendants(pid: int) -> set[int]:
    """The live processes under ``pid`` (children, their children...), read from ``/proc``."""
    parents: dict[int, int] = {}
    for stat in Path("/proc").glob("[0-9]*/stat"):
        with contextlib.suppress(OSError, ValueError, IndexError):
            fields = stat.read_text().rsplit(")", 1)[1].split()
            if fields[0] != "Z":
                parents[int(stat.parent.name)] = int(fields[1])
    found: set[int] = set()
    frontier = {pid}
    while frontier:
        frontier = {p for p, parent in parents.items() if parent in frontier} - found
        found |= frontier
    return found


def alive(pid: int) -> bool:
    """Whether process ``pid`` exists and is not a zombie."""
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # pragma: no cover - someone else's process
        return True
    with contextlib.suppress(OSError):  # a zombie is dead
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0] != "Z"
    return True


if __name__ == "__main__":  # pragma: no cover - run by start_reaper
    reap(
        int(sys.argv[1]),
        None if sys.argv[2] == "-" else Path(sys.argv[2]),
        pids=[int(p) for p in sys.argv[3:]],
    )
