"""A sweep on a two-node Ray cluster on this machine that loses a node mid-run.

Run by hand (not part of the test suite):

    RAY_AUTH_MODE=disabled .venv/bin/python benchmarks/bench_ray_cluster.py [--episodes 40]

1. The grid (the zoo's Banana DQN, clean and randomly jammed, 6 base seeds) runs
   on the local pool with 1 and with 2 workers: the throughput figures and the
   reference ``results.csv``.
2. ``ray start --head --num-cpus 1`` and a second node (``ray start --address
   HEAD --num-cpus 1 --block``, so that its processes are one tree) make a
   cluster; ``jamrl sweep --backend ray --address HEAD`` runs the grid on it.
3. Once the second node runs tasks and the store holds a first task, every
   process of the second node is SIGKILLed. Ray reruns its tasks on the head
   node (``runners.RAY_RETRIES``); the sweep must finish with every episode
   once and a ``results.csv`` identical to the local run's.

Prints one line per step and a summary; exits 1 if the cluster run's results
differ. Both nodes run with ``--block`` in their own sessions, so that the end
kills exactly their process trees (never ``ray stop``, which would stop every
Ray on the machine) and removes the temporary folder.
"""

from __future__ import annotations

import argparse
import contextlib
import csv
import os
import shutil
import signal
import socket
import sqlite3
import subprocess
import sys
import tempfile
import time
from pathlib import Path

BIN = Path(sys.executable).parent
GRID = """
name = "cluster"
envs = ["jamrl/Banana-v0"]
victims = ["zoo:banana-dqn"]
timings = ["never", "random"]
noises = ["zero"]
budgets = [40]
seeds = [0, 1000, 2000, 3000, 4000, 5000]
episodes = {episodes}
n_envs = 4
"""


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def sweep(grid: Path, out: Path, *args: str) -> subprocess.Popen[bytes]:
    cmd = [str(BIN / "jamrl"), "sweep", str(grid), "--out", str(out), *args]
    log = (out.parent / f"{out.name}.log").open("wb")
    return subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT)


def timed(grid: Path, out: Path, *args: str) -> float:
    start = time.perf_counter()
    proc = sweep(grid, out, *args)
    if proc.wait() != 0:
        sys.exit(f"sweep {' '.join(args)} failed: {(out.parent / f'{out.name}.log').read_text()}")
    return time.perf_counter() - start


def rows(out: Path) -> list[tuple[str, ...]]:
    with (out / "results.csv").open() as f:
        return sorted(
            (r["cell"], r["seed"], r["return"], r["attacks"], r["steps"], r["status"])
            for r in csv.DictReader(f)
        )


def committed(out: Path) -> int:
    path = out / "results.sqlite"
    if not path.is_file():
        return 0
    with contextlib.suppress(sqlite3.Error):
        db = sqlite3.connect(f"file:{path}?mode=ro", uri=True, timeout=5)
        try:
            return int(db.execute("SELECT COUNT(*) FROM episodes").fetchone()[0])
        finally:
            db.close()
    return 0


def tree(pid: int) -> set[int]:
    """``pid`` and every live process under it."""
    parents = {}
    for stat in Path("/proc").glob("[0-9]*/stat"):
        with contextlib.suppress(OSError, ValueError, IndexError):
            fields = stat.read_text().rsplit(")", 1)[1].split()
            parents[int(stat.parent.name)] = int(fields[1])
    found, frontier = {pid}, {pid}
    while frontier:
        frontier = {p for p, parent in parents.items() if parent in frontier} - found
        found |= frontier
    return found


def start_node(log: Path, *args: str) -> subprocess.Popen[bytes]:
    """``ray start ARGS --block`` in its own session, once it says the node is up."""
    with log.open("wb") as f:
        proc = subprocess.Popen(
            [str(BIN / "ray"), "start", *args], stdout=f, stderr=subprocess.STDOUT,
            start_new_session=True,
        )  # fmt: skip
    deadline = time.monotonic() + 180
    while b"Ray runtime started" not in log.read_bytes():
        if proc.poll() is not None or time.monotonic() > deadline:
            sys.exit(f"ray start {' '.join(args)} failed:\n{log.read_text()}")
        time.sleep(0.2)
    return proc


def busy_workers(pids: set[int]) -> int:
    """How many of ``pids`` are Ray workers running a task (``ray::run_task``)."""
    n = 0
    for pid in pids:
        with contextlib.suppress(OSError):
            if Path(f"/proc/{pid}/cmdline").read_bytes().startswith(b"ray::run_task"):
                n += 1
    return n


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--episodes", type=int, default=40, help="episodes per base seed")
    args = parser.parse_args()
    os.environ["RAY_AUTH_MODE"] = "disabled"
    work = Path(tempfile.mkdtemp(prefix="jamrl-cluster-"))
    grid = work / "grid.toml"
    grid.write_text(GRID.format(episodes=args.episodes))
    episodes = 2 * 6 * args.episodes
    nodes: list[subprocess.Popen[bytes]] = []
    try:
        one = timed(grid, work / "local1", "--workers", "1")
        two = timed(grid, work / "local2", "--workers", "2")
        print(
            f"local pool, 1 worker:  {episodes} episodes in {one:.1f} s, {episodes / one:.1f} ep/s"
        )
        print(
            f"local pool, 2 workers: {episodes} episodes in {two:.1f} s, {episodes / two:.1f} ep/s"
        )
        assert rows(work / "local1") == rows(work / "local2")

        port = free_port()
        head = f"127.0.0.1:{port}"
        common = ["--num-cpus", "1", "--disable-usage-stats", "--block"]
        nodes.append(
            start_node(
                work / "head.log", "--head", "--port", str(port), "--include-dashboard", "false",
                "--temp-dir", str(work / "ray"), *common,
            )
        )  # fmt: skip
        node = start_node(work / "node.log", "--address", head, *common)
        nodes.append(node)
        start = time.perf_counter()
        proc = sweep(grid, work / "cluster", "--backend", "ray", "--address", head)
        deadline = time.monotonic() + 300
        while not (committed(work / "cluster") > 0 and busy_workers(tree(node.pid)) > 0):
            if proc.poll() is not None or time.monotonic() > deadline:
                sys.exit("the cluster sweep ended, or never used the second node, before the kill")
            time.sleep(0.2)
        victims = tree(node.pid)
        stored = committed(work / "cluster")
        for pid in victims:
            with contextlib.suppress(OSError):
                os.kill(pid, signal.SIGKILL)
        print(
            f"killed the second node ({len(victims)} processes, {busy_workers(victims)} running "
            f"tasks) at {time.perf_counter() - start:.1f} s with {stored} episodes stored"
        )
        rc = proc.wait(timeout=1800)
        wall = time.perf_counter() - start
        same = rc == 0 and rows(work / "cluster") == rows(work / "local1")
        with sqlite3.connect(work / "cluster" / "results.sqlite") as db:
            n, unique = db.execute(
                "SELECT COUNT(*), COUNT(DISTINCT key || ':' || seed) FROM episodes"
            ).fetchone()
        print(
            f"cluster sweep after losing a node: rc {rc}, {n} episodes ({unique} distinct, "
            f"{episodes} expected) in {wall:.1f} s; results.csv identical to the local run: {same}"
        )
        return 0 if same and n == unique == episodes else 1
    finally:
        for n in nodes:
            for pid in tree(n.pid):
                with contextlib.suppress(OSError):
                    os.kill(pid, signal.SIGKILL)
            n.wait()
        shutil.rmtree(work, ignore_errors=True)


if __name__ == "__main__":
    sys.exit(main())
