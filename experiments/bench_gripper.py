"""The env's joint-driven gripper vs a mocap body welded to the hand: control steps/s and a grasp hold.

  python -m experiments.bench_gripper --batch=16 --steps=20 --out=/tmp/gripper.json

Both variants use the goal suite's scene (envs.scene.build_xml); the mocap one swaps the hand's
slide/hinge joints and their position actuators for a free joint welded to a mocap body. Speed: a
jitted, vmapped control step (10 physics substeps) timed after its compile. Grasp hold: one open-loop
script for both (above the red cube, descend, close, lift 13 cm, hold 1 s), run as a lax.scan over a
batch of slightly shifted cube positions; held = cube still >= 8 cm above its rest height at the end.
"""

from __future__ import annotations

import json
import re
import time

from absl import app, flags, logging

from sjax import runtime

from envs import dataset, scene, tasks  # noqa: E402

_BATCH = flags.DEFINE_integer("batch", 16, "Episodes per vmapped call.", lower_bound=1)
_STEPS = flags.DEFINE_integer("steps", 20, "Timed control steps.", lower_bound=1)
_OUT = flags.DEFINE_string("out", None, "Write the JSON results here.")

SUBSTEPS = 10
GRASP_Z = 0.02
TRAVEL_Z = 0.15


def mocap_xml(xml: str) -> str:
  """The scene with the hand on a free joint welded to a mocap body `hand_target` (no hand actuators)."""
  xml = re.sub(r'<joint name="hand_(x|y|z|yaw)"[^>]*/>', "", xml)
  xml = xml.replace('<body name="hand" pos="0 0 0" gravcomp="1">',
                    '<body name="hand" pos="0 0 0" gravcomp="1"><freejoint name="hand_free"/>', 1)
  xml = re.sub(r'<position name="hand_(x|y|z|yaw)"[^>]*/>', "", xml)
  xml = xml.replace("<worldbody>", '<worldbody><body name="hand_target" mocap="true" pos="0 0 0"/>', 1)
  xml = xml.replace("<actuator>", '<equality><weld body1="hand" body2="hand_target"/></equality><actuator>', 1)
  if "hand_x" in xml or "<weld" not in xml:
    raise ValueError("bench_gripper: the scene XML no longer has the expected hand joints/actuators")
  return xml


def variant(kind: str):
  """(mjx model, MjModel, set_hand(data, target xyz) -> data, initial data, cube body id, rest z)."""
  import jax.numpy as jnp  # pylint: disable=g-import-not-at-top
  import mujoco  # pylint: disable=g-import-not-at-top
  from mujoco import mjx  # pylint: disable=g-import-not-at-top

  spec = tasks.get_suite("goal")
  xml = scene.build_xml(scene.SceneSpec(spec.objects, spec.fixtures, spec.turntable_xy, False))
  m = mujoco.MjModel.from_xml_string(mocap_xml(xml) if kind == "mocap" else xml)
  mx = mjx.put_model(m, impl="jax")
  act = lambda n: mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_ACTUATOR, n)
  fingers = jnp.array([act("finger_left"), act("finger_right")])
  home = jnp.asarray(scene.HAND_HOME)
  d = mjx.make_data(mx)
  if kind == "mocap":
    adr = int(m.jnt_qposadr[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, "hand_free")])
    d = d.replace(qpos=d.qpos.at[adr:adr + 3].set(home), mocap_pos=d.mocap_pos.at[0].set(home))
    set_hand = lambda data, xyz: data.replace(mocap_pos=data.mocap_pos.at[0].set(xyz))
  else:
    qadr = [int(m.jnt_qposadr[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, j)]) for j in scene.HAND_JOINTS[:3]]
    d = d.replace(qpos=d.qpos.at[jnp.array(qadr)].set(home), ctrl=d.ctrl.at[:3].set(home))
    set_hand = lambda data, xyz: data.replace(ctrl=data.ctrl.at[:3].set(xyz))
  d = d.replace(ctrl=d.ctrl.at[fingers].set(scene.FINGER_OPEN))
  cube = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, "red_cube")
  rest = spec.objects[0].rest_z
  return mx, m, set_hand, fingers, mjx.forward(mx, d), cube, rest


def measure(kind: str) -> dict:
  """Steps/s at --batch and the grasp-hold rate of one gripper variant."""
  import jax  # pylint: disable=g-import-not-at-top
  import jax.numpy as jnp  # pylint: disable=g-import-not-at-top
  import numpy as np  # pylint: disable=g-import-not-at-top
  from mujoco import mjx  # pylint: disable=g-import-not-at-top

  mx, m, set_hand, fingers, d0, cube, rest = variant(kind)
  b = _BATCH.value

  def control(d, target, close):
    d = set_hand(d, target)
    d = d.replace(ctrl=d.ctrl.at[fingers].set(scene.FINGER_OPEN * (1.0 - close)))
    return jax.lax.fori_loop(0, SUBSTEPS, lambda _, x: mjx.step(mx, x), d)

  shift = jax.random.uniform(jax.random.PRNGKey(0), (b, 2), minval=-0.01, maxval=0.01)
  cube_adr = int(m.jnt_qposadr[m.body_jntadr[cube]])
  batch = jax.vmap(lambda s: d0.replace(qpos=d0.qpos.at[cube_adr:cube_adr + 2].add(s)))(shift)
  step = jax.jit(jax.vmap(control))
  target = jnp.broadcast_to(jnp.asarray(scene.HAND_HOME), (b, 3))
  t0 = time.time()
  d = jax.block_until_ready(step(batch, target, jnp.zeros(b)))
  compile_s = time.time() - t0
  d = jax.block_until_ready(step(d, target, jnp.zeros(b)))  # the step's own output types: no retrace
  t0 = time.time()
  for _ in range(_STEPS.value):
    d = step(d, target, jnp.zeros(b))
  jax.block_until_ready(d)
  steps_per_s = b * _STEPS.value / (time.time() - t0)

  def episode(d):
    start = d.xpos[cube]
    plan = [(jnp.array([start[0], start[1], TRAVEL_Z]), 0.0, 15), (jnp.array([start[0], start[1], GRASP_Z]), 0.0, 12),
            (jnp.array([start[0], start[1], GRASP_Z]), 1.0, 8), (jnp.array([start[0], start[1], TRAVEL_Z]), 1.0, 15),
            (jnp.array([start[0], start[1], TRAVEL_Z]), 1.0, 20)]
    goals = jnp.concatenate([jnp.broadcast_to(g, (n, 3)) for g, _, n in plan])
    close = jnp.concatenate([jnp.full((n,), c) for _, c, n in plan])

    def body(carry, x):
      d, cmd = carry
      goal, c = x
      cmd = cmd + jnp.clip(goal - cmd, -0.02, 0.02)  # the env's 2 cm per step
      return (control(d, cmd, c), cmd), None

    cmd0 = jnp.asarray(scene.HAND_HOME)
    (d, _), _ = jax.lax.scan(body, (d, cmd0), (goals, close))
    return d.xpos[cube, 2], jnp.all(jnp.isfinite(d.qpos))

  z, finite = jax.jit(jax.vmap(episode))(batch)
  held = (np.asarray(z) > rest + 0.08) & np.asarray(finite)
  row = {"gripper": kind, "batch": b, "ctrl_steps_per_s": round(steps_per_s, 1), "compile_s": round(compile_s, 1),
         "hold_rate": float(held.mean()), "cube_z_mean": round(float(np.mean(z)), 4),
         "ncon": int(batch._impl.contact.dist.shape[-1]) if hasattr(batch, "_impl") else -1,
         "nefc": int(batch._impl.efc_J.shape[-2]) if hasattr(batch, "_impl") else -1}
  logging.info("%s", row)
  return row


def main(argv):
  del argv
  runtime.enable_compilation_cache()
  rows = [measure(kind) for kind in ("joints", "mocap")]
  import jax  # pylint: disable=g-import-not-at-top
  result = {"rows": rows, "device": str(jax.devices()[0].device_kind), "substeps": SUBSTEPS}
  print(json.dumps(result, indent=2))
  if _OUT.value:
    dataset.write_json(_OUT.value, result)


if __name__ == "__main__":
  app.run(main)
