"""Scripted experts: a small state machine per stage kind, pure JAX, unbatched (vmap it).

place / lift: approach above the object, descend, close, lift, move above the target, lower, open,
retreat. push: go behind the object on the line to the marker, lower the half-closed gripper yawed
across that line (a pusher as wide as the object), push in 1 cm steps re-aimed at the object's current
position, and start again from behind it if it slides off the pusher. drawer: above the handle, descend, close, pull, open, retreat.
Targets are read from the current state every step, so a turntable's moving bowl is tracked (with a
lead from the target's last displacement). Seeded noise on the transit motion and the grasp height
makes demonstrations differ. Actions drive the commanded end-effector target (`data.ctrl`), so the
script is exact in the env's own action units.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import jax
import jax.numpy as jnp

from envs import core
from envs import scene as scene_lib
from envs import tasks as tasks_lib

_K = {k: i for i, k in enumerate(tasks_lib.KINDS)}
TRAVEL_Z = 0.15
NOISE = 0.15  # std of the action noise during transit, in action units
# Pushing: a pad is 12 mm thick along the push, a cube 20 mm in half-width, so the hand centre touches
# at 32 mm behind the cube centre (a corner between the pads: less); aiming at 18 mm keeps it pressed.
PUSH_BACKOFF = 0.07  # m behind the object centre where the pusher is lowered
PUSH_REACH = 0.018  # m behind the object centre that the hand is driven to while pushing
PUSH_Z = 0.02  # hand height while pushing (pads span z -5 .. 45 mm)
PUSH_GRIP = 0.6  # fingers 9 mm out: pads 18 mm apart, 42 mm across (a cube corner cannot wedge far)
PUSH_SPEED = 0.5  # action units while pushing (1 cm per step)
PUSH_LATERAL = 0.015  # m off the push line at which the push is restarted from behind
# Feedback labelling (make(feedback=True)): the object counts as held when the fingers are commanded
# closed and its centre is within these of the hand's (a grasp puts the hand at the object's height).
# The pads reach 25 mm above and below the hand and a cube 20 mm from its centre: the policy's grasps
# by the cube's top (hand 30 mm above its centre) hold.
HOLD_XY = 0.03
HOLD_Z = 0.045
APPROACH_NEAR = core.GRIPPER_REACH  # m (xy): within the open gripper's reach a feedback approach keeps its height


# Per stage kind (tasks_lib.KINDS order: none, place, push, drawer, lift), the first phase of the
# script in which it does the task's work: place 4 (carry), push 2 (push), drawer 3 (pull), lift 3.
WORK_PHASE = (0, 4, 2, 3, 3)


class Expert(NamedTuple):
  init: Any  # (key, State) -> expert_state
  act: Any  # (expert_state, State) -> (expert_state, action f32 (7,))
  # (expert_state, task_id) -> bool []: whether the script went through every stage of the task.
  # Its phases advance on its own precise execution, so where a policy drove the env (sjax.dagger)
  # a success the script did not follow means its labels lost track of the state.
  finished: Any = None


def _wrap(angle, period):
  return (angle + period / 2) % period - period / 2


class Grasp(NamedTuple):
  """A grasping stage's geometry, read off the state every step (make's and envs.reactive's act)."""
  obj_pos: jax.Array  # (3,) the object's centre
  grasp_yaw: jax.Array  # [] the hand yaw that closes the pads across it (a long block's narrow side)
  rest: jax.Array  # [] its centre's height resting on the table
  tgt_pos: jax.Array  # (3,) the target fixture's position
  lead_xy: jax.Array  # (2,) the target's xy a few steps ahead (a bowl on the turntable moves)
  grasp_z: jax.Array  # [] the hand's grasp height, with the episode's jitter


def grasp_geometry(tb, data, obj, tgt, es) -> Grasp:
  """Grasp of object `obj` for target fixture `tgt` (int []); tb: env.tables as arrays; es: an
  expert state (its z_jitter, and last_target, the target's xy at the previous step or zeros)."""
  obj_pos = data.xpos[tb["obj_body"][obj]]
  q = data.xquat[tb["obj_body"][obj]]
  obj_yaw = 2 * jnp.arctan2(q[3], q[0])
  period = tb["obj_yaw_period"][obj]
  grasp_yaw = _wrap(obj_yaw, period)
  is_block = period > 2  # long blocks: close across the narrow x side
  grasp_yaw = jnp.where(is_block, _wrap(obj_yaw + jnp.pi / 2, jnp.pi), grasp_yaw)
  tgt_pos = data.xpos[tb["fix_body"][tgt]]
  moved = jnp.where(jnp.any(es["last_target"] != 0), tgt_pos[:2] - es["last_target"], 0.0)
  lead_xy = tgt_pos[:2] + 6.0 * moved
  grasp_z = jnp.maximum(obj_pos[2], 0.018) + es["z_jitter"]
  return Grasp(obj_pos, grasp_yaw, tb["obj_rest"][obj], tgt_pos, lead_xy, grasp_z)


def grip_around(data, obj_pos, hand):
  """Whether the fingers are commanded closed with the object's centre between the pads (HOLD_XY,
  HOLD_Z of the hand's); bool []. Holding it also needs the fingers to have closed on it."""
  rel = obj_pos - hand[:3]
  return ((core.finger_command(data) < 0.5 * scene_lib.FINGER_OPEN)
          & (jnp.linalg.norm(rel[:2]) < HOLD_XY) & (jnp.abs(rel[2]) < HOLD_Z))


def make(env: core.Env, *, noise: float = NOISE, feedback: bool = False) -> Expert:
  """The expert for every task of `env`. Pure, unbatched functions; vmap over episodes.

  feedback=True (a labeller for states another policy drove, sjax.dagger): a place or lift script
  re-reads its phase off the state where the state contradicts it, and acts from where the hand is:
  - holding the object in phases 0-1 (the policy grasped before the script's precise descent
    condition held) -> 2: close and wait where the hand is, then lift;
  - not holding it in phases 3-5 (lift, move, lower) -> 6 (open, retreat) where the object is over
    the target (the policy let go before the script's lowering condition held), else 0 (never
    grasped, or dropped: approach again, fingers open);
  - approaching (phase 0) within APPROACH_NEAR of the object and 3 cm or more below travel height,
    it aligns at the hand's height: the script's approach climbs to travel height first, so at a
    policy that descends while still aligning its labels say "up" (17% of the steps of the
    placement policy's own successes at beta = 0; a policy trained on them flew to the ceiling).
  On the expert's own episodes none of this fires, so its actions are those of the plain script
  (tested); push and drawer scripts are unchanged (push re-aims from the state already).
  """
  tb = {k: jnp.asarray(v) for k, v in env.tables.items() if k != "cam_ids"}
  has_drawer = env.tables["drawer_qadr"] >= 0

  def init(key, state: core.State) -> dict[str, jax.Array]:
    """Expert state: stage, phase, count int32 []; rng key; grasp-height jitter; last target xy;
    with feedback, grasp_here bool [] (the grasp under way is where the policy closed)."""
    k_rng, k_z = jax.random.split(key)
    es = {"stage": jnp.int32(0), "phase": jnp.int32(0), "count": jnp.int32(0), "rng": k_rng,
          "z_jitter": jax.random.uniform(k_z, (), minval=-0.004, maxval=0.004),
          "last_target": jnp.zeros(2)}
    if feedback:  # whether the current grasp is the policy's (closing where the hand is)
      es["grasp_here"] = jnp.bool_(False)
    return es

  def act(es, state: core.State):
    d = state.data
    stage = jnp.minimum(es["stage"], 1)
    kind = tb["stage_kind"][state.task_id, stage]
    kind = jnp.where(es["stage"] > 1, _K["none"], kind)
    obj = tb["stage_obj"][state.task_id, stage]
    tgt = tb["stage_target"][state.task_id, stage]
    hand = d.qpos[tb["hand_qadr"][:4]]
    cmd = d.ctrl[:4]
    phase, count = es["phase"], es["count"]

    obj_pos, grasp_yaw, rest, tgt_pos, lead_xy, grasp_z = grasp_geometry(tb, d, obj, tgt, es)

    approach_z, close_z = TRAVEL_Z, grasp_z
    if feedback:  # the place / lift phase re-read off the state (make's docstring)
      holding = grip_around(d, obj_pos, hand)
      grasping = (kind == _K["place"]) | (kind == _K["lift"])
      # let go over the target: the release the script would do next (open), not a drop to re-grasp
      over = (kind == _K["place"]) & (jnp.linalg.norm(obj_pos[:2] - tgt_pos[:2]) < tb["fix_radius"][tgt])
      resync = jnp.where(holding & (phase <= 1), 2,
                         jnp.where(~holding & (phase >= 3) & (phase <= 5), jnp.where(over, 6, 0), phase))
      resync = jnp.where(grasping, resync, phase)
      grasp_here = (es["grasp_here"] | ((resync == 2) & (phase <= 1))) & (resync != 0)
      phase, count = resync, jnp.where(resync != phase, 0, count)
      close_z = jnp.where(grasp_here, hand[2], grasp_z)  # the policy's grasp: close where the hand is
      # near the object and well below travel height: align there (never climb, then descend)
      near = (jnp.linalg.norm(obj_pos[:2] - hand[:2]) < APPROACH_NEAR) & (hand[2] < TRAVEL_Z - 0.03)
      approach_z = jnp.where(near, hand[2], TRAVEL_Z)

    # place / lift phases: 0 approach, 1 descend, 2 close, 3 lift, 4 move, 5 lower, 6 open, 7 retreat
    place_goals = jnp.stack([
        jnp.array([obj_pos[0], obj_pos[1], approach_z]), jnp.array([obj_pos[0], obj_pos[1], grasp_z]),
        jnp.array([hand[0], hand[1], close_z]), jnp.array([hand[0], hand[1], TRAVEL_Z]),
        jnp.array([lead_xy[0], lead_xy[1], TRAVEL_Z]),
        jnp.array([lead_xy[0], lead_xy[1], tgt_pos[2] + rest + 0.025]),
        jnp.array([lead_xy[0], lead_xy[1], tgt_pos[2] + rest + 0.025]),
        jnp.array([hand[0], hand[1], TRAVEL_Z])])
    place_grip = jnp.array([-1, -1, 1, 1, 1, 1, -1, -1.0])
    # push phases: 0 above the pre-push point (yawed so the two half-closed pads make a broad pusher
    # across the push line), 1 lower, 2 push in short re-aimed steps, 3 rise; then the next stage if the
    # object is on the marker, else (it slid off the pusher) the approach again from behind it.
    to_goal = tgt_pos[:2] - obj_pos[:2]
    direction = to_goal / jnp.maximum(jnp.linalg.norm(to_goal), 1e-6)
    behind = obj_pos[:2] - direction * PUSH_BACKOFF
    contact = obj_pos[:2] - direction * PUSH_REACH
    push_goals = jnp.stack([
        jnp.array([behind[0], behind[1], 0.1]), jnp.array([behind[0], behind[1], PUSH_Z]),
        jnp.array([contact[0], contact[1], PUSH_Z])] + [jnp.array([hand[0], hand[1], 0.1])] * 5)
    rel = hand[:2] - obj_pos[:2]
    off_line = jnp.abs(rel[0] * direction[1] - rel[1] * direction[0]) > PUSH_LATERAL
    push_yaw = jnp.arctan2(direction[1], direction[0])  # pads' local x along the push
    push_yaw = hand[3] + _wrap(push_yaw - hand[3], jnp.pi)  # the pad pair is symmetric under pi
    # drawer phases: 0 above handle, 1 descend, 2 close, 3 pull, 4 open, 5 retreat
    handle = d.geom_xpos[env.tables["handle_geom"]] if has_drawer else jnp.zeros(3)
    drawer_goals = jnp.stack([
        jnp.array([handle[0], handle[1], TRAVEL_Z]), handle, handle,
        jnp.array([handle[0], handle[1] - 0.05, handle[2]]), jnp.array([hand[0], hand[1], hand[2]]),
        jnp.array([hand[0], hand[1], TRAVEL_Z])] + [jnp.array([hand[0], hand[1], TRAVEL_Z])] * 2)
    drawer_grip = jnp.array([-1, -1, 1, 1, -1, -1, -1, -1.0])

    p = jnp.minimum(phase, 7)
    goal = jnp.select([kind == _K["place"], kind == _K["lift"], kind == _K["push"], kind == _K["drawer"]],
                      [place_goals[p], place_goals[jnp.minimum(p, 3)], push_goals[p], drawer_goals[p]],
                      jnp.array([hand[0], hand[1], TRAVEL_Z]))
    grip = jnp.select([kind == _K["place"], kind == _K["lift"], kind == _K["push"], kind == _K["drawer"]],
                      [place_grip[p], place_grip[jnp.minimum(p, 3)], jnp.float32(PUSH_GRIP), drawer_grip[p]],
                      jnp.float32(-1.0))
    yaw_goal = jnp.where(kind == _K["drawer"], 0.0, jnp.where(kind == _K["push"], push_yaw, grasp_yaw))
    yaw_goal = jnp.where((kind == _K["place"]) & (p >= 3), cmd[3], yaw_goal)  # hold yaw while carrying

    err = jnp.linalg.norm(goal - hand[:3])
    xy_err = jnp.linalg.norm(goal[:2] - hand[:2])
    yaw_ok = jnp.abs(_wrap(yaw_goal - hand[3], 2 * jnp.pi)) < 0.08
    drawer_q = d.qpos[env.tables["drawer_qadr"]] if has_drawer else jnp.float32(0.0)
    wait = count >= jnp.where(p == 2, 8, 5)
    advance_place = jnp.select(
        [p == 0, p == 1, p == 2, p == 3, p == 4, p == 5, p == 6, p == 7],
        [(xy_err < 0.008) & yaw_ok, err < 0.006, wait, hand[2] > TRAVEL_Z - 0.02, xy_err < 0.01, err < 0.01,
         wait, hand[2] > TRAVEL_Z - 0.03], False)
    advance_lift = advance_place & (p < 3)
    on_marker = jnp.linalg.norm(to_goal) < 0.02
    pushed = (jnp.linalg.norm(to_goal) < 0.03) | state.info["stage_done"][stage]
    advance_push = jnp.select([p == 0, p == 1, p == 2, p == 3],
                              [(xy_err < 0.01) & yaw_ok, err < 0.008, on_marker | off_line,
                               hand[2] > 0.1 - 0.01], False)
    advance_drawer = jnp.select(
        [p == 0, p == 1, p == 2, p == 3, p == 4, p == 5],
        [xy_err < 0.008, err < 0.006, wait, drawer_q > 0.13, wait, hand[2] > TRAVEL_Z - 0.03], False)
    advance = jnp.select([kind == _K["place"], kind == _K["lift"], kind == _K["push"], kind == _K["drawer"]],
                         [advance_place, advance_lift, advance_push, advance_drawer], False)
    last_phase = jnp.select([kind == _K["drawer"], kind == _K["push"]], [5, 3], 7)
    stage_over = advance & (p == last_phase) & ((kind != _K["push"]) | pushed)
    retry = advance & (p == last_phase) & (kind == _K["push"]) & ~pushed  # back behind the object

    rng, k_noise = jax.random.split(es["rng"])
    transit = ((kind == _K["place"]) & ((p == 0) | (p == 4))) | ((kind == _K["drawer"]) & (p == 0))
    delta = (goal - cmd[:3]) / core.POS_SCALE
    delta = delta + transit * noise * jax.random.normal(k_noise, (3,)) * jnp.clip(xy_err / 0.05, 0, 1)
    speed = jnp.where((kind == _K["push"]) & (p == 2), PUSH_SPEED, 1.0)
    a_pos = jnp.clip(delta, -speed, speed)
    a_yaw = jnp.clip(_wrap(yaw_goal - cmd[3], 2 * jnp.pi) / core.ROT_SCALE, -1.0, 1.0)
    action = jnp.concatenate([a_pos, jnp.zeros(2), a_yaw[None], jnp.atleast_1d(grip)]).astype(jnp.float32)

    new_phase = jnp.where(stage_over | retry, 0, jnp.where(advance, phase + 1, phase))
    new_es = {"stage": es["stage"] + stage_over.astype(jnp.int32), "phase": new_phase,
              "count": jnp.where(advance, 0, count + 1), "rng": rng, "z_jitter": es["z_jitter"],
              "last_target": tgt_pos[:2]}
    if feedback:
      new_es["grasp_here"] = grasp_here & (new_phase != 0)
    return new_es, action

  def finished(es, task_id):
    """The script is past its last stage, or in it at or beyond the phase that does the task's
    work (carrying for place, lifting, pushing, pulling): an env success it did not drive into
    (still approaching, say) means it lost track."""
    last = jnp.sum(tb["stage_kind"][task_id] != _K["none"]) - 1
    kind = tb["stage_kind"][task_id, jnp.clip(last, 0, 1)]
    work = jnp.asarray(WORK_PHASE)[kind]
    return (es["stage"] > last) | ((es["stage"] == last) & (es["phase"] >= work))

  return Expert(init=init, act=act, finished=finished)


EXEC_NOISE_FOLD = 0xDA27  # fold_in tag of the executed-action noise keys (the other keys stay as they were)


def rollout(env: core.Env, expert: Expert, key: jax.Array, task_id, num_steps: int | None = None,
            *, observe: bool = False, perturb=None, exec_noise: float = 0.0):
  """One unbatched expert episode as a lax.scan; vmap over (key, task_id) for a batch.

  exec_noise > 0 (a host float, DART-style data): the env executes the expert's action plus
  N(0, exec_noise^2) on its motion dims (the gripper command stays clean), while `actions` records
  the expert's own action. The expert reads the state every step, so the labels of the states the
  noise pushes it into are its corrections: demonstrations that show recoveries.

  Returns (final State, per-step dict: proprio (T, 7), actions (T, 7), states (T, nq) before each
  action, done (T,) after each action, with observe=True images uint8 (T, C, R, R, 3), and with
  exec_noise > 0 executed (T, 7), the actions the env ran).
  """
  num_steps = env.max_steps if num_steps is None else num_steps
  if not exec_noise >= 0.0:
    raise ValueError(f"exec_noise must be >= 0, got {exec_noise}")
  k_env, k_exp = jax.random.split(key)
  k_noise = jax.random.fold_in(key, EXEC_NOISE_FOLD)
  state = env.reset(k_env, task_id, perturb)
  es = expert.init(k_exp, state)

  def body(carry, t):
    st, e = carry
    e, a = expert.act(e, st)
    out = {"proprio": st.proprio, "actions": a, "states": st.data.qpos}
    if observe:
      obs = env.observe(st)
      out["images"], out["proprio"] = obs["images"], obs["proprio"]
    if exec_noise > 0.0:
      eps = jax.random.normal(jax.random.fold_in(k_noise, t), a.shape).at[-1].set(0.0)
      a = out["executed"] = jnp.clip(a + exec_noise * eps, -1.0, 1.0)
    st = env.step(st, a)
    out["done"] = st.done
    return (st, e), out

  (state, _), traj = jax.lax.scan(body, (state, es), jnp.arange(num_steps))
  return state, traj
