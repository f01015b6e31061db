"""The Pong victim's timing table: every timing at about 5% of frames, per noise.

    .venv/bin/python scripts/pong_table.py [--victim zoo:pong-ppo] [--episodes 10]
        [--oracle-episodes 2] [--n-envs 4] [--workers 2] [--out docs/results/pong.md]
        [--store runs/pong_table]

A thin front to ``jamrl.experiments.timing_table`` (the columns, the pairing and the
Lin-share table are described there): every cell runs through the grid engine into
``--store``/results.sqlite, so a killed run resumes and the two workers run two cells
at once. Noise lands on the sensor (one 84x84 frame), so a jam stays in the victim's
4-frame stack for three more steps. T is the ALE's 27,000-step cap.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from jamrl.experiments.timing_table import TableJob, run_table
from jamrl.specs import entry_env


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--victim", default="zoo:pong-ppo")
    ap.add_argument("--episodes", type=int, default=10)
    ap.add_argument("--oracle-episodes", type=int, default=2, help="0: no oracle column")
    ap.add_argument("--n-envs", type=int, default=4)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--out", type=Path, default=Path("docs/results/pong.md"))
    ap.add_argument("--store", type=Path, default=Path("runs/pong_table"),
                    help="the results store's folder (a killed run resumes)")  # fmt: skip
    args = ap.parse_args()
    env = entry_env(args.victim) or "PongNoFrameskip-v4"
    job = TableJob(args.victim, env, args.episodes, args.oracle_episodes, n_envs=args.n_envs)
    command = "scripts/pong_table.py " + " ".join(sys.argv[1:])
    result = run_table(job, args.store, args.out, args.workers, command=command.strip())
    print(result.files["table"].read_text())


if __name__ == "__main__":
    main()
