"""A state-feedback expert for the grasping tasks: its action is a function of the state alone.

The scripted expert (envs/expert.py) is a sequential controller: its phases advance on conditions
its own precise motion meets, so along another policy's path its labels stop being a plan (at
DAgger's beta = 0 they contradicted what ran on 23-27% of the steps and trained a chunked policy
to 0%; BUILD_NOTES "The copycat test at beta = 0"). This controller keeps no phase. Every step it
reads from the state whether the object is held, where it is and where the hand is, and acts:

- not holding: open the fingers and funnel onto the object, the height allowed above the grasp
  growing with the xy and yaw misalignment (FUNNEL m per m, at most up to travel height), so a
  hand that descends while still aligning is corrected by aligning, never by a climb; close when
  the hand is at the grasp pose with the fingers open;
- closing (fingers commanded closed, the object between the pads, still squeezing): keep still;
- holding: carry to the target through the same funnel at release height (lift first: the xy
  motion starts as the object clears LIFT_CLEAR; flat within RELEASE_IN of the target's radius),
  open where it is over the target and low;
  a lift task lifts straight up;
- the object on the target and the fingers open: retreat up.

Its episode-level state is what the script draws once (transit-noise key, grasp-height jitter) and
the target's last position (a turntable's lead). Tasks with a push or drawer stage are the
script's, unchanged (their scripts already re-aim from the state). `finished` is always true: a
controller without phases cannot lose track of an episode another policy drove.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from envs import core
from envs import expert as expert_lib
from envs import scene as scene_lib

FUNNEL = 2.5  # m of allowed height above the grasp (or release) point per m of xy misalignment
YAW_FUNNEL = 0.3  # m of allowed height per radian of yaw misalignment
ALIGN_XY = 0.008  # m: the script's alignment tolerance before it closes
ALIGN_YAW = 0.08  # rad: the script's yaw tolerance
AT_GRASP_Z = 0.006  # m
SQUEEZE_MARGIN = 0.001  # m: a closing grip has settled once the fingers are within this of the
# object's half-width across the pads (a pad's inner face sits at the finger joint's position)
OPEN_ENOUGH = 0.9  # of FINGER_OPEN: the fingers count as open (free to descend around the object)
LIFT_CLEAR = 0.02  # m the object rises above its table rest height before a carry moves in xy (the
# release point over any target is higher, so lowering onto it never reads as a lift)
SPEED = 0.5  # the largest motion action: paces the placement like the script (which climbs, aligns, descends)
RELEASE_IN = 0.3  # of the target's radius: the object is lowered and let go within this of its centre
RELEASE_Z = 0.01  # m above the release height at which the fingers open


def make(env: core.Env, *, noise: float = expert_lib.NOISE, speed: float = SPEED) -> expert_lib.Expert:
  """The reactive expert for `env` (same interface as envs.expert.make; vmap over episodes).

  speed: the largest motion action (of 1). At SPEED its placement episodes are about as long as
  the script's, so that a task stays longer than the 50-action chunk as the script's does.
  """
  script = expert_lib.make(env, noise=noise)
  tb = {k: jnp.asarray(v) for k, v in env.tables.items() if k != "cam_ids"}
  kinds = env.tables["stage_kind"]
  k_place, k_lift, k_none = (expert_lib._K[k] for k in ("place", "lift", "none"))  # pylint: disable=protected-access
  # per task: every stage is a place, a lift or unused, so this controller acts (else the script)
  reactive_task = jnp.asarray(((kinds == k_place) | (kinds == k_lift) | (kinds == k_none)).all(axis=1))
  # per object: its half-width across the pads as the script grasps it, size[0] for every shape
  # (cubes; long blocks are closed across their narrow x side; a can's or ball's radius)
  grip_half = jnp.asarray([o.size[0] for o in env.spec.objects], jnp.float32)

  def init(key, state: core.State):
    """The script's state (its draws, and its phases for the tasks it keeps)."""
    return script.init(key, state)

  def act(es, state: core.State):
    new_script, script_action = script.act(es, state)
    d = state.data
    done = state.info["stage_done"]
    stage = jnp.where(done[0], 1, 0)
    kind = jnp.where(done[stage], k_none, tb["stage_kind"][state.task_id, stage])
    obj = tb["stage_obj"][state.task_id, stage]
    tgt = tb["stage_target"][state.task_id, stage]
    hand = d.qpos[tb["hand_qadr"][:4]]
    fingers = d.qpos[tb["hand_qadr"][4:6]]
    cmd = d.ctrl[:4]

    obj_pos, grasp_yaw, rest, tgt_pos, lead_xy, grasp_z = expert_lib.grasp_geometry(tb, d, obj, tgt, es)
    release_z = tgt_pos[2] + rest + 0.025

    around = expert_lib.grip_around(d, obj_pos, hand)
    squeezed = jnp.mean(fingers) < grip_half[obj] + SQUEEZE_MARGIN
    holding = around & squeezed
    closing = around & ~squeezed
    fingers_open = jnp.min(fingers) > OPEN_ENOUGH * scene_lib.FINGER_OPEN
    on_target = ((kind == k_place) & (jnp.linalg.norm(obj_pos[:2] - tgt_pos[:2]) < tb["fix_radius"][tgt])
                 & (obj_pos[2] < release_z + 0.01))

    # approach: funnel onto the grasp pose; the fingers must be open to come within 4 cm of it
    yaw_err = jnp.abs(expert_lib._wrap(grasp_yaw - hand[3], 2 * jnp.pi))  # pylint: disable=protected-access
    xy_obj = jnp.linalg.norm(obj_pos[:2] - hand[:2])
    room = expert_lib.TRAVEL_Z - grasp_z
    above = FUNNEL * jnp.maximum(xy_obj - ALIGN_XY / 2, 0.0) + YAW_FUNNEL * jnp.maximum(yaw_err - ALIGN_YAW, 0.0)
    above = jnp.where(fingers_open, above, jnp.maximum(above, 0.04))
    approach = jnp.array([obj_pos[0], obj_pos[1], grasp_z + jnp.clip(above, 0.0, room)])
    at_grasp = ((xy_obj < ALIGN_XY) & (jnp.abs(hand[2] - grasp_z) < AT_GRASP_Z) & (yaw_err < ALIGN_YAW)
                & fingers_open)

    # carry: lift until the object clears, then funnel onto the release point over the target
    xy_tgt = jnp.linalg.norm(lead_xy - hand[:2])
    clear = obj_pos[2] >= rest + LIFT_CLEAR
    carry_xy = jnp.where(clear, lead_xy, hand[:2])
    release_xy = RELEASE_IN * tb["fix_radius"][tgt]  # flat over the target: noise must not bounce it
    carry_z = release_z + jnp.clip(FUNNEL * jnp.maximum(xy_tgt - release_xy, 0.0), 0.0,
                                   expert_lib.TRAVEL_Z - release_z)
    carry_z = jnp.where(clear, carry_z, jnp.maximum(carry_z, hand[2] + core.POS_SCALE))
    carry = jnp.array([carry_xy[0], carry_xy[1], carry_z])
    release = (xy_tgt < release_xy) & (hand[2] < release_z + RELEASE_Z)
    up = jnp.array([hand[0], hand[1], expert_lib.TRAVEL_Z])  # a lift task's goal, and the retreat

    held_goal = jnp.where(kind == k_lift, up, carry)
    goal = jnp.where(holding, held_goal, jnp.where(closing, hand[:3], jnp.where(on_target, up, approach)))
    goal = jnp.where(kind == k_none, up, goal)
    grip = jnp.where(holding, jnp.where((kind == k_place) & release, -1.0, 1.0),
                     jnp.where(closing | (at_grasp & ~on_target), 1.0, -1.0))
    yaw_goal = jnp.where(holding | closing, cmd[3], grasp_yaw)

    xy_err = jnp.linalg.norm(goal[:2] - hand[:2])
    transit = ~closing & (kind != k_none)
    rng, k_noise = jax.random.split(es["rng"])
    delta = (goal - cmd[:3]) / core.POS_SCALE
    delta = delta + transit * noise * jax.random.normal(k_noise, (3,)) * jnp.clip(xy_err / 0.05, 0, 1)
    a_pos = jnp.clip(delta, -speed, speed)
    a_yaw = jnp.clip(expert_lib._wrap(yaw_goal - cmd[3], 2 * jnp.pi) / core.ROT_SCALE, -1.0, 1.0)  # pylint: disable=protected-access
    action = jnp.concatenate([a_pos, jnp.zeros(2), a_yaw[None], jnp.atleast_1d(grip)]).astype(jnp.float32)

    mine = reactive_task[state.task_id]
    action = jnp.where(mine, action, script_action)
    new_es = jax.tree.map(lambda s, r: jnp.where(mine, r, s), new_script,
                          {**es, "rng": rng, "last_target": tgt_pos[:2]})
    return new_es, action

  def finished(es, task_id):
    return jnp.where(reactive_task[task_id], True, script.finished(es, task_id))

  return expert_lib.Expert(init=init, act=act, finished=finished)
