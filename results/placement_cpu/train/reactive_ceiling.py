"""The reactive and the scripted expert's success and episode length on every task of a suite.

  .venv/bin/python results/placement_cpu/train/reactive_ceiling.py [SUITE] [N] [EXPERTS] [NOISES]

N episodes a task (default 16; keys split(key(0), tasks * N)); EXPERTS: how many of (reactive,
script) to run (default 2); NOISES: comma-separated DART executed-action noise levels (default
0,0.3). Twenty-fifth session: reactive at noise 0.3, 32 episodes, every spatial task 1.00.
"""

import sys
import time

import jax
import jax.numpy as jnp
import numpy as np

from sjax import runtime

runtime.configure_xla_flags()
runtime.enable_compilation_cache()
from envs import core, expert as ex, reactive  # noqa: E402  pylint: disable=g-import-not-at-top,wrong-import-position

suite = sys.argv[1] if len(sys.argv) > 1 else "spatial"
n = int(sys.argv[2]) if len(sys.argv) > 2 else 16
env = core.make(suite)
T = len(env.tasks)
for name, e in [("reactive", reactive.make(env)), ("script", ex.make(env))][:int(sys.argv[3]) if len(sys.argv) > 3 else 2]:
  for noise in [float(x) for x in (sys.argv[4] if len(sys.argv) > 4 else "0,0.3").split(",")]:
    f = jax.jit(jax.vmap(lambda k, t, e=e, noise=noise: ex.rollout(env, e, k, t, exec_noise=noise)))
    ids = jnp.repeat(jnp.arange(T), n)
    keys = jax.random.split(jax.random.PRNGKey(0), T * n)
    t0 = time.time()
    fin, _ = f(keys, ids)
    fin.success.block_until_ready()
    s = np.asarray(fin.success).reshape(T, n)
    ln = np.asarray(fin.t).reshape(T, n)
    print(f"{name} noise {noise}: {time.time() - t0:.0f}s", flush=True)
    for i, t in enumerate(env.tasks):
      print(f"   {t.name:28s} {s[i].mean():.2f} len {ln[i][s[i]].mean() if s[i].any() else 0:.1f}")
