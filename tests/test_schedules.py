"""Schedules against an analytic fake host (exactness, counting, gating) and the tiny real host."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from sjax import config, models, schedules
from sjax.models.hosts import Host
from sjax.schedules import flow, samplers

B, A = 3, 7


def _cfg(**kw):
  return dataclasses.replace(config.get_preset("tiny"), **kw)


def fake_host(cfg, counter=None, nonlinear=False):
  """Exact velocity for the target params["A"] (+ an observation offset); counts calls if asked."""
  def tick(name):
    def cb(_):
      counter[name] += 1
    return cb

  def plan(params, obs, tokens):
    if counter is not None:
      jax.debug.callback(tick("plan"), obs["proprio"])
    return jnp.zeros((obs["proprio"].shape[0], 1, 1)), obs["proprio"][:, :2]

  def encode(params, obs):
    return obs["proprio"][:, None, :]

  def predict(params, h, z):
    return 2.0 * h + z.sum(-1)[:, None, None]

  def velocity(params, x, tau, h, f_hat, e):
    if counter is not None:
      jax.debug.callback(tick("velocity"), x)
    target = params["A"] + h.mean((1, 2))[:, None, None]
    if nonlinear:
      return jnp.sin(x) * (1.0 + tau[:, None, None]) + target
    return (target - x) / (1.0 - tau)[:, None, None]

  zero = lambda *a: jnp.zeros((a[-1].shape[0], cfg.d_z))
  return Host("fake", cfg, None, plan, encode, predict, velocity, zero, None, None, False)


def _obs_seq(key, n, b=B, cfg=None):
  cfg = cfg or _cfg()
  k1, k2 = jax.random.split(key)
  return {"images": jax.random.randint(k1, (b, n, cfg.num_cameras, cfg.image_size, cfg.image_size, 3),
                                       0, 255).astype(jnp.uint8),
          "proprio": jax.random.normal(k2, (b, n, cfg.proprio_dim))}


def _params(cfg, b=B, seed=0):
  return {"A": jax.random.normal(jax.random.PRNGKey(seed), (b, cfg.H, A))}


TOKENS = jnp.ones((B, 4), jnp.int32)


def test_readout_is_exact_under_analytic_field_at_every_boundary():
  cfg = _cfg()
  sched = schedules.make_schedule("staircase", fake_host(cfg), cfg)
  params, obs = _params(cfg), _obs_seq(jax.random.PRNGKey(1), cfg.K)
  acts, _ = jax.jit(lambda p, o: schedules.run_chunk(sched, p, o, TOKENS, jax.random.PRNGKey(2)))(params, obs)
  offset = obs["proprio"].mean(-1)  # (B, K): the target shift seen at boundary j
  want = params["A"] + jnp.repeat(offset, cfg.G, axis=1)[..., None]
  np.testing.assert_allclose(acts, want, atol=1e-5)


def test_staircase_with_one_boundary_equals_vanilla_with_one_step():
  cfg = _cfg(K=1, G=50)
  host = fake_host(cfg, nonlinear=True)
  params, obs = _params(cfg), _obs_seq(jax.random.PRNGKey(3), 1)
  key = jax.random.PRNGKey(4)
  st = schedules.make_schedule("staircase", host, cfg)
  va = schedules.make_schedule("vanilla", host, cfg, n_steps=1, h_exec=50)
  a_st, _ = schedules.run_chunk(st, params, obs, TOKENS, key)
  obs_v = jax.tree.map(lambda a: a[:, :1], obs)
  a_va, _ = schedules.run_chunk(va._replace(emit=50, calls_per_chunk=1), params, obs_v, TOKENS, key)
  np.testing.assert_allclose(a_st, a_va, atol=1e-5)


@pytest.mark.parametrize("noise_scale", [1.0, 0.5])
def test_vanilla_equals_hand_written_euler_loop(noise_scale):
  cfg = _cfg()
  host = fake_host(cfg, nonlinear=True)
  params, obs = _params(cfg), _obs_seq(jax.random.PRNGKey(5), 5)
  key = jax.random.PRNGKey(6)
  sched = schedules.make_schedule("vanilla", host, cfg, n_steps=7, h_exec=50, noise_scale=noise_scale)
  acts, info = schedules.run_chunk(sched, params, obs, TOKENS, key)
  keys = schedules.example_keys(key, B)
  _, x = schedules.chunk_noise(keys, cfg.H, A)
  x, h = noise_scale * np.asarray(x), np.asarray(obs["proprio"][:, 0]).mean(-1)[:, None, None]
  for i in range(7):
    x = x + (np.sin(x) * (1.0 + i / 7) + np.asarray(params["A"]) + h) / 7
  np.testing.assert_allclose(acts, x, atol=1e-4)
  assert info["did_plan"].tolist() == [[True] + [False] * 4] * B


def _reads_everything(cfg):
  """fake_host whose expert reads x, tau, h and f_hat, so a wrong Euler step of the buffer or a stale
  f_hat reaches the readout (the analytic field's readout is exact whatever x is)."""
  def velocity(params, x, tau, h, f_hat, e):
    return (jnp.sin(x) * (1.0 + tau[:, None, None]) + params["A"] + h.mean((1, 2))[:, None, None]
            + 0.5 * jnp.tanh(f_hat.mean((1, 2)))[:, None, None])
  return fake_host(cfg)._replace(velocity=velocity)


def test_staircase_equals_a_hand_written_algorithm_1_loop():
  cfg = _cfg()
  params, obs = _params(cfg), _obs_seq(jax.random.PRNGKey(21), cfg.K)
  key = jax.random.PRNGKey(22)
  got, _ = schedules.run_chunk(schedules.make_schedule("staircase", _reads_everything(cfg), cfg),
                               params, obs, TOKENS, key)
  _, x = schedules.chunk_noise(schedules.example_keys(key, B), cfg.H, A)
  x, tau, want = np.asarray(x, np.float64), 0.0, []
  prop, a = np.asarray(obs["proprio"], np.float64), np.asarray(params["A"], np.float64)
  z = prop[:, 0, :2].sum(-1)[:, None, None]  # z from o_0, fixed for the chunk
  for j in range(cfg.K):
    h = prop[:, j][:, None, :]  # h_j = E(o_j)
    f_hat = 2.0 * h + z  # f_hat_j = g(h_j, z), refreshed before the expert pass
    v = (np.sin(x) * (1.0 + tau) + a + h.mean((1, 2))[:, None, None]
         + 0.5 * np.tanh(f_hat.mean((1, 2)))[:, None, None])
    want.append((x + (1.0 - tau) * v)[:, j * cfg.G:(j + 1) * cfg.G])  # read out sub-chunk j
    x, tau = x + v / cfg.K, tau + 1.0 / cfg.K  # one Euler step for the whole buffer
  np.testing.assert_allclose(got, np.concatenate(want, 1), rtol=1e-4, atol=1e-4)


def test_backbone_runs_once_per_chunk_and_expert_K_times_when_jitted():
  cfg = _cfg()
  counter = {"plan": 0, "velocity": 0}
  host = fake_host(cfg, counter)
  params, obs = _params(cfg), _obs_seq(jax.random.PRNGKey(7), 3 * cfg.K)
  for name, kw, plans, vel in (("staircase", {}, 3, 3 * cfg.K),
                               ("vanilla", dict(n_steps=10, h_exec=50), 3, 30),
                               ("vanilla", dict(n_steps=4, h_exec=10), 15, 60),
                               ("vanilla", dict(h_exec=50), 3, 3 * cfg.K)):  # default: the paper's K
    sched = schedules.make_schedule(name, host, cfg, **kw)
    n = 3 * cfg.K  # three staircase chunks' worth of calls
    def loop(p, o):
      c = sched.init(p, jax.tree.map(lambda a: a[:, 0], o), TOKENS, jax.random.PRNGKey(0))
      def body(c, oi):
        c, a, info = sched.step(p, c, oi)
        return c, info
      return jax.lax.scan(body, c, jax.tree.map(lambda a: jnp.moveaxis(a, 1, 0), o))[1]
    counter.update(plan=0, velocity=0)
    info = jax.block_until_ready(jax.jit(loop)(params, obs))
    jax.effects_barrier()
    assert counter == {"plan": plans, "velocity": vel}, (name, kw, counter)
    assert int(info["did_plan"][:, 0].sum()) == plans
    assert int(info["expert_calls"][:, 0].sum()) == vel


def test_tau_grid_is_j_over_K_and_all_positions_share_tau():
  cfg = _cfg()
  sched = schedules.make_schedule("staircase", fake_host(cfg), cfg)
  obs = _obs_seq(jax.random.PRNGKey(8), 1)
  o0 = jax.tree.map(lambda a: a[:, 0], obs)
  params = _params(cfg)
  carry = sched.init(params, o0, TOKENS, jax.random.PRNGKey(0))
  step = jax.jit(sched.step)
  taus = []
  for _ in range(cfg.K + 1):
    carry, _, _ = step(params, carry, o0)
    taus.append(np.asarray(carry.tau))
  want = [(j + 1) / cfg.K if j < cfg.K - 1 else 1.0 for j in range(cfg.K)] + [1.0 / cfg.K]
  np.testing.assert_allclose(np.stack(taus), np.repeat(np.array(want)[:, None], B, 1), atol=1e-6)
  np.testing.assert_allclose(flow.tau_grid(5), np.arange(5) / 5)


def test_delta_is_the_chain_mse_of_previous_prediction_and_new_features():
  cfg = _cfg()
  host = fake_host(cfg)
  sched = schedules.make_schedule("gated", host, cfg)
  params, obs = _params(cfg), _obs_seq(jax.random.PRNGKey(9), cfg.K)
  _, info = schedules.run_chunk(sched, params, obs, TOKENS, jax.random.PRNGKey(0))
  h = obs["proprio"]  # (B, K, P): h_j = proprio_j
  z = obs["proprio"][:, 0, :2].sum(-1)[:, None, None]  # z fixed at plan time
  f_prev = 2.0 * h[:, :-1] + z
  want = np.concatenate([np.zeros((B, 1)), np.mean((f_prev - h[:, 1:]) ** 2, -1)], axis=1)
  np.testing.assert_allclose(info["delta"], want, rtol=1e-5, atol=1e-6)


def test_without_refresh_a_chunk_is_conditioned_on_its_first_observation_alone():
  cfg = _cfg()
  host = fake_host(cfg, nonlinear=True)
  params, obs = _params(cfg), _obs_seq(jax.random.PRNGKey(10), cfg.K)
  held = jax.tree.map(lambda a: jnp.repeat(a[:, :1], cfg.K, axis=1), obs)  # o_0 at every boundary
  run = lambda sched, o: schedules.run_chunk(sched, params, o, TOKENS, jax.random.PRNGKey(0))
  stale, info = run(schedules.make_schedule("gated", host, cfg, refresh=False), obs)
  fresh, _ = run(schedules.make_schedule("gated", host, cfg), obs)
  np.testing.assert_allclose(stale, run(schedules.make_schedule("gated", host, cfg), held)[0],
                             rtol=1e-6, atol=1e-6)
  np.testing.assert_allclose(stale[:, :cfg.G], fresh[:, :cfg.G], rtol=1e-6, atol=1e-6)
  assert np.abs(stale[:, cfg.G:] - fresh[:, cfg.G:]).min() > 1e-4  # the refresh reaches every later action
  # delta_j still compares the (held) prediction with the observation that arrived.
  h = obs["proprio"]
  f0 = 2.0 * h[:, :1] + h[:, 0, :2].sum(-1)[:, None, None]
  want = np.concatenate([np.zeros((B, 1)), np.mean((f0 - h[:, 1:]) ** 2, -1)], axis=1)
  np.testing.assert_allclose(info["delta"], want, rtol=1e-5, atol=1e-6)
  with pytest.raises(ValueError, match="refresh=False"):
    schedules.make_schedule("vanilla", host, cfg, refresh=False)


def test_hold_mask_holds_exactly_its_boundaries_per_episode():
  cfg = _cfg()
  K = cfg.K
  host = fake_host(cfg, nonlinear=True)
  params, obs = _params(cfg), _obs_seq(jax.random.PRNGKey(13), K)
  run = lambda sched, o, knobs=None: schedules.run_chunk(sched, params, o, TOKENS, jax.random.PRNGKey(0),
                                                         knobs)[0]
  plain = schedules.make_schedule("gated", host, cfg)
  ablation = schedules.make_schedule("gated", host, cfg, refresh=False)
  assert "hold_mask" in ablation.knobs and "hold_mask" not in plain.knobs

  def fed(sources):  # the refreshed schedule fed o_{sources[j]} at boundary j
    return run(plain, jax.tree.map(lambda a: a[:, np.array(sources)], obs))
  first, late = (1,), tuple(range(2, K))
  masks = jnp.array([samplers.hold_mask(K, first), samplers.hold_mask(K, late), 0], jnp.int32)
  got = run(ablation, obs, {"hold_mask": masks})
  close = lambda a, b: np.testing.assert_allclose(a, b, rtol=1e-6, atol=1e-6)
  close(got[0], fed([0, 0] + list(range(2, K)))[0])  # boundary 1 keeps h_0, the rest re-encode
  close(got[1], fed([0, 1] + [1] * (K - 2))[1])      # h_1 refreshed, then held on
  close(got[2], run(plain, obs)[2])                  # mask 0: Algorithm 1
  assert np.abs(got[0, cfg.G:2 * cfg.G] - run(plain, obs)[0, cfg.G:2 * cfg.G]).min() > 1e-4
  close(run(ablation, obs, {"hold_mask": jnp.full((B,), samplers.hold_mask(K), jnp.int32)}),
        run(ablation, obs))  # the default knob is every boundary: the plain ablation
  # A chunk the gate ends early (commit-2) replans at call 2: the held h is that chunk's own.
  commit2 = dict(threshold=-np.inf, min_commit=2)
  gated = schedules.make_schedule("gated", host, cfg, refresh=False, **commit2)
  got = run(gated, obs, {"hold_mask": jnp.full((B,), samplers.hold_mask(K, first), jnp.int32)})
  sources = [0, 0, 2, 2, 4][:K]
  close(got, run(schedules.make_schedule("gated", host, cfg, **commit2),
                 jax.tree.map(lambda a: a[:, np.array(sources)], obs)))
  assert samplers.parse_held("2-4", 5) == (2, 3, 4) and samplers.parse_held("1+3-4", 5) == (1, 3, 4)
  assert samplers.hold_mask(5, (1, 3)) == 0b1010 and samplers.hold_mask(5) == 0b11110
  for bad in ("0", "1-5", "x", "2-"):
    with pytest.raises(ValueError, match="held boundaries"):
      samplers.parse_held(bad, 5)
  with pytest.raises(ValueError, match="unknown knobs"):
    run(plain, obs, {"hold_mask": masks})


def test_backbone_refresh_replans_e_and_z_at_every_boundary_and_keeps_the_buffer():
  cfg = _cfg()
  host = fake_host(cfg, nonlinear=True)
  params, obs = _params(cfg), _obs_seq(jax.random.PRNGKey(11), cfg.K)
  held = jax.tree.map(lambda a: jnp.repeat(a[:, :1], cfg.K, axis=1), obs)
  run = lambda sched, o: schedules.run_chunk(sched, params, o, TOKENS, jax.random.PRNGKey(0))
  diag = schedules.make_schedule("gated", host, cfg, refresh_backbone=True)
  plain = schedules.make_schedule("gated", host, cfg)
  # Fed o_0 at every boundary the backbone gives the chunk's own (e, z) again: Algorithm 1 exactly.
  np.testing.assert_allclose(run(diag, held)[0], run(plain, held)[0], rtol=1e-6, atol=1e-6)
  acts, info = run(diag, obs)
  base, _ = run(plain, obs)
  # The fake expert reads h alone, so equal actions say the buffer and tau were left as they were.
  np.testing.assert_allclose(acts, base, rtol=1e-6, atol=1e-6)
  assert bool(np.all(info["did_plan"]))  # a backbone pass at every boundary
  # delta_j compares g(h_{j-1}, z_{j-1}), z from o_{j-1}'s plan, with h_j.
  h = obs["proprio"]
  z = h[:, :, :2].sum(-1)[:, :, None]
  want = np.concatenate([np.zeros((B, 1)), np.mean((2.0 * h[:, :-1] + z[:, :-1] - h[:, 1:]) ** 2, -1)], 1)
  np.testing.assert_allclose(info["delta"], want, rtol=1e-5, atol=1e-6)
  for bad in (dict(refresh=False, refresh_backbone=True),):
    with pytest.raises(ValueError, match="refresh_backbone"):
      schedules.make_schedule("staircase", host, cfg, **bad)
  with pytest.raises(ValueError, match="refresh_backbone"):
    schedules.make_schedule("vanilla", host, cfg, refresh_backbone=True)


def test_refresh_only_wires_each_half_of_the_refresh_to_its_own_input():
  cfg = _cfg()
  reads_h = fake_host(cfg, nonlinear=True)  # its expert reads h alone
  # the same expert fed f_hat where it reads h: it then reads the prediction alone
  reads_f = reads_h._replace(velocity=lambda p, x, tau, h, f, e: reads_h.velocity(p, x, tau, f, f, e))
  params, obs = _params(cfg), _obs_seq(jax.random.PRNGKey(12), cfg.K)
  run = lambda host, **kw: schedules.run_chunk(schedules.make_schedule("gated", host, cfg, **kw),
                                               params, obs, TOKENS, jax.random.PRNGKey(0))
  close = lambda a, b: np.testing.assert_allclose(a, b, rtol=1e-6, atol=1e-6)
  for host in (reads_h, reads_f):
    fresh, info_fresh = run(host)
    stale, info_stale = run(host, refresh=False)
    assert np.abs(stale[:, cfg.G:] - fresh[:, cfg.G:]).mean() > 1e-2  # so the checks below can tell them apart
    only_h, info_h = run(host, refresh_only="h")
    only_f, info_f = run(host, refresh_only="f_hat")
    close(only_h, fresh if host is reads_h else stale)  # "h" reaches the expert's h and nothing else
    close(only_f, stale if host is reads_h else fresh)  # "f_hat" reaches the prediction alone
    # delta_j is MSE(f_hat_{j-1}, h_j) of the prediction each ran with
    close(info_h["delta"], info_stale["delta"])
    close(info_f["delta"], info_fresh["delta"])
  for bad in (dict(refresh_only="x"), dict(refresh_only="h", refresh=False),
              dict(refresh_only="f_hat", refresh_backbone=True)):
    with pytest.raises(ValueError, match="refresh_only"):
      schedules.make_schedule("staircase", reads_h, cfg, **bad)
  with pytest.raises(ValueError, match="refresh_only"):
    schedules.make_schedule("vanilla", reads_h, cfg, refresh_only="h")


@pytest.mark.parametrize("min_commit", [1, 2, 4, 5])
def test_gate_never_ends_a_chunk_before_the_minimum_commit(min_commit):
  cfg = _cfg()
  host = fake_host(cfg)
  params, obs = _params(cfg), _obs_seq(jax.random.PRNGKey(10), 12)
  sched = schedules.make_schedule("gated", host, cfg, threshold=-1.0, min_commit=min_commit)
  sched = sched._replace(calls_per_chunk=12)  # run 12 calls through run_chunk's scan
  _, info = schedules.run_chunk(sched, params, obs, TOKENS, jax.random.PRNGKey(0))
  plans = np.flatnonzero(np.asarray(info["did_plan"][0]))
  assert np.all(np.diff(plans) == min_commit)  # always-exceeding gate: ends exactly at the commit
  never = schedules.make_schedule("gated", host, cfg, threshold=np.inf)._replace(calls_per_chunk=12)
  _, info = schedules.run_chunk(never, params, obs, TOKENS, jax.random.PRNGKey(0))
  assert np.flatnonzero(np.asarray(info["did_plan"][0])).tolist() == [0, 5, 10]


def test_gate_needs_delta_strictly_above_the_threshold():
  """A perfect prediction (delta = 0) at threshold 0 ends no chunk: the rule is delta_j > threshold."""
  cfg = _cfg()
  obs = jax.tree.map(jnp.zeros_like, _obs_seq(jax.random.PRNGKey(28), 2 * cfg.K))  # delta = 0
  s = schedules.make_schedule("gated", fake_host(cfg), cfg, threshold=0.0, min_commit=1)._replace(
      calls_per_chunk=2 * cfg.K)
  _, info = schedules.run_chunk(s, _params(cfg), obs, TOKENS, jax.random.PRNGKey(0))
  assert float(np.abs(np.asarray(info["delta"])).max()) == 0.0
  assert np.flatnonzero(np.asarray(info["did_plan"][0])).tolist() == [0, cfg.K]


def test_same_key_same_actions_regardless_of_batch_size():
  cfg = _cfg()
  host = fake_host(cfg, nonlinear=True)
  obs = _obs_seq(jax.random.PRNGKey(11), cfg.K)
  params = _params(cfg)
  sched = schedules.make_schedule("staircase", host, cfg)
  a3, _ = schedules.run_chunk(sched, params, obs, TOKENS, jax.random.PRNGKey(12))
  a3b, _ = schedules.run_chunk(sched, params, obs, TOKENS, jax.random.PRNGKey(12))
  one = jax.tree.map(lambda a: a[:1], obs)
  a1, _ = schedules.run_chunk(sched, {"A": params["A"][:1]}, one, TOKENS[:1], jax.random.PRNGKey(12))
  np.testing.assert_array_equal(a3, a3b)
  np.testing.assert_allclose(a1, a3[:1], atol=1e-6)
  a_other, _ = schedules.run_chunk(sched, params, obs, TOKENS, jax.random.PRNGKey(13))
  assert not np.allclose(a_other, a3)


def test_long_chunks_H75_K5_G15_work():
  cfg = _cfg(H=75, K=5, G=15)
  sched = schedules.make_schedule("staircase", fake_host(cfg), cfg)
  params, obs = _params(cfg), _obs_seq(jax.random.PRNGKey(14), 5)
  acts, _ = schedules.run_chunk(sched, params, obs, TOKENS, jax.random.PRNGKey(0))
  assert acts.shape == (B, 75, A) and sched.emit == 15
  want = params["A"] + jnp.repeat(obs["proprio"].mean(-1), 15, axis=1)[..., None]
  np.testing.assert_allclose(acts, want, atol=1e-5)


def test_vanilla_emission_rule():
  cfg = _cfg()
  host = fake_host(cfg)
  for h_exec, emit, calls in ((50, 10, 5), (10, 10, 1), (25, 25, 1), (7, 7, 1)):
    s = schedules.make_schedule("vanilla", host, cfg, h_exec=h_exec)
    assert (s.emit, s.calls_per_chunk, s.h_exec) == (emit, calls, h_exec)


def test_vanilla_emit_changes_the_calls_not_the_executed_actions():
  cfg = _cfg()
  host = fake_host(cfg, nonlinear=True)
  params, key = _params(cfg), jax.random.PRNGKey(26)
  all_obs, out = _obs_seq(jax.random.PRNGKey(27), 10), {}
  for emit in (10, 5, 25):
    s = schedules.make_schedule("vanilla", host, cfg, n_steps=3, h_exec=50, emit=emit)
    obs = jax.tree.map(lambda v: v[:, :s.calls_per_chunk], all_obs)  # vanilla reads call 0's only
    out[emit] = np.asarray(schedules.run_chunk(s, params, obs, TOKENS, key)[0])
  np.testing.assert_allclose(out[5], out[10], atol=1e-6)
  np.testing.assert_allclose(out[25], out[10], atol=1e-6)


@pytest.mark.parametrize("kw,match", [
    (dict(name="stair"), "did you mean 'staircase'"),
    (dict(name="vanilla", h_exec=0), "h_exec=0"),
    (dict(name="vanilla", h_exec=51), "h_exec=51"),
    (dict(name="staircase", h_exec=15), "multiple of G"),
    (dict(name="gated", min_commit=6), "min_commit=6"),
    (dict(name="vanilla", n_steps=0), "n_steps=0"),
])
def test_bad_schedule_settings_raise_clear_errors(kw, match):
  cfg = _cfg()
  name = kw.pop("name")
  with pytest.raises(ValueError, match=match):
    schedules.make_schedule(name, fake_host(cfg), cfg, **kw)


def test_threshold_from_deltas_is_the_percentile():
  d = np.arange(101, dtype=np.float32)
  assert schedules.threshold_from_deltas(d, 90) == pytest.approx(90.0)
  assert schedules.threshold_from_deltas(np.array([1.0, np.nan, 3.0]), 50) == pytest.approx(2.0)
  with pytest.raises(ValueError, match="no finite"):
    schedules.threshold_from_deltas(np.array([np.nan]))


def _calls(sched, params, obs, knobs=None):
  """Every call of a closed loop over obs (B, n, ...): (actions (B, n * emit, A), did_plan (B, n))."""
  def loop(p, o):
    c = sched.init(p, jax.tree.map(lambda a: a[:, 0], o), TOKENS, jax.random.PRNGKey(3), knobs)
    def body(c, oi):
      c, a, info = sched.step(p, c, oi)
      return c, (a, info["did_plan"])
    return jax.lax.scan(body, c, jax.tree.map(lambda a: jnp.moveaxis(a, 1, 0), o))[1]
  acts, plans = jax.jit(loop)(params, obs)
  return np.asarray(jnp.moveaxis(acts, 0, 1).reshape(B, -1, A)), np.asarray(plans).T


def test_consecutive_chunks_and_the_examples_of_a_batch_draw_fresh_noise():
  cfg = _cfg()
  host = fake_host(cfg, nonlinear=True)
  params = _params(cfg)
  same = jax.tree.map(lambda v: jnp.repeat(v, 2 * cfg.K, axis=1), _obs_seq(jax.random.PRNGKey(23), 1))
  for name, kw in (("staircase", {}), ("vanilla", dict(n_steps=3))):  # two chunks, one observation
    acts, _ = _calls(schedules.make_schedule(name, host, cfg, **kw), params, same)
    assert acts.shape[1] == 2 * cfg.H
    assert np.abs(acts[:, :cfg.H] - acts[:, cfg.H:]).min() > 1e-6, name
  # identical examples in one batch: only their per-example noise can tell them apart
  one = {"A": jnp.broadcast_to(_params(cfg, b=1)["A"], (B, cfg.H, A))}
  o = jax.tree.map(lambda v: jnp.repeat(v[:1], B, axis=0), _obs_seq(jax.random.PRNGKey(24), cfg.K))
  acts = np.asarray(schedules.run_chunk(schedules.make_schedule("staircase", host, cfg), one, o, TOKENS,
                                        jax.random.PRNGKey(25))[0])
  assert all(np.abs(acts[0] - acts[i]).min() > 1e-6 for i in range(1, B))


def test_per_episode_knobs_reproduce_each_settings_own_program():
  """One program with knobs per episode = each episode under a schedule made with its settings.

  This is what lets experiments.eval.evaluate_variants run a sweep's settings side by side.
  """
  cfg = _cfg()
  host = fake_host(cfg, nonlinear=True)
  params, obs = _params(cfg), _obs_seq(jax.random.PRNGKey(15), 3 * cfg.K)
  # A threshold inside the deltas' range, so that this gate fires on some boundaries only.
  _, info = schedules.run_chunk(schedules.make_schedule("gated", host, cfg), params,
                                jax.tree.map(lambda a: a[:, :cfg.K], obs), TOKENS, jax.random.PRNGKey(3))
  mid = float(np.median(np.asarray(info["delta"])[:, 1:]))
  rows = [("staircase", dict(h_exec=50)), ("gated", dict(threshold=mid, min_commit=2)),
          ("gated", dict(threshold=-np.inf, min_commit=3))]
  knobs = {"h_exec": jnp.array([50, 50, 50]), "threshold": jnp.array([np.inf, mid, -np.inf]),
           "min_commit": jnp.array([5, 2, 3])}
  shared = schedules.make_schedule("staircase", host, cfg)
  acts, plans = _calls(shared, params, obs, knobs)
  assert len({tuple(p) for p in plans}) == 3  # three different chunkings in one program
  for b, (name, kw) in enumerate(rows):
    own_acts, own_plans = _calls(schedules.make_schedule(name, host, cfg, **kw), params, obs)
    np.testing.assert_array_equal(plans[b], own_plans[b])
    np.testing.assert_allclose(acts[b], own_acts[b], atol=1e-6)
  # Vanilla: knob h_exec on a schedule of emit 10 and of emit 5 (twice the calls, same actions).
  for emit, n_calls in ((10, 3 * cfg.K), (5, 6 * cfg.K)):
    o = _obs_seq(jax.random.PRNGKey(16), n_calls)
    shared = schedules.make_schedule("vanilla", host, cfg, n_steps=3, h_exec=10, emit=emit)
    acts, plans = _calls(shared, params, o, {"h_exec": jnp.array([10, 20, 50])})
    for b, h in enumerate((10, 20, 50)):
      own = schedules.make_schedule("vanilla", host, cfg, n_steps=3, h_exec=h, emit=emit)
      own_acts, own_plans = _calls(own, params, o)
      np.testing.assert_array_equal(plans[b], own_plans[b])
      np.testing.assert_allclose(acts[b], own_acts[b], atol=1e-6)
      assert plans[b].sum() == -(-n_calls * emit // h)  # a plan at every chunk start
  with pytest.raises(ValueError, match="unknown knobs"):
    shared.init(params, jax.tree.map(lambda a: a[:, 0], o), TOKENS, jax.random.PRNGKey(3),
                {"threshold": jnp.zeros(B)})
  with pytest.raises(ValueError, match="emit=4 must divide h_exec=10"):
    schedules.make_schedule("vanilla", host, cfg, h_exec=10, emit=4)


def test_zero_noise_makes_every_readout_independent_of_the_key():
  """noise_scale=0 (the temperature diagnostic): the chunk is a function of the observations alone,
  for vanilla and along Algorithm 1; with the prior's noise two keys differ."""
  cfg = _cfg()
  host = fake_host(cfg, nonlinear=True)
  params, obs = _params(cfg), _obs_seq(jax.random.PRNGKey(8), cfg.K)
  for name, kw in (("vanilla", dict(n_steps=3)), ("staircase", {})):
    run = lambda scale, k: schedules.run_chunk(
        schedules.make_schedule(name, host, cfg, noise_scale=scale, **kw), params, obs, TOKENS,
        jax.random.PRNGKey(k))[0]
    np.testing.assert_array_equal(run(0.0, 1), run(0.0, 2))
    assert not np.allclose(run(1.0, 1), run(1.0, 2)), name
  with pytest.raises(ValueError, match="noise_scale"):
    schedules.make_schedule("staircase", host, cfg, noise_scale=-1.0)
