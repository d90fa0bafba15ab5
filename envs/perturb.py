"""Perturbations after LIBERO-Plus: seven families, each a seeded, vmappable `(key, level) -> Perturb`.

Every family returns the same pytree (the identity in the fields it does not touch), so perturbations
batch and stack freely; level 0 is the identity. Camera, light and background act on the renderer
(envs.render.RenderParams), noise on observations, robot_init and layout on reset (layout: object
placement noise and distractor objects, envs.scene.DISTRACTORS); language is a host-side string
function because instructions are tokenised outside jit. An eighth family, displace, is not
LIBERO-Plus's: it moves the task's object once, mid-episode (Env.step), so that the scene departs
from what a chunk was planned on (the paper's case for the refresh and the gate).
"""

from __future__ import annotations

import difflib

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

LIBERO_PLUS_FAMILIES = ("camera", "robot_init", "language", "light", "background", "noise", "layout")
FAMILIES = LIBERO_PLUS_FAMILIES + ("displace",)
DISPLACE_STEPS = (3, 8)  # the step of the jump is drawn from [3, 8]: the approach, before the descent
LEVELS = 4  # levels 0..3
NUM_CAMERAS = 2
NUM_DISTRACTORS = 3  # = len(envs.scene.DISTRACTORS); the layout family places `level` of them
DISTRACTOR_CANDIDATES = 64  # candidate spots per distractor; reset takes the first one that is clear


@struct.dataclass
class Perturb:
  """Shapes: C = 2 cameras. Zeros / ones are the identity."""
  cam_pos: jax.Array  # f32 (C, 3) camera position offset (camera frame, m)
  cam_rot: jax.Array  # f32 (C, 3) camera rotation offset (axis-angle, rad)
  light_dir: jax.Array  # f32 (3,) added to the light direction before normalising
  light_scale: jax.Array  # f32 [] multiplies the diffuse intensity
  ambient_scale: jax.Array  # f32 [] multiplies the ambient term
  table_rgb: jax.Array  # f32 (3,) table colour, used where background_mix > 0
  floor_rgb: jax.Array  # f32 (3,)
  background_mix: jax.Array  # f32 [] 0 keeps the model colours, 1 uses table_rgb / floor_rgb
  image_noise: jax.Array  # f32 [] std of Gaussian pixel noise (in 0..255 units)
  proprio_noise: jax.Array  # f32 [] std of Gaussian proprio noise
  robot_init: jax.Array  # f32 (4,) offset of the gripper's initial x, y, z, yaw
  layout_scale: jax.Array  # f32 [] extra object placement noise (m, uniform half-width)
  distractors: jax.Array  # f32 [] how many distractor objects reset puts on the table (0 .. D)
  distractor_gap: jax.Array  # f32 [] their least clearance from task things (m; see Env.reset)
  distractor_u: jax.Array  # f32 (D, M, 2) candidate spots, fractions of the table area in [0, 1)
  distractor_yaw: jax.Array  # f32 (D,) their yaw (rad)
  displace_t: jax.Array  # f32 [] the step whose start moves the task's first object (-1: never)
  displace_xy: jax.Array  # f32 (2,) by how much (m), if it is still resting on the table then


def identity() -> Perturb:
  z = jnp.float32(0.0)
  return Perturb(cam_pos=jnp.zeros((NUM_CAMERAS, 3)), cam_rot=jnp.zeros((NUM_CAMERAS, 3)),
                 light_dir=jnp.zeros(3), light_scale=jnp.float32(1.0), ambient_scale=jnp.float32(1.0),
                 table_rgb=jnp.zeros(3), floor_rgb=jnp.zeros(3), background_mix=z, image_noise=z,
                 proprio_noise=z, robot_init=jnp.zeros(4), layout_scale=z, distractors=z,
                 distractor_gap=z, distractor_u=jnp.zeros((NUM_DISTRACTORS, DISTRACTOR_CANDIDATES, 2)),
                 distractor_yaw=jnp.zeros(NUM_DISTRACTORS), displace_t=jnp.float32(-1.0),
                 displace_xy=jnp.zeros(2))


def check_family(family: str) -> None:
  if family not in FAMILIES:
    close = difflib.get_close_matches(family, FAMILIES, n=1)
    hint = f"; did you mean {close[0]!r}?" if close else ""
    raise ValueError(f"unknown perturbation family {family!r}{hint} (known: {', '.join(FAMILIES)})")


def sample(family: str, key: jax.Array, level) -> Perturb:
  """A random perturbation of `family` at `level` (int or int32[] in 0..3; 0 is the identity).

  Pure in (key, level), so `jax.vmap(lambda k, l: sample(f, k, l))` batches it. The language family
  returns the identity here: use `paraphrase` on the instruction string.
  """
  check_family(family)
  lv = jnp.clip(jnp.asarray(level, jnp.float32), 0, LEVELS - 1)
  s = lv / (LEVELS - 1)  # 0..1
  p = identity()
  k1, k2, k3 = jax.random.split(key, 3)
  u = lambda k, shape: jax.random.uniform(k, shape, minval=-1.0, maxval=1.0)
  if family == "camera":  # up to 6 cm and 0.15 rad per axis
    return p.replace(cam_pos=0.06 * s * u(k1, (NUM_CAMERAS, 3)), cam_rot=0.15 * s * u(k2, (NUM_CAMERAS, 3)))
  if family == "robot_init":
    return p.replace(robot_init=s * jnp.array([0.08, 0.06, 0.05, 0.6]) * u(k1, (4,)))
  if family == "light":
    return p.replace(light_dir=1.2 * s * u(k1, (3,)), light_scale=1.0 + 0.6 * s * u(k2, ()),
                     ambient_scale=1.0 + 0.6 * s * u(k3, ()))
  if family == "background":
    return p.replace(table_rgb=jax.random.uniform(k1, (3,)), floor_rgb=jax.random.uniform(k2, (3,)),
                     background_mix=s)
  if family == "noise":
    return p.replace(image_noise=12.0 * s, proprio_noise=0.01 * s)
  if family == "layout":
    # Placement noise grows with the level, and (after LIBERO-Plus) distractor objects appear: `level`
    # of them (a fractional level counts its floor), placed closer to the task's objects, targets and
    # push paths as the level rises (clearance 4, 3, 2 cm beyond the open gripper's reach around an
    # object and beyond the fixtures' and distractors' edges). Env.reset places them.
    count = jnp.floor(lv + 1e-4)
    return p.replace(layout_scale=0.03 * s, distractors=count,
                     distractor_gap=jnp.where(count > 0, 0.05 - 0.01 * lv, 0.0),
                     distractor_u=jnp.where(count > 0, jax.random.uniform(
                         k2, (NUM_DISTRACTORS, DISTRACTOR_CANDIDATES, 2)), 0.0),
                     distractor_yaw=jnp.where(count > 0, jax.random.uniform(
                         k3, (NUM_DISTRACTORS,), maxval=2 * jnp.pi), 0.0))
  if family == "displace":  # 2-4 cm in a random direction, once, during the approach
    t = jnp.floor(jax.random.uniform(k1, (), minval=DISPLACE_STEPS[0], maxval=DISPLACE_STEPS[1] + 1))
    angle = jax.random.uniform(k2, (), maxval=2 * jnp.pi)
    dist = (0.02 + 0.02 * s) * jnp.array([jnp.cos(angle), jnp.sin(angle)])
    return p.replace(displace_t=jnp.where(lv > 0, t, -1.0), displace_xy=jnp.where(lv > 0, dist, 0.0))
  return p  # language


_SYNONYMS = {
    "pick up": ("grab", "lift up", "take"), "place": ("put", "set", "drop"), "put": ("place", "set"),
    "cube": ("block", "box"), "bowl": ("dish", "basin"), "plate": ("platter", "saucer"),
    "push": ("shove", "slide"), "open": ("pull open",), "basket": ("bin", "crate"),
    "left": ("left-hand side",), "right": ("right-hand side",), "can": ("tin",),
}
_FILLERS = ("please", "carefully", "now", "gently", "quickly", "the robot should")
_DISTRACTORS = ("near the window", "while the music plays", "as usual", "before lunch", "for me")


def paraphrase(instruction: str, key_int: int, level: int) -> str:
  """Host-side language perturbation: level 1 synonyms, 2 adds fillers, 3 adds distractor clauses.

  Deterministic in (instruction, key_int, level); level 0 returns the instruction unchanged.
  """
  if not 0 <= int(level) < LEVELS:
    raise ValueError(f"level: expected 0..{LEVELS - 1}, got {level}")
  rng = np.random.default_rng([int(key_int) % (2**32), int(level)])
  text = instruction
  if level >= 1:
    for phrase, options in _SYNONYMS.items():
      if phrase in text and rng.random() < 0.7:
        text = text.replace(phrase, options[rng.integers(len(options))], 1)
  if level >= 2:
    text = f"{_FILLERS[rng.integers(len(_FILLERS))]} {text}"
  if level >= 3:
    text = f"{text} {_DISTRACTORS[rng.integers(len(_DISTRACTORS))]}"
  return text
