"""gen_data end to end on the goal suite: the expert solves every task, the dataset loads, resume works."""

import contextlib
import os

import jax
import numpy as np
import pytest

from envs import dataset, tasks
from experiments import gen_data

GOAL_TASKS = [t.name for t in tasks.get_suite("goal").tasks]


# `generated` (the goal dataset, session-wide) is in conftest.py.


@contextlib.contextmanager
def _goal_rollout_wrapped(cache, wrap):
  """Within the block gen_data's compiled goal rollout is wrap(rollout); restored after."""
  (key, fn), = [(k, f) for k, f in cache.items() if k[0] == "goal"]
  cache[key] = wrap(fn)
  try:
    yield
  finally:
    cache[key] = fn


def test_gen_data_writes_a_dataset_that_load_accepts(generated):
  out, meta, _ = generated
  data = dataset.load(out)
  assert data.num_episodes == 2 * len(GOAL_TASKS) == meta.episodes
  assert data.images.shape[1:] == (80, 2, 16, 16, 3) and data.images.dtype == np.uint8
  assert [t["name"] for t in data.meta.tasks] == GOAL_TASKS
  assert data.meta.extra["exec_noise"] == 0.0  # plain demonstrations (--exec_noise: DART-style)
  assert data.meta.extra["expert"] == "script"
  np.testing.assert_array_equal(data.task_id, np.repeat(np.arange(len(GOAL_TASKS)), 2))
  assert os.path.getsize(os.path.join(out, "preview.png")) > 1000
  # padding repeats the last valid frame
  e = int(np.argmin(data.length))
  np.testing.assert_array_equal(data.images[e, -1], data.images[e, data.length[e] - 1])


@pytest.mark.parametrize("task", GOAL_TASKS)
def test_expert_solves_every_goal_task(generated, task):
  out, meta, _ = generated
  assert meta.extra["per_task_success"][task] == 1.0, meta.extra["per_task_success"]


def test_episodes_differ_between_seeds_of_one_task(generated):
  data = dataset.load(generated[0])
  np.testing.assert_raises(AssertionError, np.testing.assert_array_equal, data.actions[0], data.actions[1])


def test_gen_data_resumes_from_the_first_missing_shard(generated):
  out, _, cache = generated
  before = {i: os.path.getmtime(dataset.shard_path(out, i)) for i in range(len(GOAL_TASKS))}
  os.remove(dataset.shard_path(out, 3))
  gen_data.generate(suite="goal", episodes_per_task=2, out=out, seed=0, image_size=16, max_steps=80,
                    _cache=cache)
  after = {i: os.path.getmtime(dataset.shard_path(out, i)) for i in range(len(GOAL_TASKS))}
  assert all(after[i] == before[i] for i in before if i != 3)
  assert dataset.load(out).num_episodes == 2 * len(GOAL_TASKS)


def test_gen_data_regenerates_a_corrupt_shard_on_resume(generated):
  out, _, cache = generated
  want = dataset.load(out).actions
  before = {i: os.path.getmtime(dataset.shard_path(out, i)) for i in range(len(GOAL_TASKS))}
  with open(dataset.shard_path(out, 4), "wb") as f:
    f.write(b"garbage")
  gen_data.generate(suite="goal", episodes_per_task=2, out=out, seed=0, image_size=16, max_steps=80,
                    _cache=cache)
  after = {i: os.path.getmtime(dataset.shard_path(out, i)) for i in range(len(GOAL_TASKS))}
  assert all(after[i] == before[i] for i in before if i != 4)
  np.testing.assert_array_equal(dataset.load(out).actions, want)  # seeded by index: the same episodes


def test_gen_data_resume_removes_a_killed_runs_partial_shard(generated):
  out, _, cache = generated
  partial = os.path.join(out, dataset.TEMP_PREFIX + "abc123shard-00001.npz")  # mkstemp's name form
  with open(partial, "wb") as f:
    f.write(b"half a shard")
  gen_data.generate(suite="goal", episodes_per_task=2, out=out, seed=0, image_size=16, max_steps=80,
                    _cache=cache)
  assert not [n for n in os.listdir(out) if n.startswith(dataset.TEMP_PREFIX)]
  assert dataset.load(out).num_episodes == 2 * len(GOAL_TASKS)


def test_corrupt_shard_is_named_in_the_error(generated, tmp_path):
  out = generated[0]
  import shutil
  copy = str(tmp_path / "copy")
  shutil.copytree(out, copy)
  with open(dataset.shard_path(copy, 2), "wb") as f:
    f.write(b"garbage")
  with pytest.raises(dataset.DatasetError, match="shard-00002.npz is corrupt"):
    dataset.load(copy)


def test_unknown_task_names_are_rejected_with_a_suggestion():
  with pytest.raises(ValueError, match="did you mean 'open_drawer'"):
    gen_data.plan("goal", ["open_drawr"])
  assert gen_data.plan("all", None)[0][2].startswith("spatial/")


def test_unknown_perturbation_family_is_rejected_before_any_rollout(tmp_path):
  with pytest.raises(ValueError, match="did you mean 'displace'"):
    gen_data.generate(suite="goal", episodes_per_task=1, out=str(tmp_path / "d"), perturbation="displac")
  assert not (tmp_path / "d").exists()


def test_a_rerun_with_other_settings_is_refused_before_any_rollout(generated):
  # its shards would mix two datasets; generation.json names what differs
  out = generated[0]
  with pytest.raises(ValueError, match=r"other settings \(exec_noise, expert: \[0.0, 'script'\]"):
    gen_data.generate(suite="goal", episodes_per_task=2, out=out, seed=0, image_size=16, max_steps=80,
                      exec_noise=0.3, expert="reactive")
  with pytest.raises(ValueError, match=r"other settings \(episodes_per_task"):
    gen_data.generate(suite="goal", episodes_per_task=3, out=out, seed=0, image_size=16, max_steps=80)
  assert dataset.load(out).num_episodes == 2 * len(GOAL_TASKS)


def test_unknown_expert_is_rejected_before_any_rollout(tmp_path):
  with pytest.raises(ValueError, match="--expert='oracle' is not one of"):
    gen_data.generate(suite="goal", episodes_per_task=1, out=str(tmp_path / "d"), expert="oracle")
  assert not (tmp_path / "d").exists()


def _shards(out, indices):
  return [dict(np.load(dataset.shard_path(out, i))) for i in indices]


def test_tasks_in_one_call_write_the_shards_one_task_a_call_writes(generated, tmp_path):
  # --tasks_per_call=0 runs a suite's tasks in one rollout (for a GPU). Keys stay the shard's own,
  # so the shards must be the one-task-a-call fixture's, array for array, and the log order and
  # the meta's per-task rates must follow the tasks.
  out, _, cache = generated
  two = GOAL_TASKS[:2]  # item indices 0 and 1, as in the fixture
  meta = gen_data.generate(suite="goal", episodes_per_task=2, out=str(tmp_path / "b"), seed=0,
                           image_size=16, max_steps=80, tasks=two, tasks_per_call=0, _cache=cache)
  for got, want in zip(_shards(str(tmp_path / "b"), [0, 1]), _shards(out, [0, 1])):
    assert set(got) == set(want)
    for k in want:
      np.testing.assert_array_equal(got[k], want[k], err_msg=k)
  assert list(meta.extra["per_task_success"]) == two and meta.episodes == 4


def test_a_call_out_of_device_memory_falls_back_to_one_task_a_call(generated, tmp_path):
  out, _, cache = generated
  calls = []

  def tight(fn):  # a device that holds one task's episodes, not two
    def call(keys, task_ids):
      calls.append(keys.shape[0])
      if keys.shape[0] > 2:
        raise jax.errors.JaxRuntimeError("RESOURCE_EXHAUSTED: Out of memory while trying to allocate")
      return fn(keys, task_ids)
    return call

  # Two calls of two tasks planned: after the first fails, every call is one task.
  with _goal_rollout_wrapped(cache, tight):
    gen_data.generate(suite="goal", episodes_per_task=2, out=str(tmp_path / "c"), seed=0,
                      image_size=16, max_steps=80, tasks=GOAL_TASKS[:4], tasks_per_call=2, _cache=cache)
  assert calls == [4, 2, 2, 2, 2]
  for got, want in zip(_shards(str(tmp_path / "c"), range(4)), _shards(out, range(4))):
    np.testing.assert_array_equal(got["actions"], want["actions"])
  with pytest.raises(ValueError, match="tasks_per_call"):
    gen_data.generate(suite="goal", episodes_per_task=2, out=str(tmp_path / "d"), tasks_per_call=-1)


def test_a_failed_call_keeps_the_shards_of_the_calls_before_it(generated, tmp_path):
  # A call's shards are written on a writer thread while the next call runs: when that next call
  # fails, its error must reach the caller and the finished call's shards must still be on disk.
  out, _, cache = generated
  calls = []

  def second_fails(fn):
    def call(keys, task_ids):
      calls.append(keys.shape[0])
      if len(calls) == 2:
        raise jax.errors.JaxRuntimeError("INTERNAL: the device went away")
      return fn(keys, task_ids)
    return call

  d = tmp_path / "e"
  with _goal_rollout_wrapped(cache, second_fails):
    with pytest.raises(jax.errors.JaxRuntimeError, match="went away"):
      gen_data.generate(suite="goal", episodes_per_task=2, out=str(d), seed=0, image_size=16,
                        max_steps=80, tasks=GOAL_TASKS[:2], tasks_per_call=1, _cache=cache)
  assert calls == [2, 2]
  assert sorted(p.name for p in d.glob("shard-*")) == ["shard-00000.npz"]
  np.testing.assert_array_equal(_shards(str(d), [0])[0]["images"], _shards(out, [0])[0]["images"])
