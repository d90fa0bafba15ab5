"""Real-time chunking (RTC, Black et al. 2025) and async vanilla: siblings of the vanilla schedule.

  schedule = make_rtc_schedule(host, cfg, n_steps=None, h_exec=s, delay=d, beta=5.0, guided=True)
  carry = schedule.init(params, obs, tokens, key)
  carry, chunk (B, H, A), info = schedule.step(params, carry, obs)

Both plan a whole chunk on every call (emit = H; calls_per_chunk = 1) and are meant for an
asynchronous executor (sjax.latency): inference starts every s = h_exec control steps and takes d
steps, during which the robot keeps executing the previous chunk; of each new chunk, positions
[d, s + d) execute (the first d are in the past once inference is done). So the previous chunk's
positions [s, H) line up with the new chunk's [0, H - s): Y[k] = prev[k + s].

RTC steers each Euler step toward Y by inpainting (the paper's Algorithm 1, in our flow convention,
tau = 0 noise, 1 data, which is also the RTC paper's):
  A_hat = x + (1 - tau) v(x)                       one-step readout (flow.readout)
  g     = J^T [W * (Y - A_hat)],  J = dA_hat / dx  via jax.vjp through the expert
  x    <- x + dtau (v + min(beta, (1 - tau) / (tau r^2)) g),  r^2 = (1 - tau)^2 / (tau^2 + (1 - tau)^2)
W is the soft prefix mask: 1 on the d frozen positions, c (e^c - 1) / (e - 1) with
c = (H - s - k) / (H - s - d + 1) over the rest of the overlap d <= k < H - s, 0 after.
async vanilla (guided=False) is the same sampler without guidance: lerobot-style async inference.

Departure from the RTC paper: with d = 0 we do not guide at all (the paper keeps the soft-masked
overlap). With no delay nothing is committed while the model runs, so RTC is plain vanilla there,
which is what lets `latency=none` runs reproduce the synchronous baseline exactly.
"""

from __future__ import annotations

from typing import Any

import flax.struct
import jax
import jax.numpy as jnp
import numpy as np

from sjax.config import ModelConfig
from sjax.models.hosts import Host, check_obs
from sjax.schedules import flow
from sjax.schedules.samplers import Schedule, chunk_noise, example_keys, vanilla_steps

RTC_SCHEDULES = ("async_vanilla", "rtc")
BETA = 5.0  # the RTC paper's maximum guidance weight


@flax.struct.dataclass
class RTCCarry:
  """tokens (B, L) or Prefix; key uint32 (B, 2); prev f32 (B, H, A) the last chunk (model space);
  has_prev bool (B,) False until the first chunk exists (no guidance on the first call)."""
  tokens: Any
  key: jax.Array
  prev: jax.Array
  has_prev: jax.Array


def prefix_weights(H: int, h_exec: int, delay: int) -> np.ndarray:
  """RTC's soft mask W f32 (H,) over the new chunk's positions (module docstring).

  1 on [0, delay), exponentially decaying on [delay, H - h_exec), 0 on [H - h_exec, H).
  """
  if not 0 <= delay <= h_exec or h_exec + delay > H:
    raise ValueError(f"prefix_weights: need 0 <= delay={delay} <= h_exec={h_exec} and "
                     f"h_exec + delay <= H={H}")
  k = np.arange(H, dtype=np.float64)
  overlap = H - h_exec
  c = (overlap - k) / (overlap - delay + 1)
  w = np.where(k < delay, 1.0, np.where(k < overlap, c * np.expm1(c) / np.expm1(1.0), 0.0))
  return w.astype(np.float32)


def guidance_weight(tau: jax.Array, beta: float) -> jax.Array:
  """min(beta, (1 - tau) / (tau r_tau^2)) = min(beta, (tau^2 + (1 - tau)^2) / (tau (1 - tau)))."""
  tau = jnp.asarray(tau, jnp.float32)
  num = jnp.square(tau) + jnp.square(1.0 - tau)
  den = tau * (1.0 - tau)
  return jnp.where(den > 0, jnp.minimum(beta, num / jnp.where(den > 0, den, 1.0)), beta)


def guided_denoise(host: Host, params, eps, grid, h, f_hat, e, target, weights, beta: float):
  """n Euler steps from eps with RTC guidance toward target.

  eps, target f32 (B, H, A); weights f32 (B, H) (0 rows: unguided up to the vjp's rounding);
  grid f32 (n,) start times. Returns x f32 (B, H, A) at tau = 1.
  """
  dtau = 1.0 / grid.shape[0]

  def body(x, tau):
    taus = jnp.full(x.shape[:1], tau)

    def readout(x_):
      v_ = host.velocity(params, x_, taus, h, f_hat, e)
      return flow.readout(x_, v_, taus), v_

    a_hat, vjp, v = jax.vjp(readout, x, has_aux=True)
    (g,) = vjp(weights[..., None] * (target - a_hat))
    return flow.euler_step(x, v + guidance_weight(tau, beta) * g, dtau), None

  return jax.lax.scan(body, eps, grid)[0]


def make_rtc_schedule(host: Host, cfg: ModelConfig, *, n_steps: int | None = None, h_exec: int | None = None,
                      delay: int = 0, beta: float = BETA, guided: bool = True) -> Schedule:
  """RTC (guided=True) or async vanilla (guided=False) over `host`; checked before tracing.

  Args:
    n_steps: Euler steps per chunk (default K, as vanilla's: samplers.vanilla_steps).
    h_exec: s, control steps between inference starts (default H - delay); delay <= s <= H - delay.
    delay: d, inference latency in control steps (the frozen prefix length); static.
    beta: maximum guidance weight (RTC paper: 5).
    guided: False gives async vanilla (the same sampler, no inpainting).
  Returns:
    A Schedule with emit = H: step(params, carry, obs) -> (carry, chunk f32 (B, H, A), info) with
    info = {"did_plan": True (B,), "expert_calls": n_steps (B,), "delta": 0 (B,)}.
  """
  name = "rtc" if guided else "async_vanilla"
  H, A = cfg.H, cfg.action_dim
  delay = int(delay)
  h_exec = H - delay if h_exec is None else int(h_exec)
  n_steps = vanilla_steps(cfg, n_steps)
  if n_steps < 1:
    raise ValueError(f"{name}: n_steps={n_steps} must be >= 1")
  if delay < 0:
    raise ValueError(f"{name}: delay={delay} control steps must be >= 0")
  if not delay <= h_exec <= H - delay or h_exec < 1:
    raise ValueError(f"{name}: --h_exec={h_exec} must be in [max(1, delay), H - delay] = "
                     f"[{max(1, delay)}, {H - delay}] for delay={delay} steps and H={H}")
  if not beta >= 0:
    raise ValueError(f"{name}: beta={beta} must be >= 0")
  grid = flow.tau_grid(n_steps)
  w_static = jnp.asarray(prefix_weights(H, h_exec, delay))
  guide = guided and delay > 0  # d = 0: nothing is committed, so RTC is vanilla (module docstring)

  def init(params, obs, tokens, key):
    del params
    check_obs(cfg, obs)
    b = obs["proprio"].shape[0]
    return RTCCarry(tokens=tokens, key=example_keys(key, b), prev=jnp.zeros((b, H, A), jnp.float32),
                    has_prev=jnp.zeros((b,), bool))

  def begin(params, carry, obs, plan_out):
    keys, eps = chunk_noise(carry.key, H, A)
    e, z = plan_out
    h = host.encode(params, obs)
    f_hat = host.predict(params, h, z)
    if guide:
      target = jnp.concatenate([carry.prev[:, h_exec:], jnp.zeros_like(carry.prev[:, :h_exec])], 1)
      weights = w_static[None] * carry.has_prev[:, None].astype(jnp.float32)
      x = guided_denoise(host, params, eps, grid, h, f_hat, e, target, weights, beta)
    else:
      def body(x, tau):
        v = host.velocity(params, x, jnp.full(x.shape[:1], tau), h, f_hat, e)
        return flow.euler_step(x, v, 1.0 / n_steps), None
      x = jax.lax.scan(body, eps, grid)[0]
    b = x.shape[0]
    info = {"did_plan": jnp.ones((b,), bool), "expert_calls": jnp.full((b,), n_steps, jnp.int32),
            "delta": jnp.zeros((b,), jnp.float32)}
    return RTCCarry(tokens=carry.tokens, key=keys, prev=x, has_prev=jnp.ones((b,), bool)), x, info

  def step(params, carry, obs):
    return begin(params, carry, obs, host.plan(params, obs, carry.tokens))

  def proceed(params, carry, obs):
    raise ValueError(f"{name} plans on every call: call begin (chunk_start is always True)")

  return Schedule(name, init, step, H, 1, h_exec, begin, proceed,
                  lambda c: jnp.ones(c.has_prev.shape, bool))
