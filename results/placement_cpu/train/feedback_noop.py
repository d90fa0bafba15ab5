"""The feedback labeller is the plain script on the expert's own episodes (twenty-third session).

  .venv/bin/python results/placement_cpu/train/feedback_noop.py SUITE [EPISODES_PER_TASK]

Runs envs.expert.rollout with make(env) and make(env, feedback=True) on the same keys, every task
of SUITE, and prints both success rates and how many episodes' actions differ anywhere (0 is the
claim; tests/test_dagger.py checks it on the goal suite's demonstrations). ~1.5-2.5 min a suite
on the 2-core CPU.
"""

import sys
import time

import jax
import jax.numpy as jnp
import numpy as np

from sjax import runtime

runtime.configure_xla_flags()
import envs  # noqa: E402  pylint: disable=g-import-not-at-top,wrong-import-position
import envs.expert as ex  # noqa: E402  pylint: disable=g-import-not-at-top,wrong-import-position


def main(suite: str, n: int) -> None:
  env = envs.make(suite, image_size=16)
  ids = jnp.repeat(jnp.arange(len(env.tasks)), n)
  keys = jax.random.split(jax.random.PRNGKey(7), ids.shape[0])
  t0 = time.time()
  out = []
  for expert in (ex.make(env), ex.make(env, feedback=True)):
    run = jax.jit(jax.vmap(lambda k, t, e=expert: ex.rollout(env, e, k, t)))
    state, traj = run(keys, ids)
    out.append((np.asarray(state.success), np.asarray(traj["actions"])))
  (sa, aa), (sb, ab) = out
  differ = np.abs(aa - ab).max(axis=(1, 2)) > 0
  print(f"{suite}: plain SR {sa.mean():.3f}, feedback SR {sb.mean():.3f}, episodes differing "
        f"{int(differ.sum())} of {differ.size} ({time.time() - t0:.0f} s)")
  for i in np.nonzero(differ)[0][:10]:
    t = int(np.nonzero(np.abs(aa[i] - ab[i]).max(-1) > 0)[0][0])
    print(f"  {env.tasks[int(ids[i])].name}: first differing step {t}")


if __name__ == "__main__":
  main(sys.argv[1], int(sys.argv[2]) if len(sys.argv) > 2 else 4)
