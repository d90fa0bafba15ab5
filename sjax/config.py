"""Model configuration: one frozen dataclass and the named presets.

`get_preset(name)` returns a `ModelConfig`; `dataclasses.replace(cfg, H=75, K=5, G=15)` derives
variants (checked again in `__post_init__`). `count_params(cfg)` counts parameters through
`jax.eval_shape`, so even the 3.5B preset is counted without allocating it.

  python -m sjax.config            # prints every preset with its parameter count
"""

from __future__ import annotations

import dataclasses
import difflib
import math
from typing import Sequence

HOSTS = ["lawam", "pi05", "flower"]  # extended by sjax.models.register_host
DTYPES = ("float32", "bfloat16")
ATTENTION = ("xla", "cudnn")


def did_you_mean(name: str, choices: Sequence[str]) -> str:
  """' (did you mean 'x'?)' for the closest of `choices`, or '' when none is close."""
  close = difflib.get_close_matches(str(name), list(choices), n=1, cutoff=0.4)
  return f" (did you mean {close[0]!r}?)" if close else ""


@dataclasses.dataclass(frozen=True)
class ModelConfig:
  """An S-WAM: host backbone, frozen encoder E, predictor g, DiT expert, latent-action encoder q.

  Chunking: H actions per chunk, K boundaries, G = H // K actions per sub-chunk.
  Backbone (the expensive part, once per chunk): optional ViT (vit_layers x vit_width, patch
  `patch_size`, `vit_merge` x `vit_merge` patch merging) feeding an LLM-like stack (n_layers x
  d_model) over [text | vision | proprio | n_queries plan queries]. Text tokens attend only to
  earlier text tokens, so their states are an instruction prefix that can be cached.
  Encoder E: a small ViT (enc_layers x enc_width, patch enc_patch) plus a proprio token;
  N_h = num_cameras * (image_size // enc_patch) ** 2 + 1 tokens of d_h = enc_width.
  """
  name: str
  host: str = "lawam"
  H: int = 50
  K: int = 5
  G: int = 10
  action_dim: int = 7
  proprio_dim: int = 7
  image_size: int = 32
  num_cameras: int = 2
  max_tokens: int = 16
  vocab_size: int = 1024
  # backbone
  d_model: int = 64
  n_layers: int = 2
  n_heads: int = 4
  mlp_ratio: float = 4.0
  patch_size: int = 8
  vit_layers: int = 0
  vit_width: int = 64
  vit_heads: int = 4
  vit_merge: int = 1
  vit_mlp_ratio: float = 4.0
  n_queries: int = 8
  d_z: int = 32
  # frozen vision encoder E and predictor g
  enc_width: int = 64
  enc_layers: int = 1
  enc_heads: int = 4
  enc_patch: int = 8
  pred_layers: int = 1
  # DiT expert
  expert_width: int = 64
  expert_layers: int = 2
  expert_heads: int = 4
  expert_mlp_ratio: float = 4.0
  # numerics: compute dtype (params are float32; inference may cast them, see sjax.bench)
  dtype: str = "float32"
  scan_unroll: int = 1  # layers unrolled per scan iteration; large values trade compile time for launches
  # jax.nn.dot_product_attention's implementation: "xla" (any device) or "cudnn" (one fused kernel
  # per attention on an NVIDIA GPU, bf16/fp16 only: fewer launches at batch 1)
  attention: str = "xla"
  nominal_params: float = 0.0  # the paper host's size, for the count check (0: no nominal size)

  def __post_init__(self):
    if self.host not in HOSTS:
      raise ValueError(f"ModelConfig.host={self.host!r} is not a registered host {tuple(HOSTS)}"
                       f"{did_you_mean(self.host, HOSTS)}")
    if self.dtype not in DTYPES:
      raise ValueError(f"ModelConfig.dtype={self.dtype!r} is not one of {DTYPES}")
    if self.attention not in ATTENTION:
      raise ValueError(f"ModelConfig.attention={self.attention!r} is not one of {ATTENTION}")
    if self.attention == "cudnn" and self.dtype == "float32":
      raise ValueError("ModelConfig.attention='cudnn' needs a 16-bit dtype (cuDNN's fused attention "
                       "has no float32 kernel); set dtype=bfloat16")
    for f in dataclasses.fields(self):
      v = getattr(self, f.name)
      if isinstance(v, int) and not isinstance(v, bool) and f.name not in ("vit_layers",) and v < 1:
        raise ValueError(f"ModelConfig.{f.name}={v} must be >= 1")
    if self.K * self.G != self.H:
      raise ValueError(f"ModelConfig: K * G must equal H, got K={self.K}, G={self.G}, H={self.H}")
    for width, heads, what in ((self.d_model, self.n_heads, "d_model/n_heads"),
                               (self.vit_width, self.vit_heads, "vit_width/vit_heads"),
                               (self.enc_width, self.enc_heads, "enc_width/enc_heads"),
                               (self.expert_width, self.expert_heads, "expert_width/expert_heads")):
      if width % heads:
        raise ValueError(f"ModelConfig.{what}: width {width} is not divisible by {heads} heads")
    if self.image_size % self.enc_patch or self.image_size % (self.patch_size * self.vit_merge):
      raise ValueError(f"ModelConfig.image_size={self.image_size} must be divisible by enc_patch="
                       f"{self.enc_patch} and patch_size*vit_merge={self.patch_size * self.vit_merge}")
    if self.max_tokens < 2:
      raise ValueError(f"ModelConfig.max_tokens={self.max_tokens} must be >= 2 (BOS + a word)")

  @property
  def num_h_tokens(self) -> int:
    """N_h: vision-encoder tokens over all cameras plus one proprio token."""
    return self.num_cameras * (self.image_size // self.enc_patch) ** 2 + 1

  @property
  def num_vision_tokens(self) -> int:
    """Backbone vision tokens over all cameras after patch merging."""
    return self.num_cameras * (self.image_size // (self.patch_size * self.vit_merge)) ** 2


_GPU = dict(dtype="bfloat16")
PRESETS: tuple[ModelConfig, ...] = (
    # Tests: a few seconds of compile on a 2-core CPU.
    ModelConfig(name="tiny", image_size=16, max_tokens=12, vocab_size=256, d_model=32, n_layers=1,
                n_heads=2, patch_size=8, n_queries=4, d_z=16, enc_width=32, enc_heads=2,
                enc_patch=8, expert_width=32, expert_layers=2, expert_heads=2),
    # The CPU main job: a few thousand steps on 2 cores in about ten minutes.
    ModelConfig(name="small", image_size=32, max_tokens=16, vocab_size=1024, d_model=96,
                n_layers=2, n_heads=4, patch_size=8, n_queries=8, d_z=32, enc_width=64,
                enc_patch=8, expert_width=96, expert_layers=3, expert_heads=4),
    # GPU training.
    ModelConfig(name="base", image_size=64, max_tokens=24, vocab_size=4096, d_model=512,
                n_layers=8, n_heads=8, patch_size=8, vit_layers=4, vit_width=384, vit_heads=6,
                vit_merge=2, n_queries=16, d_z=64, enc_width=256, enc_layers=2, enc_heads=4,
                enc_patch=16, pred_layers=2, expert_width=384, expert_layers=6, expert_heads=6,
                **_GPU),
    # The paper's hosts, for speed at scale. LaWAM: QwenVL-2B-like (ViT ~0.6B, LLM ~1.5B) + 16-layer DiT.
    ModelConfig(name="lawam-2.3b", host="lawam", image_size=224, max_tokens=32, vocab_size=32768,
                d_model=1536, n_layers=28, n_heads=12, mlp_ratio=8.0, patch_size=14, vit_layers=32,
                vit_width=1280, vit_heads=16, vit_merge=2, n_queries=32, d_z=128, enc_width=384,
                enc_layers=4, enc_heads=6, enc_patch=32, pred_layers=2, expert_width=768,
                expert_layers=16, expert_heads=12, scan_unroll=32, nominal_params=2.3e9, **_GPU),
    # pi0.5: PaliGemma-3B-like (SigLIP ~0.4B, Gemma ~2.5B) + ~300M expert over backbone tokens.
    ModelConfig(name="pi05-3.5b", host="pi05", image_size=224, max_tokens=48, vocab_size=65536,
                d_model=2048, n_layers=18, n_heads=8, mlp_ratio=16.0, patch_size=14,
                vit_layers=27, vit_width=1152, vit_heads=16, vit_mlp_ratio=3.74, vit_merge=1, n_queries=1, d_z=128, enc_width=384,
                enc_layers=4, enc_heads=6, enc_patch=32, pred_layers=2, expert_width=1024,
                expert_layers=12, expert_heads=8, expert_mlp_ratio=3.0, scan_unroll=32,
                nominal_params=3.5e9, **_GPU),
    # FLOWER: Florence-2-large-like (~0.8B) + a smaller expert.
    ModelConfig(name="flower-1.0b", host="flower", image_size=224, max_tokens=32,
                vocab_size=51200, d_model=1024, n_layers=24, n_heads=16, patch_size=16,
                vit_layers=36, vit_width=1024, vit_heads=16, vit_merge=2, n_queries=16, d_z=64,
                enc_width=256, enc_layers=2, enc_heads=4, enc_patch=32, pred_layers=1,
                expert_width=768, expert_layers=12, expert_heads=12, scan_unroll=32,
                nominal_params=1.0e9, **_GPU),
)
PRESET_NAMES = tuple(p.name for p in PRESETS)


def get_preset(name: str, **overrides) -> ModelConfig:
  """The named preset, with optional field overrides; unknown names raise with a suggestion."""
  for p in PRESETS:
    if p.name == name:
      if overrides:
        unknown = sorted(set(overrides) - {f.name for f in dataclasses.fields(ModelConfig)})
        if unknown:
          raise ValueError(f"get_preset: unknown ModelConfig field(s) {unknown}"
                           f"{did_you_mean(unknown[0], [f.name for f in dataclasses.fields(ModelConfig)])}")
        return dataclasses.replace(p, **overrides)
      return p
  raise ValueError(f"unknown preset {name!r}; choose from {PRESET_NAMES}{did_you_mean(name, PRESET_NAMES)}")


def count_params(cfg: ModelConfig, by_component: bool = False):
  """Number of parameters of cfg's host (no allocation: jax.eval_shape of init).

  Returns an int, or with by_component a dict {top-level params key: count}.
  """
  import jax  # pylint: disable=g-import-not-at-top
  from sjax import models  # pylint: disable=g-import-not-at-top

  shapes = jax.eval_shape(models.make_host(cfg).init, jax.random.PRNGKey(0))
  counts = {k: sum(math.prod(a.shape) for a in jax.tree.leaves(v)) for k, v in shapes.items()}
  return counts if by_component else sum(counts.values())


def main() -> None:
  for p in PRESETS:
    counts = count_params(p, by_component=True)
    total = sum(counts.values())
    parts = ", ".join(f"{k} {v / 1e6:.2f}M" for k, v in counts.items())
    print(f"{p.name:12s} host={p.host:7s} total {total / 1e6:9.2f}M  ({parts})")


if __name__ == "__main__":
  main()
