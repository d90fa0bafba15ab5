"""The Env API (after mujoco_playground's MjxEnv): pure, unbatched reset / step / observe; callers vmap.

Action (7,): delta end-effector position (3, times POS_SCALE m), delta rotation (3, axis-angle times
ROT_SCALE rad; the gripper is top-down, so only the z (yaw) component acts), gripper command (1,
-1 open .. +1 closed). Everything is clipped to [-1, 1] first. Proprio (7,): hand position (3), hand
rotation as axis-angle (3, (0, 0, yaw)), gripper opening (1, 1 open .. 0 closed).
"""

from __future__ import annotations

import dataclasses
from typing import Any

import chex
import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from flax import struct
from mujoco import mjx

from envs import perturb as perturb_lib
from envs import render as render_lib
from envs import scene as scene_lib
from envs import tasks as tasks_lib

CONTROL_HZ = 20.0
POS_SCALE = 0.02  # m per control step at |action| = 1 (0.4 m/s)
ROT_SCALE = 0.15  # rad per control step
_KIND = {k: i for i, k in enumerate(tasks_lib.KINDS)}
# Distractor placement (Env._place_distractors): the table area for their centres (x0, y0), (x1, y1),
# in which the third camera sees a whole distractor; the push path's half width (the pads and the cube
# they push, 3.5 cm) and how far behind the object it starts (the expert lowers its pusher 7 cm behind).
DISTRACTOR_AREA = ((-0.29, -0.2), (0.29, 0.33))
PUSH_PATH_HALF_WIDTH = 0.035
PUSH_PATH_BEHIND = 0.08
PUSH_REACH = 0.035  # m: a push stage holds once its object rests this close to its marker (xy)
PROGRESS_FLAGS = ("lifted", "over_goal", "released")  # State.info["progress"], Env.progress
# Around a task object the keep-out is at least the open gripper's reach from its centre (the pads'
# outer faces, 5.7 cm), so the descending pads never pass through a distractor.
GRIPPER_REACH = 0.006 + scene_lib.FINGER_OPEN + 0.006
# The drawer's keep-out beyond the cabinet: it opens 16 cm toward -y, its handle 3.5 cm out, and the
# pulling hand's pads reach 6 cm around the handle.
_DRAWER_REACH = 0.08 + 0.035 + 0.16 + 0.06


@struct.dataclass
class State:
  """One episode's state; every field unbatched (vmap adds a leading B)."""
  data: mjx.Data
  proprio: jax.Array  # f32 (7,)
  reward: jax.Array  # f32 []
  done: jax.Array  # bool []
  success: jax.Array  # bool [] latched
  unstable: jax.Array  # bool [] NaN physics: done, never success
  t: jax.Array  # int32 [] control steps taken
  task_id: jax.Array  # int32 []
  rng: jax.Array  # key
  metrics: dict[str, jax.Array]
  # stage_done bool (2,); perturb Perturb; progress {lifted, over_goal, released} bool []: whether
  # stage 0's object has been off the table / over its target / let go over it at any step (where a
  # failure stopped); progress_step {same keys} int32 []: the control step (t after it) at which each
  # first held, -1 while it has not (when, on the clock of success's t, so that the phases of a
  # policy can be placed on its chunk grid)
  info: dict[str, Any]


@dataclasses.dataclass(frozen=True, eq=False)
class Env:
  """A task suite in one MJX scene. Build with `envs.make`."""
  suite: str
  dynamic: bool
  image_size: int
  max_steps: int
  tasks: tuple[tasks_lib.TaskSpec, ...]
  spec: tasks_lib.SuiteSpec
  model: mujoco.MjModel
  mx: mjx.Model
  substeps: int
  tables: dict[str, np.ndarray]
  render_defaults: render_lib.RenderParams
  control_hz: float = CONTROL_HZ
  action_dim: int = 7
  proprio_dim: int = 7
  cameras: tuple[str, ...] = ("third", "wrist")

  # -- reset ----------------------------------------------------------------------------------------
  def reset(self, key: jax.Array, task_id, perturb: perturb_lib.Perturb | None = None) -> State:
    """A new episode of task `task_id` (int32 []); `perturb` (unbatched Perturb) defaults to identity."""
    p = perturb_lib.identity() if perturb is None else perturb
    chex.assert_shape(p.robot_init, (4,), custom_message="perturb.robot_init: pass one unbatched Perturb")
    tb = self.tables
    k_obj, k_yaw, k_hand, k_turn, k_rng = jax.random.split(key, 5)
    qpos = jnp.asarray(self.model.qpos0, jnp.float32)
    hand = jnp.asarray(scene_lib.HAND_HOME + (0.0,)) + p.robot_init
    hand = hand + jax.random.uniform(k_hand, (4,), minval=-1, maxval=1) * jnp.array([0.02, 0.02, 0.01, 0.1])
    qpos = qpos.at[tb["hand_qadr"][:4]].set(hand)
    qpos = qpos.at[tb["hand_qadr"][4:]].set(scene_lib.FINGER_OPEN)
    n = tb["obj_qadr"].shape[0]
    half = 0.015 + p.layout_scale
    xy = jnp.asarray(tb["obj_xy"]) + jax.random.uniform(k_obj, (n, 2), minval=-1, maxval=1) * half
    yaw = jax.random.uniform(k_yaw, (n,), minval=-0.3, maxval=0.3)
    quat = jnp.stack([jnp.cos(yaw / 2), jnp.zeros(n), jnp.zeros(n), jnp.sin(yaw / 2)], -1)
    pose = jnp.concatenate([xy, jnp.asarray(tb["obj_rest"])[:, None] + 0.002, quat], -1)  # (n, 7)
    qpos = qpos.at[tb["obj_qadr"][:, None] + jnp.arange(7)].set(pose)
    ctrl = jnp.zeros(self.model.nu).at[:4].set(hand).at[4:6].set(scene_lib.FINGER_OPEN)
    if self.dynamic:
      qpos = qpos.at[tb["turntable_qadr"]].set(jax.random.uniform(k_turn, (), maxval=2 * jnp.pi))
      ctrl = ctrl.at[6].set(scene_lib.TURNTABLE_OMEGA)
    data = mjx.make_data(self.mx).replace(qpos=qpos, ctrl=ctrl)
    mocap_pos, mocap_quat = self._place_distractors(p, xy, data.mocap_pos, data.mocap_quat)
    data = data.replace(mocap_pos=mocap_pos, mocap_quat=mocap_quat)
    data = mjx.forward(self.mx, data)
    task_id = jnp.asarray(task_id, jnp.int32)
    zero = jnp.float32(0.0)
    return State(data=data, proprio=self._proprio(data), reward=zero, done=jnp.bool_(False),
                 success=jnp.bool_(False), unstable=jnp.bool_(False), t=jnp.int32(0), task_id=task_id,
                 rng=k_rng, metrics={"success": zero, "unstable": zero, "stages_done": zero},
                 info={"stage_done": jnp.zeros(2, bool), "perturb": p,
                       "progress": {k: jnp.bool_(False) for k in PROGRESS_FLAGS},
                       "progress_step": {k: jnp.int32(-1) for k in PROGRESS_FLAGS}})

  def _place_distractors(self, p: perturb_lib.Perturb, obj_xy: jax.Array, pos0: jax.Array,
                         quat0: jax.Array) -> tuple[jax.Array, jax.Array]:
    """Mocap poses of the distractors: the first `p.distractors` go on the table, the rest stay hidden.

    Distractor i takes the first of its candidate spots (p.distractor_u, scaled to DISTRACTOR_AREA)
    whose footprint clears by p.distractor_gap: the open gripper's reach around each task object where
    reset put it (obj_xy (n, 2)), the fixtures (the whole turntable in the dynamic variant), the
    cabinet with its opened drawer and the pulling hand, the push paths from every object to every
    marker, and the distractors placed before it. One with no clear candidate stays hidden (with 64
    candidates that was never seen in the goal suite, the most crowded). Where none is placed (level 0)
    the result is pos0 / quat0 exactly.
    """
    tb = self.tables
    lo, hi = jnp.asarray(tb["distractor_area"][0]), jnp.asarray(tb["distractor_area"][1])
    cand = lo + p.distractor_u * (hi - lo)  # (D, M, 2)
    gap = p.distractor_gap
    obj_r = jnp.asarray(tb["obj_keepout"])
    circles, rects, markers = tb["distractor_circles"], tb["distractor_rects"], tb["push_goals"]
    placed_xy, placed_r, placed_on = [], [], []
    pos, quat = pos0, quat0
    for i in range(perturb_lib.NUM_DISTRACTORS):
      c, r = cand[i], float(tb["distractor_radius"][i])
      clear = lambda dist, radius: dist > radius + r + gap  # noqa: E731
      ok = jnp.all(clear(jnp.linalg.norm(c[:, None] - obj_xy[None], axis=-1), obj_r[None]), -1)
      if circles.shape[0]:
        ok &= jnp.all(clear(jnp.linalg.norm(c[:, None] - circles[None, :, :2], axis=-1), circles[None, :, 2]), -1)
      if rects.shape[0]:
        m = r + gap
        inside = ((c[:, None, 0] > rects[None, :, 0] - m) & (c[:, None, 0] < rects[None, :, 2] + m)
                  & (c[:, None, 1] > rects[None, :, 1] - m) & (c[:, None, 1] < rects[None, :, 3] + m))
        ok &= ~jnp.any(inside, -1)
      if markers.shape[0]:  # segments (n objects x P markers), from behind each object to the marker
        goal = jnp.asarray(markers)[None]  # (1, P, 2)
        to_goal = goal - obj_xy[:, None]
        unit = to_goal / jnp.maximum(jnp.linalg.norm(to_goal, axis=-1, keepdims=True), 1e-6)
        start = obj_xy[:, None] - PUSH_PATH_BEHIND * unit  # (n, P, 2)
        seg = goal - start
        rel = c[:, None, None] - start[None]  # (M, n, P, 2)
        t = jnp.clip(jnp.sum(rel * seg, -1) / jnp.maximum(jnp.sum(seg * seg, -1), 1e-12), 0.0, 1.0)
        dist = jnp.linalg.norm(rel - t[..., None] * seg, axis=-1)
        ok &= jnp.all(clear(dist, PUSH_PATH_HALF_WIDTH), (-2, -1))
      for xy_j, r_j, on_j in zip(placed_xy, placed_r, placed_on):
        ok &= ~on_j | clear(jnp.linalg.norm(c - xy_j, axis=-1), r_j)
      k = jnp.argmax(ok)
      on = (i < p.distractors) & ok[k]
      placed_xy.append(c[k])
      placed_r.append(r)
      placed_on.append(on)
      mid = int(tb["distractor_mocap"][i])
      yaw = p.distractor_yaw[i]
      target = jnp.concatenate([c[k], jnp.asarray(tb["distractor_rest"][i:i + 1])])
      pos = pos.at[mid].set(jnp.where(on, target, pos0[mid]))
      q = jnp.stack([jnp.cos(yaw / 2), 0.0, 0.0, jnp.sin(yaw / 2)])
      quat = quat.at[mid].set(jnp.where(on, q, quat0[mid]))
    return pos, quat

  # -- step -----------------------------------------------------------------------------------------
  def step(self, state: State, action: jax.Array, *, prior: jax.Array | None = None,
           prior_substeps: jax.Array | int = 0) -> State:
    """One 20 Hz control step (physics only). action f32 (7,). A no-op once state.done.

    prior f32 (7,), prior_substeps int [] in [0, substeps): an action that arrives mid-step (a
    sub-step inference latency, sjax.latency): the step's first prior_substeps physics substeps
    run with prior's command (what the robot still held), the rest with action's; both are deltas
    from the same commanded pose, and action's command is the one the step leaves in place.
    """
    a = self._check_action(action, "action")
    d = self._displace(state)
    ctrl = self._command(d.ctrl, a)
    if prior is None:
      d = jax.lax.fori_loop(0, self.substeps, lambda _, x: mjx.step(self.mx, x), d.replace(ctrl=ctrl))
    else:
      early = self._command(d.ctrl, self._check_action(prior, "prior"))
      m = jnp.asarray(prior_substeps, jnp.int32)
      d = jax.lax.fori_loop(0, self.substeps, lambda k, x: mjx.step(
          self.mx, x.replace(ctrl=jnp.where(k < m, early, ctrl))), d).replace(ctrl=ctrl)
    unstable = ~(jnp.all(jnp.isfinite(d.qpos)) & jnp.all(jnp.isfinite(d.qvel)))
    d = jax.tree.map(lambda new, old: jnp.where(unstable, old, new), d, state.data)
    stage_done = state.info["stage_done"] | self.stage_success(d, state.task_id)
    latched = state.info["progress"]
    progress = jax.tree.map(jnp.logical_or, latched, self.progress(d, state.task_id, latched["lifted"]))
    success = jnp.all(stage_done) & ~unstable
    t = state.t + 1
    first = jax.tree.map(lambda was, now, step: jnp.where(now & ~was, t, step),
                         latched, progress, state.info["progress_step"])
    done = success | unstable | (t >= self.max_steps)
    new = state.replace(
        data=d, proprio=self._proprio(d), reward=success.astype(jnp.float32), done=done,
        success=success, unstable=unstable, t=t,
        metrics={"success": success.astype(jnp.float32), "unstable": unstable.astype(jnp.float32),
                 "stages_done": jnp.sum(stage_done).astype(jnp.float32)},
        info={**state.info, "stage_done": stage_done, "progress": progress, "progress_step": first})
    return jax.tree.map(lambda old, nw: jnp.where(state.done, old, nw), state, new)

  def _check_action(self, action, name: str) -> jax.Array:
    action = jnp.asarray(action)
    if action.shape != (self.action_dim,):
      raise ValueError(f"{name}: expected shape ({self.action_dim},) per episode, got {action.shape} "
                       "(vmap env.step over a batch)")
    return jnp.clip(jnp.nan_to_num(action.astype(jnp.float32)), -1.0, 1.0)

  def _command(self, ctrl: jax.Array, a: jax.Array) -> jax.Array:
    """The actuator command after action a (clipped) from the commanded pose ctrl."""
    target = ctrl[:4] + jnp.concatenate([a[:3] * POS_SCALE, a[5:6] * ROT_SCALE])
    lo, hi = self.mx.actuator_ctrlrange[:4, 0], self.mx.actuator_ctrlrange[:4, 1]
    ctrl = ctrl.at[:4].set(jnp.clip(target, lo, hi))
    return ctrl.at[4:6].set(scene_lib.FINGER_OPEN * (1.0 - a[6]) / 2.0)

  def _displace(self, state: State) -> mjx.Data:
    """The displace perturbation: at step displace_t, the task's first object, if still resting on
    the table, jumps by displace_xy (its velocity zeroed) before this step's physics."""
    p, tb, d = state.info["perturb"], self.tables, state.data
    obj = jnp.asarray(tb["stage_obj"])[state.task_id][0]
    adr = jnp.asarray(tb["obj_qadr"])[obj]
    resting = d.xpos[jnp.asarray(tb["obj_body"])[obj]][2] < jnp.asarray(tb["obj_rest"])[obj] + 0.01
    now = (state.t.astype(jnp.float32) == p.displace_t) & resting
    xy = jax.lax.dynamic_slice(d.qpos, (adr,), (2,)) + jnp.where(now, p.displace_xy, 0.0)
    qvel = jnp.where(now, d.qvel.at[jnp.asarray(tb["obj_dadr"])[obj] + jnp.arange(6)].set(0.0), d.qvel)
    return d.replace(qpos=jax.lax.dynamic_update_slice(d.qpos, xy, (adr,)), qvel=qvel)

  # -- success --------------------------------------------------------------------------------------
  def stage_success(self, data: mjx.Data, task_id) -> jax.Array:
    """bool (2,): whether each stage's predicate holds on `data` (unused stages hold trivially)."""
    tb = self.tables
    kinds = jnp.asarray(tb["stage_kind"])[task_id]
    objs = jnp.asarray(tb["stage_obj"])[task_id]
    tgts = jnp.asarray(tb["stage_target"])[task_id]
    return jax.vmap(lambda k, o, g: self._predicate(data, k, o, g))(kinds, objs, tgts)

  def progress(self, data: mjx.Data, task_id, was_lifted=False) -> dict[str, jax.Array]:
    """How far stage 0 has got on `data`, for telling failures apart: {lifted: its object is 3 cm
    above its rest height (grasped and carried), over_goal: a place or push stage's object is within
    its success radius of the target in xy (carried there, whatever its height), released: a place
    stage's object, lifted now or before (was_lifted: the episode's latch), is over its goal while
    the fingers are commanded open (let go there: a failure with it set fell out or bounced off;
    without it, it was never let go over the goal)}."""
    tb = self.tables
    kind = jnp.asarray(tb["stage_kind"])[task_id][0]
    obj, target = jnp.asarray(tb["stage_obj"])[task_id][0], jnp.asarray(tb["stage_target"])[task_id][0]
    pos, rest, _, dxy = self._geometry(data, obj, target)
    place_reach = scene_lib.PLACE_REACH * jnp.asarray(tb["fix_radius"])[target]
    reach = jnp.where(kind == _KIND["push"], PUSH_REACH, place_reach)
    movable = (kind == _KIND["place"]) | (kind == _KIND["push"]) | (kind == _KIND["lift"])
    lifted = movable & (pos[2] > rest + 0.03)
    over_goal = ((kind == _KIND["place"]) | (kind == _KIND["push"])) & (dxy < reach)
    opened = finger_command(data) > 0.5 * scene_lib.FINGER_OPEN  # the command, not the fingers: no lag
    return {"lifted": lifted, "over_goal": over_goal,
            "released": (kind == _KIND["place"]) & (lifted | was_lifted) & over_goal & opened}

  def _geometry(self, data, obj, target):
    """(object position, its rest height, target position, their xy distance) on `data`: what the
    success predicate and the progress flags both read."""
    tb = self.tables
    pos = data.xpos[jnp.asarray(tb["obj_body"])[obj]]
    goal = data.xpos[jnp.asarray(tb["fix_body"])[target]]
    return pos, jnp.asarray(tb["obj_rest"])[obj], goal, jnp.linalg.norm(pos[:2] - goal[:2])

  def _predicate(self, data, kind, obj, target):
    tb = self.tables
    pos, rest, goal, dxy = self._geometry(data, obj, target)
    radius = jnp.asarray(tb["fix_radius"])[target]
    resting = (pos[2] < goal[2] + rest + 0.015) & (pos[2] > goal[2] + rest - 0.02)
    place = (dxy < scene_lib.PLACE_REACH * radius) & resting
    push = (dxy < PUSH_REACH) & resting  # on the marker, not carried over it
    drawer = data.qpos[tb["drawer_qadr"]] > 0.1 if tb["drawer_qadr"] >= 0 else jnp.bool_(False)
    lift = pos[2] > rest + 0.08
    return jnp.select([kind == _KIND["place"], kind == _KIND["push"], kind == _KIND["drawer"],
                       kind == _KIND["lift"]], [place, push, drawer, lift], jnp.bool_(True))

  # -- observe --------------------------------------------------------------------------------------
  def _proprio(self, data: mjx.Data) -> jax.Array:
    q = data.qpos[self.tables["hand_qadr"]]
    opening = (q[4] + q[5]) / (2 * scene_lib.FINGER_OPEN)
    return jnp.concatenate([q[:3], jnp.zeros(2), q[3:4], opening[None]]).astype(jnp.float32)

  def render_params(self, p: perturb_lib.Perturb) -> render_lib.RenderParams:
    """The renderer's parameters under perturbation p (camera, light, background fields)."""
    base = self.render_defaults
    rgba = base.geom_rgba
    for gid, rgb in ((self.tables["table_geom"], p.table_rgb), (self.tables["floor_geom"], p.floor_rgb)):
      rgba = rgba.at[gid, :3].set((1 - p.background_mix) * rgba[gid, :3] + p.background_mix * rgb)
    light = base.light_dir + p.light_dir
    return base.replace(cam_pos=base.cam_pos + p.cam_pos, cam_rot=base.cam_rot + p.cam_rot,
                        light_dir=light / jnp.maximum(jnp.linalg.norm(light), 1e-6),
                        light_intensity=base.light_intensity * p.light_scale,
                        ambient=base.ambient * p.ambient_scale, geom_rgba=rgba)

  def observe(self, state: State, perturb: perturb_lib.Perturb | None = None) -> dict[str, jax.Array]:
    """{"images": uint8 (C, R, R, 3), "proprio": f32 (7,)} of one state (renders: the costly part).

    perturb defaults to the one the episode was reset with; sensor noise is seeded by (rng, t).
    """
    p = state.info["perturb"] if perturb is None else perturb
    images = render_lib.render(self.mx, state.data, self.render_params(p), cameras=self.tables["cam_ids"],
                               image_size=self.image_size)
    k_img, k_pro = jax.random.split(jax.random.fold_in(state.rng, state.t))
    noisy = images.astype(jnp.float32) + p.image_noise * jax.random.normal(k_img, images.shape)
    images = jnp.where(p.image_noise > 0, jnp.clip(jnp.round(noisy), 0, 255), images).astype(jnp.uint8)
    proprio = state.proprio + p.proprio_noise * jax.random.normal(k_pro, (self.proprio_dim,))
    return {"images": images, "proprio": proprio}


def finger_command(data: mjx.Data) -> jax.Array:
  """The fingers' commanded joint position (m), 0 closed to scene.FINGER_OPEN open, f32 []: what
  Env.step writes to ctrl[4:6] from the action's gripper dim (the joints follow it with a lag)."""
  return jnp.mean(data.ctrl[4:6])


def _tables(m: mujoco.MjModel, spec: tasks_lib.SuiteSpec, dynamic: bool) -> dict[str, Any]:
  """Integer/float index tables so that task data is indexed by a traced task_id."""
  body = lambda n: mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, n)
  jnt = lambda n: int(m.jnt_qposadr[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, n)])
  geom = lambda n: mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, n)
  obj_names = [o.name for o in spec.objects]
  fix_names = [f.name for f in spec.fixtures]
  kind = np.zeros((len(spec.tasks), 2), np.int32)
  obj = np.zeros_like(kind)
  tgt = np.zeros_like(kind)
  for i, task in enumerate(spec.tasks):
    for j, (k, o, g) in enumerate(task.stages):
      kind[i, j] = _KIND[k]
      obj[i, j] = obj_names.index(o) if o else 0
      tgt[i, j] = fix_names.index(g) if g else 0
  has_drawer = any(f.kind == "drawer" for f in spec.fixtures)
  # Keep-out circles (x, y, radius) and rectangles (x0, y0, x1, y1) for distractors; see _place_distractors.
  circles, rects = [], []
  for f in spec.fixtures:
    if f.kind == "drawer":
      rects.append((f.xy[0] - 0.09, f.xy[1] - _DRAWER_REACH, f.xy[0] + 0.09, f.xy[1] + 0.08))
    elif not (dynamic and f.on_turntable):
      r = scene_lib.CONTAINER_RADIUS[f.kind] * (np.sqrt(2) if f.kind in ("basket", "goal") else 1.0)
      circles.append((f.xy[0], f.xy[1], r + 0.008))  # + the bowl's rim
  if dynamic:
    circles.append((spec.turntable_xy[0], spec.turntable_xy[1], scene_lib.TURNTABLE_RADIUS))
  distractor_bodies = [body(o.name) for o in scene_lib.DISTRACTORS]
  return {
      "hand_qadr": np.array([jnt(j) for j in scene_lib.HAND_JOINTS], np.int32),
      "obj_qadr": np.array([jnt(n) for n in obj_names], np.int32),
      "obj_dadr": np.array([int(m.jnt_dofadr[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, n)])
                            for n in obj_names], np.int32),
      "obj_body": np.array([body(n) for n in obj_names], np.int32),
      "obj_xy": np.array([o.xy for o in spec.objects], np.float32),
      "obj_rest": np.array([o.rest_z for o in spec.objects], np.float32),
      "obj_half_width": np.array([min(o.size[0], o.size[1]) if o.shape == "box" else o.size[0]
                                  for o in spec.objects], np.float32),
      "obj_yaw_period": np.array([np.pi / 2 if o.shape == "box" and o.size[0] == o.size[1] else np.pi
                                  for o in spec.objects], np.float32),
      "fix_body": np.array([body(n) for n in fix_names], np.int32),
      "fix_radius": np.array([scene_lib.CONTAINER_RADIUS.get(f.kind, 0.05) for f in spec.fixtures], np.float32),
      "stage_kind": kind, "stage_obj": obj, "stage_target": tgt,
      "drawer_qadr": jnt("drawer") if has_drawer else -1,
      "handle_geom": geom("handle") if has_drawer else -1,
      "turntable_qadr": jnt("turntable") if dynamic else -1,
      "table_geom": geom("table"), "floor_geom": geom("floor"),
      "cam_ids": render_lib.camera_ids(m, ("third", "wrist")),
      "obj_keepout": np.array([max(scene_lib.footprint_radius(o), GRIPPER_REACH) for o in spec.objects],
                              np.float32),
      "distractor_mocap": np.array([m.body_mocapid[b] for b in distractor_bodies], np.int32),
      "distractor_rest": np.array([o.rest_z for o in scene_lib.DISTRACTORS], np.float32),
      "distractor_radius": np.array([scene_lib.footprint_radius(o) for o in scene_lib.DISTRACTORS], np.float32),
      "distractor_area": np.array(DISTRACTOR_AREA, np.float32),
      "distractor_circles": np.array(circles, np.float32).reshape(-1, 3),
      "distractor_rects": np.array(rects, np.float32).reshape(-1, 4),
      "push_goals": np.array([f.xy for f in spec.fixtures if f.kind == "goal"], np.float32).reshape(-1, 2),
  }


def make(suite: str, *, dynamic: bool = False, image_size: int = 32, **overrides) -> Env:
  """Builds suite `suite` (envs.SUITES). overrides: max_steps (int), substeps (int, default 10).

  dynamic=True puts the suite's targets on a turntable at 22.5 deg/s; only tasks with
  `TaskSpec.dynamic_ok` have a moving target then. Unknown suite/override: ValueError naming it.
  """
  spec = tasks_lib.get_suite(suite)
  unknown = sorted(set(overrides) - {"max_steps", "substeps"})
  if unknown:
    raise ValueError(f"envs.make: unknown override(s) {unknown}; known: max_steps, substeps")
  if not isinstance(image_size, int) or image_size <= 0:
    raise ValueError(f"image_size: expected a positive int, got {image_size!r}")
  max_steps = int(overrides.get("max_steps", spec.max_steps))
  substeps = int(overrides.get("substeps", round(1.0 / (CONTROL_HZ * scene_lib.TIMESTEP))))
  if max_steps < 1 or substeps < 1:
    raise ValueError(f"max_steps and substeps must be >= 1, got {max_steps}, {substeps}")
  scene = scene_lib.SceneSpec(spec.objects, spec.fixtures, spec.turntable_xy, dynamic)
  m = mujoco.MjModel.from_xml_string(scene_lib.build_xml(scene))
  mx = mjx.put_model(m, impl="jax")
  tables = _tables(m, spec, dynamic)
  return Env(suite=suite, dynamic=dynamic, image_size=image_size, max_steps=max_steps, tasks=spec.tasks,
             spec=spec, model=m, mx=mx, substeps=substeps, tables=tables,
             render_defaults=render_lib.default_params(m, ("third", "wrist")))
