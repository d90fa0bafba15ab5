"""Task suites after LIBERO, registered in one place: spatial, object, goal, long.

A task is up to two stages; each stage is (kind, object, target) with kind one of place (object into
or onto a container), push (object onto a flat marker), drawer (open it), lift. The success predicate of
every kind is one pure-JAX function (envs.core), so a task is data: the tables here are turned into
int arrays indexed by task_id inside jit.
"""

from __future__ import annotations

import dataclasses
import difflib

from envs import scene as _scene

KINDS = ("none", "place", "push", "drawer", "lift")


@dataclasses.dataclass(frozen=True)
class TaskSpec:
  name: str
  instruction: str
  stages: tuple[tuple[str, str, str], ...]  # ((kind, object name or "", target name or ""), ...)
  dynamic_ok: bool = False  # whether the dynamic variant moves this task's target


@dataclasses.dataclass(frozen=True)
class SuiteSpec:
  name: str
  objects: tuple[_scene.ObjectSpec, ...]
  fixtures: tuple[_scene.FixtureSpec, ...]
  tasks: tuple[TaskSpec, ...]
  max_steps: int
  turntable_xy: tuple[float, float] = (0.0, 0.15)


def _cube(name, rgba, xy, words, half=0.02):
  return _scene.ObjectSpec(name, "box", (half, half, half), rgba, xy, words)


RED, BLUE, GREEN, YELLOW = (0.85, 0.1, 0.1, 1), (0.1, 0.25, 0.85, 1), (0.1, 0.7, 0.2, 1), (0.9, 0.8, 0.1, 1)
_BOWL = (0.9, 0.9, 0.85, 1)
_PLATE = (0.75, 0.85, 0.95, 1)
_MARKER = (0.2, 0.8, 0.3, 1)


def _place(obj, target, instruction, dynamic_ok=True):
  return (("place", obj, target),), instruction, dynamic_ok


def _spatial() -> SuiteSpec:
  objects = (_cube("cube_left", RED, (-0.16, -0.07), "red cube on the left"),
             _cube("cube_middle", RED, (0.0, -0.09), "red cube in the middle"),
             _cube("cube_right", RED, (0.16, -0.07), "red cube on the right"))
  fixtures = (_scene.FixtureSpec("bowl", "bowl", (-0.07, 0.15), _BOWL, True),
              _scene.FixtureSpec("plate", "plate", (0.07, 0.15), _PLATE, True),
              _scene.FixtureSpec("marker", "goal", (-0.24, 0.06), _MARKER))
  tasks = []
  for obj in objects:
    where = obj.name.split("_")[1]
    for fx, prep in (("bowl", "in the bowl"), ("plate", "on the plate")):
      tasks.append(TaskSpec(f"{where}_cube_to_{fx}",
                            f"pick up the {obj.description} and place it {prep}", (("place", obj.name, fx),), True))
  for obj in objects:
    tasks.append(TaskSpec(f"lift_{obj.name.split('_')[1]}_cube", f"pick up the {obj.description}",
                          (("lift", obj.name, ""),)))
  tasks.append(TaskSpec("push_left_cube_to_marker", "push the red cube on the left onto the green marker",
                        (("push", "cube_left", "marker"),)))
  return SuiteSpec("spatial", objects, fixtures, tuple(tasks), max_steps=150)


def _object() -> SuiteSpec:
  objects = (_cube("red_cube", RED, (-0.17, -0.06), "red cube"),
             _scene.ObjectSpec("blue_can", "capsule", (0.02, 0.025), BLUE, (-0.06, -0.1), "blue can"),
             _scene.ObjectSpec("yellow_block", "box", (0.015, 0.032, 0.02), YELLOW, (0.06, -0.1), "yellow block"),
             _cube("green_cube", GREEN, (0.17, -0.06), "green cube", half=0.018))
  fixtures = (_scene.FixtureSpec("basket", "basket", (-0.065, 0.15), (0.6, 0.45, 0.25, 1), True),
              _scene.FixtureSpec("bowl", "bowl", (0.07, 0.15), _BOWL, True))
  tasks = []
  for fx, prep in (("basket", "in the basket"), ("bowl", "in the bowl")):
    for obj in objects:
      tasks.append(TaskSpec(f"{obj.name}_to_{fx}", f"pick up the {obj.description} and put it {prep}",
                            (("place", obj.name, fx),), True))
  return SuiteSpec("object", objects, fixtures, tuple(tasks), max_steps=150)


def _goal_layout():
  objects = (_cube("red_cube", RED, (-0.16, -0.08), "red cube"),
             _cube("blue_cube", BLUE, (0.06, -0.1), "blue cube"))
  fixtures = (_scene.FixtureSpec("bowl", "bowl", (-0.17, 0.15), _BOWL, True),
              _scene.FixtureSpec("plate", "plate", (-0.03, 0.15), _PLATE, True),
              _scene.FixtureSpec("marker", "goal", (-0.05, 0.0), _MARKER),
              _scene.FixtureSpec("drawer", "drawer", (0.2, 0.2), (0.55, 0.4, 0.3, 1)))
  return objects, fixtures


def _goal() -> SuiteSpec:
  objects, fixtures = _goal_layout()
  tasks = (
      TaskSpec("red_cube_in_bowl", "put the red cube in the bowl", (("place", "red_cube", "bowl"),), True),
      TaskSpec("red_cube_on_plate", "put the red cube on the plate", (("place", "red_cube", "plate"),), True),
      TaskSpec("blue_cube_in_bowl", "put the blue cube in the bowl", (("place", "blue_cube", "bowl"),), True),
      TaskSpec("blue_cube_on_plate", "put the blue cube on the plate", (("place", "blue_cube", "plate"),), True),
      TaskSpec("push_red_cube_to_marker", "push the red cube to the green marker",
               (("push", "red_cube", "marker"),)),
      TaskSpec("push_blue_cube_to_marker", "push the blue cube to the green marker",
               (("push", "blue_cube", "marker"),)),
      TaskSpec("open_drawer", "open the drawer of the cabinet", (("drawer", "", "drawer"),)),
      TaskSpec("lift_red_cube", "pick up the red cube and hold it", (("lift", "red_cube", ""),)),
  )
  return SuiteSpec("goal", objects, fixtures, tasks, max_steps=150, turntable_xy=(-0.1, 0.15))


def _long() -> SuiteSpec:
  objects, fixtures = _goal_layout()
  tasks = (
      TaskSpec("open_drawer_then_red_cube_in_bowl", "open the drawer and put the red cube in the bowl",
               (("drawer", "", "drawer"), ("place", "red_cube", "bowl")), True),
      TaskSpec("red_in_bowl_then_blue_on_plate", "put the red cube in the bowl and the blue cube on the plate",
               (("place", "red_cube", "bowl"), ("place", "blue_cube", "plate")), True),
      TaskSpec("red_on_plate_then_blue_in_bowl", "put the red cube on the plate and the blue cube in the bowl",
               (("place", "red_cube", "plate"), ("place", "blue_cube", "bowl")), True),
      TaskSpec("push_red_then_blue_in_bowl", "push the red cube to the marker and put the blue cube in the bowl",
               (("push", "red_cube", "marker"), ("place", "blue_cube", "bowl")), True),
      TaskSpec("open_drawer_then_blue_on_plate", "open the drawer and put the blue cube on the plate",
               (("drawer", "", "drawer"), ("place", "blue_cube", "plate")), True),
      TaskSpec("both_cubes_in_bowl", "put both cubes in the bowl",
               (("place", "red_cube", "bowl"), ("place", "blue_cube", "bowl")), True),
  )
  return SuiteSpec("long", objects, fixtures, tasks, max_steps=300, turntable_xy=(-0.1, 0.15))


_BUILDERS = {"spatial": _spatial, "object": _object, "goal": _goal, "long": _long}
SUITES = tuple(_BUILDERS)


def _unknown(what: str, name: str, known) -> ValueError:
  close = difflib.get_close_matches(name, list(known), n=1)
  hint = f"; did you mean {close[0]!r}?" if close else ""
  return ValueError(f"unknown {what} {name!r}{hint} (known: {', '.join(known)})")


def get_suite(name: str) -> SuiteSpec:
  """The suite registered as `name`; ValueError with did-you-mean otherwise."""
  if name not in _BUILDERS:
    raise _unknown("suite", name, SUITES)
  return _BUILDERS[name]()


def task_index(suite: SuiteSpec, name: str) -> int:
  """Index of task `name` in `suite`; ValueError with did-you-mean otherwise."""
  names = [t.name for t in suite.tasks]
  if name not in names:
    raise _unknown(f"task of suite {suite.name!r}:", name, names)
  return names.index(name)
