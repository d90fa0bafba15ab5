"""RTC and async vanilla on the tiny host: reduction to vanilla, guidance toward the frozen prefix."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from sjax import config, models, schedules
from sjax.schedules import rtc

B = 2


@pytest.fixture(scope="module")
def tiny():
  cfg = config.get_preset("tiny")
  host = models.make_host(cfg)
  params = jax.jit(host.init)(jax.random.PRNGKey(0))
  k1, k2 = jax.random.split(jax.random.PRNGKey(1))
  obs = {"images": jax.random.randint(k1, (B, cfg.num_cameras, cfg.image_size, cfg.image_size, 3),
                                      0, 255).astype(jnp.uint8),
         "proprio": jax.random.normal(k2, (B, cfg.proprio_dim))}
  tokens = jnp.ones((B, 4), jnp.int32)
  return cfg, host, params, obs, tokens


def _one_chunk(sched, params, obs, tokens, key, prev=None):
  carry = sched.init(params, obs, tokens, key)
  if prev is not None:
    carry = carry.replace(prev=prev, has_prev=jnp.ones((B,), bool))
  return jax.jit(sched.step)(params, carry, obs)


def test_rtc_with_zero_delay_equals_vanilla_for_the_same_key(tiny):
  cfg, host, params, obs, tokens = tiny
  key = jax.random.PRNGKey(5)
  van = schedules.make_schedule("vanilla", host, cfg, n_steps=4)
  want, _ = jax.jit(lambda p, o: schedules.run_chunk(van, p, o, tokens, key))(
      params, jax.tree.map(lambda a: jnp.repeat(a[:, None], van.calls_per_chunk, 1), obs))
  sched = rtc.make_rtc_schedule(host, cfg, n_steps=4, delay=0)
  prev = jax.random.normal(jax.random.PRNGKey(9), (B, cfg.H, cfg.action_dim))
  for p in (None, prev):  # a previous chunk does not matter at d = 0
    carry, got, info = _one_chunk(sched, params, obs, tokens, key, p)
    np.testing.assert_array_equal(np.asarray(got), np.asarray(want))
  assert info["did_plan"].all() and (info["expert_calls"] == 4).all()
  np.testing.assert_array_equal(np.asarray(carry.prev), np.asarray(got))


def test_guided_prefix_is_closer_to_the_committed_actions_than_unguided(tiny):
  cfg, host, params, obs, tokens = tiny
  d, s = 4, 20
  committed = 0.8 * jax.random.normal(jax.random.PRNGKey(3), (B, cfg.H, cfg.action_dim))
  key = jax.random.PRNGKey(11)
  _, guided, _ = _one_chunk(rtc.make_rtc_schedule(host, cfg, n_steps=5, h_exec=s, delay=d),
                            params, obs, tokens, key, committed)
  _, free, _ = _one_chunk(rtc.make_rtc_schedule(host, cfg, n_steps=5, h_exec=s, delay=d, guided=False),
                          params, obs, tokens, key, committed)
  target = np.asarray(committed[:, s:s + d])
  err_guided = np.mean((np.asarray(guided[:, :d]) - target) ** 2)
  err_free = np.mean((np.asarray(free[:, :d]) - target) ** 2)
  assert err_guided < 0.5 * err_free, (err_guided, err_free)
  # Past the overlap (W = 0) guidance changes the chunk only through the shared denoising path,
  # so those positions stay far from the committed chunk's tail.
  assert np.isfinite(np.asarray(guided)).all()


def test_async_vanilla_ignores_the_previous_chunk(tiny):
  cfg, host, params, obs, tokens = tiny
  sched = rtc.make_rtc_schedule(host, cfg, n_steps=3, h_exec=20, delay=4, guided=False)
  key = jax.random.PRNGKey(2)
  _, a, _ = _one_chunk(sched, params, obs, tokens, key)
  _, b, _ = _one_chunk(sched, params, obs, tokens, key, jnp.ones((B, cfg.H, cfg.action_dim)))
  np.testing.assert_array_equal(np.asarray(a), np.asarray(b))


def test_first_chunk_is_not_guided_toward_a_previous_chunk_that_does_not_exist(tiny):
  cfg, host, params, obs, tokens = tiny
  key = jax.random.PRNGKey(2)
  out = [_one_chunk(rtc.make_rtc_schedule(host, cfg, n_steps=3, h_exec=20, delay=4, guided=g),
                    params, obs, tokens, key)[1] for g in (True, False)]
  np.testing.assert_allclose(np.asarray(out[0]), np.asarray(out[1]), atol=1e-5)


def test_prefix_weights_are_one_on_the_delay_then_decay_to_zero_after_the_overlap():
  H, s, d = 50, 20, 5
  w = rtc.prefix_weights(H, s, d)
  assert w.shape == (H,)
  np.testing.assert_array_equal(w[:d], 1.0)
  soft = w[d:H - s]
  assert np.all(soft > 0) and np.all(soft < 1) and np.all(np.diff(soft) < 0)
  np.testing.assert_array_equal(w[H - s:], 0.0)
  for k in (d, 12, H - s - 1):  # the decay is RTC's: W_k = c (e^c - 1) / (e - 1), c = (H-s-k)/(H-s-d+1)
    c = (H - s - k) / (H - s - d + 1)
    np.testing.assert_allclose(w[k], c * np.expm1(c) / np.expm1(1.0), rtol=1e-6)
  with pytest.raises(ValueError, match="delay=30"):
    rtc.prefix_weights(H, s, 30)


def test_guidance_weight_is_clipped_at_beta_and_follows_the_rtc_formula():
  tau = jnp.asarray([0.0, 0.1, 0.5, 0.9])
  w = np.asarray(rtc.guidance_weight(tau, 5.0))
  np.testing.assert_allclose(w, [5.0, 5.0, 2.0, 5.0], rtol=1e-6)
  t = 0.4
  r2 = (1 - t) ** 2 / (t ** 2 + (1 - t) ** 2)
  np.testing.assert_allclose(float(rtc.guidance_weight(jnp.float32(t), 100.0)), (1 - t) / (t * r2),
                             rtol=1e-5)


def test_bad_rtc_settings_fail_naming_the_flag(tiny):
  cfg, host = tiny[:2]
  with pytest.raises(ValueError, match="--h_exec=48"):
    rtc.make_rtc_schedule(host, cfg, h_exec=48, delay=5)
  with pytest.raises(ValueError, match="--h_exec=2"):
    rtc.make_rtc_schedule(host, cfg, h_exec=2, delay=5)
  with pytest.raises(ValueError, match="delay=-1"):
    rtc.make_rtc_schedule(host, cfg, delay=-1)
