"""Where a dataset's gripper events fall on the policy's chunk grid: per task, the steps at which the
expert closes and reopens the gripper, and, for each execution horizon, which sub-chunk decides the
release and how old the frame is that the expert conditions on there, with and without the refresh.

  python -m experiments.events --data=DIR --out=DIR [--preset=base | --H=50 --G=10]
      [--h_exec=10,20,30,40,50]

Why: at base, holding the staircase's refresh cost ~46 points on the middle cube's two placements
and nothing on the other eight spatial tasks (thirty-first session). A chunk of H_exec actions is
planned on the frame at its first step; with the refresh, sub-chunk j's expert pass sees the frame
at the chunk's step j*G, held it sees the chunk's first frame. So an event decided in a late
sub-chunk is decided on a frame up to H_exec - 1 steps old when the refresh is held, and one decided
in sub-chunk 0 is decided on a fresh frame either way. This tool reads that off the demonstrations.

Events (the action's gripper dim, -1 open .. +1 closed, and its z dim, envs.core): release = the
last step that reopens a closed gripper (the placement that ends the task; none in lift and push
tasks); grasp = the first step of the closed run it ends; set-down = the first step of the last
descent between them (z command <= -0.5). Only steps < length count (the rest is padding).

Writes OUT/events.json: {data, suite, H, G, h_exec, tasks: {name: {episodes, length, grasp,
set_down, release (each [min, median, max] over the episodes with the event), releases, per_h_exec:
{h: {set_down | release: {sub_chunk: [count per j], late (fraction with j >= 1), held_age and
fresh_age ([min, median, max] steps between the event and the frame the expert sees, refresh held /
refreshed)}}}}}}, and OUT/events.png (each
task's set-down and release steps against the chunk boundaries of the largest H_exec). Successful episodes only.
"""

from __future__ import annotations

import os
from typing import Any

import numpy as np
from absl import app, flags, logging

FLAGS = flags.FLAGS
GRIPPER_DIM = 6  # envs.core: the action's gripper command


def define_flags() -> None:
  flags.DEFINE_string("data", None, "dataset directory (experiments.gen_data)", required=True)
  flags.DEFINE_string("out", None, "output directory for events.json and events.png", required=True)
  flags.DEFINE_string("preset", "base", "model preset whose H and G set the grid (unless --H/--G)")
  flags.DEFINE_integer("H", None, "chunk length (default: the preset's)", lower_bound=1)
  flags.DEFINE_integer("G", None, "sub-chunk length (default: the preset's)", lower_bound=1)
  flags.DEFINE_list("h_exec", ["10", "20", "30", "40", "50"], "execution horizons (multiples of G, <= H)")


def gripper_events(actions: np.ndarray, length: np.ndarray, dim: int = GRIPPER_DIM):
  """(grasp, release) int arrays (E,): release = the last step that reopens a closed gripper (the
  placement that ends the task: in a two-stage task the second), grasp = the first step of the
  closed run it ends (without a release: the first closed step); -1 where there is none.
  actions (E, T, A), length (E,)."""
  actions, length = np.asarray(actions), np.asarray(length)
  if actions.ndim != 3 or actions.shape[-1] <= dim or length.shape != actions.shape[:1]:
    raise ValueError(f"gripper_events: actions (E, T, A > {dim}) and length (E,) expected, got "
                     f"{actions.shape} and {length.shape}")
  t = np.arange(actions.shape[1])[None]
  valid = t < length[:, None]
  g = actions[..., dim]
  closed = valid & (g > 0)
  before = np.pad(closed[:, :-1], ((0, 0), (1, 0)))  # closed at t - 1
  opens = valid & (g < 0) & before
  starts = closed & ~before
  release = np.where(opens, t, -1).max(1)
  last_start = np.where(starts & (t < release[:, None]), t, -1).max(1)
  first_start = np.where(starts.any(1), starts.argmax(1), -1)
  grasp = np.where(release >= 0, last_start, first_start)
  return grasp, release


def set_down_start(actions: np.ndarray, grasp: np.ndarray, release: np.ndarray, z_dim: int = 2,
                   down: float = -0.5) -> np.ndarray:
  """(E,) the first step of the last descent before the release (the hand's z command <= `down`,
  the scripted expert's lowering is saturated at -1, its transport jitter is not), -1 without one."""
  t = np.arange(actions.shape[1])[None]
  g, r = grasp[:, None], release[:, None]
  m = (actions[..., z_dim] <= down) & (t > g) & (t < r) & (g >= 0) & (r >= 0)
  last = np.where(m, t, -1).max(1)
  before = ~m & (t < last[:, None])  # the last non-descending step before the run's end
  start = np.where(before, t, -1).max(1) + 1
  return np.where(last >= 0, start, -1)


def on_grid(step: np.ndarray, h_exec: int, G: int):
  """For events at `step` under chunks of h_exec actions replanned at multiples of h_exec: (j, held
  age, fresh age): the sub-chunk that executes the step, and the steps since the frame its expert
  pass conditions on with the refresh held (the chunk's first frame) and with it (the frame at the
  sub-chunk's start)."""
  step = np.asarray(step)
  offset = step % h_exec
  return offset // G, offset, offset % G


def check_grid(H: int, G: int, h_exec) -> list[int]:
  if H % G:
    raise ValueError(f"--G={G} does not divide --H={H}")
  out = [int(h) for h in h_exec]
  bad = [h for h in out if h <= 0 or h > H or h % G]
  if bad:
    raise ValueError(f"--h_exec: {bad} are not positive multiples of G={G} up to H={H}")
  return out


def _spread(x: np.ndarray) -> list[int] | None:
  return [int(x.min()), int(np.median(x)), int(x.max())] if x.size else None


def _on_grid_stats(steps: np.ndarray, h: int, G: int) -> dict[str, Any]:
  j, held, fresh = on_grid(steps, h, G)
  return {"sub_chunk": np.bincount(j, minlength=h // G).tolist(),
          "late": round(float((j >= 1).mean()), 4) if steps.size else None,
          "held_age": _spread(held), "fresh_age": _spread(fresh)}


def task_events(actions, length, task_id, names, success=None) -> dict[str, dict[str, np.ndarray]]:
  """{task: {length, grasp, set_down, release}}: the lengths of each task's episodes (successful
  ones only when `success` (E,) bool is given: those training learns from) and their event steps,
  episodes without the event left out. Tasks without episodes are absent."""
  actions, length, task_id = np.asarray(actions), np.asarray(length), np.asarray(task_id)
  keep = np.ones(length.shape, bool) if success is None else np.asarray(success, bool)
  grasp, release = gripper_events(actions, length)
  found = {"grasp": grasp, "set_down": set_down_start(actions, grasp, release), "release": release}
  out = {}
  for i, name in enumerate(names):
    sel = (task_id == i) & keep
    if sel.any():
      out[name] = dict({k: v[sel & (v >= 0)] for k, v in found.items()}, length=length[sel])
  return out


def summarise(by_task: dict[str, dict[str, np.ndarray]], H: int, G: int, h_exec) -> dict[str, Any]:
  """The events.json contents (module docstring) from task_events' output."""
  h_exec = check_grid(H, G, h_exec)
  tasks = {name: {"episodes": int(e["length"].size), "length": _spread(e["length"]),
                  "grasp": _spread(e["grasp"]), "set_down": _spread(e["set_down"]),
                  "release": _spread(e["release"]), "releases": int(e["release"].size),
                  "per_h_exec": {str(h): {k: _on_grid_stats(e[k], h, G) for k in ("set_down", "release")}
                                 for h in h_exec}}
           for name, e in by_task.items()}
  return {"H": H, "G": G, "h_exec": h_exec, "tasks": tasks}


def table(summary: dict[str, Any]) -> str:
  """Markdown: a row per task with a release; at each H_exec, the share of set-downs and of releases
  executed after a chunk's first sub-chunk (decided on a stale frame when the refresh is held)."""
  hs = summary["h_exec"]
  head = ("| task | grasp | set-down | release | "
          + " | ".join(f"H_exec {h}: late set-down / release" for h in hs)
          + " |\n|---|---|---|---|" + "---|" * len(hs) + "\n")
  span = lambda x: "-" if x is None else f"{x[0]}-{x[2]}"
  pct = lambda x: "-" if x is None else f"{100 * x:.0f}%"
  rows = []
  for name, t in summary["tasks"].items():
    if not t["releases"]:
      continue
    cells = [f"{pct(t['per_h_exec'][str(h)]['set_down']['late'])} / {pct(t['per_h_exec'][str(h)]['release']['late'])}"
             for h in hs]
    rows.append(f"| {name} | {span(t['grasp'])} | {span(t['set_down'])} | {span(t['release'])} | "
                + " | ".join(cells) + " |")
  return head + "\n".join(rows) + "\n"


def plot(summary: dict[str, Any], by_task: dict[str, dict[str, np.ndarray]], path: str) -> None:
  """Each task's set-down starts (hollow) and releases (filled) against the largest H_exec's chunk
  boundaries (black) and sub-chunk boundaries (grey); by_task: task_events' output."""
  from sjax import report  # pylint: disable=g-import-not-at-top
  plt = report._plt()  # pylint: disable=protected-access
  names = [n for n in summary["tasks"] if n in by_task and by_task[n]["release"].size]
  if not names:
    return
  h, G = max(summary["h_exec"]), summary["G"]
  top = max(int(by_task[n]["release"].max()) for n in names) + G
  fig, ax = plt.subplots(figsize=(8, 0.4 * len(names) + 1.2))
  for x in range(0, top + 1, G):
    ax.axvline(x, color="k" if x % h == 0 else "0.8", lw=1.2 if x % h == 0 else 0.6, zorder=0)
  rng = np.random.default_rng(0)  # vertical jitter only, so equal steps stay visible
  for i, n in enumerate(names):
    low, rel = by_task[n]["set_down"], by_task[n]["release"]
    line = ax.scatter(rel, i + rng.uniform(-0.2, 0.2, rel.size), s=8, label="release" if i == 0 else None)
    ax.scatter(low, i + rng.uniform(-0.2, 0.2, low.size), s=10, facecolors="none",
               edgecolors=line.get_facecolor(), label="set-down start" if i == 0 else None)
  ax.set_yticks(range(len(names)), names)
  ax.set_xlabel(f"step (black: a new chunk every {h} steps; grey: sub-chunks of {G})")
  ax.set_xlim(0, top)
  ax.legend(loc="upper left", fontsize=8)
  report._save(fig, path)  # pylint: disable=protected-access


def main(argv):
  del argv
  from envs import dataset as dataset_lib  # pylint: disable=g-import-not-at-top
  from sjax import config as config_lib  # pylint: disable=g-import-not-at-top
  cfg = config_lib.get_preset(FLAGS.preset)
  H, G = FLAGS.H or cfg.H, FLAGS.G or (cfg.G if not FLAGS.H else None)
  if G is None:
    raise app.UsageError("--H without --G: give both, or neither (the preset's)")
  try:
    h_exec = check_grid(H, G, FLAGS.h_exec)
    data = dataset_lib.load(FLAGS.data)
  except ValueError as err:  # DatasetError included: one line naming the flag or the file
    raise SystemExit(f"events: {err}") from None
  names = [t["name"] for t in data.meta.tasks]
  by_task = task_events(data.actions, data.length, data.task_id, names, data.success)
  summary = dict(summarise(by_task, H, G, h_exec), data=os.path.abspath(FLAGS.data), suite=data.meta.suite)
  dataset_lib.write_json(os.path.join(FLAGS.out, "events.json"), summary)
  plot(summary, by_task, os.path.join(FLAGS.out, "events.png"))
  print(table(summary))
  logging.info("wrote %s/events.json and events.png", FLAGS.out)


if __name__ == "__main__":
  define_flags()
  app.run(main)
