"""Test helpers for the training area: a tiny synthetic dataset and a small linear fake host.

The fake host implements the host protocol (DESIGN.md section 3) with a few linear maps, so loss
properties can be checked exactly and compile in well under a second. With `oracle=True` its
velocity is the exact field toward params["oracle"] (B, H, A), so every readout equals the oracle.
"""

from __future__ import annotations

from typing import Any, Callable, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from envs import dataset as dataset_lib


def write_synthetic_dataset(directory: str, *, episodes: int = 12, steps: int = 40,
                            image_size: int = 16, cameras: tuple[str, ...] = ("third", "wrist"),
                            tasks: int = 2, failed: int = 1, seed: int = 0) -> dataset_lib.DatasetMeta:
  """Writes a dataset in the envs/dataset.py format whose actions depend on what the images show.

  Each episode has a random phase c; its actions are smooth functions of (t, c) and the frames'
  brightness encodes c and t, so a policy can learn them. The last `failed` episodes are marked
  unsuccessful (training must skip them); lengths vary so windows cross episode ends.
  """
  rng = np.random.default_rng(seed)
  C, R, A, P = len(cameras), image_size, 7, 7
  t = np.arange(steps, dtype=np.float32)
  phase = rng.uniform(0, 2 * np.pi, size=episodes).astype(np.float32)
  length = rng.integers(steps // 2, steps + 1, size=episodes).astype(np.int32)
  actions = np.stack([np.sin(0.15 * t[None] * (d + 1) / 3 + phase[:, None]) for d in range(A)], -1)
  actions[..., 6] = np.sign(actions[..., 6])  # a gripper-like binary command
  bright = 0.5 + 0.4 * np.sin(phase[:, None] + 0.05 * t[None])  # (E, T)
  images = np.broadcast_to(bright[:, :, None, None, None, None], (episodes, steps, C, R, R, 3))
  images = (images * 255 + rng.integers(0, 8, size=images.shape)).clip(0, 255).astype(np.uint8)
  proprio = np.cumsum(actions, axis=1).astype(np.float32) * 0.01
  valid = t[None, :] < length[:, None]
  last = np.maximum(length - 1, 0)
  pad = lambda a: np.where(valid.reshape(valid.shape + (1,) * (a.ndim - 2)), a,
                           a[np.arange(episodes), last][:, None])
  success = np.ones(episodes, bool)
  success[episodes - failed:] = False
  arrays = dict(images=pad(images), proprio=pad(proprio), actions=pad(actions.astype(np.float32)),
                states=pad(proprio.copy()), length=length,
                task_id=(np.arange(episodes) % tasks).astype(np.int32), success=success)
  dataset_lib.write_shard(directory, 0, arrays)
  meta = dataset_lib.DatasetMeta(
      suite="synthetic", tasks=tuple({"name": f"task{i}", "instruction": f"do thing {i}"}
                                     for i in range(tasks)),
      episodes=episodes, expert_success_rate=float(success.mean()), action_dim=A, proprio_dim=P,
      control_hz=20.0, image_size=R, cameras=tuple(cameras), max_steps=steps, shards=1, seed=seed)
  dataset_lib.write_meta(directory, meta)
  return meta


def simple_tokenize(instructions: list[str], max_len: int = 6) -> np.ndarray:
  """Byte tokens, padded: enough for tests that must not depend on the model's tokenizer."""
  out = np.zeros((len(instructions), max_len), np.int32)
  for i, s in enumerate(instructions):
    b = np.frombuffer(s.encode()[:max_len], np.uint8)
    out[i, :b.size] = b
  return out


class FakeHost(NamedTuple):
  init: Callable
  plan: Callable
  encode: Callable
  predict: Callable
  velocity: Callable
  latent_target: Callable
  has_latent_teacher: bool


def make_fake_host(H: int, action_dim: int = 7, num_cameras: int = 2, d_h: int = 4, d_z: int = 3,
                   d_e: int = 5, oracle: bool = False) -> FakeHost:
  """A linear host; N_h = num_cameras + 1 tokens (one per camera plus proprio), N_e = 1."""
  A = action_dim

  def init(key) -> dict[str, Any]:
    ks = jax.random.split(key, 9)
    n = lambda k, s: 0.3 * jax.random.normal(k, s, jnp.float32)
    return {
        "encoder": {"w_img": n(ks[0], (3, d_h)), "w_prop": n(ks[1], (7, d_h))},
        "backbone": {"w_e": n(ks[2], (7, d_e)), "w_z": n(ks[3], (7, d_z)), "tok": n(ks[4], (256, d_e))},
        "predictor": {"w": n(ks[5], (d_z, d_h)), "a": jnp.ones((d_h,))},
        "expert": {"w_x": n(ks[6], (A, A)), "w_t": jnp.zeros((A,)), "w_c": n(ks[7], (d_h + d_e, A)),
                   "pos": jnp.zeros((H, A))},
        "latent": {"w": n(ks[8], (d_h, d_z))},
    }

  def encode(params, obs):
    img = obs["images"].astype(jnp.float32).mean(axis=(2, 3)) / 255.0  # (B, C, 3)
    p = params["encoder"]
    return jnp.concatenate([img @ p["w_img"], (obs["proprio"] @ p["w_prop"])[:, None]], axis=1)

  def plan(params, obs, tokens):
    p = params["backbone"]
    e = obs["proprio"] @ p["w_e"] + p["tok"][tokens % 256].mean(axis=1)
    pixels = obs["images"].astype(jnp.float32).mean(axis=(1, 2, 3, 4))[:, None] / 255.0
    z = jnp.tanh(obs["proprio"] @ p["w_z"] + pixels)
    return e[:, None, :], z

  def predict(params, h, z):
    p = params["predictor"]
    return h * p["a"] + (z @ p["w"])[:, None, :]

  def velocity(params, x, tau, h, f_hat, e):
    if oracle:
      return (params["oracle"] - x) / (1.0 - tau)[:, None, None]
    p = params["expert"]
    cond = jnp.concatenate([(h + f_hat).mean(axis=1), e[:, 0]], axis=-1) @ p["w_c"]  # (B, A)
    return x @ p["w_x"] + tau[:, None, None] * p["w_t"] + cond[:, None, :] + p["pos"]

  def latent_target(params, h_seq):
    return jnp.tanh((h_seq[:, -1] - h_seq[:, 0]).mean(axis=1) @ params["latent"]["w"])

  return FakeHost(init, plan, encode, predict, velocity, latent_target, True)
