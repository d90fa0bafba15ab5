"""Where a staircase aims its grasp, against where the cube is (twenty-seventh session).

  [DATA=D] [H_EXEC=h] .venv/bin/python results/placement_cpu/train/aim_check.py N WORKDIR:WHICH ...

Each WORKDIR's staircase drives N episodes of DATA's task on experiments.dagger's keys (seed 0, the
collections of chain11.sh) alone (beta 0). Per policy: successes, and at the first step where the
hand is below 4 cm (its first descent to grasp height) the hand's xy minus the cube's: its median
over the episodes that got there, and the fraction of them within 2 cm of the cube. The takeover-trained staircases of chain11.sh failed
by aiming beside the cube, not by failing to close.
"""

import os
import sys

import numpy as np

from sjax import runtime

runtime.configure_xla_flags()
runtime.enable_compilation_cache()
from envs import dataset  # noqa: E402  pylint: disable=g-import-not-at-top,wrong-import-position
from experiments import dagger as dagger_cli  # noqa: E402  pylint: disable=g-import-not-at-top,wrong-import-position
from experiments import eval as eval_lib  # noqa: E402  pylint: disable=g-import-not-at-top,wrong-import-position
from sjax import dagger  # noqa: E402  pylint: disable=g-import-not-at-top,wrong-import-position

DATA = os.environ.get("DATA", "runs/placement/reactive0.3/data")
LOW = 0.04  # m: grasp height (the cube's centre is at 2 cm)
NEAR = 0.02  # m: a descent this close to the cube in xy is aimed at it


def main(n: int, runs: list[str]) -> None:
  src = dataset.load_meta(DATA)
  env = eval_lib.get_env(src.suite, src.dynamic, src.image_size)
  task = [t.name for t in env.tasks].index(src.tasks[0]["name"])
  obj = int(env.tables["obj_qadr"][env.tables["stage_obj"][task][0]])  # the first stage's object
  h_exec = os.environ.get("H_EXEC")
  ids = np.full((n,), task, np.int32)
  for run in runs:
    workdir, which = run.rsplit(":", 1)
    policy = eval_lib.get_policy(workdir, which, "staircase", **({"h_exec": int(h_exec)} if h_exec else {}))
    tokens = policy.tokenize([t.instruction for t in env.tasks])[ids]
    success, tr = dagger.collect(env, policy, eval_lib.get_restored(workdir, which).params, ids,
                                 dagger_cli.episode_keys(0, n), tokens=tokens, beta=0.0,
                                 expert=dagger.labeller(env, "reactive"))
    errs = []
    for e in range(n):
      low = np.flatnonzero(tr["states"][e, :, 2] < LOW)
      if low.size:
        t = low[0]
        errs.append(tr["states"][e, t, :2] - tr["states"][e, t, obj:obj + 2])
    errs = np.array(errs).reshape(-1, 2)
    med = np.median(errs, 0) if len(errs) else np.full(2, np.nan)
    near = np.mean(np.linalg.norm(errs, axis=1) < NEAR) if len(errs) else np.nan
    print(f"{workdir} ({which}, H_exec {h_exec or 'H'}): {int(success.sum())} of {n} solved; first "
          f"descent below {LOW} m in {len(errs)}: hand - cube median x {med[0] * 100:+.1f} y "
          f"{med[1] * 100:+.1f} cm, within {NEAR * 100:.0f} cm of it in {near:.2f}")


if __name__ == "__main__":
  main(int(sys.argv[1]), sys.argv[2:])
