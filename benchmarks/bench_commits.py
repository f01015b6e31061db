"""The same cells at an earlier commit and now, alternating, CPU seconds each.

Run by hand: ``.venv/bin/python benchmarks/bench_commits.py [REV]`` (default 5936a49).
The earlier commit is checked out into a temporary git worktree and put first on
``PYTHONPATH`` of a fresh interpreter; each side plays the cells of ``CODE`` at
``n_envs`` 10 (as ``jamrl reproduce`` does), twice, and the fastest is kept; the returns
must be the same. It tells a slower machine from slower code.
"""

import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
REV = sys.argv[1] if len(sys.argv) > 1 else "5936a49"
CODE = r"""
import time, json, sys
import torch; torch.set_num_threads(1)
import jamrl
from jamrl.attack import AttackSpec
from jamrl.evaluation import evaluate
from jamrl.victims.load import load_victim
out = {}
for name, env, spec, n in [
    ("banana-dqn", "jamrl/Banana-v0", ("lin", "fgsm"), 20),
    ("reacher-dqn", "jamrl/ReacherDiscrete-v0", ("wma", "zero"), 6),
    ("donkey-dqn", "jamrl/DonkeyDiscrete-v0", ("lin", "fgsm"), 6),
    ("donkey-a3c", "jamrl/DonkeyDiscrete-v0", ("random", "zero"), 6)]:
    v = load_victim("zoo:" + name)
    s = AttackSpec(spec[0], spec[1], 40, **({"beta": 0.3} if spec[0] in ("lin", "wma") else {}))
    evaluate(v, env, s, episodes=1, seed=1, n_envs=10)
    t = time.process_time()
    r = evaluate(v, env, s, episodes=n, seed=2020, n_envs=10)
    out[name] = (time.process_time() - t, r.steps, float(r.mean_return))
print(json.dumps(out))
"""
res: dict[str, list] = {"old": [], "new": []}
tree = tempfile.mkdtemp(prefix="jamrl-bench-")
subprocess.run(["git", "worktree", "add", "--detach", tree, REV], cwd=ROOT, check=True)
for _ in range(2):
    for label, path in (("old", f"{tree}/src"), ("new", str(ROOT / "src"))):
        env = dict(os.environ, PYTHONPATH=path, OMP_NUM_THREADS="1")
        p = subprocess.run(
            [sys.executable, "-c", CODE],
            env=env,
            capture_output=True,
            text=True,
            cwd=tempfile.gettempdir(),
        )
        if p.returncode:
            sys.exit(p.stderr[-2000:])
        res[label].append(json.loads(p.stdout.strip().splitlines()[-1]))
subprocess.run(["git", "worktree", "remove", "--force", tree], cwd=ROOT, check=True)
print(f"# load average {os.getloadavg()[0]:.2f} at the end; CPU seconds, fastest of 2")
for name in res["old"][0]:
    o = min(r[name][0] for r in res["old"])
    n = min(r[name][0] for r in res["new"])
    same = res["old"][0][name][1:] == res["new"][0][name][1:]
    steps = res["new"][0][name][1]
    print(
        f"{name:12s} steps {steps:7d}  {REV} {o:6.2f} s  now {n:6.2f} s  {o / n:5.2f}x  same {same}"
    )
