"""The flow-matching DiT action expert v_theta(x, tau | h, f_hat, e).

Per layer: adaLN-zero on the tau embedding (shift/scale/gate for self-attention, cross-attention
and MLP), self-attention over the H action tokens, cross-attention to c = (h, f_hat, e). Built for
few kernel launches per Euler step, since at batch 1 the step is launch-bound rather than
bandwidth-bound: the adaLN modulation of all layers is one matmul, the cross-attention keys and
values of all layers are one einsum over the context, and the layers run in one lax.scan over
stacked weights with a fused qkv projection.
"""

from __future__ import annotations

from typing import Any

import flax.linen as nn
import jax
import jax.numpy as jnp

from sjax.models import layers

_N_MOD = 9  # (shift, scale, gate) x (self-attention, cross-attention, MLP)


class Expert(nn.Module):
  """x (B, H, A), tau (B,), h (B, N_h, d_h), f_hat (B, N_h, d_h), e (B, N_e, d_e) -> v f32 (B, H, A).

  `mask_zero_e`: rows of e that are exactly zero are padding, and the cross-attention does not see
  them (pi05, whose e holds the instruction's pad positions as zero rows).
  """
  H: int
  width: int
  n_layers: int
  heads: int
  mlp_ratio: float = 4.0
  dtype: Any = jnp.float32
  unroll: int = 1
  attention: str = "xla"
  mask_zero_e: bool = False

  @nn.compact
  def __call__(self, x, tau, h, f_hat, e):
    dt, d, n = self.dtype, self.width, self.n_layers
    b, hh, a = x.shape
    hd, m = d // self.heads, int(self.mlp_ratio * d)
    zeros, ones = nn.initializers.zeros, nn.initializers.ones

    # Condition: tau embedding -> all layers' adaLN parameters in one matmul (zero-init: DiT).
    cond = layers.MLP(d, d, dt, name="time")(layers.sinusoidal(tau, 256).astype(dt))
    cond = nn.silu(cond)
    mod = nn.Dense(n * _N_MOD * d, dtype=dt, kernel_init=zeros, name="adaln")(cond)
    mod = mod.reshape(b, n, _N_MOD, 1, d).transpose(1, 2, 0, 3, 4)  # (n, 9, B, 1, d)

    # Context c = (h, f_hat, e) with a type embedding each, then every layer's K/V in one einsum.
    kinds = self.param("ctx_type", nn.initializers.normal(0.02), (3, d)).astype(dt)
    ctx = jnp.concatenate([
        nn.Dense(d, dtype=dt, name="ctx_h")(h.astype(dt)) + kinds[0],
        nn.Dense(d, dtype=dt, name="ctx_f")(f_hat.astype(dt)) + kinds[1],
        nn.Dense(d, dtype=dt, name="ctx_e")(e.astype(dt)) + kinds[2],
    ], axis=1)
    ctx = nn.LayerNorm(dtype=dt, name="ctx_norm")(ctx)
    cross_mask = None
    if self.mask_zero_e:  # (B, H, N_ctx): h and f_hat always, e where its row is not all zero
      keep = jnp.concatenate([jnp.ones(h.shape[:2], bool), jnp.ones(f_hat.shape[:2], bool),
                              jnp.any(e != 0, axis=-1)], axis=1)
      cross_mask = jnp.broadcast_to(keep[:, None, :], (b, hh, keep.shape[1]))
    w_ckv = self.param("cross_kv", layers.dense_init(), (n, d, 2 * d)).astype(dt)
    ckv = jnp.einsum("bsd,ndk->nbsk", ctx, w_ckv).reshape(n, b, ctx.shape[1], 2, self.heads, hd)

    p = {
        "qkv": self.param("qkv", layers.dense_init(), (n, d, 3 * d)),
        "out": self.param("out", layers.dense_init(), (n, d, d)),
        "cq": self.param("cross_q", layers.dense_init(), (n, d, d)),
        "cout": self.param("cross_out", layers.dense_init(), (n, d, d)),
        "up": self.param("up", layers.dense_init(), (n, d, m)),
        "up_b": self.param("up_bias", zeros, (n, m)),
        "down": self.param("down", layers.dense_init(), (n, m, d)),
    }
    p = jax.tree.map(lambda w: w.astype(dt), p)
    one, nil = jnp.ones((d,), dt), jnp.zeros((d,), dt)

    def body(y, layer):
      lp, md, kv = layer
      z = layers.layer_norm(y, one, nil) * (1 + md[1]) + md[0]
      qkv = (z @ lp["qkv"]).reshape(b, hh, 3, self.heads, hd)
      o = layers.attention(qkv[:, :, 0], qkv[:, :, 1], qkv[:, :, 2], None, self.attention).reshape(b, hh, d)
      y = y + md[2] * (o @ lp["out"])
      z = layers.layer_norm(y, one, nil) * (1 + md[4]) + md[3]
      q = (z @ lp["cq"]).reshape(b, hh, self.heads, hd)
      o = layers.attention(q, kv[:, :, 0], kv[:, :, 1], cross_mask, self.attention).reshape(b, hh, d)
      y = y + md[5] * (o @ lp["cout"])
      z = layers.layer_norm(y, one, nil) * (1 + md[7]) + md[6]
      y = y + md[8] * (nn.gelu(z @ lp["up"] + lp["up_b"], approximate=True) @ lp["down"])
      return y, None

    pos = self.param("pos", nn.initializers.normal(0.02), (self.H, d)).astype(dt)
    y = nn.Dense(d, dtype=dt, name="embed")(x.astype(dt)) + pos[None, :hh]
    y, _ = jax.lax.scan(body, y, (p, mod, ckv), unroll=min(self.unroll, n))
    fmod = nn.Dense(2 * d, dtype=dt, kernel_init=zeros, name="final_adaln")(cond)[:, None]
    y = layers.layer_norm(y, one, nil) * (1 + fmod[..., d:]) + fmod[..., :d]
    v = nn.Dense(a, dtype=dt, kernel_init=zeros, name="final")(y)
    return v.astype(jnp.float32)
