"""The two training objectives, written against the host protocol only (DESIGN.md section 3).

Flow time: tau = 0 is noise, tau = 1 is data; x_tau = (1 - tau) eps + tau A, u = A - eps; readout
A_hat = x + (1 - tau) v.

- Vanilla: flow matching on the chunk, conditioned on the window's first observation only.
- Streaming (the paper's Sec. 3.4, Eq. 3): the deployment schedule unrolled over the K boundaries
  with the buffer detached between them, all K expert graphs differentiated in one backward pass.

Batches are the dicts of sjax.train.data.WindowSampler:
  images uint8 (B, K+1, C, R, R, 3), proprio f32 (B, K+1, P), actions f32 (B, H, A),
  mask f32 (B, H), tokens int32 (B, L).
"""

from __future__ import annotations

from typing import Any, NamedTuple

import chex
import jax
import jax.numpy as jnp

from sjax.schedules import flow
from sjax.schedules.samplers import REFRESH_PARTS

LAMBDA_NE = 0.25
BETA = 0.1
# pi0's flow-time density, mapped to our convention (their t = 1 is noise): tau = 1 - t with
# t ~ 0.999 Beta(1.5, 1) + 0.001, so noisy times are sampled more often and tau < 1 always.
TAU_BETA_A, TAU_BETA_B, TAU_EPS = 1.5, 1.0, 1e-3


class LossOut(NamedTuple):
  loss: jax.Array  # f32 [] the optimised total
  metrics: dict[str, jax.Array]  # f32 [] each


def check_batch(batch: dict[str, Any], *, H: int, K: int) -> None:
  """Shape checks where data enters a loss (chex raises naming the field)."""
  B = batch["actions"].shape[0]
  chex.assert_rank(batch["images"], 6)
  chex.assert_shape(batch["images"], (B, K + 1, None, None, None, 3))
  chex.assert_shape(batch["proprio"], (B, K + 1, None))
  chex.assert_shape(batch["actions"], (B, H, None))
  chex.assert_shape(batch["mask"], (B, H))
  chex.assert_rank(batch["tokens"], 2)


def boundary_obs(batch: dict[str, Any], j: int) -> dict[str, jax.Array]:
  return {"images": batch["images"][:, j], "proprio": batch["proprio"][:, j]}


def encode_boundaries(host, params, batch: dict[str, Any]) -> jax.Array:
  """h for all K+1 boundaries in one encoder call: (B, K+1, N_h, d_h), detached (E is frozen)."""
  images, proprio = batch["images"], batch["proprio"]
  B, K1 = images.shape[:2]
  flat = {"images": images.reshape((B * K1,) + images.shape[2:]),
          "proprio": proprio.reshape((B * K1,) + proprio.shape[2:])}
  h = host.encode(params, flat)
  return jax.lax.stop_gradient(h.reshape((B, K1) + h.shape[1:]))


def sample_tau(key: jax.Array, shape) -> jax.Array:
  """tau in [0, 0.999] from the pi0 density (see TAU_BETA_*)."""
  t = jax.random.beta(key, TAU_BETA_A, TAU_BETA_B, shape)
  return 1.0 - (TAU_EPS + (1.0 - TAU_EPS) * t)


def _latent_loss(host, params, h_all: jax.Array, z: jax.Array) -> jax.Array:
  if not getattr(host, "has_latent_teacher", False):
    return jnp.zeros((), jnp.float32)
  z_target = jax.lax.stop_gradient(host.latent_target(params, h_all))
  return jnp.mean(jnp.square(z - z_target))


def vanilla_loss(host, params, batch: dict[str, Any], key: jax.Array, *, K: int,
                 beta: float = BETA) -> LossOut:
  """Flow matching on the whole chunk from boundary 0: ||v - (A - eps)||^2 under the mask.

  f_hat = g(h_0, z) stays attached (the vanilla expert reads it too); L_f needs the future
  boundaries, which vanilla does not see, so only L_z is added: L = L_fm + beta L_z.
  """
  A, mask = batch["actions"], batch["mask"]
  H = A.shape[1]
  check_batch(batch, H=H, K=K)
  B, _, d_a = A.shape
  k_eps, k_tau = jax.random.split(key)
  obs0 = boundary_obs(batch, 0)
  e, z = host.plan(params, obs0, batch["tokens"])
  # Only q's target (L_z) needs the later boundaries; without a teacher encode boundary 0 alone.
  teacher = getattr(host, "has_latent_teacher", False)
  h_all = encode_boundaries(host, params, batch if teacher else {
      "images": batch["images"][:, :1], "proprio": batch["proprio"][:, :1]})
  h0 = h_all[:, 0]
  f_hat = host.predict(params, h0, z)
  eps = jax.random.normal(k_eps, A.shape, A.dtype)
  tau = sample_tau(k_tau, (B,))
  x = flow.interpolate(eps, A, tau)
  v = host.velocity(params, x, tau, h0, f_hat, e).astype(jnp.float32)
  sq = jnp.sum(jnp.square(v - flow.target_velocity(eps, A)), axis=-1)  # (B, H)
  l_fm = jnp.sum(sq * mask) / (d_a * jnp.maximum(jnp.sum(mask), 1.0))
  l_z = _latent_loss(host, params, h_all, z)
  loss = l_fm + beta * l_z
  return LossOut(loss, {"loss": loss, "l_fm": l_fm, "l_z": l_z})


def subchunk_weights(H: int, K: int, lambda_ne: float = LAMBDA_NE) -> jax.Array:
  """w_j(p) before the mask: 1 where p lies in sub-chunk j, lambda_ne elsewhere. f32 (K, H)."""
  G = H // K
  own = (jnp.arange(H)[None, :] // G) == jnp.arange(K)[:, None]
  return jnp.where(own, 1.0, lambda_ne).astype(jnp.float32)


class StreamingTerms(NamedTuple):
  sq: jax.Array  # f32 (K, B, H): ||A_hat_j^full(p) - A(p)||^2 summed over action dims
  l_f: jax.Array  # f32 (K,): MSE(g(h_j, z), h_{j+1})
  z: jax.Array  # f32 (B, d_z)
  h_all: jax.Array  # f32 (B, K+1, N_h, d_h)


def streaming_terms(host, params, batch: dict[str, Any], x0: jax.Array, *, K: int,
                    detach: bool = True, unroll: bool = False, refresh: bool = True,
                    refresh_only: str | None = None) -> StreamingTerms:
  """Unrolls Algorithm 1 over one window from the initial buffer x0 (B, H, A) at tau = 0.

  detach=False removes the stop_gradient on the buffer; it exists only so tests can show that the
  detached version really cuts the gradient path between boundaries. unroll=True unrolls the K
  boundaries (same values; used for FLOP counting, as XLA's cost analysis counts a loop body once).
  refresh=False conditions every boundary on h_0 (the schedules' refresh ablation; l_f still
  targets the real h_{j+1}): experiments.refresh_probe compares the two readouts.
  refresh_only="h" | "f_hat" refreshes one half, as make_schedule(refresh_only=...) does: the
  expert's h_j with f_hat = g(h_0, z), or f_hat_j = g(h_j, z) with the expert on h_0.
  """
  A = batch["actions"]
  B, H, _ = A.shape
  e, z = host.plan(params, boundary_obs(batch, 0), batch["tokens"])
  h_all = encode_boundaries(host, params, batch)
  h_seq = jnp.moveaxis(h_all, 1, 0)  # (K+1, B, N_h, d_h)

  def boundary(carry, hs):
    x, tau = carry
    h_exp, h_pred, h_next = hs
    f_hat = host.predict(params, h_pred, z)  # self-predicted, attached: L_act trains g and z
    v = host.velocity(params, x, jnp.full((B,), tau), h_exp, f_hat, e).astype(jnp.float32)
    a_full = flow.readout(x, v, tau)
    sq = jnp.sum(jnp.square(a_full - A), axis=-1)
    l_f = jnp.mean(jnp.square(f_hat.astype(jnp.float32) - h_next))
    x = flow.euler_step(x, v, 1.0 / K)
    if detach:
      x = jax.lax.stop_gradient(x)
    return (x, tau + 1.0 / K), (sq, l_f)

  if refresh_only is not None and (refresh_only not in REFRESH_PARTS or not refresh):
    raise ValueError(f"refresh_only={refresh_only!r} must be one of {REFRESH_PARTS}, with refresh on")
  held = jnp.broadcast_to(h_seq[:1], h_seq[:-1].shape)
  h_in = h_seq[:-1] if refresh else held
  h_exp = held if refresh_only == "f_hat" else h_in
  h_pred = held if refresh_only == "h" else h_in
  _, (sq, l_f) = jax.lax.scan(boundary, (x0, jnp.float32(0.0)), (h_exp, h_pred, h_seq[1:]),
                              unroll=bool(unroll))
  return StreamingTerms(sq=sq, l_f=l_f, z=z, h_all=h_all)


def streaming_loss(host, params, batch: dict[str, Any], key: jax.Array, *, K: int,
                   lambda_ne: float = LAMBDA_NE, beta: float = BETA, unroll: bool = False,
                   refresh_only: str | None = None) -> LossOut:
  """The paper's Eq. 3: L = L_act + beta (L_f + L_z), one backward pass through the K boundaries.

  L_act = sum_{j,p} w_j(p) ||A_hat_j^full(p) - A(p)||^2 / (d_a sum_{j,p} w_j(p)), pooled over the
  batch, with w_j(p) = mask(p) (1 on sub-chunk j, lambda_ne elsewhere). refresh_only: train the
  streaming_terms variant that refreshes one half of the conditioning (None: Algorithm 1).
  """
  A, mask = batch["actions"], batch["mask"]
  B, H, d_a = A.shape
  check_batch(batch, H=H, K=K)
  x0 = jax.random.normal(key, A.shape, jnp.float32)
  t = streaming_terms(host, params, batch, x0, K=K, unroll=unroll, refresh_only=refresh_only)
  w = subchunk_weights(H, K, lambda_ne)[:, None, :] * mask[None]  # (K, B, H)
  l_act = jnp.sum(w * t.sq) / (d_a * jnp.maximum(jnp.sum(w), 1e-8))
  l_f = jnp.mean(t.l_f)
  l_z = _latent_loss(host, params, t.h_all, t.z)
  loss = l_act + beta * (l_f + l_z)
  # The executed-actions error (weight 0 off the emitted sub-chunk) is what the controller sees.
  w_exec = subchunk_weights(H, K, 0.0)[:, None, :] * mask[None]
  exec_mse = jnp.sum(w_exec * t.sq) / (d_a * jnp.maximum(jnp.sum(w_exec), 1e-8))
  return LossOut(loss, {"loss": loss, "l_act": l_act, "l_f": l_f, "l_z": l_z,
                        "readout_mse": jax.lax.stop_gradient(exec_mse)})


def vanilla_chunk(host, params, batch: dict[str, Any], x0: jax.Array, *, n_steps: int) -> jax.Array:
  """The chunk vanilla inference emits: n Euler steps from x0 (B, H, A) on boundary 0. f32 (B, H, A).

  With n_steps = 1 this is x0 + v(x0, 0), which is also the staircase's readout at boundary 0 from
  the same x0 (streaming_terms(...).sq[0]): a staircase chunk's first sub-chunk is a one-pass sample.
  """
  B = x0.shape[0]
  e, z = host.plan(params, boundary_obs(batch, 0), batch["tokens"])
  h0 = host.encode(params, boundary_obs(batch, 0))
  f_hat = host.predict(params, h0, z)

  def euler(x, i):
    tau = i / n_steps
    v = host.velocity(params, x, jnp.full((B,), tau), h0, f_hat, e).astype(jnp.float32)
    return flow.euler_step(x, v, 1.0 / n_steps), None

  x, _ = jax.lax.scan(euler, x0.astype(jnp.float32), jnp.arange(n_steps, dtype=jnp.float32))
  return x


def vanilla_readout_mse(host, params, batch: dict[str, Any], key: jax.Array, *, K: int,
                        n_steps: int | None = None) -> jax.Array:
  """Masked MSE of the chunk after n Euler steps from noise (what vanilla inference emits; default
  K, vanilla's default steps). f32 []."""
  A, mask = batch["actions"], batch["mask"]
  d_a = A.shape[-1]
  x = vanilla_chunk(host, params, batch, jax.random.normal(key, A.shape, jnp.float32),
                    n_steps=K if n_steps is None else n_steps)
  sq = jnp.sum(jnp.square(x - A), axis=-1)
  return jnp.sum(sq * mask) / (d_a * jnp.maximum(jnp.sum(mask), 1.0))


OBJECTIVES = ("staircase", "vanilla")


def objective_loss(objective: str, host, params, batch, key, *, K: int,
                   unroll: bool = False, refresh_only: str | None = None) -> LossOut:
  """Dispatches on the objective name (the --schedule flag of experiments.train)."""
  if objective == "staircase":
    return streaming_loss(host, params, batch, key, K=K, unroll=unroll, refresh_only=refresh_only)
  if refresh_only is not None:
    raise ValueError(f"refresh_only={refresh_only!r} is a streaming-objective setting, not {objective!r}'s")
  if objective == "vanilla":
    return vanilla_loss(host, params, batch, key, K=K)
  raise ValueError(f"unknown objective {objective!r}; expected one of {OBJECTIVES}")


def validation_metric(objective: str, host, params, batch, key, *, K: int,
                      refresh_only: str | None = None) -> dict[str, jax.Array]:
  """The readout error of the objective's own inference schedule (lower is better), plus its loss.

  Staircase: the emitted sub-chunks' error along Algorithm 1 (teacher-forced boundary frames);
  vanilla: the chunk after K Euler steps (vanilla inference's default). Both are MSE in normalised
  action units, so comparable.
  """
  k_loss, k_read = jax.random.split(key)
  out = objective_loss(objective, host, params, batch, k_loss, K=K, refresh_only=refresh_only)
  if objective == "staircase":
    readout = out.metrics["readout_mse"]
  else:
    readout = vanilla_readout_mse(host, params, batch, k_read, K=K)
  return {"val_loss": out.loss, "val_readout_mse": readout}
