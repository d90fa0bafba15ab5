"""The vision side of an S-WAM: frozen encoder E, future predictor g, latent-action encoder q.

E maps an observation to h (B, N_h, d_h): a small patch ViT over every camera plus one proprio
token, so the refreshed condition at each boundary carries the robot's current state. g(h, z)
predicts the feature map of the next boundary's observation (same shape as h). q reads the
boundary features of a demonstration window and produces the latent plan target for L_z.
"""

from __future__ import annotations

from typing import Any

import flax.linen as nn
import jax
import jax.numpy as jnp

from sjax.models import layers


class VisionEncoder(nn.Module):
  """E: images uint8 (B, C, R, R, 3), proprio (B, P) -> h float32 (B, N_h, d_h)."""
  width: int
  n_layers: int
  heads: int
  patch: int
  dtype: Any = jnp.float32
  unroll: int = 1
  attention: str = "xla"

  @nn.compact
  def __call__(self, images, proprio):
    x = layers.PatchEmbed(self.patch, self.width, self.dtype, name="patch")(
        layers.preprocess_images(images, self.dtype))
    p = nn.Dense(self.width, dtype=self.dtype, name="proprio")(proprio.astype(self.dtype))
    x = jnp.concatenate([x, p[:, None]], axis=1)
    x, _ = layers.TransformerStack(self.n_layers, self.heads, 4 * self.width, self.dtype,
                                   self.unroll, self.attention, name="layers")(x, None)
    return nn.LayerNorm(dtype=self.dtype, name="norm")(x).astype(jnp.float32)


class FuturePredictor(nn.Module):
  """g: h (B, N_h, d_h), z (B, d_z) -> f_hat (B, N_h, d_h), a residual update of h given the plan."""
  n_layers: int
  heads: int
  dtype: Any = jnp.float32
  unroll: int = 1
  attention: str = "xla"

  @nn.compact
  def __call__(self, h, z):
    d = h.shape[-1]
    x = h.astype(self.dtype) + nn.Dense(d, dtype=self.dtype, name="plan")(z.astype(self.dtype))[:, None]
    x, _ = layers.TransformerStack(self.n_layers, self.heads, 2 * d, self.dtype, self.unroll,
                                   self.attention, name="layers")(x, None)
    x = nn.LayerNorm(dtype=self.dtype, name="norm")(x)
    return h + nn.Dense(d, dtype=self.dtype, name="out")(x).astype(jnp.float32)


class LatentActionEncoder(nn.Module):
  """q: boundary features h_seq (B, K + 1, N_h, d_h) -> z_target (B, d_z).

  Token-pooled frame features and their changes from the first frame, through an MLP: a latent
  action model in the spirit of Genie / LaWAM (what changed over the window), kept small.
  """
  d_z: int
  hidden: int

  @nn.compact
  def __call__(self, h_seq):
    frames = h_seq.mean(axis=2)  # (B, K+1, d_h)
    feats = jnp.concatenate([frames[:, :1], frames[:, 1:] - frames[:, :1]], axis=1)
    feats = feats.reshape(feats.shape[0], -1)
    return layers.MLP(self.hidden, self.d_z, name="mlp")(nn.LayerNorm(name="norm")(feats))
