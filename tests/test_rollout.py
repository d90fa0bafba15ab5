"""The closed-loop rollout against a tiny fake env: expert parity, latching, limits, instability."""

import types

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from flax import struct

from sjax import policy as policy_lib
from sjax import rollout as rollout_lib


@struct.dataclass
class _State:
  pos: jax.Array
  target: jax.Array
  proprio: jax.Array
  reward: jax.Array
  done: jax.Array
  success: jax.Array
  unstable: jax.Array
  t: jax.Array
  task_id: jax.Array
  rng: jax.Array


def _fake_env(max_steps=30):
  """A 2-D point that must reach a task-dependent target; NaN actions make it unstable."""
  targets = jnp.asarray([[0.5, 0.0], [-0.5, 0.5]], jnp.float32)

  def reset(key, task_id, perturb=None):
    del perturb
    k1, k2 = jax.random.split(key)
    pos = jax.random.uniform(k1, (2,), minval=-0.2, maxval=0.2)
    return _State(pos=pos, target=targets[task_id], proprio=jnp.zeros(7).at[:2].set(pos),
                  reward=jnp.float32(0), done=jnp.bool_(False), success=jnp.bool_(False),
                  unstable=jnp.bool_(False), t=jnp.int32(0), task_id=task_id, rng=k2)

  def step(s, action):
    pos = s.pos + 0.1 * jnp.clip(action[:2], -1, 1)
    unstable = s.unstable | ~jnp.all(jnp.isfinite(pos))
    success = s.success | (jnp.linalg.norm(pos - s.target) < 0.05) & ~unstable
    t = s.t + 1
    new = s.replace(pos=pos, proprio=s.proprio.at[:2].set(pos), success=success, unstable=unstable,
                    t=t, done=success | unstable | (t >= max_steps), reward=success.astype(jnp.float32))
    return jax.tree.map(lambda a, b: jnp.where(s.done, a, b), s, new)

  def observe(s, perturb=None):
    del perturb
    img = jnp.zeros((1, 4, 4, 3), jnp.uint8) + (128 * (s.pos[0] > 0)).astype(jnp.uint8)
    return {"images": img, "proprio": s.proprio}

  tasks = (types.SimpleNamespace(name="right", instruction="go right"),
           types.SimpleNamespace(name="up_left", instruction="go up left"))
  return types.SimpleNamespace(tasks=tasks, max_steps=max_steps, action_dim=7, reset=reset, step=step,
                               observe=observe, cameras=("third",), image_size=4)


def _expert_init(key, state):
  return {"key": key, "gain": jax.random.uniform(key, (), minval=0.0, maxval=0.25)}


def _expert_act(es, state):
  key, k = jax.random.split(es["key"])
  direction = state.target - state.pos
  a = es["gain"] * 10.0 * direction + 0.5 * jax.random.normal(k, (2,))
  return {"key": key, "gain": es["gain"]}, jnp.zeros(7).at[:2].set(a)


@pytest.fixture(scope="module")
def env():
  return _fake_env()


@pytest.fixture(scope="module")
def expert(env):
  return policy_lib.scripted_policy(_expert_init, _expert_act)


def _expert_reference(env, task_ids, keys):
  """The expert's own rollout, written independently: a Python-free scan over every step."""
  def one(task_id, key):
    reset_key, policy_key = jax.random.split(key)
    s = env.reset(reset_key, task_id)
    es = _expert_init(policy_key, s)

    def body(c, _):
      s, es = c
      es2, a = _expert_act(es, s)
      return (env.step(s, a), es2), None
    (s, _), _ = jax.lax.scan(body, (s, es), None, length=env.max_steps)
    return s.success, s.t
  return jax.jit(jax.vmap(one))(jnp.asarray(task_ids), keys)


def test_expert_policy_rollout_matches_the_experts_own_rollout(env, expert):
  n = 24
  task_ids = np.arange(n) % 2
  keys = jax.random.split(jax.random.key(7), n)
  out = rollout_lib.rollout(env, expert, {}, task_ids, keys)
  ref_success, ref_t = _expert_reference(env, task_ids, keys)
  np.testing.assert_array_equal(out["success"], np.asarray(ref_success))
  np.testing.assert_array_equal(out["steps"], np.asarray(ref_t))
  assert 0 < out["success"].mean() < 1  # a non-trivial rate, so a mismatch would show
  assert np.all(out["backbone_calls"] == 0)
  # Successful episodes end at success; failures run to the limit.
  assert np.all(out["steps"][~out["success"]] == env.max_steps)
  assert np.all(out["steps"][out["success"]] < env.max_steps)


def test_episode_outcome_does_not_depend_on_batch_composition(env, expert):
  keys = jax.random.split(jax.random.key(7), 24)
  task_ids = np.arange(24) % 2
  full = rollout_lib.rollout(env, expert, {}, task_ids, keys)
  sub = rollout_lib.rollout(env, expert, {}, task_ids[5:12], keys[5:12])
  np.testing.assert_array_equal(sub["success"], full["success"][5:12])
  np.testing.assert_array_equal(sub["steps"], full["steps"][5:12])


def _chunk_policy(emit, plan_every):
  """A batched fake schedule: replans (batch-level) every `plan_every` calls, emits `emit` actions."""
  def init(params, obs, tokens, keys):
    return {"i": jnp.zeros((), jnp.int32), "b": jnp.zeros(obs["proprio"].shape[0])}

  def step(params, carry, obs):
    b = obs["proprio"].shape[0]
    plan = carry["i"] % plan_every == 0
    a = jnp.zeros((b, emit, 7)).at[..., 0].set(params["speed"])
    info = {"did_plan": jnp.broadcast_to(plan, (b,)), "expert_calls": jnp.ones((b,), jnp.int32),
            "delta": jnp.full((b,), 0.5)}
    return {"i": carry["i"] + 1, "b": carry["b"]}, a, info
  return policy_lib.Policy(init=init, step=step, emit=emit, name="chunk",
                           tokenize=lambda t: np.zeros((len(t), 1), np.int32), settings={},
                           has_delta=True)


def test_counters_latching_and_instability(env):
  pol = _chunk_policy(emit=5, plan_every=2)
  n = 4
  keys = jax.random.split(jax.random.key(1), n)
  # speed 0: nobody reaches the target; the whole limit runs: 30 steps = 6 calls, plans at 0, 2, 4.
  out = rollout_lib.rollout(env, pol, {"speed": jnp.float32(0.0)}, np.zeros(n, np.int32), keys)
  assert not out["success"].any()
  np.testing.assert_array_equal(out["steps"], 30)
  np.testing.assert_array_equal(out["backbone_calls"], 3)
  np.testing.assert_array_equal(out["expert_calls"], 6)
  # delta_j is only defined between boundaries: NaN on the planning calls 0, 2, 4.
  assert out["delta"].shape == (n, 6)
  assert np.isnan(out["delta"][:, ::2]).all() and np.all(out["delta"][:, 1::2] == 0.5)
  # NaN actions: unstable at the first step, done, never a success, no further calls counted.
  out = rollout_lib.rollout(env, pol, {"speed": jnp.float32(np.nan)}, np.zeros(n, np.int32), keys)
  assert out["unstable"].all() and not out["success"].any()
  np.testing.assert_array_equal(out["expert_calls"], 1)
  assert np.isnan(out["delta"][:, 1:]).all()


def test_step_limit_shorter_than_the_envs_equals_an_env_with_that_limit(env, expert):
  keys = jax.random.split(jax.random.key(3), 8)
  ids = np.arange(8) % 2
  short = rollout_lib.rollout(env, expert, {}, ids, keys, max_steps=12)
  native = rollout_lib.rollout(_fake_env(max_steps=12), expert, {}, ids, keys)
  assert np.all(short["steps"] <= 12)
  for k in ("success", "steps", "unstable"):
    np.testing.assert_array_equal(short[k], native[k])


def test_bad_rollout_inputs_fail_with_one_line_errors(env, expert):
  keys = jax.random.split(jax.random.key(0), 2)
  with pytest.raises(ValueError, match="task_ids outside"):
    rollout_lib.rollout(env, expert, {}, np.asarray([0, 5]), keys)
  with pytest.raises(ValueError, match="3 keys for 2"):
    rollout_lib.rollout(env, expert, {}, np.asarray([0, 1]), jax.random.split(jax.random.key(0), 3))


def test_counters_and_deltas_stop_at_each_episodes_own_end(env):
  """In a batch whose episodes end at different calls, an ended episode counts no further calls
  and records no further delta_j while the others run on."""
  def step(params, carry, obs):
    b = obs["proprio"].shape[0]
    plan = carry["i"] % 2 == 0
    right = obs["proprio"][:, 0] > 0  # NaN actions: these episodes go unstable at their first step
    a = jnp.zeros((b, 5, 7)).at[..., 0].set(jnp.where(right, jnp.nan, 0.0)[:, None])
    info = {"did_plan": jnp.broadcast_to(plan, (b,)), "expert_calls": jnp.ones((b,), jnp.int32),
            "delta": jnp.full((b,), 0.5)}
    return {"i": carry["i"] + 1, "b": carry["b"]}, a, info
  pol = _chunk_policy(emit=5, plan_every=2)._replace(step=step)
  keys = jax.random.split(jax.random.key(5), 8)
  out = rollout_lib.rollout(env, pol, {}, np.zeros(8, np.int32), keys)
  bad = out["unstable"]
  assert 0 < bad.sum() < 8  # both kinds in one batch
  np.testing.assert_array_equal(out["steps"], np.where(bad, 1, 30))
  np.testing.assert_array_equal(out["expert_calls"], np.where(bad, 1, 6))
  np.testing.assert_array_equal(out["backbone_calls"], np.where(bad, 1, 3))
  assert np.isnan(out["delta"][bad]).all()  # call 0 planned; the calls after the end have no delta
  assert np.all(out["delta"][~bad][:, 1::2] == 0.5) and np.isnan(out["delta"][~bad][:, ::2]).all()


def test_a_step_limit_that_emit_does_not_divide_runs_every_step_and_none_past_it(env):
  """max_steps 12 with 5 actions a call: all 12 steps run (3 calls, the last one cut), and a success
  at step 13, past the limit, is no success."""
  def step(s, action):
    nxt = env.step(s, action)
    late = (nxt.t >= 13) & ~s.done  # this env declares success at its 13th step
    return nxt.replace(success=nxt.success | late, done=nxt.done | late)
  late_env = types.SimpleNamespace(**{**vars(env), "step": step})
  pol = _chunk_policy(emit=5, plan_every=1)
  keys = jax.random.split(jax.random.key(2), 4)
  out = rollout_lib.rollout(late_env, pol, {"speed": jnp.float32(0.0)}, np.zeros(4, np.int32), keys,
                            max_steps=12)
  np.testing.assert_array_equal(out["steps"], 12)
  np.testing.assert_array_equal(out["expert_calls"], 3)
  assert not out["success"].any()
  out = rollout_lib.rollout(late_env, pol, {"speed": jnp.float32(0.0)}, np.zeros(4, np.int32), keys,
                            max_steps=13)
  assert out["success"].all() and np.all(out["steps"] == 13)
