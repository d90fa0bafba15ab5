"""How a labeller's labels compare with what a policy ran, on its beta = 0 episodes (twenty-third session).

  [DATA=D] [H_EXEC=h] .venv/bin/python results/placement_cpu/train/label_check.py WORKDIR [script|feedback|reactive] [N] [best|latest]

WORKDIR's staircase drives N episodes (default 128) of the DART 0.3 placement data's task on
experiments.dagger's keys (seed 0: the collections of chain7.sh), the labeller labelling every
step. Prints how many successes the labeller's script followed, the fraction of steps whose
label closes the gripper, per axis the fraction of steps where label and executed action are both
above 0.2 in size and of opposite sign, and the highest the hand went after the gripper closed;
then what the policy ran: how often it closed, and below 0.12 m with the gripper opening how often
it lifted or descended (twenty-seventh session: the takeover-trained staircase lifts open).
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

DATA = os.environ.get("DATA", "runs/placement/dart0.3/data")  # DATA=runs/placement/reactive0.3/data: chain10.sh


def policy_episodes(data: str, workdir: str, which: str, n: int, name: str):
  """WORKDIR's staircase alone on n episodes of dataset `data`'s task (experiments.dagger's keys,
  seed 0), labeller `name` labelling every step; H_EXEC=h (environment) replans after h actions
  (sweep's staircase_h10). Returns (env, task index, success (n,), dagger.collect's traj, length (n,))."""
  src = dataset.load_meta(data)
  restored = eval_lib.get_restored(workdir, which)
  env = eval_lib.get_env(src.suite, src.dynamic, src.image_size)
  h_exec = os.environ.get("H_EXEC")
  policy = eval_lib.get_policy(workdir, which, "staircase", **({"h_exec": int(h_exec)} if h_exec else {}))
  task = [t.name for t in env.tasks].index(src.tasks[0]["name"])
  ids = np.full((n,), task, np.int32)
  tokens = policy.tokenize([t.instruction for t in env.tasks])[ids]
  success, tr = dagger.collect(env, policy, restored.params, ids, dagger_cli.episode_keys(0, n),
                               tokens=tokens, beta=0.0, expert=dagger.labeller(env, name))
  length = dataset.pack_episodes(tr, success, 0, env.max_steps, int(env.model.nq))["length"]
  return env, task, success, tr, length


def main(workdir: str, name: str, n: int, which: str) -> None:
  _, _, success, tr, length = policy_episodes(DATA, workdir, which, n, name)
  print(f"{workdir} ({which}), labeller {name}: {int(success.sum())} of {n} solved, "
        f"{int((success & tr['expert_finished']).sum())} followed by the labeller")
  for e_set, what in ((np.nonzero(success)[0], "successes"), (np.arange(n), "all episodes")):
    if not e_set.size:
      continue
    lab = np.concatenate([tr["actions"][e, :length[e]] for e in e_set])
    ran = np.concatenate([tr["executed"][e, :length[e]] for e in e_set])
    both = (np.abs(lab) > 0.2) & (np.abs(ran) > 0.2)
    opposite = (both & (np.sign(lab) != np.sign(ran))).mean(0)
    top = [tr["proprio"][e, :length[e], 2][np.argmax(tr["executed"][e, :length[e], 6] > 0):].max()
           for e in e_set]
    print(f"  {what}: labels close the gripper on {np.mean(lab[:, 6] > 0):.2f} of the steps; opposite "
          f"sign x {opposite[0]:.2f} y {opposite[1]:.2f} z {opposite[2]:.2f}; label up (> 0.99) while "
          f"descending (< -0.2) {np.mean((lab[:, 2] > 0.99) & (ran[:, 2] < -0.2)):.2f}; hand z after "
          f"closing up to {np.min(top):.3f}-{np.max(top):.3f} m")
    low_open = (np.concatenate([tr["proprio"][e, :length[e], 2] for e in e_set]) < 0.12) & (ran[:, 6] < 0)
    print(f"  {what}, the policy: closes the gripper on {np.mean(ran[:, 6] > 0):.2f} of the steps; below "
          f"0.12 m with the gripper opening it lifts (z > 0.2) on {np.mean(ran[low_open, 2] > 0.2):.2f} "
          f"of {int(low_open.sum())} steps, descends (z < -0.2) on {np.mean(ran[low_open, 2] < -0.2):.2f}")


if __name__ == "__main__":
  args = sys.argv[1:]
  main(args[0], args[1] if len(args) > 1 else "feedback", int(args[2]) if len(args) > 2 else 128,
       args[3] if len(args) > 3 else "best")
