"""Env API, success predicates, perturbations, turntable and input errors (tiny shapes, shared jits)."""

import dataclasses

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from mujoco import mjx

import envs
from envs import dataset, expert, perturb, render, scene, tasks

ALL_TASKS = [(s, t.name) for s in tasks.SUITES for t in tasks.get_suite(s).tasks]


@pytest.fixture(scope="session")
def goal_env():
  return envs.make("goal", image_size=16, max_steps=40)


@pytest.fixture(scope="session")
def goal_fns(goal_env):
  return {"reset": jax.jit(goal_env.reset), "step": jax.jit(goal_env.step),
          "observe": jax.jit(goal_env.observe)}


@pytest.fixture(scope="session")
def goal_state(goal_fns):
  return goal_fns["reset"](jax.random.PRNGKey(0), jnp.int32(0), perturb.identity())


def _native_data(env, edit=None):
  """mjx.Data of the env's initial pose after `edit(m, d)`, via native MuJoCo (no jit compile)."""
  d = mujoco.MjData(env.model)
  if edit:
    edit(env.model, d)
  mujoco.mj_forward(env.model, d)
  return mjx.put_data(env.model, d)


def test_state_and_observation_shapes_and_dtypes(goal_env, goal_fns, goal_state):
  s = goal_state
  assert s.proprio.shape == (7,) and s.proprio.dtype == jnp.float32
  assert s.done.dtype == jnp.bool_ and s.success.shape == () and s.t.dtype == jnp.int32
  obs = goal_fns["observe"](s, perturb.identity())
  assert obs["images"].shape == (2, 16, 16, 3) and obs["images"].dtype == jnp.uint8
  assert obs["proprio"].shape == (7,)
  assert len(goal_env.tasks) >= 6 and goal_env.cameras == ("third", "wrist")
  # The table fills the middle of the third-person view: not all one colour, not background only.
  assert len(np.unique(np.asarray(obs["images"][0]).reshape(-1, 3), axis=0)) > 3


def test_same_key_gives_same_episode_and_different_keys_differ(goal_env, goal_fns, goal_state):
  again = goal_fns["reset"](jax.random.PRNGKey(0), jnp.int32(0), perturb.identity())
  other = goal_fns["reset"](jax.random.PRNGKey(1), jnp.int32(0), perturb.identity())
  np.testing.assert_array_equal(goal_state.data.qpos, again.data.qpos)
  assert not np.allclose(goal_state.data.qpos, other.data.qpos)
  # the key reaches every draw: each object's placement and the hand's start differ between keys
  tb = goal_env.tables
  for adr in tb["obj_qadr"]:
    assert not np.allclose(goal_state.data.qpos[adr:adr + 2], other.data.qpos[adr:adr + 2]), adr
  hand = tb["hand_qadr"][:4]
  assert not np.allclose(goal_state.data.qpos[hand], other.data.qpos[hand])
  a = jnp.array([0.5, -0.5, -1.0, 0, 0, 0.3, 1.0])
  s1, s2 = goal_fns["step"](goal_state, a), goal_fns["step"](again, a)
  np.testing.assert_array_equal(s1.data.qpos, s2.data.qpos)


def test_action_moves_the_hand_in_its_direction(goal_fns, goal_state):
  s = goal_state
  for _ in range(3):
    s = goal_fns["step"](s, jnp.array([1.0, 0, 0, 0, 0, 0, -1]))
  assert s.proprio[0] - goal_state.proprio[0] > 0.03  # 3 steps at 0.02 m each, minus PD lag
  assert abs(float(s.proprio[1] - goal_state.proprio[1])) < 0.01


def test_actions_clip_to_one_only_yaw_rotates_and_plus_one_closes(goal_env, goal_fns, goal_state):
  """The action contract (envs.core): clipped to [-1, 1]; of the rotation only z (yaw) acts; the
  gripper command -1 opens, +1 closes; proprio is the hand's (x, y, z, 0, 0, yaw, opening)."""
  step = lambda a: goal_fns["step"](goal_state, jnp.asarray(a, jnp.float32))
  q = lambda st: np.asarray(st.data.qpos)
  np.testing.assert_array_equal(q(step([5.0, 0, 0, 0, 0, 0, -1])), q(step([1.0, 0, 0, 0, 0, 0, -1])))
  still = step([0.0, 0, 0, 0, 0, 0, -1])
  np.testing.assert_array_equal(q(step([0.0, 0, 0, 1, -1, 0, -1])), q(still))  # roll, pitch: ignored
  turned = step([0.0, 0, 0, 0, 0, 1, -1])
  assert float(turned.proprio[5] - still.proprio[5]) > 0.01  # +yaw turns the hand
  assert float(envs.core.finger_command(still.data)) == pytest.approx(scene.FINGER_OPEN)
  assert float(envs.core.finger_command(step([0.0, 0, 0, 0, 0, 0, 1]).data)) == 0.0
  hand = np.asarray(goal_state.data.qpos)[goal_env.tables["hand_qadr"][:4]]
  p = np.asarray(goal_state.proprio)
  np.testing.assert_allclose(p[:6], [hand[0], hand[1], hand[2], 0.0, 0.0, hand[3]], atol=1e-6)
  assert p[6] == pytest.approx(1.0)  # reset opens the fingers all the way


def test_an_action_arriving_mid_step_runs_the_prior_command_first(goal_env, goal_fns, goal_state):
  """Env.step's prior (a sub-step inference latency): with no late substeps, or a prior equal to
  the action, it is the plain step bit for bit; a later arrival moves the hand less within the step
  and leaves the same command in place."""
  late = jax.jit(lambda s, a, p, m: goal_env.step(s, a, prior=p, prior_substeps=m))
  a, hold = jnp.array([1.0, 0, 0, 0, 0, 0, -1]), jnp.array([0.0, 0, 0, 0, 0, 0, -1])
  plain = goal_fns["step"](goal_state, a)
  for p, m in ((hold, 0), (a, 7)):
    np.testing.assert_array_equal(late(goal_state, a, p, m).data.qpos, plain.data.qpos)
  runs = [late(goal_state, a, hold, m) for m in (0, 4, goal_env.substeps - 1)]
  x = [float(r.proprio[0] - goal_state.proprio[0]) for r in runs]
  assert x[0] > x[1] > x[2] > 0, x
  for r in runs:
    np.testing.assert_array_equal(r.data.ctrl, plain.data.ctrl)


def test_step_after_done_is_a_noop(goal_fns, goal_state):
  done = goal_state.replace(done=jnp.bool_(True))
  after = goal_fns["step"](done, jnp.ones(7))
  np.testing.assert_array_equal(after.data.qpos, done.data.qpos)
  assert int(after.t) == int(done.t)


def test_progress_latches_over_the_episode(goal_fns, goal_state, goal_env):
  """Task 0 places red_cube in the bowl: a cube raised 10 cm is lifted, and stays counted as lifted
  after it is back on the table; an untouched episode is neither."""
  flags = lambda st: {k: bool(v) for k, v in st.info["progress"].items()}
  assert flags(goal_fns["step"](goal_state, jnp.zeros(7))) == {"lifted": False, "over_goal": False,
                                                                 "released": False}
  adr = int(goal_env.tables["obj_qadr"][0])
  raised = goal_state.replace(data=goal_state.data.replace(
      qpos=goal_state.data.qpos.at[adr + 2].add(0.1)))
  up = goal_fns["step"](raised, jnp.zeros(7))
  assert flags(up) == {"lifted": True, "over_goal": False, "released": False}
  back = up.replace(data=up.data.replace(qpos=goal_state.data.qpos, qvel=goal_state.data.qvel))
  after = goal_fns["step"](back, jnp.zeros(7))
  assert flags(after) == {"lifted": True, "over_goal": False, "released": False}
  # The first step each flag held, on the clock of t: lifted at the step that raised it (t = 1), kept
  # when it is back down; the others never (-1).
  first = lambda st: {k: int(v) for k, v in st.info["progress_step"].items()}
  assert int(up.t) == 1 and first(up) == {"lifted": 1, "over_goal": -1, "released": -1}
  assert int(after.t) == 2 and first(after) == first(up)


def test_nan_physics_ends_episode_as_unstable_never_success(goal_fns, goal_state):
  bad = goal_state.replace(data=goal_state.data.replace(qvel=goal_state.data.qvel.at[0].set(jnp.nan)))
  after = goal_fns["step"](bad, jnp.zeros(7))
  assert bool(after.unstable) and bool(after.done) and not bool(after.success)
  assert float(after.metrics["unstable"]) == 1.0
  assert np.all(np.isfinite(np.asarray(after.data.qpos)))


def test_success_needs_every_stage_latched_and_stable_physics_and_time_runs_out(goal_env, goal_fns,
                                                                                goal_state):
  # a stage done at an earlier step stays done (two-stage tasks): success reads the latch, not
  # whether the predicate still holds; NaN physics is never a success, even with every stage done
  latched = goal_state.replace(info={**goal_state.info, "stage_done": jnp.ones(2, bool)})
  after = goal_fns["step"](latched, jnp.zeros(7))
  assert bool(after.success) and bool(after.done) and float(after.reward) == 1.0
  bad = latched.replace(data=latched.data.replace(qvel=latched.data.qvel.at[0].set(jnp.nan)))
  after = goal_fns["step"](bad, jnp.zeros(7))
  assert bool(after.unstable) and bool(after.done) and not bool(after.success)
  # the step limit: the step that makes t == max_steps ends the episode, the one before does not
  near = goal_state.replace(t=jnp.int32(goal_env.max_steps - 2))
  once = goal_fns["step"](near, jnp.zeros(7))
  assert not bool(once.done) and bool(goal_fns["step"](once, jnp.zeros(7)).done)


@pytest.fixture(scope="session")
def suite_envs():
  return {s: envs.make(s) for s in tasks.SUITES}


def _make_stage_true(env, stage):
  """An edit(m, d) that satisfies one stage's predicate by placing objects/joints."""
  kind, obj, target = stage
  tb = env.tables

  def edit(m, d):
    mujoco.mj_forward(m, d)
    if kind == "drawer":
      d.qpos[tb["drawer_qadr"]] = 0.15
      return
    i = [o.name for o in env.spec.objects].index(obj)
    adr = tb["obj_qadr"][i]
    rest = tb["obj_rest"][i]
    if kind == "lift":
      d.qpos[adr + 2] = rest + 0.1
    else:
      j = [f.name for f in env.spec.fixtures].index(target)
      goal = d.xpos[tb["fix_body"][j]]
      d.qpos[adr:adr + 3] = (goal[0], goal[1], goal[2] + rest)
  return edit


@pytest.mark.parametrize("suite,task", ALL_TASKS)
def test_success_predicate_on_constructed_positive_and_negative_states(suite_envs, suite, task):
  env = suite_envs[suite]
  spec = env.tasks[tasks.task_index(env.spec, task)]
  tid = tasks.task_index(env.spec, task)
  initial = np.asarray(env.stage_success(_native_data(env), tid))
  used = len(spec.stages)
  assert not initial[:used].any(), "a stage holds in the initial layout"
  assert initial[used:].all(), "unused stages must hold trivially"
  edits = [_make_stage_true(env, st) for st in spec.stages]
  for j, edit in enumerate(edits):
    holds = np.asarray(env.stage_success(_native_data(env, edit), tid))
    assert holds[j], f"stage {j} {spec.stages[j]} not satisfied by its constructed state"
  both = lambda m, d: [e(m, d) for e in edits]
  assert np.asarray(env.stage_success(_native_data(env, both), tid)).all()
  progress = lambda edit=None: {k: bool(v) for k, v in env.progress(_native_data(env, edit), tid).items()}
  assert progress() == {"lifted": False, "over_goal": False, "released": False}, "initial layout"
  kind = spec.stages[0][0]
  # Stage 0 done: a placed or pushed object is over its goal and a lifted one off the table; with
  # the fingers closed (native MjData's zero ctrl) nothing was let go.
  assert progress(edits[0]) == {"lifted": kind == "lift", "over_goal": kind in ("place", "push"),
                                "released": False}
  if kind == "place":  # hovering above the target is not placed, but it is lifted and over the goal
    def hover(m, d):
      edits[0](m, d)
      d.qpos[env.tables["obj_qadr"][[o.name for o in env.spec.objects].index(spec.stages[0][1])] + 2] += 0.1
    assert not np.asarray(env.stage_success(_native_data(env, hover), tid))[0]
    assert progress(hover) == {"lifted": True, "over_goal": True, "released": False}

    def let_go(m, d):  # the same with the fingers commanded open: let go over the goal
      hover(m, d)
      d.ctrl[4:6] = scene.FINGER_OPEN
    assert progress(let_go)["released"]
    # Open over the goal at rest height counts only after a lift (the episode's latch): the
    # expert lets go low, 2.5 cm above the resting height.
    def placed_open(m, d):
      edits[0](m, d)
      d.ctrl[4:6] = scene.FINGER_OPEN
    assert not progress(placed_open)["released"]
    latched = env.progress(_native_data(env, placed_open), tid, was_lifted=True)
    assert bool(latched["released"])


def test_predicates_hold_just_past_their_thresholds_and_not_short_of_them(goal_env):
  """BUILD_NOTES' numbers: place within 0.8 of the container's radius (in xy, whichever way the
  object is off) and resting; push within 3.5 cm of the marker and resting; drawer open > 10 cm;
  lift 8 cm."""
  env, tb = goal_env, goal_env.tables
  obj = [o.name for o in env.spec.objects].index("red_cube")
  fix = lambda n: [f.name for f in env.spec.fixtures].index(n)  # noqa: E731
  adr, rest = int(tb["obj_qadr"][obj]), float(tb["obj_rest"][obj])

  def holds(task, edit):
    return bool(env.stage_success(_native_data(env, edit), tasks.task_index(env.spec, task))[0])

  def at(target, reach, angle, frac):
    def edit(m, d):
      mujoco.mj_forward(m, d)
      goal = d.xpos[tb["fix_body"][fix(target)]].copy()
      d.qpos[adr:adr + 3] = (goal[0] + frac * reach * np.cos(angle), goal[1] + frac * reach * np.sin(angle),
                             goal[2] + rest)
    return edit
  place = scene.PLACE_REACH * scene.CONTAINER_RADIUS["bowl"]
  for angle in (0.0, np.pi / 2, 3 * np.pi / 4, -np.pi / 2):
    assert holds("red_cube_in_bowl", at("bowl", place, angle, 0.9)), angle
    assert not holds("red_cube_in_bowl", at("bowl", place, angle, 1.1)), angle
    assert holds("push_red_cube_to_marker", at("marker", 0.035, angle, 0.9)), angle
    assert not holds("push_red_cube_to_marker", at("marker", 0.035, angle, 1.1)), angle

  # A cube carried over the marker is not pushed there: a grasping policy would otherwise score
  # a push by lifting the cube over it (the reactive controller did, forty-third session).
  def above_marker(m, d):
    at("marker", 0.035, 0.0, 0.0)(m, d)
    d.qpos[adr + 2] += 0.1
  assert not holds("push_red_cube_to_marker", above_marker)

  def set_q(i, value):
    def edit(m, d):
      d.qpos[i] = value
    return edit
  drawer = int(tb["drawer_qadr"])
  assert holds("open_drawer", set_q(drawer, 0.11)) and not holds("open_drawer", set_q(drawer, 0.09))
  assert holds("lift_red_cube", set_q(adr + 2, rest + 0.09))
  assert not holds("lift_red_cube", set_q(adr + 2, rest + 0.07))


def test_every_task_names_what_its_stages_move_and_where():
  # the instruction is what a policy reads and the stages what scores it: a stage on another
  # object or target would score a policy that follows the words as failing
  for s in tasks.SUITES:
    suite = tasks.get_suite(s)
    words = {o.name: o.description for o in suite.objects}
    for t in suite.tasks:
      assert len(set(t.stages)) == len(t.stages), f"{s}/{t.name}: a stage repeated"
      for kind, obj, target in t.stages:
        if obj and "both" not in t.instruction.split():
          assert words[obj] in t.instruction, (s, t.name, obj)
        if target:
          assert target in t.instruction, (s, t.name, target)
        if kind == "place":
          assert target in t.name, (s, t.name, target)


def test_every_suite_has_enough_tasks_with_instructions():
  for s in tasks.SUITES:
    suite = tasks.get_suite(s)
    assert len(suite.tasks) >= 6, s
    assert len({t.instruction for t in suite.tasks}) == len(suite.tasks), f"{s}: duplicate instructions"
    assert sum(t.dynamic_ok for t in suite.tasks) >= 3, f"{s}: fewer than 3 dynamic tasks"


@pytest.mark.parametrize("family", ["light", "camera", "background"])
def test_render_perturbation_changes_pixels_not_physics(goal_fns, goal_state, family):
  p = perturb.sample(family, jax.random.PRNGKey(3), 3)
  base = goal_fns["observe"](goal_state, perturb.identity())
  moved = goal_fns["observe"](goal_state, p)
  assert np.any(np.asarray(base["images"]) != np.asarray(moved["images"]))
  np.testing.assert_array_equal(base["proprio"], moved["proprio"])
  reset_p = goal_fns["reset"](jax.random.PRNGKey(0), jnp.int32(0), p)
  np.testing.assert_array_equal(reset_p.data.qpos, goal_state.data.qpos)


def test_level_zero_is_identity_for_every_family(goal_fns, goal_state):
  base = goal_fns["observe"](goal_state, perturb.identity())
  for family in perturb.FAMILIES:
    p = perturb.sample(family, jax.random.PRNGKey(5), 0)
    obs = goal_fns["observe"](goal_state, p)
    np.testing.assert_array_equal(obs["images"], base["images"], err_msg=family)
    np.testing.assert_array_equal(obs["proprio"], base["proprio"], err_msg=family)
    s = goal_fns["reset"](jax.random.PRNGKey(0), jnp.int32(0), p)
    np.testing.assert_array_equal(s.data.qpos, goal_state.data.qpos, err_msg=family)
    np.testing.assert_array_equal(s.data.mocap_pos, goal_state.data.mocap_pos, err_msg=family)
    np.testing.assert_array_equal(s.data.mocap_quat, goal_state.data.mocap_quat, err_msg=family)
    np.testing.assert_array_equal(goal_fns["observe"](s, p)["images"], base["images"], err_msg=family)


def test_noise_perturbs_observations_only(goal_fns, goal_state):
  p = perturb.sample("noise", jax.random.PRNGKey(1), 3)
  base = goal_fns["observe"](goal_state, perturb.identity())
  noisy = goal_fns["observe"](goal_state, p)
  assert np.any(np.asarray(base["images"]) != np.asarray(noisy["images"]))
  assert not np.allclose(base["proprio"], noisy["proprio"])
  np.testing.assert_array_equal(goal_state.proprio, base["proprio"])


def test_sensor_noise_is_drawn_afresh_each_step_and_seeded(goal_fns, goal_state):
  p = perturb.sample("noise", jax.random.PRNGKey(1), 3)
  now = goal_fns["observe"](goal_state, p)
  later = goal_fns["observe"](goal_state.replace(t=goal_state.t + 1), p)  # the same scene, next step
  assert np.any(np.asarray(now["images"]) != np.asarray(later["images"]))
  assert not np.allclose(now["proprio"], later["proprio"])
  np.testing.assert_array_equal(goal_fns["observe"](goal_state, p)["images"], now["images"])


@pytest.mark.parametrize("family", ["robot_init", "layout"])
def test_reset_perturbation_moves_initial_state(goal_fns, goal_state, goal_env, family):
  p = perturb.sample(family, jax.random.PRNGKey(2), 3)
  s = goal_fns["reset"](jax.random.PRNGKey(0), jnp.int32(0), p)
  hand = goal_env.tables["hand_qadr"][:4]
  changed_hand = not np.allclose(s.data.qpos[hand], goal_state.data.qpos[hand])
  assert changed_hand == (family == "robot_init")
  objs = goal_env.tables["obj_qadr"]
  changed_objs = not np.allclose(s.data.qpos[objs], goal_state.data.qpos[objs])
  assert changed_objs == (family == "layout")


def test_displace_moves_the_task_object_once_at_its_step(goal_fns, goal_state, goal_env):
  shift = np.array([0.03, -0.02], np.float32)
  p = perturb.identity().replace(displace_t=jnp.float32(1.0), displace_xy=jnp.asarray(shift))
  s = goal_fns["reset"](jax.random.PRNGKey(0), jnp.int32(0), p)
  np.testing.assert_array_equal(s.data.qpos, goal_state.data.qpos)  # reset is untouched
  obj = int(goal_env.tables["stage_obj"][0][0])
  adr = int(goal_env.tables["obj_qadr"][obj])
  still, moved = goal_state, s
  xy = []
  for _ in range(3):  # the step starting at t = 1 moves it; the others do not move it again
    still = goal_fns["step"](still, jnp.zeros(7))
    moved = goal_fns["step"](moved, jnp.zeros(7))
    xy.append(np.asarray(moved.data.qpos[adr:adr + 2] - still.data.qpos[adr:adr + 2]))
  np.testing.assert_allclose(xy[0], 0.0, atol=1e-6)
  np.testing.assert_allclose(xy[1], shift, atol=3e-3)
  np.testing.assert_allclose(xy[2], xy[1], atol=3e-3)
  sampled = jax.vmap(lambda k: perturb.sample("displace", k, 2))(jax.random.split(jax.random.PRNGKey(4), 64))
  t = np.asarray(sampled.displace_t)
  assert t.min() >= perturb.DISPLACE_STEPS[0] and t.max() <= perturb.DISPLACE_STEPS[1]
  np.testing.assert_allclose(np.linalg.norm(np.asarray(sampled.displace_xy), axis=-1), 0.02 + 0.02 * 2 / 3,
                             rtol=1e-5)


def test_displace_leaves_a_carried_object_alone(goal_fns, goal_state, goal_env):
  # only an object still resting on the table jumps: one the gripper has lifted stays in its grip
  obj = int(goal_env.tables["stage_obj"][0][0])
  adr = int(goal_env.tables["obj_qadr"][obj])
  raised = goal_state.replace(data=goal_state.data.replace(qpos=goal_state.data.qpos.at[adr + 2].add(0.1)))
  up = goal_fns["step"](raised, jnp.zeros(7))  # t = 1, positions now say it is 10 cm up
  p = up.info["perturb"].replace(displace_t=jnp.float32(1.0), displace_xy=jnp.array([0.03, -0.02]))
  jumped = goal_fns["step"](up.replace(info={**up.info, "perturb": p}), jnp.zeros(7))
  np.testing.assert_array_equal(jumped.data.qpos, goal_fns["step"](up, jnp.zeros(7)).data.qpos)


# The Perturb fields each family draws (the others stay the identity's).
FAMILY_FIELDS = {
    "camera": {"cam_pos", "cam_rot"}, "robot_init": {"robot_init"}, "language": set(),
    "light": {"light_dir", "light_scale", "ambient_scale"},
    "background": {"table_rgb", "floor_rgb", "background_mix"}, "noise": {"image_noise", "proprio_noise"},
    "layout": {"layout_scale", "distractors", "distractor_gap", "distractor_u", "distractor_yaw"},
    "displace": {"displace_t", "displace_xy"},
}


def test_each_family_perturbs_its_own_fields_and_none_at_level_zero():
  assert set(FAMILY_FIELDS) == set(perturb.FAMILIES)
  base = perturb.identity()
  names = [f.name for f in dataclasses.fields(base)]
  for family in perturb.FAMILIES:
    for seed in range(3):
      key = jax.random.PRNGKey(seed)
      zero = perturb.sample(family, key, 0)
      # level 0 is the identity field by field (displace included: it acts in step), but for the
      # background colours, which a background_mix of 0 leaves unused
      for n in set(names) - {"table_rgb", "floor_rgb"}:
        np.testing.assert_array_equal(getattr(zero, n), getattr(base, n), err_msg=f"{family}.{n}")
      top = perturb.sample(family, key, 3)
      changed = {n for n in names if not np.array_equal(getattr(top, n), getattr(base, n))}
      assert changed == FAMILY_FIELDS[family], (family, changed)
      if family == "background":  # table and floor drawn apart, not one colour
        assert not np.allclose(top.table_rgb, top.floor_rgb)


def test_perturbations_are_vmappable_and_seeded():
  keys = jax.random.split(jax.random.PRNGKey(0), 4)
  batch = jax.vmap(lambda k, l: perturb.sample("camera", k, l))(keys, jnp.array([0, 1, 2, 3]))
  assert batch.cam_pos.shape == (4, 2, 3)
  np.testing.assert_array_equal(batch.cam_pos[0], 0.0)
  mags = np.abs(np.asarray(batch.cam_pos)).max(axis=(1, 2))
  assert mags[3] > mags[1] > 0


def test_paraphrase_is_deterministic_and_level_dependent():
  text = "pick up the red cube and place it in the bowl"
  assert perturb.paraphrase(text, 7, 0) == text
  assert perturb.paraphrase(text, 7, 3) == perturb.paraphrase(text, 7, 3)
  assert len({perturb.paraphrase(text, k, 3) for k in range(10)}) > 1
  assert len(perturb.paraphrase(text, 7, 3).split()) > len(text.split())
  # level 2 puts a filler before the verb, level 3 also a clause after the object; 0..3 only
  verbs = ("pick up", "grab", "lift up", "take")
  for k in range(5):
    assert perturb.paraphrase(text, k, 1).startswith(verbs)
    assert not perturb.paraphrase(text, k, 2).startswith(verbs)
    assert perturb.paraphrase(text, k, 2).endswith(("bowl", "dish", "basin"))
    assert not perturb.paraphrase(text, k, 3).endswith(("bowl", "dish", "basin"))
  for level in (-1, perturb.LEVELS):
    with pytest.raises(ValueError, match="level"):
      perturb.paraphrase(text, 7, level)


def test_objects_touch_the_support_and_the_pads_but_not_each_other(suite_envs):
  """scene.py's collision filter: objects meet the table and the finger pads, never each other;
  distractors meet nothing (no contacts: their physics cost is zero)."""
  for s, env in suite_envs.items():
    m = env.model
    gid = lambda n: mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, n)  # noqa: E731
    touch = lambda a, b: bool((m.geom_contype[a] & m.geom_conaffinity[b])  # noqa: E731
                              | (m.geom_contype[b] & m.geom_conaffinity[a]))
    objs = [gid(o.name) for o in env.spec.objects]
    for a in objs:
      assert touch(a, gid("table_collision")) and touch(a, gid("pad_left")) and touch(a, gid("pad_right")), s
      assert not any(touch(a, b) for b in objs if b != a), s
    for o in scene.DISTRACTORS:
      assert not any(touch(gid(o.name), g) for g in range(m.ngeom)), (s, o.name)


def test_every_object_settles_upright_at_its_rest_height(suite_envs):
  # rest_z is where reset drops an object and what the place, push, lift and displace predicates
  # measure heights from: a wrong one (a capsule's half-length without its radius) starts the object
  # inside the table, and it pops out or tips over. Native MuJoCo, 0.5 s with no command: no compile.
  for s, env in suite_envs.items():
    m, d, tb = env.model, mujoco.MjData(env.model), env.tables
    mujoco.mj_forward(m, d)
    xy0 = d.xpos[tb["obj_body"]][:, :2].copy()
    for _ in range(int(0.5 / m.opt.timestep)):
      mujoco.mj_step(m, d)
    for i, o in enumerate(env.spec.objects):
      b = tb["obj_body"][i]
      assert abs(d.xpos[b][2] - o.rest_z) < 0.002, (s, o.name, d.xpos[b][2], o.rest_z)
      assert d.xmat[b].reshape(3, 3)[2, 2] > np.cos(np.radians(2)), (s, o.name, "tipped")
      assert np.abs(d.xpos[b][:2] - xy0[i]).max() < 0.001, (s, o.name, "slid")


def test_a_turntable_container_off_its_support_is_refused():
  spec = tasks.get_suite("spatial")
  tx, ty = spec.turntable_xy
  build = lambda xy: scene.build_xml(scene.SceneSpec(  # noqa: E731
      spec.objects, (scene.FixtureSpec("bowl", "bowl", xy, on_turntable=True),), spec.turntable_xy, True))
  assert "turntable" in build((tx + 0.07, ty))  # on the support's axis, inside its length
  for xy in ((tx + 0.07, ty + 0.03), (tx + 0.1, ty)):  # off the axis; past the support's end
    with pytest.raises(ValueError, match="off the turntable support"):
      build(xy)


@pytest.fixture(scope="session")
def spatial_dynamic_env():
  return envs.make("spatial", dynamic=True)


def test_turntable_rotates_objects_placed_on_it(spatial_dynamic_env):
  """The dynamic reset drives the turntable; native MuJoCo steps the same model (no step compile)."""
  env = spatial_dynamic_env
  s = jax.jit(env.reset)(jax.random.PRNGKey(0), jnp.int32(0))
  assert float(s.data.ctrl[6]) == pytest.approx(scene.TURNTABLE_OMEGA)
  d = mjx.get_data(env.model, s.data)
  tx, ty = env.spec.turntable_xy
  theta0 = float(d.qpos[env.tables["turntable_qadr"]])
  adr = env.tables["obj_qadr"][1]
  # 9 cm out along the turntable's local x axis, where its containers (and its support box) are.
  d.qpos[adr:adr + 7] = (tx + 0.09 * np.cos(theta0), ty + 0.09 * np.sin(theta0), 0.032, 1, 0, 0, 0)
  d.qvel[:] = 0
  mujoco.mj_forward(env.model, d)
  bowl0 = d.xpos[env.tables["fix_body"][0]].copy()
  mujoco.mj_step(env.model, d, nstep=int(round(1.0 / scene.TIMESTEP)))  # 1 s
  p = d.xpos[env.tables["obj_body"][1]]
  angle = (np.arctan2(p[1] - ty, p[0] - tx) - theta0 + np.pi) % (2 * np.pi) - np.pi
  assert 0.2 < angle < 0.6, f"cube turned {angle:.2f} rad in 1 s, expected about 0.39"
  assert p[2] > 0.025, "the cube fell off the turntable's support"
  assert np.linalg.norm(d.xpos[env.tables["fix_body"][0]] - bowl0) > 0.01


def test_turntable_is_a_round_disc_that_renders_and_never_sweeps_past_its_edge(spatial_dynamic_env):
  """The disc is a cylinder (mjx.ray has none: envs.render.scene_ray adds it) and matches native
  mj_ray; the collision support under it stays inside the disc at every angle."""
  env = spatial_dynamic_env
  m = env.model
  disc = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, "turntable")
  support = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, "turntable_support")
  assert m.geom_type[disc] == mujoco.mjtGeom.mjGEOM_CYLINDER and m.geom_contype[disc] == 0
  assert m.geom_group[support] == 3 and m.geom_contype[support] == 1
  assert np.hypot(*m.geom_size[support][:2]) <= m.geom_size[disc][0] + 1e-9
  d = mujoco.MjData(m)
  mujoco.mj_forward(m, d)
  tx, ty = env.spec.turntable_xy
  r = scene.TURNTABLE_RADIUS
  # down onto the top, down just outside the rim, sideways into the rim, sideways just above it
  rays = [((tx, ty + 0.1, 0.3), (0, 0, -1)), ((tx, ty + r + 0.004, 0.3), (0, 0, -1)),
          ((tx - 0.5, ty + 0.02, 0.004), (1, 0, 0)), ((tx - 0.5, ty + 0.02, 0.013), (1, 0, 0)),
          ((tx, ty - 0.6, 0.3), (0, 0.8, -0.6 * 0.42))]
  groups = np.array(render.VISIBLE_GROUPS, np.uint8)
  dx = mjx.put_data(m, d)
  ray = jax.jit(lambda p, v: render.scene_ray(env.mx, dx, p, v))
  for pnt, vec in rays:
    vec = np.array(vec, np.float64) / np.linalg.norm(vec)
    gid = np.zeros(1, np.int32)
    want = mujoco.mj_ray(m, d, np.array(pnt, np.float64), vec, groups, 1, -1, gid)
    dist, geom = ray(jnp.asarray(pnt, jnp.float32), jnp.asarray(vec, jnp.float32))
    assert int(geom) == int(gid[0]), (pnt, vec, int(geom), int(gid[0]))
    if gid[0] >= 0:
      assert float(dist) == pytest.approx(want, abs=1e-4)
  hits = [int(ray(jnp.asarray(p, jnp.float32), jnp.asarray(v, jnp.float32) / np.linalg.norm(v))[1])
          for p, v in rays[:3]]
  assert hits[0] == disc and hits[1] != disc and hits[2] == disc


# The expert on every task of the suites that test_gen_data.py does not run (it runs goal): one compiled
# rollout per suite, its tasks mapped in sequence (lax.map: an unbatched compile costs about half a
# vmapped one on CPU, and compiling dominates), with step limits below the suites' own.
EXPERT_SUITES = {"spatial": 80, "object": 80, "long": 160}  # seed 0 solves in <= 58, 58, 126 steps


@pytest.fixture(scope="session")
def expert_results():
  """get(suite, perturb=None, label=None): the expert's final states on every task, seed 0.

  One compiled rollout per suite; the (unbatched, shared by all tasks) Perturb is an argument, so a
  perturbed run (cached under `label`) reuses the compile.
  """
  cache, runs = {}, {}

  def get(suite, p=None, label=None):
    if (suite, label) not in cache:
      if suite not in runs:
        env = envs.make(suite, max_steps=EXPERT_SUITES[suite])
        ex = expert.make(env)
        runs[suite] = env, jax.jit(lambda keys, ids, pt: jax.lax.map(
            lambda a: expert.rollout(env, ex, a[0], a[1], perturb=pt)[0], (keys, ids)))
      env, run = runs[suite]
      n = len(env.tasks)
      final = run(jax.random.split(jax.random.PRNGKey(0), n), jnp.arange(n, dtype=jnp.int32),
                  perturb.identity() if p is None else p)
      cache[suite, label] = {"success": np.asarray(final.success), "unstable": np.asarray(final.unstable),
                             "t": np.asarray(final.t), "names": [t.name for t in env.tasks],
                             "qpos": np.asarray(final.data.qpos), "mocap_pos": np.asarray(final.data.mocap_pos)}
    return cache[suite, label]
  return get


@pytest.mark.parametrize("suite,task", [st for st in ALL_TASKS if st[0] in EXPERT_SUITES])
def test_expert_solves_every_task(expert_results, suite, task):
  r = expert_results(suite)
  i = r["names"].index(task)
  assert not r["unstable"][i], f"{suite}/{task}: physics went unstable"
  assert r["success"][i], f"{suite}/{task}: not solved in {EXPERT_SUITES[suite]} steps"


def _distractors_only(key, level):
  """A layout perturbation with its distractors but without its extra placement noise."""
  return perturb.sample("layout", key, level).replace(layout_scale=jnp.float32(0.0))


def test_layout_places_more_distractors_with_level_clear_of_the_task(goal_env, goal_fns, goal_state):
  tb = goal_env.tables
  hidden = np.asarray(goal_state.data.mocap_pos)
  np.testing.assert_array_equal(hidden[:, 2], scene.DISTRACTOR_HIDDEN[2])  # unperturbed: out of view
  for level in range(perturb.LEVELS):
    p = perturb.sample("layout", jax.random.PRNGKey(10 + level), level)
    s = goal_fns["reset"](jax.random.PRNGKey(0), jnp.int32(0), p)
    pos = np.asarray(s.data.mocap_pos)[tb["distractor_mocap"]]
    on = pos[:, 2] > -1
    assert on.sum() == level, (level, pos)
    if level == 0:
      np.testing.assert_array_equal(np.asarray(s.data.mocap_pos), hidden)
      continue
    gap = float(p.distractor_gap)
    obj_xy = np.asarray(s.data.qpos)[tb["obj_qadr"][:, None] + np.arange(2)]
    lo, hi = tb["distractor_area"]
    for i in np.nonzero(on)[0]:
      xy, r = pos[i, :2], tb["distractor_radius"][i]
      assert pos[i, 2] == pytest.approx(tb["distractor_rest"][i])  # standing on the table
      assert np.all(xy >= lo) and np.all(xy <= hi)
      assert np.all(np.linalg.norm(obj_xy - xy, axis=1) > tb["obj_keepout"] + r + gap - 1e-5)
      for cx, cy, cr in tb["distractor_circles"]:  # containers, marker
        assert np.hypot(xy[0] - cx, xy[1] - cy) > cr + r + gap - 1e-5
      for j in np.nonzero(on)[0]:
        if j != i:
          assert np.linalg.norm(xy - pos[j, :2]) > r + tb["distractor_radius"][j] + gap - 1e-5
  jax.tree.map(np.testing.assert_array_equal, perturb.sample("layout", jax.random.PRNGKey(3), 0),
               perturb.identity())  # level 0 is the identity field by field
  gaps = [float(perturb.sample("layout", jax.random.PRNGKey(0), lv).distractor_gap) for lv in (1, 2, 3)]
  assert gaps[0] > gaps[1] > gaps[2] > 0  # closer with the level
  batch = jax.vmap(lambda k, lv: perturb.sample("layout", k, lv))(
      jax.random.split(jax.random.PRNGKey(0), 4), jnp.arange(4))
  np.testing.assert_array_equal(batch.distractors, [0, 1, 2, 3])
  assert batch.distractor_u.shape == (4, perturb.NUM_DISTRACTORS, perturb.DISTRACTOR_CANDIDATES, 2)


def _pixel_boxes(model, data, cam, size, centres, half_extents):
  """Pixel (row, col) bounding boxes, 1 px wider, of axis-aligned world boxes seen by camera `cam`."""
  pos, mat = np.asarray(data.cam_xpos[cam]), np.asarray(data.cam_xmat[cam]).reshape(3, 3)
  tan_half = np.tan(np.deg2rad(model.cam_fovy[cam]) / 2)
  boxes = []
  for c, h in zip(centres, half_extents):
    corners = c + h * np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)])
    local = (corners - pos) @ mat  # camera frame: x right, y up, looking along -z
    u, v = local[:, 0] / -local[:, 2] / tan_half, local[:, 1] / -local[:, 2] / tan_half
    cols, rows = (u + 1) / 2 * size - 0.5, (1 - v) / 2 * size - 0.5
    boxes.append((rows.min() - 1, rows.max() + 1, cols.min() - 1, cols.max() + 1))
  return boxes


def test_layout_distractors_show_in_the_image_where_they_stand(goal_env, goal_fns, goal_state):
  tb = goal_env.tables
  p = _distractors_only(jax.random.PRNGKey(4), 3)
  s = goal_fns["reset"](jax.random.PRNGKey(0), jnp.int32(0), p)
  np.testing.assert_array_equal(s.data.qpos, goal_state.data.qpos)  # same task layout, same physics
  base = np.asarray(goal_fns["observe"](goal_state, perturb.identity())["images"])
  img = np.asarray(goal_fns["observe"](s, p)["images"])
  changed = np.any(img != base, axis=-1)  # (C, R, R)
  assert changed[0].sum() >= 3, "distractors should be visible in the third-person view"
  pos = np.asarray(s.data.mocap_pos)[tb["distractor_mocap"]]
  assert np.all(pos[:, 2] > 0)
  half = [np.array([r, r, z]) for r, z in zip(tb["distractor_radius"], tb["distractor_rest"])]
  boxes = _pixel_boxes(goal_env.model, s.data, tb["cam_ids"][0], goal_env.image_size, pos, half)
  inside = lambda i, j, b: b[0] <= i <= b[1] and b[2] <= j <= b[3]  # noqa: E731
  changed_px = list(zip(*np.nonzero(changed[0])))
  for i, j in changed_px:  # only where a distractor stands (no shadows: nothing else changes)
    assert any(inside(i, j, b) for b in boxes), (i, j, boxes)
  seen = sum(any(inside(i, j, b) for i, j in changed_px) for b in boxes)
  assert seen >= 2, f"only {seen} of 3 distractors changed a pixel at {goal_env.image_size} px"


def test_expert_is_untouched_by_distractors(expert_results):
  """Distractors have no dofs or contacts: the seeded expert episodes are bit-identical with them."""
  base = expert_results("spatial")
  p = _distractors_only(jax.random.PRNGKey(7), 3)
  with_d = expert_results("spatial", p, label="distractors")
  assert np.all(with_d["mocap_pos"][:, :, 2] > 0), "all three distractors on the table in every task"
  assert with_d["success"].all()
  np.testing.assert_array_equal(with_d["success"], base["success"])
  np.testing.assert_array_equal(with_d["t"], base["t"])
  np.testing.assert_array_equal(with_d["qpos"], base["qpos"])


def test_executed_action_noise_keeps_clean_labels_and_the_expert_corrects_it():
  # DART-style data: the env runs the noisy action, `actions` keeps the expert's own, and the
  # expert (which reads the state every step) still lifts the cube from where the noise took it.
  env = envs.make("spatial", max_steps=60)
  ex = expert.make(env)
  task = [t.name for t in env.tasks].index("lift_left_cube")
  run = jax.jit(jax.vmap(lambda k, t: expert.rollout(env, ex, k, t, exec_noise=0.3)))
  keys, ids = jax.random.split(jax.random.PRNGKey(0), 2), jnp.full((2,), task, jnp.int32)
  final, traj = run(keys, ids)
  a, e = np.asarray(traj["actions"]), np.asarray(traj["executed"])
  assert np.asarray(final.success).all()
  np.testing.assert_array_equal(e[..., -1], a[..., -1])  # the gripper command stays clean
  free = np.abs(e[..., :6]) < 1.0  # not clipped
  assert 0.25 < float((e - a)[..., :6][free].std()) < 0.35
  moved = np.abs(np.diff(e - a, axis=1)[..., :3]) > 1e-6  # drawn afresh each step, not one offset
  assert moved.mean() > 0.9, moved.mean()
  np.testing.assert_array_equal(np.asarray(run(keys, ids)[1]["executed"]), e)  # seeded
  with pytest.raises(ValueError, match="exec_noise"):
    expert.rollout(env, ex, keys[0], task, exec_noise=-0.1)


def test_expert_transit_noise_is_drawn_afresh_each_step_and_seeded(goal_env, goal_state):
  # the seeded noise that makes demonstrations differ is a new draw each step, not one offset held
  # over the whole approach; the same expert state gives the same action
  ex = expert.make(goal_env)
  act = jax.jit(ex.act)
  tb = goal_env.tables
  cube = goal_state.data.xpos[tb["obj_body"][int(tb["stage_obj"][0][0])]]  # task 0: red cube, bowl
  near = jnp.array([cube[0] + 0.02, cube[1], expert.TRAVEL_Z])  # approaching, 2 cm off: noise on
  d = goal_state.data
  st = goal_state.replace(data=d.replace(qpos=d.qpos.at[tb["hand_qadr"][:3]].set(near),
                                         ctrl=d.ctrl.at[:3].set(near)))
  es = ex.init(jax.random.PRNGKey(0), st)
  es1, a1 = act(es, st)
  _, a2 = act(es1, st)  # the same state one step on
  assert not np.allclose(a1[1:3], a2[1:3]), (a1, a2)
  np.testing.assert_array_equal(act(es, st)[1], a1)


def test_expert_suites_cover_every_suite():
  assert set(EXPERT_SUITES) | {"goal"} == set(tasks.SUITES)  # goal: tests/test_gen_data.py


def test_bad_input_gives_one_line_errors_naming_it(goal_env, goal_state, tmp_path):
  with pytest.raises(ValueError, match="unknown suite 'spatail'.*did you mean 'spatial'"):
    envs.make("spatail")
  with pytest.raises(ValueError, match="unknown task.*'open_drawr'.*did you mean 'open_drawer'"):
    tasks.task_index(goal_env.spec, "open_drawr")
  with pytest.raises(ValueError, match=r"action: expected shape \(7,\)"):
    goal_env.step(goal_state, jnp.zeros(6))
  with pytest.raises(ValueError, match="unknown perturbation family 'lihgt'.*did you mean 'light'"):
    perturb.sample("lihgt", jax.random.PRNGKey(0), 1)
  with pytest.raises(ValueError, match="unknown override"):
    envs.make("goal", max_step=3)
  (tmp_path / "meta.json").write_text("{not json")
  with pytest.raises(dataset.DatasetError, match="meta.json is not valid JSON"):
    dataset.load(str(tmp_path))
