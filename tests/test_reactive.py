"""The reactive (state-feedback) expert: it solves the grasping tasks under DART noise, and its
action is a function of the state, not of the episode's history (what makes it a labeller for
states another policy drove: BUILD_NOTES "The copycat test at beta = 0")."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import envs
from envs import expert, reactive, scene, tasks

KINDS = tasks.KINDS


@pytest.fixture(scope="module")
def spatial():
  env = envs.make("spatial", max_steps=100)
  return env, reactive.make(env)


def test_reactive_expert_solves_every_spatial_task_under_dart_noise(spatial):
  # one episode per task, the executed motion noised as DART data is (gen_data --exec_noise=0.3);
  # the push task is the script's (unchanged), the place and lift tasks the controller's
  env, ex = spatial
  n = len(env.tasks)
  run = jax.jit(lambda keys, ids: jax.lax.map(
      lambda a: expert.rollout(env, ex, a[0], a[1], exec_noise=0.3)[0], (keys, ids)))
  final = run(jax.random.split(jax.random.PRNGKey(0), n), jnp.arange(n, dtype=jnp.int32))
  solved = dict(zip([t.name for t in env.tasks], np.asarray(final.success)))
  assert all(solved.values()), solved
  assert not np.asarray(final.unstable).any()


def _place_task(env):
  kinds = np.asarray(env.tables["stage_kind"])
  return int(np.nonzero((kinds[:, 0] == KINDS.index("place")) & (kinds[:, 1] == KINDS.index("none")))[0][0])


def test_reactive_label_is_a_function_of_the_state(spatial):
  env, ex = spatial
  quiet = reactive.make(env, noise=0.0)
  task = _place_task(env)
  state = jax.jit(env.reset)(jax.random.PRNGKey(1), jnp.int32(task))  # eager MJX: ~50 s of op compiles
  tb = env.tables
  obj = int(tb["stage_obj"][task, 0])
  obj_pos = state.data.xpos[int(tb["obj_body"][obj])]
  hand_q = np.asarray(tb["hand_qadr"])
  act = jax.jit(lambda es, st: quiet.act(es, st))
  es0 = quiet.init(jax.random.PRNGKey(2), state)
  grasp_z = jnp.maximum(obj_pos[2], 0.018) + es0["z_jitter"]

  def at(hand_xyz, *, closed=False, fingers=scene.FINGER_OPEN):
    d = state.data
    hand = jnp.concatenate([hand_xyz, d.qpos[hand_q[3:4]]])
    d = d.replace(qpos=d.qpos.at[hand_q[:4]].set(hand).at[hand_q[4:6]].set(fingers),
                  ctrl=d.ctrl.at[:4].set(hand).at[4:6].set(0.0 if closed else scene.FINGER_OPEN))
    return state.replace(data=d)

  # the same state under two histories (the script's phase, count and stage it carries along)
  # gives the same label; the script's own label differs with its phase
  st = at(obj_pos.at[2].set(grasp_z + 0.05) + jnp.array([0.02, 0.0, 0.0]))
  later = dict(es0, phase=jnp.int32(4), count=jnp.int32(7), stage=jnp.int32(0))
  np.testing.assert_array_equal(act(es0, st)[1], act(later, st)[1])
  script = jax.jit(expert.make(env, noise=0.0).act)
  assert not np.array_equal(script(es0, st)[1], script(later, st)[1])

  # at the grasp pose with the fingers open: close, in place
  _, a = act(es0, at(obj_pos.at[2].set(grasp_z)))
  assert a[6] == 1.0 and np.abs(np.asarray(a[:3])).max() < 1e-3
  # commanded closed on the object, fingers still open: keep still and closed
  _, a = act(es0, at(obj_pos.at[2].set(grasp_z), closed=True))
  assert a[6] == 1.0 and np.abs(np.asarray(a[:3])).max() < 1e-3
  # squeezed on it: lift (straight up: the object has not cleared the table)
  _, a = act(es0, at(obj_pos.at[2].set(grasp_z), closed=True, fingers=0.019))
  assert a[6] == 1.0 and a[2] > 0.4 and np.abs(np.asarray(a[:2])).max() < 1e-3
  # beside the object, low and 2 cm off: align, and rise only to the funnel (never to travel height)
  st = at(obj_pos.at[2].set(grasp_z + 0.035) + jnp.array([0.02, 0.0, 0.0]))
  _, a = act(es0, st)
  goal_z = grasp_z + reactive.FUNNEL * (0.02 - reactive.ALIGN_XY / 2)
  assert a[0] == -reactive.SPEED and a[6] == -1.0
  np.testing.assert_allclose(a[2], (goal_z - (grasp_z + 0.035)) / envs.core.POS_SCALE, atol=1e-4)
  assert goal_z < expert.TRAVEL_Z - 0.05
  # closed on nothing (a missed grasp): open and approach again
  _, a = act(es0, at(obj_pos.at[2].set(grasp_z) + jnp.array([0.05, 0.0, 0.0]), closed=True, fingers=0.0))
  assert a[6] == -1.0
  assert bool(quiet.finished(es0, jnp.int32(task)))  # no phases: never loses track
  # held, over the target but above the release height: keep holding (let go only low over it)
  tgt_xy = state.data.xpos[int(tb["fix_body"][int(tb["stage_target"][task, 0])]), :2]
  high = at(jnp.concatenate([tgt_xy, jnp.array([0.12])]), closed=True, fingers=0.019)
  high = high.replace(data=high.data.replace(xpos=high.data.xpos.at[int(tb["obj_body"][obj])].set(
      jnp.concatenate([tgt_xy, jnp.array([0.12])]))))
  assert act(es0, high)[1][6] == 1.0
  # a push task is the script's, action for action
  push = [t.name for t in env.tasks].index("push_left_cube_to_marker")
  pushed = jax.jit(env.reset)(jax.random.PRNGKey(1), jnp.int32(push))
  np.testing.assert_array_equal(act(es0, pushed)[1], script(es0, pushed)[1])
  from sjax import dagger  # pylint: disable=g-import-not-at-top
  lab = dagger.labeller(env, "reactive")  # the DAgger labeller: this controller, made once per env
  assert lab is dagger.labeller(env, "reactive") and lab is not dagger.labeller(env, "script")
  np.testing.assert_array_equal(jax.jit(lab.act)(es0, st)[1][6], a[6])
