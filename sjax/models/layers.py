"""Shared building blocks: image preprocessing, patchify, attention, a scanned transformer stack.

Layer stacks keep every weight stacked along a leading layer axis and run one `lax.scan` over it,
so a 32-layer tower is one compiled loop body (few kernel launches per layer: fused qkv, one
attention, one MLP) rather than 32 copies; `unroll` trades compile time for loop overhead.
"""

from __future__ import annotations

from typing import Any

import flax.linen as nn
import jax
import jax.numpy as jnp

# ImageNet statistics: a fixed, documented normalisation (no per-dataset state to carry around).
_MEAN = jnp.array([0.485, 0.456, 0.406], jnp.float32)
_STD = jnp.array([0.229, 0.224, 0.225], jnp.float32)


def preprocess_images(images: jax.Array, dtype: Any = jnp.float32) -> jax.Array:
  """uint8 (B, C, R, R, 3) camera frames -> normalised float (B, C, R, R, 3).

  Float input is taken to be in [0, 1] already (e.g. a rendered frame before quantisation).
  """
  x = images.astype(jnp.float32)
  if images.dtype == jnp.uint8:
    x = x / 255.0
  return ((x - _MEAN) / _STD).astype(dtype)


def patchify(images: jax.Array, patch: int) -> jax.Array:
  """(B, C, R, R, 3) -> (B, C, (R // patch) ** 2, patch * patch * 3), row-major patches."""
  b, c, r, _, ch = images.shape
  n = r // patch
  x = images.reshape(b, c, n, patch, n, patch, ch).transpose(0, 1, 2, 4, 3, 5, 6)
  return x.reshape(b, c, n * n, patch * patch * ch)


def layer_norm(x: jax.Array, scale: jax.Array, bias: jax.Array, eps: float = 1e-6) -> jax.Array:
  """LayerNorm over the last axis in float32, returned in x's dtype."""
  xf = x.astype(jnp.float32)
  mean = xf.mean(-1, keepdims=True)
  var = jnp.square(xf - mean).mean(-1, keepdims=True)
  y = (xf - mean) * jax.lax.rsqrt(var + eps)
  return (y * scale.astype(jnp.float32) + bias.astype(jnp.float32)).astype(x.dtype)


def attention(q: jax.Array, k: jax.Array, v: jax.Array, mask: jax.Array | None,
              implementation: str = "xla") -> jax.Array:
  """q (B, T, N, Dh), k/v (B, S, N, Dh), mask bool (B, T, S) or None -> (B, T, N, Dh).

  implementation "cudnn" is one fused kernel on an NVIDIA GPU (ModelConfig.attention).
  """
  if implementation == "cudnn" and jax.default_backend() != "gpu":
    raise ValueError(f"attention implementation 'cudnn' needs an NVIDIA GPU, not {jax.default_backend()!r}; "
                     "use ModelConfig.attention='xla'")
  return jax.nn.dot_product_attention(q, k, v, mask=None if mask is None else mask[:, None],
                                      implementation=implementation)


def sinusoidal(t: jax.Array, dim: int, max_period: float = 10_000.0) -> jax.Array:
  """Sinusoidal embedding of a scalar per example: t (B,) -> (B, dim)."""
  half = dim // 2
  freqs = jnp.exp(-jnp.log(max_period) * jnp.arange(half, dtype=jnp.float32) / half)
  angles = t.astype(jnp.float32)[:, None] * 1000.0 * freqs[None]  # tau in [0, 1] -> [0, 1000]
  return jnp.concatenate([jnp.cos(angles), jnp.sin(angles)], axis=-1)


def dense_init(scale: float = 1.0):
  """Fan-in scaled normal; for stacked (L, d_in, d_out) weights fan-in is d_in."""
  return nn.initializers.variance_scaling(scale, "fan_in", "truncated_normal")


class MLP(nn.Module):
  """Two-layer GELU MLP with hidden width `hidden`; output width = input width unless `out`."""
  hidden: int
  out: int | None = None
  dtype: Any = jnp.float32

  @nn.compact
  def __call__(self, x):
    y = nn.gelu(nn.Dense(self.hidden, dtype=self.dtype, name="up")(x), approximate=True)
    return nn.Dense(self.out or x.shape[-1], dtype=self.dtype, name="down")(y)


class TransformerStack(nn.Module):
  """`n_layers` pre-LN self-attention blocks, weights stacked, one lax.scan.

  __call__(x (B, T, D), mask bool (B, T, P + T), prefix_kv=None) -> (x (B, T, D), (k, v)) with
  k, v (n_layers, B, T, N, D // N): the keys and values of x's own tokens at every layer. With
  prefix_kv = (k_p, v_p), each (n_layers, B, P, N, D // N), x's queries also attend to the P
  prefix tokens (mask columns 0..P-1), which is how cached instruction states are reused.
  """
  n_layers: int
  heads: int
  mlp_hidden: int
  dtype: Any = jnp.float32
  unroll: int = 1
  attention: str = "xla"

  @nn.compact
  def __call__(self, x, mask, prefix_kv=None):
    d, n, hd = x.shape[-1], self.n_layers, x.shape[-1] // self.heads
    ones, zeros = nn.initializers.ones, nn.initializers.zeros
    p = {
        "ln1_s": self.param("ln1_scale", ones, (n, d)), "ln1_b": self.param("ln1_bias", zeros, (n, d)),
        "qkv": self.param("qkv", dense_init(), (n, d, 3 * d)),
        "qkv_b": self.param("qkv_bias", zeros, (n, 3 * d)),
        "out": self.param("out", dense_init(), (n, d, d)),
        "out_b": self.param("out_bias", zeros, (n, d)),
        "ln2_s": self.param("ln2_scale", ones, (n, d)), "ln2_b": self.param("ln2_bias", zeros, (n, d)),
        "up": self.param("up", dense_init(), (n, d, self.mlp_hidden)),
        "up_b": self.param("up_bias", zeros, (n, self.mlp_hidden)),
        "down": self.param("down", dense_init(), (n, self.mlp_hidden, d)),
        "down_b": self.param("down_bias", zeros, (n, d)),
    }
    p = jax.tree.map(lambda a: a.astype(self.dtype), p)
    x = x.astype(self.dtype)
    b, t = x.shape[:2]

    def body(x, layer):
      lp, pkv = layer
      y = layer_norm(x, lp["ln1_s"], lp["ln1_b"])
      qkv = (y @ lp["qkv"] + lp["qkv_b"]).reshape(b, t, 3, self.heads, hd)
      q, k, v = qkv[:, :, 0], qkv[:, :, 1], qkv[:, :, 2]
      ka, va = (k, v) if pkv is None else (jnp.concatenate([pkv[0], k], 1),
                                           jnp.concatenate([pkv[1], v], 1))
      o = attention(q, ka, va, mask, self.attention).reshape(b, t, d)
      x = x + o @ lp["out"] + lp["out_b"]
      y = layer_norm(x, lp["ln2_s"], lp["ln2_b"])
      x = x + nn.gelu(y @ lp["up"] + lp["up_b"], approximate=True) @ lp["down"] + lp["down_b"]
      return x, (k, v)

    return jax.lax.scan(body, x, (p, prefix_kv), unroll=min(self.unroll, n))


class PatchEmbed(nn.Module):
  """(B, C, R, R, 3) preprocessed images -> (B, C * n_patches, width) with position + camera ids."""
  patch: int
  width: int
  dtype: Any = jnp.float32

  @nn.compact
  def __call__(self, images):
    x = patchify(images, self.patch)  # (B, C, P, p*p*3)
    _, c, n, _ = x.shape
    x = nn.Dense(self.width, dtype=self.dtype, name="proj")(x)
    pos = self.param("pos", nn.initializers.normal(0.02), (n, self.width))
    cam = self.param("camera", nn.initializers.normal(0.02), (c, self.width))
    x = x + pos[None, None].astype(self.dtype) + cam[None, :, None].astype(self.dtype)
    return x.reshape(x.shape[0], c * n, self.width)
