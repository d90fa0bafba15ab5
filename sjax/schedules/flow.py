"""Flow-matching algebra shared by every sampler and loss (DESIGN.md section 3).

tau = 0 is noise, tau = 1 is data. x_tau = (1 - tau) eps + tau A; target velocity u = A - eps;
Euler step x <- x + dtau v; readout A_hat = x + (1 - tau) v, which equals A from any tau when v
is the exact velocity. tau is per example, shape (B,); x, v, A, eps are (B, H, A).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp


def _b(tau: jax.Array, like: jax.Array) -> jax.Array:
  """Broadcasts tau (B,) against (B, ...)."""
  return jnp.reshape(tau, tau.shape + (1,) * (like.ndim - tau.ndim)).astype(like.dtype)


def tau_grid(n: int) -> jax.Array:
  """The n Euler start times of a uniform schedule: f32 (n,) = [0, 1/n, ..., (n-1)/n]."""
  if n < 1:
    raise ValueError(f"tau_grid: the number of steps must be >= 1, got {n}")
  return jnp.arange(n, dtype=jnp.float32) / n


def interpolate(eps: jax.Array, actions: jax.Array, tau: jax.Array) -> jax.Array:
  """x_tau = (1 - tau) eps + tau A. eps, actions (B, H, A), tau (B,) -> (B, H, A)."""
  t = _b(tau, actions)
  return (1.0 - t) * eps + t * actions


def target_velocity(eps: jax.Array, actions: jax.Array) -> jax.Array:
  """u = A - eps, the velocity of the straight path; (B, H, A)."""
  return actions - eps


def euler_step(x: jax.Array, v: jax.Array, dtau: float | jax.Array) -> jax.Array:
  """x + dtau v (dtau a scalar or (B,))."""
  dtau = jnp.asarray(dtau, x.dtype)
  return x + (_b(dtau, x) if dtau.ndim else dtau) * v


def readout(x: jax.Array, v: jax.Array, tau: jax.Array) -> jax.Array:
  """A_hat = x + (1 - tau) v: the one-step extrapolation to tau = 1; (B, H, A)."""
  return x + (1.0 - _b(tau, x)) * v
