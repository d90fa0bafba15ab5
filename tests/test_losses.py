"""Objective properties on a small linear fake host: exactness, gradient paths, weights and mask."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from sjax.train import losses
from sjax.train import testing

B, H, K, A, C, R = 3, 10, 5, 7, 2, 4
G = H // K


def make_batch(seed=0, mask_len=(10, 7, 3)):
  rng = np.random.default_rng(seed)
  mask = (np.arange(H)[None] < np.array(mask_len)[:, None]).astype(np.float32)
  return {
      "images": jnp.asarray(rng.integers(0, 255, (B, K + 1, C, R, R, 3)), jnp.uint8),
      "proprio": jnp.asarray(rng.normal(size=(B, K + 1, 7)), jnp.float32),
      "actions": jnp.asarray(rng.normal(size=(B, H, A)) * mask[..., None], jnp.float32),
      "mask": jnp.asarray(mask),
      "tokens": jnp.asarray(rng.integers(0, 50, (B, 6)), jnp.int32),
  }


@pytest.fixture(scope="module")
def host():
  return testing.make_fake_host(H, A, C)


@pytest.fixture(scope="module")
def params(host):
  return host.init(jax.random.key(0))


def test_vanilla_and_streaming_losses_vanish_for_the_exact_velocity():
  oracle = testing.make_fake_host(H, A, C, oracle=True)
  batch = make_batch()
  p = dict(oracle.init(jax.random.key(1)), oracle=batch["actions"])
  out = losses.vanilla_loss(oracle, p, batch, jax.random.key(2), K=K, beta=0.0)
  assert float(out.metrics["l_fm"]) < 1e-9
  out = losses.streaming_loss(oracle, p, batch, jax.random.key(3), K=K, beta=0.0)
  assert float(out.metrics["l_act"]) < 1e-9 and float(out.metrics["readout_mse"]) < 1e-9


def test_lambda_ne_weights_and_mask_pool_known_errors_per_position():
  # Oracle readout = A + delta, so the error at (b, p) is sum_a delta(b, p, a)^2 at every boundary.
  oracle = testing.make_fake_host(H, A, C, oracle=True)
  batch = make_batch(seed=4)
  delta = np.random.default_rng(5).normal(size=(B, H, A)).astype(np.float32)
  p = dict(oracle.init(jax.random.key(1)), oracle=batch["actions"] + delta)
  out = losses.streaming_loss(oracle, p, batch, jax.random.key(0), K=K, lambda_ne=0.25, beta=0.0)
  err = (delta ** 2).sum(-1)
  mask = np.asarray(batch["mask"])
  num = den = num_exec = den_exec = 0.0
  for j in range(K):
    for b in range(B):
      for q in range(H):
        own = j * G <= q < (j + 1) * G
        w = mask[b, q] * (1.0 if own else 0.25)
        num, den = num + w * err[b, q], den + w
        num_exec += mask[b, q] * own * err[b, q]
        den_exec += mask[b, q] * own
  np.testing.assert_allclose(float(out.metrics["l_act"]), num / (A * den), rtol=1e-5)
  np.testing.assert_allclose(float(out.metrics["readout_mse"]), num_exec / (A * den_exec), rtol=1e-5)


def test_no_gradient_flows_through_the_buffer_between_boundaries(host, params):
  batch = make_batch()
  x0 = jax.random.normal(jax.random.key(7), (B, H, A))

  def later(x0, detach):  # boundaries j >= 1 see x0 only through the buffer
    return jnp.sum(losses.streaming_terms(host, params, batch, x0, K=K, detach=detach).sq[1:])

  def first(x0):
    return jnp.sum(losses.streaming_terms(host, params, batch, x0, K=K).sq[0])

  assert float(jnp.max(jnp.abs(jax.grad(later)(x0, True)))) == 0.0
  assert float(jnp.max(jnp.abs(jax.grad(later)(x0, False)))) > 1e-4  # the test can fail
  assert float(jnp.max(jnp.abs(jax.grad(first)(x0)))) > 1e-4


def test_act_loss_alone_trains_predictor_and_z_head_but_not_encoder(host, params):
  batch = make_batch()
  grads = jax.grad(lambda p: losses.streaming_loss(host, p, batch, jax.random.key(1), K=K,
                                                   beta=0.0).loss)(params)
  norm = lambda t: float(sum(jnp.sum(jnp.abs(x)) for x in jax.tree.leaves(t)))
  assert norm(grads["predictor"]) > 1e-5
  assert norm(grads["backbone"]["w_z"]) > 1e-5
  assert norm(grads["expert"]) > 1e-5
  assert norm(grads["encoder"]) == 0.0
  assert norm(grads["latent"]) == 0.0  # q is a frozen target


def test_latent_teacher_gets_no_gradient_from_its_own_loss(host, params):
  """L_z's target q is detached in the loss itself, not only frozen by the optimiser's mask."""
  batch = make_batch()
  for fn in (losses.streaming_loss, losses.vanilla_loss):
    g = jax.grad(lambda p: fn(host, p, batch, jax.random.key(1), K=K, beta=1.0).loss)(params)
    assert float(sum(jnp.abs(x).sum() for x in jax.tree.leaves(g["latent"]))) == 0.0, fn.__name__


def test_future_loss_is_mean_mse_of_self_prediction_against_next_boundary(host, params):
  batch = make_batch()
  t = losses.streaming_terms(host, params, batch, jnp.zeros((B, H, A)), K=K)
  e, z = host.plan(params, losses.boundary_obs(batch, 0), batch["tokens"])
  for j in range(K):
    h_j = host.encode(params, losses.boundary_obs(batch, j))
    h_n = host.encode(params, losses.boundary_obs(batch, j + 1))
    want = jnp.mean((host.predict(params, h_j, z) - h_n) ** 2)
    np.testing.assert_allclose(float(t.l_f[j]), float(want), rtol=1e-5)


def test_held_refresh_reads_out_as_if_every_boundary_showed_frame_zero(host, params):
  batch = make_batch(seed=6)
  held = dict(batch, images=jnp.repeat(batch["images"][:, :1], K + 1, axis=1),
              proprio=jnp.repeat(batch["proprio"][:, :1], K + 1, axis=1))
  x0 = jax.random.normal(jax.random.key(8), (B, H, A))
  stale = losses.streaming_terms(host, params, batch, x0, K=K, refresh=False)
  np.testing.assert_allclose(stale.sq, losses.streaming_terms(host, params, held, x0, K=K).sq,
                             rtol=1e-5, atol=1e-6)
  fresh = losses.streaming_terms(host, params, batch, x0, K=K)
  np.testing.assert_allclose(stale.sq[0], fresh.sq[0], rtol=1e-6)
  assert float(jnp.min(jnp.abs(stale.sq[1:] - fresh.sq[1:]).max(-1))) > 1e-6
  np.testing.assert_allclose(stale.l_f[0], fresh.l_f[0], rtol=1e-6)  # l_f still targets h_{j+1}


@pytest.mark.parametrize("part", ["h", "f_hat"])
def test_refresh_only_training_feeds_each_half_its_own_frame(host, params, part):
  """The readout under refresh_only equals a hand-written boundary loop with the halves split."""
  from sjax.schedules import flow  # pylint: disable=g-import-not-at-top
  batch = make_batch(seed=9)
  x0 = jax.random.normal(jax.random.key(10), (B, H, A))
  t = losses.streaming_terms(host, params, batch, x0, K=K, refresh_only=part)
  e, z = host.plan(params, losses.boundary_obs(batch, 0), batch["tokens"])
  h = [host.encode(params, losses.boundary_obs(batch, j)) for j in range(K + 1)]
  x, tau = x0, 0.0
  for j in range(K):
    h_exp, h_pred = (h[j], h[0]) if part == "h" else (h[0], h[j])
    f_hat = host.predict(params, h_pred, z)
    v = host.velocity(params, x, jnp.full((B,), tau), h_exp, f_hat, e)
    want = jnp.sum(jnp.square(flow.readout(x, v, jnp.float32(tau)) - batch["actions"]), -1)
    np.testing.assert_allclose(t.sq[j], want, rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(t.l_f[j], jnp.mean(jnp.square(f_hat - h[j + 1])), rtol=1e-5)
    x, tau = flow.euler_step(x, v, 1.0 / K), tau + 1.0 / K
  fresh = losses.streaming_terms(host, params, batch, x0, K=K)
  assert float(jnp.abs(t.sq[1:] - fresh.sq[1:]).max()) > 1e-6  # the split is not Algorithm 1
  with pytest.raises(ValueError, match="refresh_only"):
    losses.streaming_terms(host, params, batch, x0, K=K, refresh_only=part, refresh=False)
  with pytest.raises(ValueError, match="streaming-objective"):
    losses.objective_loss("vanilla", host, params, batch, jax.random.key(0), K=K, refresh_only=part)


def test_staircase_first_readout_is_the_one_step_vanilla_chunk_and_n_steps_is_euler(host, params):
  batch = make_batch(seed=7)
  x0 = jax.random.normal(jax.random.key(9), (B, H, A))
  one = losses.vanilla_chunk(host, params, batch, x0, n_steps=1)
  sq0 = losses.streaming_terms(host, params, batch, x0, K=K).sq[0]
  np.testing.assert_allclose(sq0, jnp.sum((one - batch["actions"]) ** 2, -1), rtol=1e-5, atol=1e-6)
  e, z = host.plan(params, losses.boundary_obs(batch, 0), batch["tokens"])
  h0 = host.encode(params, losses.boundary_obs(batch, 0))
  f_hat, x = host.predict(params, h0, z), x0
  for i in range(4):  # hand-written Euler loop, tau = i / 4
    x = x + 0.25 * host.velocity(params, x, jnp.full((B,), i / 4), h0, f_hat, e)
  np.testing.assert_allclose(losses.vanilla_chunk(host, params, batch, x0, n_steps=4), x, rtol=1e-5,
                             atol=1e-6)


def test_total_is_act_plus_beta_times_future_and_latent(host, params):
  out = losses.streaming_loss(host, params, make_batch(), jax.random.key(2), K=K, beta=0.1)
  m = out.metrics
  assert float(m["l_z"]) > 0.0
  np.testing.assert_allclose(float(m["loss"]), float(m["l_act"] + 0.1 * (m["l_f"] + m["l_z"])),
                             rtol=1e-6)


def test_vanilla_loss_ignores_masked_positions(host, params):
  batch = make_batch()
  noisy = dict(batch, actions=batch["actions"] + 100.0 * (1.0 - batch["mask"])[..., None])
  a = losses.vanilla_loss(host, params, batch, jax.random.key(3), K=K).metrics["l_fm"]
  b = losses.vanilla_loss(host, params, noisy, jax.random.key(3), K=K).metrics["l_fm"]
  np.testing.assert_allclose(float(a), float(b), rtol=1e-5)


def test_tau_distribution_stays_inside_the_open_data_end():
  tau = np.asarray(losses.sample_tau(jax.random.key(0), (20000,)))
  assert tau.min() >= 0.0 and tau.max() <= 1.0 - losses.TAU_EPS + 1e-6
  assert np.mean(tau < 0.5) > 0.6  # the pi0 density favours noisy times


def test_bad_batch_shape_is_rejected_before_tracing(host, params):
  batch = make_batch()
  bad = dict(batch, mask=batch["mask"][:, :5])
  with pytest.raises(AssertionError, match="mask|shape"):
    losses.streaming_loss(host, params, bad, jax.random.key(0), K=K)


def test_real_host_act_loss_reaches_predictor_and_z_head_but_not_encoder():
  from sjax import config as config_lib  # pylint: disable=g-import-not-at-top
  from sjax import models  # pylint: disable=g-import-not-at-top
  cfg = config_lib.get_preset("tiny", H=H, K=K, G=G, expert_layers=1)
  real = models.make_host(cfg)
  # Zero-initialised output layers (adaLN-zero, the predictor's residual head) block every input
  # gradient at exact init, so jitter all weights: the test is about which paths exist.
  p = real.init(jax.random.key(0))
  leaves, tree = jax.tree.flatten(p)
  keys = jax.random.split(jax.random.key(9), len(leaves))
  p = jax.tree.unflatten(tree, [x + 0.05 * jax.random.normal(k, x.shape) for x, k in zip(leaves, keys)])
  rng = np.random.default_rng(0)
  batch = dict(make_batch(), images=jnp.asarray(
      rng.integers(0, 255, (B, K + 1, cfg.num_cameras, cfg.image_size, cfg.image_size, 3)), jnp.uint8))
  grads = jax.jit(jax.grad(lambda q: losses.streaming_loss(real, q, batch, jax.random.key(1), K=K,
                                                           beta=0.0).loss))(p)
  norm = lambda t: float(sum(jnp.sum(jnp.abs(x)) for x in jax.tree.leaves(t)))
  assert norm(grads["predictor"]) > 0.0 and norm(grads["heads"]["z"]) > 0.0
  assert norm(grads["encoder"]) == 0.0 and norm(grads["latent"]) == 0.0
