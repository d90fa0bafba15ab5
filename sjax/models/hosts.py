"""Hosts: a backbone family behind the four-function host protocol (DESIGN.md section 3).

A `Host` is a NamedTuple of pure functions over ONE params pytree
{"encoder", "backbone", "heads", "predictor", "expert", "latent"} ("encoder" is the frozen E):

  init(key) -> params
  plan(params, obs, tokens) -> (e (B, N_e, d_e), z (B, d_z))      the backbone, once per chunk
  encode(params, obs) -> h (B, N_h, d_h)                           frozen E (+ a proprio token)
  predict(params, h, z) -> f_hat (B, N_h, d_h)                     light g
  velocity(params, x (B, H, A), tau (B,), h, f_hat, e) -> v (B, H, A)   one expert pass
  latent_target(params, h_seq (B, K + 1, N_h, d_h)) -> z_target (B, d_z)
  prefix(params, tokens) -> Prefix; plan_cached(params, obs, prefix) -> (e, z)   the prompt cache:
      plan(p, obs, tokens) == plan_cached(p, obs, prefix(p, tokens))

obs = {"images": uint8 (B, C, R, R, 3), "proprio": f32 (B, P)}; tokens int32 (B, L), 0 = pad.

The three hosts follow the paper's transfer study and differ in what the expert reads as e:
  lawam   e = the states of N_q learned plan queries; z = a head on the pooled queries; q teaches z.
  pi05    e = every backbone token state (text, vision, proprio), the instruction's pad positions
          as zero rows that its expert does not attend to; z = a pooled projection with no
          teacher (has_latent_teacher=False, latent_target returns zeros).
  flower  e = the vision, proprio and query states (the encoder side of a Florence-like model); a
          smaller backbone and expert by preset.

Adding a host: write a function `build(cfg) -> Host` (reuse `make_standard_host` with your own
`heads` module, or write the functions from scratch against the protocol above) and call
`sjax.models.register_host("name", build)`; then `ModelConfig(host="name")` and every schedule and
loss work unchanged.
"""

from __future__ import annotations

from typing import Any, Callable, NamedTuple

import flax.linen as nn
import jax
import jax.numpy as jnp

from sjax import config as config_lib
from sjax.config import ModelConfig
from sjax.models.backbone import Backbone, Prefix
from sjax.models.expert import Expert
from sjax.models.vision import FuturePredictor, LatentActionEncoder, VisionEncoder


class Host(NamedTuple):
  """The host protocol; see the module docstring for shapes."""
  name: str
  cfg: ModelConfig
  init: Callable[..., Any]
  plan: Callable[..., Any]
  encode: Callable[..., Any]
  predict: Callable[..., Any]
  velocity: Callable[..., Any]
  latent_target: Callable[..., Any]
  prefix: Callable[..., Any]
  plan_cached: Callable[..., Any]
  has_latent_teacher: bool


class QueryHeads(nn.Module):
  """lawam / flower: e from the plan queries (lawam) or all non-text states (flower); z from queries."""
  cfg: ModelConfig
  e_from: str  # "queries" | "rest"

  @nn.compact
  def __call__(self, text, rest, text_mask):
    del text, text_mask
    queries = rest[:, -self.cfg.n_queries:]
    e = queries if self.e_from == "queries" else rest
    z = nn.Dense(self.cfg.d_z, name="z")(queries.astype(jnp.float32).mean(1))
    return e.astype(jnp.float32), z


class TokenHeads(nn.Module):
  """pi05: e = every token state, the instruction's pad positions as zero rows (its expert masks
  them: Expert.mask_zero_e); z = a projection of the mean over the non-pad tokens."""
  cfg: ModelConfig

  @nn.compact
  def __call__(self, text, rest, text_mask):
    w = jnp.concatenate([text_mask, jnp.ones(rest.shape[:2], bool)], axis=1).astype(jnp.float32)
    e = jnp.concatenate([text, rest], axis=1).astype(jnp.float32) * w[..., None]
    pooled = e.sum(1) / w.sum(1, keepdims=True)
    return e, nn.Dense(self.cfg.d_z, name="z")(pooled)


def check_obs(cfg: ModelConfig, obs: dict, what: str = "obs") -> None:
  """Raises a one-line ValueError naming the field when obs does not match cfg."""
  if not isinstance(obs, dict) or "images" not in obs or "proprio" not in obs:
    raise ValueError(f"{what} must be a dict with 'images' and 'proprio', got {type(obs).__name__}"
                     f" with keys {sorted(obs) if isinstance(obs, dict) else '-'}")
  img, pro = obs["images"], obs["proprio"]
  want = (cfg.num_cameras, cfg.image_size, cfg.image_size, 3)
  if img.ndim != 5 or tuple(img.shape[1:]) != want:
    raise ValueError(f"{what}['images'] must have shape (B, {', '.join(map(str, want))}) for preset "
                     f"{cfg.name!r}, got {tuple(img.shape)}")
  if pro.ndim != 2 or pro.shape[1] != cfg.proprio_dim or pro.shape[0] != img.shape[0]:
    raise ValueError(f"{what}['proprio'] must have shape ({img.shape[0]}, {cfg.proprio_dim}), "
                     f"got {tuple(pro.shape)}")


def check_tokens(cfg: ModelConfig, tokens) -> None:
  if tokens.ndim != 2 or tokens.shape[1] > cfg.max_tokens or not jnp.issubdtype(tokens.dtype, jnp.integer):
    raise ValueError(f"tokens must be integer (B, L) with L <= max_tokens={cfg.max_tokens}, got "
                     f"{tokens.dtype} {tuple(tokens.shape)}")


def make_standard_host(cfg: ModelConfig, heads: nn.Module, has_latent_teacher: bool,
                       mask_zero_e: bool = False) -> Host:
  """A host from the shared Backbone / VisionEncoder / FuturePredictor / Expert with custom heads.

  `mask_zero_e`: the heads mark padding in e as zero rows, which the expert does not attend to."""
  dt = jnp.dtype(cfg.dtype)
  encoder = VisionEncoder(cfg.enc_width, cfg.enc_layers, cfg.enc_heads, cfg.enc_patch, dt,
                          cfg.scan_unroll, cfg.attention)
  backbone = Backbone(cfg)
  predictor = FuturePredictor(cfg.pred_layers, cfg.enc_heads, dt, cfg.scan_unroll, cfg.attention)
  expert = Expert(cfg.H, cfg.expert_width, cfg.expert_layers, cfg.expert_heads,
                  cfg.expert_mlp_ratio, dt, cfg.scan_unroll, cfg.attention, mask_zero_e)
  latent = LatentActionEncoder(cfg.d_z, 2 * cfg.enc_width)

  def init(key):
    b, l = 1, cfg.max_tokens
    img = jnp.zeros((b, cfg.num_cameras, cfg.image_size, cfg.image_size, 3), jnp.uint8)
    pro = jnp.zeros((b, cfg.proprio_dim), jnp.float32)
    tok = jnp.ones((b, l), jnp.int32)
    ks = jax.random.split(key, 6)
    p = {"encoder": encoder.init(ks[0], img, pro)["params"],
         "backbone": backbone.init(ks[1], img, pro, tok, method="full")["params"]}
    text, rest = jax.eval_shape(lambda: backbone.apply({"params": p["backbone"]}, img, pro, tok,
                                                       method="full"))
    text, rest = jnp.zeros(text.shape, jnp.float32), jnp.zeros(rest.shape, jnp.float32)
    p["heads"] = heads.init(ks[2], text, rest, tok != 0)["params"]
    e, z = heads.apply({"params": p["heads"]}, text, rest, tok != 0)
    h = jnp.zeros((b, cfg.num_h_tokens, cfg.enc_width), jnp.float32)
    p["predictor"] = predictor.init(ks[3], h, z)["params"]
    x = jnp.zeros((b, cfg.H, cfg.action_dim), jnp.float32)
    p["expert"] = expert.init(ks[4], x, jnp.zeros((b,)), h, h, e)["params"]
    hs = jnp.zeros((b, cfg.K + 1) + h.shape[1:], jnp.float32)
    p["latent"] = latent.init(ks[5], hs)["params"] if has_latent_teacher else {}
    return p

  def prefix(params, tokens):
    check_tokens(cfg, tokens)
    return backbone.apply({"params": params["backbone"]}, tokens.astype(jnp.int32), method="prefix")

  def plan_cached(params, obs, pre: Prefix):
    check_obs(cfg, obs)
    text, rest = backbone.apply({"params": params["backbone"]}, obs["images"], obs["proprio"], pre)
    return heads.apply({"params": params["heads"]}, text, rest, pre.mask)

  def plan(params, obs, tokens):
    return plan_cached(params, obs, prefix(params, tokens))

  def encode(params, obs):
    check_obs(cfg, obs)
    return encoder.apply({"params": params["encoder"]}, obs["images"], obs["proprio"])

  def predict(params, h, z):
    return predictor.apply({"params": params["predictor"]}, h, z)

  def velocity(params, x, tau, h, f_hat, e):
    if x.ndim != 3 or x.shape[1:] != (cfg.H, cfg.action_dim):
      raise ValueError(f"velocity: x must be (B, H={cfg.H}, A={cfg.action_dim}), got {tuple(x.shape)}")
    return expert.apply({"params": params["expert"]}, x, tau, h, f_hat, e)

  def latent_target(params, h_seq):
    if h_seq.ndim != 4 or h_seq.shape[1] != cfg.K + 1:
      raise ValueError(f"latent_target: h_seq must be (B, K+1={cfg.K + 1}, N_h, d_h), got "
                       f"{tuple(h_seq.shape)}")
    if not has_latent_teacher:
      return jnp.zeros((h_seq.shape[0], cfg.d_z), jnp.float32)
    return latent.apply({"params": params["latent"]}, h_seq)

  # init is one jitted program: op by op, every initializer and dummy forward op compiles on its own
  # (the tiny host at the test suite's LLVM level 0 on the 2-core CPU: 7.7 s jitted, 11.8 s eager).
  return Host(cfg.host, cfg, jax.jit(init), plan, encode, predict, velocity, latent_target, prefix,
              plan_cached, has_latent_teacher)


_REGISTRY: dict[str, Callable[[ModelConfig], Host]] = {
    "lawam": lambda cfg: make_standard_host(cfg, QueryHeads(cfg, "queries"), True),
    "pi05": lambda cfg: make_standard_host(cfg, TokenHeads(cfg), False, mask_zero_e=True),
    "flower": lambda cfg: make_standard_host(cfg, QueryHeads(cfg, "rest"), True),
}


def register_host(name: str, build: Callable[[ModelConfig], Host]) -> None:
  """Adds a host: `build(cfg) -> Host`; afterwards ModelConfig(host=name) is accepted."""
  _REGISTRY[name] = build
  if name not in config_lib.HOSTS:
    config_lib.HOSTS.append(name)


def make_host(cfg: ModelConfig) -> Host:
  """The Host for cfg.host (unknown names raise with a suggestion)."""
  if cfg.host not in _REGISTRY:
    raise ValueError(f"unknown host {cfg.host!r}; registered: {sorted(_REGISTRY)}"
                     f"{config_lib.did_you_mean(cfg.host, list(_REGISTRY))}")
  return _REGISTRY[cfg.host](cfg)
