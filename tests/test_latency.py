"""The latency-aware closed loop: zero latency is the synchronous rollout, delays advance the world,
and each execution mode runs exactly the actions it should, in order."""

import math
import types

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from flax import struct

from sjax import bench
from sjax import config as config_lib
from sjax import latency
from sjax import models
from sjax import policy as policy_lib
from sjax import report
from sjax import rollout as rollout_lib

LIMIT = 40
SUBSTEPS = 10


@struct.dataclass
class _State:
  pos: jax.Array
  target: jax.Array
  proprio: jax.Array
  hist: jax.Array  # (LIMIT, 7) the action executed at each step
  late: jax.Array  # (LIMIT, 2) per step: the prior's dim-2 tag and its substeps (Env.step's prior)
  reward: jax.Array
  done: jax.Array
  success: jax.Array
  unstable: jax.Array
  t: jax.Array
  task_id: jax.Array
  rng: jax.Array


def _moving_target_env(cfg):
  """A 2-D point chasing a target on a circle (a turntable in miniature); logs every action."""
  def target_at(t, task_id):
    ang = 0.05 * t + jnp.pi * task_id
    return 0.4 * jnp.stack([jnp.cos(ang), jnp.sin(ang)])

  def reset(key, task_id, perturb=None):
    del perturb
    k1, k2 = jax.random.split(key)
    pos = jax.random.uniform(k1, (2,), minval=-0.2, maxval=0.2)
    z = jnp.float32(0)
    return _State(pos=pos, target=target_at(0, task_id), proprio=jnp.zeros(7).at[:2].set(pos),
                  hist=jnp.zeros((LIMIT, 7)), late=jnp.zeros((LIMIT, 2)), reward=z, done=jnp.bool_(False), success=jnp.bool_(False),
                  unstable=jnp.bool_(False), t=jnp.int32(0), task_id=task_id, rng=k2)

  def step(s, action, prior=None, prior_substeps=0):
    frac = jnp.asarray(prior_substeps, jnp.float32) / SUBSTEPS
    moved = action if prior is None else frac * prior + (1 - frac) * action
    pos = s.pos + 0.05 * jnp.clip(moved[:2], -1, 1)
    late = jnp.stack([jnp.float32(0) if prior is None else prior[2], frac * SUBSTEPS])
    t = s.t + 1
    target = target_at(t, s.task_id)
    success = s.success | (jnp.linalg.norm(pos - target) < 0.05)
    new = s.replace(pos=pos, target=target, proprio=s.proprio.at[:2].set(pos), success=success, t=t,
                    hist=s.hist.at[s.t].set(action), late=s.late.at[s.t].set(late),
                    done=success | (t >= LIMIT),
                    reward=success.astype(jnp.float32))
    return jax.tree.map(lambda a, b: jnp.where(s.done, a, b), s, new)

  def observe(s, perturb=None):
    del perturb
    shade = (100 + 100 * jnp.tanh(s.pos[0] - s.target[0])).astype(jnp.uint8)
    img = jnp.full((cfg.num_cameras, cfg.image_size, cfg.image_size, 3), shade, jnp.uint8)
    return {"images": img, "proprio": s.proprio.at[2:4].set(s.target)}

  tasks = (types.SimpleNamespace(name="ccw", instruction="follow the plate"),
           types.SimpleNamespace(name="cw", instruction="follow the cup"))
  return types.SimpleNamespace(tasks=tasks, max_steps=LIMIT, substeps=SUBSTEPS, action_dim=7, reset=reset, step=step,
                               observe=observe, cameras=("third", "wrist"), image_size=cfg.image_size)


@struct.dataclass
class _Carry:
  c: jax.Array  # (B,) chunks planned so far
  j: jax.Array  # (B,) next boundary, as StaircaseCarry (0 = plan on the next call)


def _tagged_policy(emit, calls_per_chunk):
  """Emits actions tagged by (chunk, position): a[k] = (100 c + k + 1) / 1e4 in dim 2, gripper +1."""
  def init(params, obs, tokens, keys):
    b = obs["proprio"].shape[0]
    return _Carry(c=jnp.zeros((b,), jnp.int32), j=jnp.zeros((b,), jnp.int32))

  def step(params, carry, obs):
    plan = carry.j == 0
    c = carry.c + plan
    k = carry.j[:, None] * emit + jnp.arange(emit)[None]
    tag = (100.0 * (c[:, None] - 1) + k + 1) / 1e4
    a = jnp.zeros(tag.shape + (7,)).at[..., 2].set(tag).at[..., 0].set(0.3).at[..., 6].set(1.0)
    info = {"did_plan": plan, "expert_calls": jnp.ones_like(c), "delta": jnp.zeros(c.shape)}
    return _Carry(c=c, j=(carry.j + 1) % calls_per_chunk), a, info

  return policy_lib.Policy(init=init, step=step, emit=emit, name="tagged",
                           tokenize=lambda t: np.zeros((len(t), 1), np.int32), settings={})


def _tags(hist):
  """Executed actions -> (chunk, position) per step, (-1, -1) for a held step."""
  tag = np.rint(hist[..., 2] * 1e4).astype(int) - 1
  return np.where(tag >= 0, tag // 100, -1), np.where(tag >= 0, tag % 100, -1)


@pytest.fixture(scope="module")
def tiny():
  cfg = config_lib.get_preset("tiny")
  params = jax.jit(models.make_host(cfg).init)(jax.random.key(0))
  norm = {"mean": np.zeros(7, np.float32), "std": np.full(7, 0.5, np.float32)}
  return cfg, params, norm


@pytest.fixture(scope="module")
def env(tiny):
  return _moving_target_env(tiny[0])


def _keys(n, seed=3):
  return jax.random.split(jax.random.key(seed), n)


@pytest.mark.parametrize("schedule,h_exec", [("vanilla", 10), ("staircase", None)])
def test_latency_none_equals_the_synchronous_rollout_bit_for_bit(tiny, env, schedule, h_exec):
  cfg, params, norm = tiny
  lp = latency.make_latency_policy((cfg, params, norm), schedule, latency.Delays(0, 0), n_steps=2,
                                   h_exec=h_exec)
  task_ids = np.asarray([0, 1, 1])
  tokens = lp.policy.tokenize([env.tasks[t].instruction for t in task_ids])
  want = rollout_lib.rollout(env, lp.policy, params, task_ids, _keys(3), tokens=tokens, max_steps=30)
  got = latency.latency_rollout(env, lp, params, task_ids, _keys(3), tokens=tokens, max_steps=30)
  for k in ("success", "steps", "unstable", "backbone_calls", "expert_calls", "delta", "task_id"):
    np.testing.assert_array_equal(got[k], want[k], err_msg=k)
  assert np.all(got["delay_steps"] == 0) and np.all(got["held_steps"] == 0)
  assert np.all(got["steps"] == 30)  # nobody succeeds by chance, so all 30 steps were compared


def test_rtc_and_async_vanilla_at_zero_latency_replay_the_synchronous_vanilla_episodes(tiny, env):
  cfg, params, norm = tiny
  task_ids = np.asarray([0, 1])
  runs = {}
  for schedule in ("vanilla", "rtc"):
    lp = latency.make_latency_policy((cfg, params, norm), schedule, latency.Delays(0, 0), n_steps=2)
    tokens = lp.policy.tokenize([env.tasks[t].instruction for t in task_ids])
    runs[schedule] = latency.latency_rollout(env, lp, params, task_ids, _keys(2), tokens=tokens,
                                             max_steps=LIMIT, with_state=True)
  assert runs["rtc"]["state"].hist.shape == (2, LIMIT, 7)
  np.testing.assert_array_equal(runs["rtc"]["state"].hist, runs["vanilla"]["state"].hist)
  np.testing.assert_array_equal(runs["rtc"]["backbone_calls"], runs["vanilla"]["backbone_calls"])


def test_fixed_delay_advances_the_world_exactly_d_steps_per_call_with_the_robot_held(env):
  d, emit = 3, 5
  lp = latency.LatencyPolicy(_tagged_policy(emit, 1), "hold", latency.Delays(d, 0), emit, 0)
  out = latency.latency_rollout(env, lp, {}, np.zeros(2, np.int32), _keys(2), max_steps=LIMIT)
  calls = math.ceil(LIMIT / (d + emit))
  t_obs = out["t_obs"][:, :calls]
  np.testing.assert_array_equal(np.diff(t_obs, axis=1), d + emit)  # world steps per call
  np.testing.assert_array_equal(out["held_steps"], calls * d)
  np.testing.assert_array_equal(out["delay_steps"], calls * d)
  np.testing.assert_array_equal(out["backbone_calls"], calls)


def test_counters_stop_at_each_episodes_own_end_under_latency(env):
  """Task 1's episodes succeed at step 7, inside their first call (3 held steps, then actions);
  task 0's run to the limit. An ended episode counts no further calls, delays or observations."""
  def step(s, action, prior=None, prior_substeps=0):
    nxt = env.step(s, action, prior, prior_substeps)
    early = (s.task_id == 1) & (nxt.t >= 7) & ~s.done
    return nxt.replace(success=nxt.success | early, done=nxt.done | early)
  early_env = types.SimpleNamespace(**{**vars(env), "step": step})
  d, emit = 3, 5
  lp = latency.LatencyPolicy(_tagged_policy(emit, 1), "hold", latency.Delays(d, 0), emit, 0)
  task_ids = np.asarray([0, 1, 0, 1])
  out = latency.latency_rollout(early_env, lp, {}, task_ids, _keys(4), max_steps=LIMIT)
  early, calls = task_ids == 1, math.ceil(LIMIT / (d + emit))
  np.testing.assert_array_equal(out["success"], early)
  np.testing.assert_array_equal(out["steps"], np.where(early, 7, LIMIT))
  for k in ("backbone_calls", "expert_calls"):
    np.testing.assert_array_equal(out[k], np.where(early, 1, calls), err_msg=k)
  for k in ("delay_steps", "held_steps"):
    np.testing.assert_array_equal(out[k], np.where(early, d, calls * d), err_msg=k)
  np.testing.assert_array_equal(out["t_obs"][early][:, 1:calls], -1)
  assert np.all(out["t_obs"][~early][:, :calls] >= 0)


def test_hold_and_pipelined_execute_every_action_once_in_order(env):
  """Sync vanilla holds d_plan per call; the staircase holds only max(0, d_refresh - G) a boundary."""
  G, K = 5, 3
  for execution, delays, held_per_refresh in (("hold", latency.Delays(4, 0), 0),
                                               ("pipelined", latency.Delays(4, 2), 0),
                                               ("pipelined", latency.Delays(4, 7), 2)):
    other = delays.refresh if execution == "pipelined" else 0
    lp = latency.LatencyPolicy(_tagged_policy(G, K), execution, delays, G, other)
    out = latency.latency_rollout(env, lp, {}, np.zeros(1, np.int32), _keys(1), max_steps=LIMIT,
                                  with_state=True)
    hist = out["state"].hist[0]
    chunk, pos = _tags(hist)
    ran = [(c, p) for c, p in zip(chunk, pos) if c >= 0]
    expect = [(c, p) for c in range(10) for p in range(K * G)][:len(ran)]
    assert ran == expect, execution  # no action skipped, repeated or reordered
    held = int(np.sum(chunk < 0))
    # Held steps do not move; the gripper keeps its last command (open until the first action).
    t, first = np.arange(LIMIT), int(np.argmax(chunk >= 0))
    assert np.all(hist[chunk < 0][:, :6] == 0)
    assert np.all(hist[(chunk < 0) & (t < first), 6] == -1) and np.all(hist[(chunk < 0) & (t > first), 6] == 1)
    bb = int(out["backbone_calls"][0])
    if execution == "hold":  # every chunk waits d_plan (the last wait may be cut by the limit)
      assert held == out["held_steps"][0] and 4 * (bb - 1) < held <= 4 * bb
    else:  # the first plan waits d_plan; a later refresh waits d_refresh - G; plans overlap (4 < G)
      refreshes = int(np.sum(out["t_obs"][0] >= 0)) - int(out["backbone_calls"][0])
      assert held == out["held_steps"][0]
      assert abs(held - (4 + held_per_refresh * refreshes)) <= held_per_refresh  # the last call may be cut


def test_async_runs_positions_d_to_s_plus_d_of_every_chunk_and_all_of_the_first(env):
  H, s, d = 30, 12, 4
  lp = latency.LatencyPolicy(_tagged_policy(H, 1), "async", latency.Delays(d, 0), s, 0)
  out = latency.latency_rollout(env, lp, {}, np.zeros(1, np.int32), _keys(1), max_steps=LIMIT,
                                with_state=True)
  chunk, pos = _tags(out["state"].hist[0])
  np.testing.assert_array_equal(chunk[:d], -1)  # nothing queued yet: the robot holds
  for t in range(d, LIMIT):
    # The first chunk runs from position 0 (the robot has not moved); chunk c >= 1 starts at
    # u = c s + d after the first action, once chunk c-1's queued positions [s, s + d) ran.
    u = t - d
    c = max(0, (u - d) // s)
    assert (chunk[t], pos[t]) == (c, u - c * s), t
  t_obs = out["t_obs"][0][out["t_obs"][0] >= 0]
  assert t_obs[1] == d + s and np.all(np.diff(t_obs[1:]) == s)
  assert out["held_steps"][0] == d and out["delay_steps"][0] == d * out["backbone_calls"][0]


@pytest.mark.parametrize("execution,delays,G,K,period", [
    ("hold", latency.Delays(2, 0, 3, 0), 5, 1, 5),
    ("pipelined", latency.Delays(2, 1, 3, 4), 5, 3, 5),
    ("pipelined", latency.Delays(4, 7, 1, 2), 5, 3, 5),  # a refresh longer than its sub-chunk
    ("async", latency.Delays(2, 0, 3, 0), 30, 1, 12),
    ("async", latency.Delays(2, 0, 3, 0), 30, 1, 2)])  # s = d: each chunk lands in the next call
def test_a_sub_step_latency_makes_each_computed_chunk_land_late_and_runs_the_same_actions(
    env, execution, delays, G, K, period):
  """The leftover substeps of a call's latency: the first action of what it computed runs that
  many substeps late, after what would have run otherwise (hold, or the previous chunk's queued
  action); every action runs at the same step as under the whole-step delays alone."""
  pipelined = execution == "pipelined"

  def run(d):
    lp = latency.LatencyPolicy(_tagged_policy(G, K), execution, d, period, d.refresh if pipelined else 0,
                               d.refresh_sub if pipelined else 0)
    return latency.latency_rollout(env, lp, {}, np.zeros(1, np.int32), _keys(1), max_steps=LIMIT,
                                   with_state=True)

  late, whole = run(delays), run(latency.Delays(delays.plan, delays.refresh))
  np.testing.assert_array_equal(late["state"].hist, whole["state"].hist)
  np.testing.assert_array_equal(late["t_obs"], whole["t_obs"])
  chunk, pos = _tags(late["state"].hist[0])
  prior_tag, m = late["state"].late[0, :, 0], np.rint(late["state"].late[0, :, 1]).astype(int)
  if execution == "async":  # each chunk lands at its first step; chunk c >= 1 after c-1's position s+d
    first = (chunk >= 0) & (chunk != np.r_[-1, chunk[:-1]])
    want_m = np.where(first, delays.plan_sub, 0)
    want_prior = np.where(first & (chunk > 0), (100.0 * (chunk - 1) + period + delays.plan + 1) / 1e4, 0.0)
  else:  # each sub-chunk lands at its first action: planned (position 0) or refreshed
    first = (chunk >= 0) & (pos % G == 0)
    want_m = np.where(first, np.where(pos == 0, delays.plan_sub, delays.refresh_sub), 0)
    want_prior = np.zeros(LIMIT)  # the robot held when it landed
  assert first.sum() >= 3
  np.testing.assert_array_equal(m, want_m)
  np.testing.assert_allclose(prior_tag[first], want_prior[first], atol=1e-7)
  assert late["late_substeps"][0] == m.sum() and np.all(whole["late_substeps"] == 0)
  assert not np.array_equal(late["state"].pos, whole["state"].pos)  # the late substeps moved less


def test_a_late_arrival_needs_substeps_to_split(env):
  lp = latency.LatencyPolicy(_tagged_policy(5, 1), "hold", latency.Delays(0, 0, SUBSTEPS, 0), 5, 0)
  with pytest.raises(ValueError, match="10-substep late arrival"):
    latency.latency_rollout(env, lp, {}, np.zeros(1, np.int32), _keys(1), max_steps=LIMIT)


def test_parse_latency_and_step_conversion():
  assert latency.parse_latency("none") == ("none", (0.0, 0.0))
  assert latency.parse_latency("measured") == ("measured", None)
  assert latency.parse_latency("300") == ("ms", (300.0, 300.0))
  assert latency.parse_latency("300/40") == ("ms", (300.0, 40.0))
  with pytest.raises(ValueError, match="--latency='fast'"):
    latency.parse_latency("fast")
  assert latency.delays_from_ms(300.0, 40.0, 20.0) == latency.Delays(6, 1)
  assert latency.delays_from_ms(26.0, 20.0, 20.0) == latency.Delays(1, 0)
  # A periodic controller: anything late for its tick waits for the next; exact multiples stay.
  assert latency.delays_from_ms(18.6, 11.5, 20.0, "ceil") == latency.Delays(1, 1)
  assert latency.delays_from_ms(18.6, 11.5, 20.0) == latency.Delays(0, 0)
  assert latency.delays_from_ms(100.0, 0.0, 20.0, "ceil") == latency.Delays(2, 0)
  # Sub-step: whole steps, then the rest in physics substeps (10 a step here: 5 ms each).
  assert latency.delays_from_ms(12.0, 3.0, 20.0, "substep", 10) == latency.Delays(0, 0, 2, 1)
  assert latency.delays_from_ms(60.0, 49.9, 20.0, "substep", 10) == latency.Delays(1, 1, 2, 0)
  assert latency.delays_from_ms(300.0, 40.0, 20.0, "substep", 10) == latency.Delays(6, 0, 0, 8)
  assert latency.delays_from_ms(47.6, 2.5, 20.0, "substep", 10) == latency.Delays(1, 0, 0, 1)  # half up
  with pytest.raises(ValueError, match="substep needs the env's physics substeps"):
    latency.delays_from_ms(12.0, 3.0, 20.0, "substep")
  with pytest.raises(ValueError, match="--latency_rounding='floor'"):
    latency.delays_from_ms(1.0, 1.0, 20.0, "floor")


def test_rtc_that_cannot_cover_its_delay_fails_naming_the_flag(tiny):
  with pytest.raises(policy_lib.PolicyError, match="--h_exec=48"):
    latency.make_latency_policy(tiny, "rtc", latency.Delays(5, 0), h_exec=48)
  with pytest.raises(policy_lib.PolicyError, match="--schedule='rtk'"):
    latency.make_latency_policy(tiny, "rtk", latency.Delays(5, 0))


def test_plot_writes_both_pngs_from_latency_results(tmp_path):
  from experiments import eval_latency
  rows = []
  for sched, ms, sr in (("vanilla", 0, 0.9), ("vanilla", 300, 0.4), ("staircase", 0, 0.9),
                        ("staircase", 300, 0.8)):
    rows.append({"config": {"schedule": sched}, "successes": int(10 * sr), "episodes": 10,
                 "latency": {"plan_ms": ms, "turntable_speed_deg_s": 22.5}})
  paths = eval_latency.plot(rows, str(tmp_path))
  assert [p.rsplit("/", 1)[1] for p in paths] == ["sr_vs_latency.png", "sr_vs_turntable_speed.png"]
  for p in paths:
    with open(p, "rb") as f:
      assert f.read(8) == b"\x89PNG\r\n\x1a\n"
  with pytest.raises(ValueError, match="no latency result"):
    eval_latency.plot([{"config": {}}], str(tmp_path))


def test_turntable_speed_needs_the_dynamic_scene_and_the_actuator_range():
  import envs
  from experiments import eval_latency
  with pytest.raises(ValueError, match="--turntable_speed needs --dynamic"):
    eval_latency.with_turntable_speed(envs.make("spatial", dynamic=False, image_size=16), 30.0)
  dyn = envs.make("spatial", dynamic=True, image_size=16)
  with pytest.raises(ValueError, match="--turntable_speed=90"):
    eval_latency.with_turntable_speed(dyn, 90)
  spun = eval_latency.with_turntable_speed(dyn, 45.0)
  assert spun.max_steps == dyn.max_steps and spun.step == dyn.step  # everything else is the env's


def test_latency_plot_lines_name_the_call_period_and_steps_other_than_K():
  name = lambda sched, h, d, steps=5: report.latency_line_name(
      {"config": {"schedule": sched, "h_exec": h, "H": 50, "K": 5, "n_steps": steps}, "latency": {"d_plan": d}})
  assert name("vanilla", 10, 6) == "vanilla(10)" and name("staircase", 50, 6) == "staircase"
  assert name("rtc", 44, 6) == name("rtc", 48, 2) == "rtc(H-d)" and name("async_vanilla", 10, 6) == "async_vanilla(10)"
  assert name("vanilla", 10, 6, steps=10) == "vanilla(10) x10"  # steps other than K: a line of its own


def test_eval_latency_end_to_end_on_the_turntable_names_horizon_and_delays():
  """experiments.eval_latency on the real MJX turntable with an untrained tiny model: the result
  records the fixed delays it ran under (whole steps and, rounding=substep, the substeps left
  over, which Env.step runs with the held command), counts them, and labels the row with its
  horizon."""
  from experiments import eval_latency  # pylint: disable=g-import-not-at-top
  r = eval_latency.evaluate(workdir="init:tiny", schedule="vanilla", h_exec=10, latency="110/20",
                            suite="spatial", tasks=["lift_left_cube"], episodes_per_task=2,
                            max_steps=24, latency_iters=2, latency_rounding="substep")
  lat, c = r["latency"], r["config"]
  assert c["label"] == "vanilla(10)@110/20 (substep)" and c["dynamic"] and c["turntable_speed"] == 22.5
  # 110 ms at 20 Hz with 5-ms substeps: 2 steps and 2 substeps; 20 ms: 4 substeps
  assert (lat["d_plan"], lat["d_plan_substeps"], lat["d_refresh"], lat["d_refresh_substeps"],
          lat["physics_substeps"], lat["control_hz"]) == (2, 2, 0, 4, 10, 20.0)
  assert lat["execution"] == "hold" and lat["mean_delay_steps"] > 0 and lat["rounding"] == "substep"
  assert lat["mean_held_steps"] == lat["mean_delay_steps"]  # the synchronous robot holds through each
  # every plan (2 held steps) lands 2 substeps late; vanilla's buffer calls take no time
  assert lat["mean_late_substeps"] == 2 * r["counters"]["backbone_calls"] > 0
  assert r["episodes"] == 2 and r["speed"]["ttfa_ms"] > 0
  # The provenance fields of eval.py's results, here of an untrained init (no seed, no data).
  assert {k: c[k] for k in ("objective", "checkpoint_step", "train_seed", "train_exec_noise")} == {
      "objective": "init", "checkpoint_step": 0, "train_seed": None, "train_exec_noise": None}


def test_only_the_staircase_family_charges_its_non_planning_calls_the_refresh_latency(tiny):
  # Vanilla's calls between plans only slice its buffer: they take no time, whatever d_refresh is.
  delays = latency.Delays(3, 2, 1, 4)
  for schedule, other in (("vanilla", (0, 0)), ("staircase", (2, 4)), ("gated", (2, 4))):
    lp = latency.make_latency_policy(tiny, schedule, delays, n_steps=2, h_exec=10 if schedule == "vanilla" else None)
    assert (lp.other_delay, lp.other_sub) == other, schedule
    assert lp.delays == delays and lp.execution == latency.EXECUTION[schedule]


def test_measure_call_ms_times_a_chunks_first_call_as_the_plan_and_the_rest_as_refreshes(tiny, monkeypatch):
  cfg, params, _ = tiny
  seen = []

  def scripted(rung, host, cfg_, schedule, **kw):  # chunk i: plan (i + 1) ms, then refreshes of 1 ms + i us
    seen.append((rung, schedule))
    count = iter(range(1000))

    def run(p, obs, tokens, key):
      i = next(count)
      return None, [1e-3 * (i + 1)] + [1e-3 + 1e-6 * i] * (cfg.K - 1)
    return run
  monkeypatch.setattr(bench, "make_chunk_runner", scripted)
  # warm-up chunks 0-1 do not count; timed chunks 2-6: plan p50 5 ms, refresh p50 1.004 ms
  st = latency.measure_call_ms(cfg, params, "staircase", warmup=2, iters=5)
  assert st["plan_ms"] == pytest.approx(5.0) and st["refresh_ms"] == pytest.approx(1.004)
  van = latency.measure_call_ms(cfg, params, "vanilla", n_steps=2, h_exec=10, warmup=2, iters=5)
  assert van == {"plan_ms": pytest.approx(5.0), "refresh_ms": 0.0}  # buffer calls cost nothing
  assert seen == [("fused", "staircase"), ("fused", "vanilla")]  # the bench protocol's fused rung
