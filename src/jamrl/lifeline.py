"""Nothing left behind: worker processes that end with their parent, SIGTERM that cleans up.

``watch_parent`` runs in a worker's initializer: a daemon thread polls
``os.getppid()`` and ends the worker (``os._exit``) once the process that
started it is gone, however it went (SIGKILL included). With its workers gone,
multiprocessing's resource tracker sees its pipe close and exits too.
``sigterm_exits`` turns SIGTERM into ``SystemExit`` for a block, so the
``finally`` clauses that stop pools and remove Ray's temporary folder run.
"""

from __future__ import annotations

import os
import signal
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from types import FrameType

POLL_SECONDS = 0.5
"""How often a worker checks that its parent is alive."""

_WATCHING: list[int] = []


def watch_parent(poll: float = POLL_SECONDS) -> None:
    """End this process within ``poll`` seconds of its parent's death (once per process)."""
    if _WATCHING:
        return
    parent = os.getppid()
    _WATCHING.append(parent)

    def watch() -> None:
        while os.getppid() == parent:
            time.sleep(poll)
        os._exit(1)  # orphaned: reparented to init or a subreaper

    threading.Thread(target=watch, name="jamrl-watch-parent", daemon=True).start()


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
