"""The tabletop scene as MJCF, built in code from MuJoCo primitives (nothing is downloaded).

Frame: the table top is z = 0, +x to the robot's right, +y away from the front camera. The gripper is a
floating parallel jaw driven by position actuators on slide joints x, y, z and a yaw hinge (cheaper
and steadier in MJX than a mocap + weld: see notes/envs.md), with gravity compensation. The body
`hand` has its origin at the grasp point between the finger pads and sits at the world origin at
qpos 0, so the hand joints' qpos (and the position actuators' ctrl) are world coordinates.

Collision filtering (contype/conaffinity bits) keeps only contacts that matter:
  bit 1 (1) static support: table collision plane, turntable support box (under the visual disc)
  bit 2 (2) objects
  bit 3 (4) finger pads
Objects have contype 2 and conaffinity 1|4, so they touch the support and the fingers but not each
other; the drawer handle has conaffinity 4 (fingers only). Containers (bowl, plate, basket) and the
cabinet are visual only: objects placed "in" them rest on the table or turntable below, and success is
a predicate on poses. Contacts dominate MJX cost, so every suite builds only what its tasks need.
Geom groups: 0 visible, 1 table, 2 floor (the renderer recolours these for background
perturbations), 3 collision-only (not rendered).

Every scene also holds the layout perturbation's distractor objects (DISTRACTORS): mocap bodies with
one visual-only geom each, parked below the floor (DISTRACTOR_HIDDEN) where no camera ray reaches them,
and moved onto the table by `Env.reset` at layout levels 1-3. They are deliberately not physical: a
mocap body has no dofs and a contype/conaffinity 0 geom no contacts, so MJX's physics cost and the
level-0 physics are unchanged, while mjx.ray still renders them. The price is that the gripper and the
task objects would pass through a distractor: reset keeps them clear of the task objects (by the open
gripper's reach), the targets and the push paths, so the expert's motions never reach one; a policy
that wanders off its task can pass through one (seen in the images, no effect on physics).
"""

from __future__ import annotations

import dataclasses

import numpy as np

TIMESTEP = 0.005  # physics dt (s); 10 substeps per 20 Hz control step
FINGER_OPEN = 0.045  # finger joint position when open (m): a 9 cm gap
FINGER_KP = 60.0  # finger squeeze stiffness (N/m)
TURNTABLE_OMEGA = float(np.deg2rad(22.5))  # rad/s: a 16 s period
HAND_HOME = (0.0, -0.05, 0.22)
# The turntable is round: a visual cylinder of TURNTABLE_RADIUS whose edge does not move as it turns.
# (A square 26 cm plate swept its corners out to 18.4 cm, past the goal/long push marker 15.8 cm from
# its centre, and knocked the cube off as it arrived.) MJX 3.17 has no cylinder-box collision, so what
# objects rest on is a collision-only box under the disc along the line of the containers (every
# layout puts them on the turntable's local x axis at +-7 cm): half sizes TURNTABLE_SUPPORT, corners
# at 13.0 cm, inside the disc, so nothing that collides sweeps beyond the disc's edge either.
TURNTABLE_RADIUS = 0.13
TURNTABLE_SUPPORT = (0.12, 0.05, 0.005)


@dataclasses.dataclass(frozen=True)
class ObjectSpec:
  """A graspable free body. shape: box | capsule | sphere; size as in MJCF (half sizes)."""
  name: str
  shape: str
  size: tuple[float, ...]
  rgba: tuple[float, float, float, float]
  xy: tuple[float, float]  # nominal position on the table
  description: str  # words used in instructions, e.g. "red cube"

  @property
  def rest_z(self) -> float:
    """Height of the body origin when resting upright on the table."""
    if self.shape == "box":
      return self.size[2]
    if self.shape == "capsule":
      return self.size[0] + self.size[1]
    return self.size[0]


@dataclasses.dataclass(frozen=True)
class FixtureSpec:
  """A container or fixture. kind: bowl | plate | basket | drawer | goal (a flat marker)."""
  name: str
  kind: str
  xy: tuple[float, float]
  rgba: tuple[float, float, float, float] = (0.8, 0.8, 0.8, 1.0)
  on_turntable: bool = False  # dynamic variants place targets on the turntable


@dataclasses.dataclass(frozen=True)
class SceneSpec:
  objects: tuple[ObjectSpec, ...]
  fixtures: tuple[FixtureSpec, ...]
  turntable_xy: tuple[float, float] = (0.12, 0.12)
  dynamic: bool = False


# Distractors (ObjectSpec for the shape and rest height; xy is unused: reset places them). Colours
# and shapes differ from every task object's, so no instruction can refer to one.
DISTRACTORS = (
    ObjectSpec("distractor_can", "capsule", (0.025, 0.025), (0.95, 0.5, 0.1, 1), (0.0, 0.0), "orange can"),
    ObjectSpec("distractor_ball", "sphere", (0.03,), (0.55, 0.2, 0.7, 1), (0.0, 0.0), "purple ball"),
    ObjectSpec("distractor_box", "box", (0.035, 0.025, 0.03), (0.1, 0.6, 0.65, 1), (0.0, 0.0), "teal box"),
)
DISTRACTOR_HIDDEN = (0.0, 0.0, -2.0)  # below the floor plane (z = -0.6, 6 m square): out of every view


def footprint_radius(obj: ObjectSpec) -> float:
  """Radius of the circle on the table that holds the object at any yaw."""
  return float(np.hypot(obj.size[0], obj.size[1])) if obj.shape == "box" else float(obj.size[0])


def _f(values) -> str:
  return " ".join(f"{v:.4g}" for v in values)


_VIS = 'contype="0" conaffinity="0" group="0"'
CONTAINER_RADIUS = {"bowl": 0.055, "plate": 0.06, "basket": 0.06, "goal": 0.04}
PLACE_REACH = 0.8  # a place stage holds within this fraction of its container's radius (xy)


def _fixture_xml(fx: FixtureSpec, origin: tuple[float, float]) -> str:
  """Visual-only geoms of a container inside a body named after it (positions relative to origin)."""
  x, y = fx.xy[0] - origin[0], fx.xy[1] - origin[1]
  base_z = 0.012 if fx.on_turntable else 0.0
  rgba = _f(fx.rgba)
  body = f'<body name="{fx.name}" pos="{x:.4g} {y:.4g} {base_z:.4g}">'
  if fx.kind == "bowl":
    r = CONTAINER_RADIUS["bowl"]
    geoms = [f'<geom name="{fx.name}_base" type="ellipsoid" size="{r:.3g} {r:.3g} 0.004" rgba="{rgba}" {_VIS}/>']
    for k in range(8):  # a rim of short capsules reads as a bowl from above
      a = 2 * np.pi * k / 8
      p = (0.9 * r * np.cos(a), 0.9 * r * np.sin(a), 0.015)
      geoms.append(f'<geom type="capsule" size="0.008 0.022" pos="{_f(p)}" '
                   f'zaxis="{_f((-np.sin(a), np.cos(a), 0))}" rgba="{rgba}" {_VIS}/>')
  elif fx.kind == "plate":
    r = CONTAINER_RADIUS["plate"]
    geoms = [f'<geom name="{fx.name}_base" type="ellipsoid" size="{r:.3g} {r:.3g} 0.003" rgba="{rgba}" {_VIS}/>']
  elif fx.kind == "basket":
    h = CONTAINER_RADIUS["basket"]
    geoms = [f'<geom name="{fx.name}_base" type="box" size="{h:.3g} {h:.3g} 0.002" rgba="{rgba}" {_VIS}/>']
    for sx, sy in ((1, 0), (-1, 0), (0, 1), (0, -1)):
      size = (0.005, h, 0.025) if sx else (h, 0.005, 0.025)
      geoms.append(f'<geom type="box" size="{_f(size)}" pos="{_f((sx * h, sy * h, 0.025))}" '
                   f'rgba="{rgba}" {_VIS}/>')
  elif fx.kind == "goal":
    r = CONTAINER_RADIUS["goal"]
    geoms = [f'<geom name="{fx.name}_base" type="box" size="{r:.3g} {r:.3g} 0.001" rgba="{rgba}" {_VIS}/>']
  else:
    raise ValueError(f"fixture {fx.name!r}: unknown kind {fx.kind!r}")
  return body + "".join(geoms) + "</body>"


def _drawer_xml(fx: FixtureSpec) -> str:
  """A cabinet (visual) with a drawer on a slide joint that opens toward -y; its handle meets fingers."""
  x, y = fx.xy
  rgba = _f(fx.rgba)
  return (
      f'<body name="cabinet" pos="{x:.4g} {y:.4g} 0">'
      f'<geom type="box" size="0.09 0.08 0.07" pos="0 0 0.07" rgba="{rgba}" {_VIS}/>'
      f'<body name="{fx.name}" pos="0 -0.08 0.07">'
      '<joint name="drawer" type="slide" axis="0 -1 0" range="0 0.16" limited="true" damping="8" '
      'armature="0.05"/>'
      f'<geom type="box" size="0.08 0.005 0.05" rgba="{rgba}" {_VIS}/>'
      '<geom type="box" size="0.075 0.07 0.002" pos="0 0.07 -0.045" rgba="0.4 0.3 0.2 1" mass="0.2" '
      f'{_VIS}/>'
      '<geom name="handle" type="box" size="0.04 0.006 0.006" pos="0 -0.035 0.0" rgba="0.2 0.2 0.2 1" '
      'contype="0" conaffinity="4" group="0" mass="0.05"/>'
      '<geom type="box" size="0.004 0.015 0.004" pos="-0.036 -0.02 0" rgba="0.2 0.2 0.2 1" '
      f'{_VIS}/>'
      '<geom type="box" size="0.004 0.015 0.004" pos="0.036 -0.02 0" rgba="0.2 0.2 0.2 1" '
      f'{_VIS}/>'
      '</body></body>')


def _object_xml(obj: ObjectSpec) -> str:
  z = obj.rest_z + 0.002
  size = _f(obj.size)
  return (f'<body name="{obj.name}" pos="{obj.xy[0]:.4g} {obj.xy[1]:.4g} {z:.4g}">'
          f'<freejoint name="{obj.name}"/>'
          f'<geom name="{obj.name}" type="{obj.shape}" size="{size}" rgba="{_f(obj.rgba)}" mass="0.05" '
          'contype="2" conaffinity="5" friction="1.2 0.01 0.001" group="0"/></body>')


def _distractor_xml(obj: ObjectSpec) -> str:
  return (f'<body name="{obj.name}" mocap="true" pos="{_f(DISTRACTOR_HIDDEN)}">'
          f'<geom name="{obj.name}" type="{obj.shape}" size="{_f(obj.size)}" rgba="{_f(obj.rgba)}" '
          f'{_VIS}/></body>')


def _check_on_support(fx: FixtureSpec, origin: tuple[float, float]) -> None:
  """A container on the turntable must sit on its support box's axis, so what is placed in it rests."""
  x, y = fx.xy[0] - origin[0], fx.xy[1] - origin[1]
  reach = PLACE_REACH * CONTAINER_RADIUS.get(fx.kind, 0.05)  # the place predicate's radius
  if abs(y) > 0.005 or abs(x) + reach > TURNTABLE_SUPPORT[0] + 0.002:
    raise ValueError(f"fixture {fx.name!r} at {fx.xy} is off the turntable support (local x axis, "
                     f"|x| + {reach:.3g} <= {TURNTABLE_SUPPORT[0]}); move it or widen TURNTABLE_SUPPORT")


def build_xml(spec: SceneSpec) -> str:
  """MJCF text of a scene: table, floor, gripper, the spec's objects and fixtures, two cameras."""
  static_fixtures = [f for f in spec.fixtures if f.kind != "drawer" and not (spec.dynamic and f.on_turntable)]
  spinning = [f for f in spec.fixtures if f.kind != "drawer" and spec.dynamic and f.on_turntable]
  drawers = [f for f in spec.fixtures if f.kind == "drawer"]
  turntable = ""
  if spec.dynamic:
    tx, ty = spec.turntable_xy
    for f in spinning:
      _check_on_support(f, spec.turntable_xy)
    turntable = (
        f'<body name="turntable" pos="{tx:.4g} {ty:.4g} 0">'
        '<joint name="turntable" type="hinge" axis="0 0 1" damping="0.5" armature="0.5"/>'
        f'<geom name="turntable" type="cylinder" size="{TURNTABLE_RADIUS:.4g} 0.005" pos="0 0 0.005" '
        f'rgba="0.35 0.35 0.4 1" mass="2" {_VIS}/>'
        f'<geom name="turntable_support" type="box" size="{_f(TURNTABLE_SUPPORT)}" pos="0 0 0.005" '
        'rgba="0.35 0.35 0.4 1" contype="1" conaffinity="0" group="3" mass="0.1"/>'
        + "".join(_fixture_xml(f, spec.turntable_xy) for f in spinning) + "</body>")
  fingers = "".join(
      f'<body name="finger_{side}" pos="0 {sign * 0.006:.3g} 0">'
      f'<joint name="finger_{side}" type="slide" axis="0 {sign} 0" damping="2" armature="0.01"/>'
      f'<geom name="pad_{side}" type="box" size="0.012 0.006 0.025" rgba="0.25 0.25 0.3 1" mass="0.05" '
      'contype="4" conaffinity="0" friction="1.5 0.01 0.001" group="0"/></body>'
      for side, sign in (("left", 1), ("right", -1)))
  actuators = "".join(
      f'<position name="{j}" joint="{j}" kp="{kp}" kv="{kv}" ctrlrange="{lo} {hi}" ctrllimited="true"/>'
      for j, kp, kv, lo, hi in (
          ("hand_x", 800, 40, -0.35, 0.35), ("hand_y", 800, 40, -0.3, 0.3),
          ("hand_z", 800, 40, 0.0, 0.35), ("hand_yaw", 2, 0.1, -3.2, 3.2),
          ("finger_left", FINGER_KP, 2, 0, FINGER_OPEN), ("finger_right", FINGER_KP, 2, 0, FINGER_OPEN)))
  if spec.dynamic:
    actuators += '<velocity name="turntable" joint="turntable" kv="20" ctrlrange="-1 1" ctrllimited="true"/>'
  return f"""<mujoco model="tabletop">
<option timestep="{TIMESTEP}" iterations="4" ls_iterations="6" cone="pyramidal">
  <flag eulerdamp="disable"/>
</option>
<visual><global offwidth="256" offheight="256"/></visual>
<asset><material name="table" rgba="0.62 0.48 0.34 1"/></asset>
<worldbody>
  <light name="sun" directional="true" dir="0.3 0.4 -1" pos="0 0 1"/>
  <geom name="floor" type="plane" size="3 3 0.1" pos="0 0 -0.6" rgba="0.45 0.42 0.4 1" contype="0" conaffinity="0" group="2"/>
  <geom name="table" type="box" size="0.45 0.38 0.02" pos="0 0 -0.02" material="table" contype="0" conaffinity="0" group="1"/>
  <geom name="table_collision" type="plane" size="0.45 0.38 0.1" contype="1" conaffinity="0" group="3"/>
  <camera name="third" pos="0 -0.72 0.55" xyaxes="1 0 0 0 0.6 0.8" fovy="50"/>
  <body name="hand" pos="0 0 0" gravcomp="1">
    <joint name="hand_x" type="slide" axis="1 0 0" damping="5"/>
    <joint name="hand_y" type="slide" axis="0 1 0" damping="5"/>
    <joint name="hand_z" type="slide" axis="0 0 1" damping="5"/>
    <joint name="hand_yaw" type="hinge" axis="0 0 1" damping="0.05" armature="0.01"/>
    <geom name="palm" type="box" size="0.014 0.06 0.012" pos="0 0 0.04" rgba="0.3 0.3 0.35 1" mass="1.0" {_VIS}/>
    <camera name="wrist" pos="0 -0.075 0.05" xyaxes="1 0 0 0 1 0.35" fovy="75"/>
    {fingers}
  </body>
  {"".join(_object_xml(o) for o in spec.objects)}
  {"".join(_fixture_xml(f, (0.0, 0.0)) for f in static_fixtures)}
  {"".join(_drawer_xml(f) for f in drawers)}
  {turntable}
  {"".join(_distractor_xml(o) for o in DISTRACTORS)}
</worldbody>
<actuator>{actuators}</actuator>
</mujoco>"""


HAND_JOINTS = ("hand_x", "hand_y", "hand_z", "hand_yaw", "finger_left", "finger_right")
