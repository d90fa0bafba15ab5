"""Latency-aware closed loop: the world keeps moving while the model computes (GitHub issue 6).

A simulator that pauses during inference hides what the paper's dynamic (turntable) result is about.
Here a schedule call that takes d control steps lets the env advance d steps before its actions are
ready. Latency is per call kind, in control steps, fixed on the host before tracing:
  d_plan     a call that runs the backbone (vanilla replan: backbone + n passes; staircase replan:
             backbone + refresh + one pass; rtc: backbone + n guided passes)
  d_refresh  a staircase boundary (encode + predict + one pass); vanilla's buffer-serving calls are 0
`parse_latency("none" | "measured" | "<ms>" | "<plan_ms>/<refresh_ms>")`, `delays_from_ms` and
`measure_call_ms` (the bench protocol, sjax.bench, per call kind) produce them.

What the robot does during the d steps (LatencyPolicy.execution):
  hold       vanilla, the synchronous baseline: zero motion, gripper command unchanged (the 7-D
             action layout: 6 motion dims, then the gripper).
  pipelined  staircase / gated: sub-chunk j executes while the refresh for j + 1 runs. The next
             observation is taken lead = min(d_next, G) steps before sub-chunk j runs out, so the
             refresh overlaps them; when d_next > G the robot holds the remaining d_next - G steps.
  async      async_vanilla / rtc (sjax.schedules.rtc): inference starts every s = h_exec steps and
             the previous chunk keeps executing meanwhile; positions [d, s + d) of each chunk run.
The first call of an episode has nothing queued, so every schedule holds through its first d_plan.
An async schedule then runs that first chunk from position 0 (positions [0, s + d)): the robot has
not moved, and the actions are position deltas, so skipping the first d would drop d steps of
motion (it did: 0% on a task that vanilla solves in 38% of episodes, at d = 2). Inference starts
d + s steps after the first, then every s steps.

A latency shorter than a control step still makes an action late. With delays_from_ms(...,
rounding="substep") a call's delay is d whole steps and m < env.substeps physics substeps: its
first new action lands m substeps into its step, which runs those m substeps with what ran in
its place otherwise (the queue's action, or the hold) and the rest with the new one
(Env.step's prior). With whole-step roundings none of this is traced: env steps run as before.

Per call the rollout observes, calls the policy (batched, not vmapped), then scans over at most
d_max + emit env steps (vmapped); steps past an episode's count for this call are masked, so the
world advances exactly d + (executed new actions) steps. With zero delays this is, step for step,
the loop of sjax.rollout, and its outputs are equal bit for bit (tests/test_latency.py).
"""

from __future__ import annotations

import math
import re
import time
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec as P

from sjax import policy as policy_lib
from sjax import rollout as rollout_lib
from sjax.policy import Policy, PolicyError

LATENCY_SCHEDULES = ("vanilla", "staircase", "gated", "async_vanilla", "rtc")
EXECUTION = {"vanilla": "hold", "staircase": "pipelined", "gated": "pipelined",
             "async_vanilla": "async", "rtc": "async"}
OPEN_GRIPPER = -1.0  # the env starts with the gripper open: command -1 (envs/core.py)
_MS = re.compile(r"^(\d+(?:\.\d*)?)(?:/(\d+(?:\.\d*)?))?$")


class Delays(NamedTuple):
  """Latency of each call kind in whole control steps, and (rounding="substep") the physics
  substeps left over, in [0, env.substeps): host ints, static in the compiled loop."""
  plan: int
  refresh: int
  plan_sub: int = 0
  refresh_sub: int = 0


class LatencyPolicy(NamedTuple):
  """A Policy, how it executes while computing, and its delays; build with make_latency_policy."""
  policy: Policy
  execution: str  # "hold" | "pipelined" | "async"
  delays: Delays
  period: int  # async: control steps between inference starts (h_exec); else the policy's emit
  other_delay: int  # delay of a non-planning call: d_refresh (staircase/gated), 0 (vanilla)
  other_sub: int = 0  # its substeps left over, as Delays.plan_sub is the planning call's


def parse_latency(spec: str) -> tuple[str, tuple[float, float] | None]:
  """'none' -> ('none', (0, 0)); 'measured' -> ('measured', None); '300' -> ('ms', (300, 300));
  '300/40' -> ('ms', (300, 40)) as (plan_ms, refresh_ms). Bad specs raise naming --latency."""
  spec = str(spec).strip()
  if spec in ("none", "measured"):
    return spec, (0.0, 0.0) if spec == "none" else None
  m = _MS.match(spec)
  if not m:
    raise ValueError(f"--latency={spec!r}: use none, measured, <ms> or <plan_ms>/<refresh_ms>")
  plan = float(m.group(1))
  return "ms", (plan, float(m.group(2)) if m.group(2) else plan)


ROUNDINGS = ("round", "ceil", "substep")


def delays_from_ms(plan_ms: float, refresh_ms: float, control_hz: float, rounding: str = "round",
                   substeps: int | None = None) -> Delays:
  """Step delays per call kind.

  rounding="round": round(latency_s x control_hz) whole steps (the issue's rule: a GPU's 20 ms
  costs nothing at 20 Hz). "ceil": the ticks of a periodic controller, where an action computed
  after its tick waits for the next one (any latency > 0 costs at least one step). "substep"
  (needs substeps, the env's physics substeps per control step): the latency rounded (half up) to
  physics substeps, split into whole steps and the substeps left over, which the step that the
  late action lands in still runs with the previous command (Env.step's prior): 12 ms at 20 Hz
  with 5 ms substeps is 0 steps + 2, 47.6 ms 1 step + 0.
  """
  if plan_ms < 0 or refresh_ms < 0 or not math.isfinite(plan_ms + refresh_ms):
    raise ValueError(f"latencies must be finite and >= 0 ms, got plan {plan_ms}, refresh {refresh_ms}")
  if rounding not in ROUNDINGS:
    raise ValueError(f"--latency_rounding={rounding!r}: expected one of {ROUNDINGS}")
  if rounding == "substep":
    if not substeps or substeps < 1:
      raise ValueError(f"--latency_rounding=substep needs the env's physics substeps, got {substeps!r}")
    plan, refresh = (divmod(int(math.floor(ms * 1e-3 * control_hz * substeps + 0.5)), substeps)
                     for ms in (plan_ms, refresh_ms))
    return Delays(plan[0], refresh[0], plan[1], refresh[1])
  # ceil with a relative tolerance, so that 100 ms at 20 Hz is 2 steps, not 3 from float error
  to_steps = ((lambda ms: int(round(ms * 1e-3 * control_hz))) if rounding == "round" else
              (lambda ms: int(math.ceil(ms * 1e-3 * control_hz - 1e-9))))
  return Delays(to_steps(plan_ms), to_steps(refresh_ms))


def measure_call_ms(cfg, params, schedule: str, *, n_steps: int | None = None, h_exec: int | None = None,
                    warmup: int = 20, iters: int = 200, seed: int = 0) -> dict[str, float]:
  """p50 latency (ms) of each call kind on this device, with the bench protocol (batch 1, warm-up,
  block_until_ready around every call, fused rung): {"plan_ms", "refresh_ms"}. n_steps: the vanilla
  family's Euler steps (default K).

  plan_ms is a chunk's first call (vanilla: backbone + n_steps passes, staircase/gated: backbone +
  refresh + one pass, rtc: backbone + n_steps guided passes); refresh_ms the other calls of a
  staircase chunk (0 for the vanilla family, whose other calls only slice a buffer).
  """
  from sjax import bench, models  # pylint: disable=g-import-not-at-top
  from sjax.schedules import rtc  # pylint: disable=g-import-not-at-top
  host = models.make_host(cfg)
  obs, tokens = bench.dummy_inputs(cfg, jax.random.PRNGKey(seed + 1))
  key = jax.random.PRNGKey(seed + 2)
  if schedule in rtc.RTC_SCHEDULES:  # timing does not depend on d, as long as rtc guides
    sched = rtc.make_rtc_schedule(host, cfg, n_steps=n_steps, h_exec=cfg.H // 2, delay=1,
                                  guided=schedule == "rtc")
    init, step = jax.jit(sched.init), jax.jit(sched.step)

    def run(p, o, t, k):
      carry = jax.block_until_ready(init(p, o, t, k))
      t0 = time.perf_counter()
      jax.block_until_ready(step(p, carry, o))
      return None, [time.perf_counter() - t0]
  else:
    kw = {"n_steps": n_steps, "h_exec": h_exec} if schedule == "vanilla" else {}
    run = bench.make_chunk_runner("fused", host, cfg, schedule, **kw)
  first, rest = [], []
  for i in range(warmup + iters):
    _, times = run(params, obs, tokens, key)
    if i >= warmup:
      first.append(times[0])
      rest.extend(times[1:])
  refresh = 1e3 * float(np.median(rest)) if rest and schedule in ("staircase", "gated") else 0.0
  return {"plan_ms": 1e3 * float(np.median(first)), "refresh_ms": refresh}


def make_latency_policy(source, schedule: str, delays: Delays, *, n_steps: int | None = None,
                        h_exec: int | None = None, threshold: float = math.inf, min_commit: int = 4,
                        beta: float | None = None) -> LatencyPolicy:
  """A policy for latency_rollout. source: Restored or (cfg, params, norm) as in sjax.policy.

  vanilla / staircase / gated come from sjax.policy.make_policy; async_vanilla / rtc wrap
  sjax.schedules.rtc with delay = delays.plan (their h_exec, default H - d, is the call period s).
  Raises PolicyError (one line, naming the flag) for settings that do not fit.
  """
  from sjax import models  # pylint: disable=g-import-not-at-top
  from sjax.models import tokenizer as tokenizer_lib  # pylint: disable=g-import-not-at-top
  from sjax.schedules import rtc, vanilla_steps  # pylint: disable=g-import-not-at-top
  if schedule not in LATENCY_SCHEDULES:
    raise PolicyError(f"--schedule={schedule!r} is not one of {LATENCY_SCHEDULES}")
  delays = Delays(*(int(v) for v in delays))
  if min(delays) < 0:
    raise PolicyError(f"--latency gives negative step delays {tuple(delays)}")
  execution = EXECUTION[schedule]
  if execution != "async":
    pol = policy_lib.make_policy(source, schedule, n_steps=n_steps, h_exec=h_exec,
                                 threshold=threshold, min_commit=min_commit)
    pipelined = execution == "pipelined"
    return LatencyPolicy(pol, execution, delays, pol.emit, delays.refresh if pipelined else 0,
                         delays.refresh_sub if pipelined else 0)
  cfg, params, norm = (source.config, source.params, source.norm) if hasattr(source, "config") else source
  policy_lib.check_params(cfg, params)
  n_steps = vanilla_steps(cfg, n_steps)
  try:
    sched = rtc.make_rtc_schedule(models.make_host(cfg), cfg, n_steps=n_steps, h_exec=h_exec,
                                  delay=delays.plan, beta=rtc.BETA if beta is None else beta,
                                  guided=schedule == "rtc")
  except ValueError as err:
    raise PolicyError(f"{err} (the delay comes from --latency)") from None
  prep, unnormalize = policy_lib.io_norm(cfg, norm)
  tok = tokenizer_lib.Tokenizer(cfg.vocab_size, cfg.max_tokens)

  def init(params, obs, tokens, keys):
    return sched.init(params, prep(obs), tokens, policy_lib._as_batched_key(keys))  # pylint: disable=protected-access

  def step(params, carry, obs):
    carry, actions, info = sched.step(params, carry, prep(obs))
    return carry, unnormalize(actions), info

  settings = dict(policy_lib.schedule_settings(cfg, schedule, n_steps, sched.h_exec, math.inf, 0),
                  beta=(rtc.BETA if beta is None else beta) if schedule == "rtc" else None)
  pol = Policy(init=init, step=step, emit=sched.emit, name=schedule,
               tokenize=lambda texts: np.asarray(tok.encode(list(texts)), np.int32), settings=settings)
  return LatencyPolicy(pol, "async", delays, sched.h_exec, 0)


def _hold(last):
  """Zero motion with the last gripper command (action layout: motion dims, then the gripper)."""
  return last.at[..., :-1].set(0.0)


def _take(actions, idx):
  """actions (B, n, A), idx int (B,) (clipped) -> (B, A)."""
  idx = jnp.clip(idx, 0, actions.shape[1] - 1)
  return jnp.take_along_axis(actions, idx[:, None, None], axis=1)[:, 0]


def _build(env, lp: LatencyPolicy, max_steps: int, with_state: bool = False):
  policy, execution = lp.policy, lp.execution
  d_plan, d_other = lp.delays.plan, lp.other_delay
  m_plan, m_other = lp.delays.plan_sub, lp.other_sub
  late_arrivals = max(m_plan, m_other) > 0  # static: without them the program is the whole-step one
  emit = policy.emit
  span = max(d_plan, d_other) + emit  # the most env steps one call can take
  queue_len = {"hold": 1, "pipelined": emit, "async": emit}[execution]
  if execution == "async":  # the first call takes d_plan + s steps, the others s (docstring)
    span, calls = lp.period + d_plan, math.ceil(max_steps / lp.period)
  elif execution == "pipelined":  # steps a call >= min d + G - min(max d, G); two calls take >= G
    least = min(d_plan, d_other) + emit - min(max(d_plan, d_other), emit)
    calls = math.ceil(max_steps / least) if least > 0 else 2 * math.ceil(max_steps / emit) + 1
  else:
    calls = math.ceil(max_steps / emit)
  freeze = max_steps < int(getattr(env, "max_steps", max_steps))
  masked = freeze or span > emit or (execution == "async" and d_plan > 0)

  def ended(s):
    return s.done | s.success | s.unstable | (s.t >= max_steps)

  def observe(s):  # the scripted expert reads the State itself (Policy.needs_state)
    return s if policy.needs_state else jax.vmap(env.observe)(s)

  def run(params, task_ids, keys, tokens):
    b = task_ids.shape[0]
    split = jax.vmap(lambda k: jax.random.split(k, 2))(keys)  # (reset, policy) as sjax.rollout
    state = jax.vmap(env.reset)(split[:, 0], task_ids)
    carry = policy.init(params, observe(state), tokens, split[:, 1])
    zeros = jnp.zeros((b,), jnp.int32)
    last = jnp.zeros((b, env.action_dim), jnp.float32).at[:, -1].set(OPEN_GRIPPER)
    queue = jnp.zeros((b, queue_len, env.action_dim), jnp.float32)
    trace = jnp.full((b, calls), jnp.nan, jnp.float32)
    t_obs = jnp.full((b, calls), -1, jnp.int32)
    counts = {k: zeros for k in ("backbone", "experts", "delay", "held", "late")}

    def body(loop):
      i, state, carry, queue, qlen, (owed, owed_prior), last, counts, trace, t_obs = loop
      active = ~ended(state)
      t_obs = t_obs.at[:, i].set(jnp.where(active, state.t, -1))
      carry, actions, info = policy.step(params, carry, observe(state))
      plan = info["did_plan"]
      d = jnp.where(plan, d_plan, d_other).astype(jnp.int32)
      m = jnp.where(plan, m_plan, m_other).astype(jnp.int32)
      if execution == "hold":
        skip, n_new = zeros, zeros + emit
      elif execution == "pipelined":
        d_next = jnp.where(carry.j == 0, d_plan, d_other)  # StaircaseCarry: j == 0 plans next
        skip, n_new = zeros, emit - jnp.minimum(d_next, emit)
      else:  # after the first call d queued actions run in the delay; the first call held
        queued_before = qlen > 0
        skip = jnp.where(queued_before, d, 0)
        n_new = jnp.where(queued_before, lp.period - d, lp.period)

      def env_step(c, k):
        s, last, delay, held, late = c
        in_delay = k < d
        queued = in_delay & (k < qlen)
        fresh = ~in_delay & (k < d + n_new)
        a = jnp.where(queued[:, None], _take(queue, k + zeros),
                      jnp.where(fresh[:, None], _take(actions, skip + k - d), _hold(last)))
        go = in_delay | fresh
        if late_arrivals:  # this call's first action lands m substeps into its step, after what
          # would run otherwise (the queue, else the hold); a call whose actions all went to the
          # queue (n_new = 0) owes that to the next call's first queued step (owed, owed_prior)
          owing = queued & (k == 0)
          m_k = jnp.where(fresh & (k == d), m, jnp.where(owing, owed, 0))
          waiting = jnp.where((fresh & (k < qlen))[:, None], _take(queue, k + zeros),
                              jnp.where(owing[:, None], owed_prior, _hold(last)))
          nxt = jax.vmap(lambda s_, a_, p_, m_: env.step(s_, a_, prior=p_, prior_substeps=m_))(
              s, a, waiting, m_k)
        else:
          m_k = zeros
          nxt = jax.vmap(env.step)(s, a)
        if masked:  # steps past this call's, and a step limit shorter than the env's
          stop = ended(s) | ~go
          nxt = jax.tree.map(lambda old, new: _select(stop, old, new), s, nxt)
        live = go & ~ended(s)
        return (nxt, jnp.where(go[:, None], a, last), delay + (in_delay & live),
                held + (in_delay & ~queued & live), late + jnp.where(go & live, m_k, 0)), None

      (state, last, delay, held, late), _ = jax.lax.scan(
          env_step, (state, last, counts["delay"], counts["held"], counts["late"]), jnp.arange(span))
      if late_arrivals:  # what the robot would run next had this call's actions not come: the
        # old queue's step d (async with s = d: the previous chunk's position s + d), else the hold
        owed_prior = jnp.where((d < qlen)[:, None], _take(queue, d), _hold(last))
      start = skip + n_new  # the chunk's unexecuted rest becomes the queue for the next call
      queue = jax.vmap(lambda a, s0: jax.lax.dynamic_slice_in_dim(
          jnp.concatenate([a, jnp.zeros((queue_len,) + a.shape[1:], a.dtype)]), s0, queue_len))(
              actions, start)
      qlen = jnp.clip(emit - start, 0, queue_len) if execution != "hold" else zeros
      if late_arrivals:
        owed = jnp.where((n_new == 0) & (qlen > 0), m, 0)
      counts = {"backbone": counts["backbone"] + (plan & active).astype(jnp.int32),
                "experts": counts["experts"] + jnp.where(active, info["expert_calls"], 0),
                "delay": delay, "held": held, "late": late}
      valid = active & ~plan if policy.has_delta else jnp.zeros_like(active)
      trace = trace.at[:, i].set(jnp.where(valid, info["delta"].astype(jnp.float32), jnp.nan))
      return i + 1, state, carry, queue, qlen, (owed, owed_prior), last, counts, trace, t_obs

    def cond(loop):
      return (loop[0] < calls) & ~jnp.all(ended(loop[1]))

    _, state, _, _, _, _, _, counts, trace, t_obs = jax.lax.while_loop(
        cond, body, (jnp.int32(0), state, carry, queue, zeros, (zeros, last), last, counts, trace, t_obs))
    return {"success": state.success & ~state.unstable, "steps": jnp.minimum(state.t, max_steps),
            "unstable": state.unstable, "backbone_calls": counts["backbone"],
            "expert_calls": counts["experts"], "delta": trace, "task_id": task_ids,
            "delay_steps": counts["delay"], "held_steps": counts["held"],
            "late_substeps": counts["late"], "t_obs": t_obs,
            **rollout_lib.progress_of(state),
            **({"state": state} if with_state else {})}

  return run


def _select(stop, old, new):
  """Per-episode where(stop, old, new), PRNG key leaves included."""
  if jnp.issubdtype(new.dtype, jax.dtypes.prng_key):
    return jax.random.wrap_key_data(
        _select(stop, jax.random.key_data(old), jax.random.key_data(new)),
        impl=jax.random.key_impl(new))
  return jnp.where(stop.reshape(stop.shape + (1,) * (new.ndim - 1)), old, new)


def _to_numpy(n):
  def conv(v):
    if jnp.issubdtype(v.dtype, jax.dtypes.prng_key):
      v = jax.random.key_data(v)
    return np.asarray(v)[:n]
  return conv


_CACHE: dict[tuple, Any] = {}


def latency_rollout(env, lp: LatencyPolicy, params, task_ids, keys, *, tokens=None,
                    max_steps: int | None = None, with_state: bool = False) -> dict[str, Any]:
  """Runs N episodes closed loop with inference latency, in one compiled program.

  Args:
    env: an envs Env (unbatched reset/step/observe; 7-D actions with the gripper last).
    lp: a LatencyPolicy (make_latency_policy); its delays are static in the program.
    params: the policy's params. task_ids: int (N,). keys: (N,) typed PRNG keys or uint32 (N, 2),
      split into (reset, policy) keys exactly as sjax.rollout does.
    tokens: int32 (N, L) instruction tokens (None for policies that ignore them).
    max_steps: the step limit (default env.max_steps).
  Returns:
    numpy dict with sjax.rollout's fields (success, steps, unstable, backbone_calls, expert_calls,
    delta (N, calls), task_id, wall_s, compile_s) plus delay_steps int32 (N,) env steps taken while
    the model computed, held_steps int32 (N,) of them with the hold action, late_substeps int32 (N,)
    physics substeps run with the previous command because an action arrived mid-step (the
    delays' plan_sub / refresh_sub), t_obs int32 (N, calls)
    the env step count at each call's observation (-1 after the episode ended); with_state=True
    adds "state", the final batched env State (numpy leaves).
  """
  if env.action_dim != 7:
    raise ValueError(f"latency_rollout: the hold action needs the 7-D layout, env has {env.action_dim}")
  task_ids, keys, tokens, max_steps, n, _ = rollout_lib.prepare_episodes(
      "latency_rollout", env, task_ids, keys, tokens, max_steps)
  dev = jax.device_count()
  subs = max(lp.delays.plan_sub, lp.other_sub)
  if subs and not 0 < subs < int(getattr(env, "substeps", 0)):
    raise ValueError(f"latency_rollout: a {subs}-substep late arrival needs an env with more physics "
                     f"substeps per step (env.substeps = {getattr(env, 'substeps', None)})")
  ckey = (id(env), id(lp.policy), with_state, lp.execution, tuple(lp.delays), lp.period, lp.other_delay,
          lp.other_sub, max_steps,
          dev, task_ids.shape, tokens.shape,
          repr(jax.tree.map(lambda a: (jnp.shape(a), str(jnp.result_type(a))), params)))
  t0 = time.perf_counter()
  if ckey not in _CACHE:
    mesh = Mesh(np.asarray(jax.devices()), ("batch",))
    batch, rep = NamedSharding(mesh, P("batch")), NamedSharding(mesh, P())
    fn = jax.jit(_build(env, lp, max_steps, with_state), in_shardings=(rep, batch, batch, batch),
                 out_shardings=batch)
    _CACHE[ckey] = (env, lp, fn.lower(params, task_ids, keys, tokens).compile())
  compiled = _CACHE[ckey][2]
  t1 = time.perf_counter()
  out = jax.block_until_ready(compiled(params, task_ids, keys, tokens))
  t2 = time.perf_counter()
  out = {k: jax.tree.map(_to_numpy(n), v) for k, v in out.items()}
  out["wall_s"], out["compile_s"] = t2 - t1, t1 - t0
  return out
