"""On the real MJX env: the expert wrapped as a Policy replays the expert's own episodes exactly.

One of the few end-to-end checks: two MJX compiles (the closed loop and the expert's own rollout),
no rendering (the expert reads the State). tests/test_rollout.py checks the same on a fake env.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import envs
import envs.expert
from sjax import policy as policy_lib
from sjax import rollout as rollout_lib


@pytest.mark.slow
def test_wrapped_expert_reaches_the_experts_own_success_on_the_same_seeds():
  env = envs.make("spatial", image_size=16)
  n = 4
  task_ids = np.arange(n) % len(env.tasks)
  keys = jax.random.split(jax.random.key(11), n)
  out = rollout_lib.rollout(env, policy_lib.expert_policy(env), {}, task_ids, keys)
  ex = envs.expert.make(env)
  ref = jax.jit(jax.vmap(lambda k, t: envs.expert.rollout(env, ex, k, t)[0]))(keys, jnp.asarray(task_ids))
  np.testing.assert_array_equal(out["success"], np.asarray(ref.success))
  np.testing.assert_array_equal(out["steps"], np.asarray(ref.t))
  assert not out["unstable"].any()
  # The expert's episodes are placements: every solved one carried its cube off the table and over
  # its target and let it go there (the latched progress flags that tell a failure's stage).
  assert out["success"].any()
  assert out["progress_lifted"][out["success"]].all() and out["progress_over_goal"][out["success"]].all()
  place = np.array([env.tasks[t].stages[0][0] == "place" for t in task_ids])
  assert (out["success"] & place).any()
  assert out["progress_released"][out["success"] & place].all() and not out["progress_released"][~place].any()
  # Each flag's first step is set exactly where the flag is, within the episode, and a solved
  # placement lifts, then reaches the goal, then lets go, by the step it succeeded.
  for f in ("lifted", "over_goal", "released"):
    first = out[f"progress_{f}_step"]
    np.testing.assert_array_equal(first >= 1, out[f"progress_{f}"])
    assert (first <= out["steps"]).all()
  ok = out["success"] & place
  assert (out["progress_lifted_step"][ok] < out["progress_over_goal_step"][ok]).all()
  assert (out["progress_over_goal_step"][ok] <= out["progress_released_step"][ok]).all()
  assert (out["progress_released_step"][ok] <= out["steps"][ok]).all()
  assert out["success"].mean() == np.asarray(ref.success).mean()
