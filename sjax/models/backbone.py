"""The VLM-style backbone: ViT over every camera, then an LLM-like stack over text and vision.

Token order in the LLM stack is [text (L) | vision (N_v) | proprio (1) | plan queries (N_q)].
Text tokens attend causally to text only, so the text states are a function of the instruction
alone: `prefix(tokens)` computes them (and every layer's keys and values) once per instruction,
and `__call__(images, proprio, prefix)` runs the observation-dependent rest. This is the JAX
analogue of the paper's prompt cache, and is exact: the full pass computes the same prefix.
"""

from __future__ import annotations

import flax.linen as nn
import flax.struct
import jax
import jax.numpy as jnp

from sjax.config import ModelConfig
from sjax.models import layers


@flax.struct.dataclass
class Prefix:
  """Cached instruction states. k, v: (n_layers, B, L, N, D // N); states (B, L, D); mask bool (B, L)."""
  k: jax.Array
  v: jax.Array
  states: jax.Array
  mask: jax.Array


class Backbone(nn.Module):
  """Returns the LLM's final text states (B, L, D) and non-text states (B, N_v + 1 + N_q, D)."""
  cfg: ModelConfig

  def setup(self):
    c = self.cfg
    dt = jnp.dtype(c.dtype)
    self.embed = nn.Embed(c.vocab_size, c.d_model, embedding_init=nn.initializers.normal(0.02),
                          dtype=dt)
    self.text_pos = self.param("text_pos", nn.initializers.normal(0.02), (c.max_tokens, c.d_model))
    vit_w = c.vit_width if c.vit_layers else c.d_model
    self.patch = layers.PatchEmbed(c.patch_size, vit_w, dt)
    if c.vit_layers:
      self.vit = layers.TransformerStack(c.vit_layers, c.vit_heads, int(c.vit_mlp_ratio * vit_w), dt,
                                         c.scan_unroll, c.attention)
      self.vit_norm = nn.LayerNorm(dtype=dt)
    self.projector = nn.Dense(c.d_model, dtype=dt)  # merged vision tokens -> LLM width
    self.proprio = nn.Dense(c.d_model, dtype=dt)
    self.queries = self.param("queries", nn.initializers.normal(0.02), (c.n_queries, c.d_model))
    self.llm = layers.TransformerStack(c.n_layers, c.n_heads, int(c.mlp_ratio * c.d_model), dt,
                                       c.scan_unroll, c.attention)
    self.norm = nn.LayerNorm(dtype=dt)

  def prefix(self, tokens: jax.Array) -> Prefix:
    """tokens int32 (B, L) (0 = pad) -> Prefix; depends on the instruction only."""
    l = tokens.shape[1]
    mask = tokens != 0
    x = self.embed(tokens) + self.text_pos[None, :l].astype(self.embed.dtype)
    causal = jnp.tril(jnp.ones((l, l), bool))[None] & mask[:, None, :]
    causal = causal | jnp.eye(l, dtype=bool)[None]  # a pad row still has one key: no NaN rows
    states, (k, v) = self.llm(x, causal)
    return Prefix(k=k, v=v, states=self.norm(states), mask=mask)

  def vision_tokens(self, images: jax.Array) -> jax.Array:
    """uint8 (B, C, R, R, 3) -> (B, N_v, D) after the ViT and m x m patch merging."""
    c = self.cfg
    x = self.patch(layers.preprocess_images(images, jnp.dtype(c.dtype)))
    if c.vit_layers:
      x, _ = self.vit(x, None)
      x = self.vit_norm(x)
    if c.vit_merge > 1:
      b, m = x.shape[0], c.vit_merge
      g = c.image_size // c.patch_size
      x = x.reshape(b, c.num_cameras, g // m, m, g // m, m, x.shape[-1]).transpose(0, 1, 2, 4, 3, 5, 6)
      x = x.reshape(b, c.num_cameras * (g // m) ** 2, m * m * x.shape[-1])
    return self.projector(x)

  def __call__(self, images, proprio, prefix: Prefix):
    """images uint8 (B,C,R,R,3), proprio (B,P), prefix -> (text (B,L,D), rest (B,N_v+1+N_q,D))."""
    c = self.cfg
    b = images.shape[0]
    dt = jnp.dtype(c.dtype)
    rest = jnp.concatenate([
        self.vision_tokens(images),
        self.proprio(proprio.astype(dt))[:, None],
        jnp.broadcast_to(self.queries.astype(dt)[None], (b, c.n_queries, c.d_model)),
    ], axis=1)
    t = rest.shape[1]
    mask = jnp.concatenate([jnp.broadcast_to(prefix.mask[:, None, :], (b, t, prefix.mask.shape[1])),
                            jnp.ones((b, t, t), bool)], axis=2)
    rest, _ = self.llm(rest, mask, prefix_kv=(prefix.k, prefix.v))
    return prefix.states, self.norm(rest)

  def full(self, images, proprio, tokens):
    """Uncached pass (used for init): prefix then the rest."""
    return self(images, proprio, self.prefix(tokens))
