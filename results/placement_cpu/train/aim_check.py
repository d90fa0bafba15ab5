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

import label_check  # this directory's (a script's own directory is on sys.path); sets up XLA first

DATA = os.environ.get("DATA", "runs/placement/reactive0.3/data")
LOW = 0.04  # m: grasp height (the cube's centre is at 2 cm)
NEAR = 0.02  # m: a descent this close to the cube in xy is aimed at it


def main(n: int, runs: list[str]) -> None:
  h_exec = os.environ.get("H_EXEC")
  for run in runs:
    workdir, which = run.rsplit(":", 1)
    env, task, success, tr, _ = label_check.policy_episodes(DATA, workdir, which, n, "reactive")
    obj = int(env.tables["obj_qadr"][env.tables["stage_obj"][task][0]])  # the first stage's object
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
