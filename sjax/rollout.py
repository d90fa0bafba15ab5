"""Closed-loop batched evaluation: one compiled program per (env, policy, batch shape).

The rollout is a loop over schedule calls (lax.while_loop that stops once every episode is done, with
a fixed call budget ceil(max_steps / emit)) with an inner lax.scan over the `emit` env steps of each
emitted sub-chunk. The env's unbatched functions are vmapped over episodes; the policy is batched and
called as is (never vmapped: its replan decision is a batch-level lax.cond). Episodes are sharded over
all devices along a "batch" mesh axis, padded to a multiple of the device count.

As on the robot, the policy reads a fresh observation (env.observe, i.e. rendering) at every call and
nothing in between. An episode ends at success (latched by the env) or at the step limit; unstable
(NaN) physics is done and never a success.
"""

from __future__ import annotations

import math
import time
from typing import Any, Mapping

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec as P

from sjax.policy import Policy


PERTURB_FOLD = 0x9E77  # fold_in tag of an episode key that gives its perturbation key


def _mesh() -> Mesh:
  return Mesh(np.asarray(jax.devices()), ("batch",))


def _wrap_keys(keys):
  keys = jnp.asarray(keys)
  if jnp.issubdtype(keys.dtype, jax.dtypes.prng_key):
    return keys
  if keys.ndim != 2 or keys.shape[-1] != 2 or keys.dtype != jnp.uint32:
    raise ValueError(f"rollout: keys must be (N,) typed PRNG keys or uint32 (N, 2), got "
                     f"{keys.dtype}{list(keys.shape)}")
  return jax.random.wrap_key_data(keys)


def _select(stop, old, new):
  """Per-episode where(stop, old, new) for any leaf, PRNG key arrays included."""
  if jnp.issubdtype(new.dtype, jax.dtypes.prng_key):
    return jax.random.wrap_key_data(_select(stop, jax.random.key_data(old), jax.random.key_data(new)),
                                    impl=jax.random.key_impl(new))
  return jnp.where(stop.reshape(stop.shape + (1,) * (new.ndim - 1)), old, new)


def _build(env, policy: Policy, max_steps: int, perturbation: tuple[str, float] | None):
  """The jitted closed loop for one env/policy (shapes specialise at the first call)."""
  calls = math.ceil(max_steps / policy.emit)
  # The env's step is a no-op after done (success, instability, its own limit); only a shorter limit
  # of ours needs the extra per-leaf select.
  freeze = max_steps < int(getattr(env, "max_steps", max_steps))
  if perturbation is not None:
    import envs.perturb  # pylint: disable=g-import-not-at-top
    family, level = perturbation

    def sample(k):
      return envs.perturb.sample(family, k, level)
  else:
    sample = None

  def observe(state, perturb):
    if policy.needs_state:
      return state
    if perturb is None:
      return jax.vmap(env.observe)(state)
    return jax.vmap(env.observe)(state, perturb)

  def run(params, task_ids, keys, tokens, knobs):
    b = task_ids.shape[0]
    # (reset, policy) = split(key) as in envs.expert.rollout, so an expert wrapped as a policy replays
    # the expert's own episodes; the perturbation key is a separate fold.
    split = jax.vmap(lambda k: jax.random.split(k, 2))(keys)
    reset_keys, policy_keys = split[:, 0], split[:, 1]
    perturb_keys = jax.vmap(lambda k: jax.random.fold_in(k, PERTURB_FOLD))(keys)
    perturb = None if sample is None else jax.vmap(sample)(perturb_keys)
    if perturb is None:
      state = jax.vmap(env.reset)(reset_keys, task_ids)
    else:
      state = jax.vmap(env.reset)(reset_keys, task_ids, perturb)
    if knobs is None:
      carry = policy.init(params, observe(state, perturb), tokens, policy_keys)
    else:
      carry = policy.init(params, observe(state, perturb), tokens, policy_keys, knobs)
    zeros = jnp.zeros((b,), jnp.int32)
    backbone = zeros + int(policy.init_plans)
    trace = jnp.full((b, calls), jnp.nan, jnp.float32)

    def ended(s):
      return s.done | s.success | s.unstable | (s.t >= max_steps)

    def env_step(s, action):
      nxt = jax.vmap(env.step)(s, action)
      if not freeze:
        return nxt, None
      # Freeze episodes that ended (success latched, limit reached): the env's step is a no-op after
      # done, and this also holds them at the step limit, which the env may not count as done.
      stop = ended(s)
      return jax.tree.map(lambda old, new: _select(stop, old, new), s, nxt), None

    def body(loop):
      i, state, carry, backbone, experts, trace = loop
      active = ~ended(state)
      carry, actions, info = policy.step(params, carry, observe(state, perturb))
      state, _ = jax.lax.scan(env_step, state, jnp.swapaxes(actions, 0, 1))
      backbone = backbone + (info["did_plan"] & active).astype(jnp.int32)
      experts = experts + jnp.where(active, info["expert_calls"], 0)
      # delta_j exists only between boundaries of one chunk (j >= 1): planning calls have none.
      valid = active & ~info["did_plan"] if policy.has_delta else jnp.zeros_like(active)
      trace = trace.at[:, i].set(jnp.where(valid, info["delta"].astype(jnp.float32), jnp.nan))
      return i + 1, state, carry, backbone, experts, trace

    def cond(loop):
      return (loop[0] < calls) & ~jnp.all(ended(loop[1]))

    _, state, _, backbone, experts, trace = jax.lax.while_loop(
        cond, body, (jnp.int32(0), state, carry, backbone, zeros, trace))
    return {"success": state.success & ~state.unstable, "steps": jnp.minimum(state.t, max_steps),
            "unstable": state.unstable, "backbone_calls": backbone, "expert_calls": experts,
            "delta": trace, "task_id": task_ids, **progress_of(state)}

  return run, calls


def progress_of(state) -> dict[str, jax.Array]:
  """{progress_lifted, progress_over_goal, progress_released}: bool (B,) from an MJX env's state
  (envs.core.Env.progress, latched over the episode), and {progress_lifted_step, ...}: int32 (B,),
  the step at which each first held (-1: never); {} for an env without them (the test fakes)."""
  info = getattr(state, "info", None)
  progress = info.get("progress") if isinstance(info, dict) else None
  if progress is None:
    return {}
  return {**{f"progress_{k}": v for k, v in progress.items()},
          **{f"progress_{k}_step": v for k, v in info["progress_step"].items()}}


_CACHE: dict[tuple, Any] = {}  # (id(env), id(policy), settings) -> (env, policy, jitted fn, {shapes: compiled})


def _compiled(env, policy, max_steps, perturbation):
  """One jitted program per (env, policy, limit, perturbation), reused across calls of equal shapes."""
  key = (id(env), id(policy), max_steps, perturbation, jax.device_count())
  if key not in _CACHE:
    run, _ = _build(env, policy, max_steps, perturbation)
    mesh = _mesh()
    batch = NamedSharding(mesh, P("batch"))
    replicated = NamedSharding(mesh, P())
    fn = jax.jit(run, in_shardings=(replicated, batch, batch, batch, batch), out_shardings=batch)
    _CACHE[key] = (env, policy, fn, {})  # holding env and policy keeps their ids valid
  return _CACHE[key][2], _CACHE[key][3]


def check_knobs(who: str, allowed: tuple[str, ...], knobs, n: int):
  """Per-episode knobs {name: (N,)} among `allowed`, as numpy arrays (None or {} -> None)."""
  if not knobs:
    return None
  unknown = sorted(set(knobs) - set(allowed))
  if unknown:
    raise ValueError(f"{who}: this policy takes the knobs {allowed}, not {unknown}")
  out = {}
  for name, value in knobs.items():
    value = np.asarray(value)
    if value.shape != (n,):
      raise ValueError(f"{who}: knob {name!r} must be one value per episode ({n},), got {value.shape}")
    out[name] = value.astype(np.float32 if name == "threshold" else np.int32)
  return out


def prepare_episodes(who: str, env, task_ids, keys, tokens, max_steps, knobs=None, allowed=()):
  """Checks a rollout's per-episode inputs and pads them to a multiple of the device count.

  Returns (task_ids (M,), keys (M,) typed, tokens int32 (M, L), max_steps, n, knobs {name: (M,)} or
  None) with M >= n; the copies of episode 0 that pad the batch are cut from the outputs by the caller
  (outputs[:n]).
  """
  task_ids = np.asarray(task_ids, np.int32)
  n = int(task_ids.shape[0]) if task_ids.ndim == 1 else 0
  if n < 1:
    raise ValueError(f"{who}: task_ids must be a non-empty int (N,) array, got shape {task_ids.shape}")
  if task_ids.min() < 0 or task_ids.max() >= len(env.tasks):
    raise ValueError(f"{who}: task_ids outside [0, {len(env.tasks)}) for this env")
  keys = _wrap_keys(keys)
  if keys.shape != (n,):
    raise ValueError(f"{who}: {keys.shape[0]} keys for {n} task_ids")
  tokens = np.zeros((n, 1), np.int32) if tokens is None else np.asarray(tokens, np.int32)
  if tokens.ndim != 2 or tokens.shape[0] != n:
    raise ValueError(f"{who}: tokens must be int32 (N={n}, L), got shape {tokens.shape}")
  knobs = check_knobs(who, allowed, knobs, n)
  pad = (-n) % jax.device_count()
  if pad:  # repeat the first episode; its copies are cut from the outputs
    task_ids = np.concatenate([task_ids, np.repeat(task_ids[:1], pad)])
    keys = jnp.concatenate([keys, jnp.repeat(keys[:1], pad)])
    tokens = np.concatenate([tokens, np.repeat(tokens[:1], pad, axis=0)])
    if knobs:
      knobs = {k: np.concatenate([v, np.repeat(v[:1], pad)]) for k, v in knobs.items()}
  return task_ids, keys, tokens, int(max_steps or env.max_steps), n, knobs


def rollout(env, policy: Policy, params, task_ids, keys, *, tokens=None, max_steps: int | None = None,
            perturbation: tuple[str, float] | None = None, knobs=None) -> dict[str, np.ndarray]:
  """Runs N episodes closed-loop in one compiled program.

  Args:
    env: an envs Env (unbatched reset/step/observe; notes/INTERFACES.md section 1).
    policy: a sjax.policy.Policy (batched; not vmapped here).
    params: the policy's params (replicated over devices).
    task_ids: int (N,) task index of each episode.
    keys: (N,) typed PRNG keys or uint32 (N, 2): one per episode: (reset key, policy key) =
      jax.random.split(key) like envs.expert.rollout, perturbation key = fold_in(key, PERTURB_FOLD);
      so an episode's outcome does not depend on N or on the device count.
    tokens: int32 (N, L) per-episode instruction tokens (policy.tokenize of each episode's
      instruction); None for policies that ignore them.
    max_steps: the step limit (default env.max_steps).
    perturbation: (family, level) from envs.perturb.FAMILIES, sampled per episode, or None.
    knobs: per-episode schedule settings {name: (N,)} from policy.knobs (e.g. h_exec, threshold), so
      that several settings run in one program; episodes with equal keys and knobs equal to a
      policy's own settings reproduce that policy's episodes. None: the policy's settings.
  Returns:
    numpy dict: success bool (N,), steps int32 (N,), unstable bool (N,), backbone_calls int32 (N,),
    expert_calls int32 (N,), delta f32 (N, calls) (delta_j of each call; NaN on planning calls, after
    the episode ended, and for policies without a gate signal), task_id int32 (N,), on an MJX env
    progress_lifted, progress_over_goal and progress_released bool (N,) and their first steps
    progress_{flag}_step int32 (N,) (progress_of), plus "wall_s" (seconds of the
    compiled run, excluding compilation) and "compile_s".
  """
  task_ids, keys, tokens, max_steps, n, knobs = prepare_episodes(
      "rollout", env, task_ids, keys, tokens, max_steps, knobs, policy.knobs)
  fn, by_shape = _compiled(env, policy, max_steps, perturbation)
  shapes = (task_ids.shape, tokens.shape, jax.tree.map(lambda a: (a.shape, str(a.dtype)), params),
            None if knobs is None else sorted(knobs))
  shapes = repr(shapes)
  t0 = time.perf_counter()
  if shapes not in by_shape:
    by_shape[shapes] = fn.lower(params, task_ids, keys, tokens, knobs).compile()
  compiled = by_shape[shapes]
  t1 = time.perf_counter()
  out = jax.block_until_ready(compiled(params, task_ids, keys, tokens, knobs))
  t2 = time.perf_counter()
  out = {k: np.asarray(v)[:n] for k, v in out.items()}
  out["wall_s"] = t2 - t1
  out["compile_s"] = t1 - t0
  return out


def throughput(out: Mapping[str, Any]) -> dict[str, float]:
  """Closed-loop evaluation speed of one rollout output: env control steps/s and episodes/s."""
  wall = max(float(out["wall_s"]), 1e-9)
  return {"env_steps_per_second": float(np.sum(out["steps"])) / wall,
          "episodes_per_second": float(len(out["steps"])) / wall, "wall_s": float(out["wall_s"]),
          "compile_s": float(out["compile_s"])}
