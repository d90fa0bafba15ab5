"""experiments.events: the gripper events read off demonstrations and placed on the chunk grid."""

import json
import os
import subprocess
import sys

import numpy as np
import pytest

from experiments import events
from sjax.train import testing

OPEN, CLOSED = -1.0, 1.0


def _episodes(commands, T=12):
  """actions (E, T, 7) whose gripper dim follows each list (then padding repeats the last)."""
  a = np.zeros((len(commands), T, 7), np.float32)
  for e, c in enumerate(commands):
    a[e, :len(c), 6] = c
    a[e, len(c):, 6] = c[-1]
  return a, np.array([len(c) for c in commands], np.int32)


def test_events_are_the_first_close_and_the_next_open_inside_the_episode():
  actions, length = _episodes([
      [OPEN] * 3 + [CLOSED] * 4 + [OPEN] * 2,  # grasp 3, release 7
      [OPEN] * 5,                              # never closes
      [CLOSED] * 6,                            # closes at 0, never reopens
      [OPEN, OPEN, CLOSED, CLOSED],            # closes at 2; an open command in the padding must not count
      [OPEN, CLOSED, CLOSED, OPEN, OPEN, CLOSED, CLOSED, CLOSED, OPEN, OPEN],  # two stages: the second
  ])
  actions[3, 6:, 6] = OPEN
  grasp, release = events.gripper_events(actions, length)
  assert grasp.tolist() == [3, -1, 0, 2, 5] and release.tolist() == [7, -1, -1, -1, 8]
  with pytest.raises(ValueError, match=r"actions \(E, T, A > 6\)"):
    events.gripper_events(actions[..., :6], length)


def test_grid_position_and_frame_ages():
  j, held, fresh = events.on_grid(np.array([0, 9, 10, 47, 50, 53]), 50, 10)
  assert j.tolist() == [0, 0, 1, 4, 0, 0]
  assert held.tolist() == [0, 9, 10, 47, 0, 3]  # steps since the chunk's first frame
  assert fresh.tolist() == [0, 9, 0, 7, 0, 3]   # steps since the sub-chunk's first frame
  j, held, fresh = events.on_grid(np.array([53]), 20, 10)  # chunks at 0, 20, 40, 60
  assert (j[0], held[0], fresh[0]) == (1, 13, 3)
  with pytest.raises(ValueError, match="--h_exec: \\[25, 60\\]"):
    events.check_grid(50, 10, ["10", "25", "60"])
  with pytest.raises(ValueError, match="--G=7 does not divide --H=50"):
    events.check_grid(50, 7, ["10"])


def test_summary_counts_releases_per_sub_chunk_and_skips_failed_episodes():
  # Three episodes of task 0 releasing at 4, 5, 9 (H = 10, G = 2), one of task 1 without a release,
  # and a failed task-0 episode releasing at 1 that must not count.
  actions, length = _episodes([[CLOSED] * r + [OPEN] for r in (4, 5, 9)] + [[CLOSED] * 6, [CLOSED, OPEN]])
  by_task = events.task_events(actions, length, np.array([0, 0, 0, 1, 0]), ["place", "lift"],
                               success=np.array([True, True, True, True, False]))
  s = events.summarise(by_task, H=10, G=2, h_exec=["4", "10"])
  place, lift = s["tasks"]["place"], s["tasks"]["lift"]
  assert place["episodes"] == 3 and place["releases"] == 3 and place["release"] == [4, 5, 9]
  at10, at4 = place["per_h_exec"]["10"]["release"], place["per_h_exec"]["4"]["release"]
  assert at10["sub_chunk"] == [0, 0, 2, 0, 1] and at10["late"] == 1.0 and at10["held_age"] == [4, 5, 9]
  # replanned every 4: offsets 0, 1, 1, all in sub-chunk 0, on frames at most a step old
  assert at4["sub_chunk"] == [3, 0] and at4["late"] == 0.0 and at4["held_age"] == [0, 1, 1]
  assert lift["releases"] == 0 and lift["release"] is None and lift["set_down"] is None
  assert lift["per_h_exec"]["10"]["release"]["late"] is None
  assert "| place | 0-0 | - | 4-9 |" in events.table(s) and "lift" not in events.table(s)


def test_set_down_is_the_last_descent_between_grasp_and_release():
  # grasp at 1; a descent 2-3 (the approach... after the grasp: the lift's jitter), the final
  # lowering 6-8, a settle step at 9, the release at 10; a descent after the release must not count
  z = np.array([-1, 0, -1, -1, 1, 0.3, -1, -1, -1, 0, 0, -1], np.float32)
  g = np.array([-1] + [1] * 9 + [-1, -1], np.float32)
  a = np.zeros((2, 12, 7), np.float32)
  a[:, :, 2], a[:, :, 6] = z, g
  a[1, :, 6] = -1  # never grasps: no set-down
  grasp, release = events.gripper_events(a, np.array([12, 12]))
  assert events.set_down_start(a, grasp, release).tolist() == [6, -1]


def test_cli_writes_json_and_plot_and_names_a_missing_dataset(tmp_path):
  data = str(tmp_path / "data")
  testing.write_synthetic_dataset(data, episodes=6, steps=30, image_size=8, tasks=2)
  out = str(tmp_path / "out")
  run = lambda *a: subprocess.run([sys.executable, "-m", "experiments.events", *a], capture_output=True,
                                  text=True, timeout=300)
  proc = run(f"--data={data}", f"--out={out}", "--H=30", "--G=10", "--h_exec=10,30")
  assert proc.returncode == 0, proc.stderr[-2000:]
  s = json.load(open(os.path.join(out, "events.json")))
  assert (s["H"], s["G"], s["h_exec"], s["suite"]) == (30, 10, [10, 30], "synthetic")
  assert set(s["tasks"]) == {"task0", "task1"} and os.path.getsize(os.path.join(out, "events.png")) > 0
  proc = run(f"--data={tmp_path / 'nothing'}", f"--out={out}")
  assert proc.returncode != 0 and "events: " in proc.stderr and "nothing" in proc.stderr
