"""Generates a demonstration dataset with the scripted experts (format: envs/dataset.py).

  python -m experiments.gen_data --suite=spatial --episodes_per_task=50 --out=runs/data/spatial
  python -m experiments.gen_data --suite=all --episodes_per_task=8 --out=DIR --preview=DIR/preview.png
  python -m experiments.gen_data --suite=spatial --perturbation=displace --level=2 --out=DIR
  python -m experiments.gen_data --suite=spatial --exec_noise=0.3 --out=DIR   (DART-style recoveries)
  python -m experiments.gen_data --suite=spatial --expert=reactive --out=DIR   (the state-feedback expert)

One jitted rollout per suite (lax.scan over steps, vmap over the episodes of --tasks_per_call
tasks); one shard per task, written atomically; a rerun regenerates only the missing or corrupt
shards. All episodes are kept with their success flag (training filters). The settings are
recorded in DIR/generation.json first, and a rerun with other settings is an error (its shards
would mix two datasets). With --suite=all, task names are prefixed by the suite, and episodes
(and qpos states, whose width differs per suite) are zero/last-frame padded to the longest.
"""

from __future__ import annotations

import concurrent.futures
import os
import time

from absl import app, flags, logging

from sjax import runtime

import envs  # noqa: E402
from envs import dataset, expert as expert_lib, reactive, tasks as tasks_lib  # noqa: E402
from sjax.rollout import PERTURB_FOLD  # noqa: E402

_SUITE = flags.DEFINE_enum("suite", "spatial", list(tasks_lib.SUITES) + ["all"], "Task suite, or all.")
_EPISODES = flags.DEFINE_integer("episodes_per_task", 8, "Expert episodes per task.", lower_bound=1)
_OUT = flags.DEFINE_string("out", None, "Output dataset directory.", required=True)
_SEED = flags.DEFINE_integer("seed", 0, "Seed of the episode keys.")
_DYNAMIC = flags.DEFINE_bool("dynamic", False, "Targets on the rotating turntable.")
_IMAGE_SIZE = flags.DEFINE_integer("image_size", 32, "Rendered image side R.", lower_bound=8)
_PREVIEW = flags.DEFINE_string("preview", None, "Write a PNG contact sheet of first frames here.")
_TASKS = flags.DEFINE_list("tasks", None, "Limit to these task names (suite/name with --suite=all).")
_MAX_STEPS = flags.DEFINE_integer("max_steps", None, "Override the suites' step limit.", lower_bound=1)
_PERTURBATION = flags.DEFINE_string("perturbation", None, "Perturb every demonstration with this family "
                                    "of envs.perturb (e.g. displace: the object jumps once mid-episode "
                                    "and the expert re-targets it).")
_LEVEL = flags.DEFINE_integer("level", 2, "Perturbation level, 1..3.", lower_bound=1, upper_bound=3)
# "script": envs.expert's sequential state machines; "reactive": envs.reactive's state-feedback
# controller for the grasping tasks (the script for the others), whose labels stay a plan where
# another policy drove (experiments.dagger --labeller=reactive).
EXPERTS = {"script": expert_lib.make, "reactive": reactive.make}
_EXPERT = flags.DEFINE_enum("expert", "script", list(EXPERTS), "The demonstrating expert.")
_TASKS_PER_CALL = flags.DEFINE_integer(
    "tasks_per_call", 1, "Tasks of one suite per rollout call (0: all of the suite's missing ones; "
    "not faster on an H200, BUILD_NOTES forty-ninth session); the episodes' keys are the same.",
    lower_bound=0)
_EXEC_NOISE = flags.DEFINE_float("exec_noise", 0.0, "Std of Gaussian noise added to the executed motion "
                                 "(action units); the labels stay the expert's own actions, so the "
                                 "data shows its corrections (DART).", lower_bound=0.0)


# How an allocation failure reads in a JaxRuntimeError (XLA's own, or through cuBLAS / the driver).
_OUT_OF_MEMORY = ("resource_exhausted", "out of memory", "alloc_failed")


def plan(suite: str, only: list[str] | None) -> list[tuple[str, int, str]]:
  """(suite, task index, dataset task name) for every selected task; unknown names raise ValueError."""
  suites = tasks_lib.SUITES if suite == "all" else (suite,)
  items = []
  for s in suites:
    spec = tasks_lib.get_suite(s)
    for i, t in enumerate(spec.tasks):
      items.append((s, i, f"{s}/{t.name}" if suite == "all" else t.name))
  if only:
    names = [n for _, _, n in items]
    for name in only:
      if name not in names:
        raise tasks_lib._unknown("task", name, names)  # pylint: disable=protected-access
    items = [it for it in items if it[2] in only]
  return items


def main(argv):
  del argv
  runtime.enable_compilation_cache()
  try:
    generate(suite=_SUITE.value, episodes_per_task=_EPISODES.value, out=_OUT.value, seed=_SEED.value,
             dynamic=_DYNAMIC.value, image_size=_IMAGE_SIZE.value, preview=_PREVIEW.value,
             tasks=_TASKS.value, max_steps=_MAX_STEPS.value, perturbation=_PERTURBATION.value,
             level=_LEVEL.value, exec_noise=_EXEC_NOISE.value, expert=_EXPERT.value,
             tasks_per_call=_TASKS_PER_CALL.value)
  except ValueError as err:  # unknown task or family, settings that differ from the dataset's: one line
    raise SystemExit(f"gen_data: {err}") from None


def generate(*, suite: str, episodes_per_task: int, out: str, seed: int = 0, dynamic: bool = False,
             image_size: int = 32, preview: str | None = None, tasks: list[str] | None = None,
             max_steps: int | None = None, perturbation: str | None = None, level: int = 2,
             exec_noise: float = 0.0, expert: str = "script", tasks_per_call: int = 1,
             _cache: dict | None = None) -> dataset.DatasetMeta:
  """Writes (or completes) the dataset at `out`; returns its meta. Arguments mirror the flags.

  perturbation: every episode gets its own sample of this envs.perturb family at `level` (key
  fold_in(episode key, sjax.rollout.PERTURB_FOLD), as evaluation draws them); None: unperturbed.
  exec_noise: envs.expert.rollout's executed-action noise (meta.extra records it).
  expert: a name of EXPERTS (meta.extra records it).
  tasks_per_call: tasks of one suite per compiled rollout call (0: every missing task of the
  suite); the episodes' keys are the same. After a call runs out of device memory every later
  call is one task.
  """
  import jax  # pylint: disable=g-import-not-at-top
  import jax.numpy as jnp  # pylint: disable=g-import-not-at-top
  import numpy as np  # pylint: disable=g-import-not-at-top
  import envs.perturb  # pylint: disable=g-import-not-at-top

  if perturbation is not None:
    envs.perturb.check_family(perturbation)
  if expert not in EXPERTS:
    raise ValueError(f"--expert={expert!r} is not one of {sorted(EXPERTS)}")
  if tasks_per_call < 0:
    raise ValueError(f"--tasks_per_call={tasks_per_call} must be >= 0 (0: all of a suite's tasks)")

  items = plan(suite, tasks)
  kw = {"max_steps": max_steps} if max_steps else {}
  suite_envs = {s: envs.make(s, dynamic=dynamic, image_size=image_size, **kw)
                for s in dict.fromkeys(s for s, _, _ in items)}
  t_max = max(e.max_steps for e in suite_envs.values())
  nq_max = max(e.model.nq for e in suite_envs.values())
  n = episodes_per_task
  rollouts = {} if _cache is None else _cache  # tests share compiled rollouts across calls
  os.makedirs(out, exist_ok=True)
  settings = {"suite": suite, "tasks": [name for _, _, name in items], "episodes_per_task": n,
              "seed": seed, "dynamic": dynamic, "image_size": image_size, "max_steps": t_max,
              "perturbation": perturbation, "level": level if perturbation else None,
              "exec_noise": float(exec_noise), "expert": expert}
  record = os.path.join(out, "generation.json")
  if os.path.exists(record):
    was = dataset.read_json(record)
    if was != settings:
      diff = sorted(k for k in settings if was.get(k) != settings[k])
      raise ValueError(f"--out={out} was generated with other settings ({', '.join(diff)}: "
                       f"{[was.get(k) for k in diff]}, not {[settings[k] for k in diff]}): use another --out")
  elif any(os.path.exists(dataset.shard_path(out, i)) for i in range(len(items))):
    logging.warning("%s holds shards but no generation.json (made before it was recorded): resuming "
                    "on trust", out)
  else:
    dataset.write_json(record, settings)
  stale = dataset.remove_stale_temps(out)  # one writer per --out: these are a killed run's
  if stale:
    logging.warning("removed %d partial file(s) a killed run left in %s: %s", len(stale), out, stale)
  successes, first_frames, pending = {}, {}, []
  for index, (s, task_index, name) in enumerate(items):
    path = dataset.shard_path(out, index)
    if os.path.exists(path):
      try:
        with np.load(path) as z:
          successes[index], first_frames[index] = z["success"], z["images"][0, 0]
      except dataset.UNREADABLE + (KeyError,) as err:  # KeyError: an array missing
        # Shards are written atomically, so this one was damaged afterwards; its seed is its index,
        # so regenerating it gives the same episodes.
        logging.warning("shard %d (%s) at %s is corrupt (%s): regenerating it", index, name, path, err)
      else:
        logging.info("shard %d (%s) exists: skipped", index, name)
        continue
    pending.append(index)

  def rollout_of(s):
    env = suite_envs[s]
    cache_key = (s, dynamic, image_size, env.max_steps, perturbation, level, exec_noise, expert)
    if cache_key not in rollouts:
      ex = EXPERTS[expert](env)

      def one(k, t, env=env, ex=ex):
        p = None if perturbation is None else envs.perturb.sample(
            perturbation, jax.random.fold_in(k, PERTURB_FOLD), level)
        return expert_lib.rollout(env, ex, k, t, observe=True, perturb=p, exec_noise=exec_noise)
      rollouts[cache_key] = jax.jit(jax.vmap(one))
    return rollouts[cache_key]

  # Calls of up to tasks_per_call missing tasks of one suite (0: all of them). Episode keys stay
  # the shard's own (fold_in(seed, index)), so a call of many tasks runs the episodes one task a
  # call would (bitwise on the CPU; a GPU may compile another batch size to other kernels). A
  # call's shards are written after it returns, so a run killed mid-call redoes that call's tasks
  # on resume.
  calls = []
  for s in dict.fromkeys(items[i][0] for i in pending):
    mine = [i for i in pending if items[i][0] == s]
    size = len(mine) if tasks_per_call == 0 else tasks_per_call
    calls += [mine[j:j + size] for j in range(0, len(mine), size)]
  start, written = time.time(), 0

  def save(index, traj, success, elapsed, done):  # on the writer thread
    arrays = dataset.pack_episodes(traj, success, index, t_max, nq_max)
    dataset.write_shard(out, index, arrays)
    successes[index], first_frames[index] = arrays["success"], arrays["images"][0, 0]
    logging.info("shard %d/%d %s: success %.2f, %.1f s, ETA %.0f s", index + 1, len(items),
                 items[index][2], arrays["success"].mean(), elapsed,
                 elapsed / done * (len(pending) - done))

  # One writer thread packs and writes a call's shards while the next call runs on the device
  # (numpy copies and file writes release the GIL). Waiting for the previous call's shards before
  # queueing a call's keeps at most two calls' trajectories on the host.
  writer, queued = concurrent.futures.ThreadPoolExecutor(1, "gen_data-writer"), []
  try:
    while calls:
      group = calls.pop(0)
      keys = jnp.concatenate([jax.random.split(jax.random.fold_in(jax.random.PRNGKey(seed), i), n)
                              for i in group])
      task_ids = jnp.asarray(np.repeat([items[i][1] for i in group], n), jnp.int32)
      try:
        final, traj = rollout_of(items[group[0]][0])(keys, task_ids)
        traj, success = jax.tree.map(np.asarray, traj), np.asarray(final.success)
      except jax.errors.JaxRuntimeError as err:
        if len(group) == 1 or not any(m in str(err).lower() for m in _OUT_OF_MEMORY):
          raise
        logging.warning("a call of %d tasks ran out of device memory: one task a call from here on",
                        len(group))
        calls = [[i] for g in [group] + calls for i in g]
        continue
      written += len(group)  # the ETA is per call: a call's shards finish together
      for f in queued:
        f.result()  # raises a write's error here
      queued = [writer.submit(save, index, jax.tree.map(lambda a: a[j * n:(j + 1) * n], traj),
                              success[j * n:(j + 1) * n], time.time() - start, written)
                for j, index in enumerate(group)]
    for f in queued:
      f.result()
  finally:
    writer.shutdown(wait=True)  # a failed call still saves the shards of the calls before it
  successes = [successes[i] for i in range(len(items))]
  first_frames = [first_frames[i] for i in range(len(items))]
  any_env = next(iter(suite_envs.values()))
  rate = float(np.concatenate(successes).mean())
  meta = dataset.DatasetMeta(
      suite=suite,
      tasks=tuple({"name": name, "instruction": suite_envs[s].tasks[i].instruction} for s, i, name in items),
      episodes=n * len(items), expert_success_rate=rate, action_dim=any_env.action_dim,
      proprio_dim=any_env.proprio_dim, control_hz=any_env.control_hz, image_size=image_size,
      cameras=any_env.cameras, max_steps=t_max, shards=len(items), dynamic=dynamic, seed=seed,
      extra={"per_task_success": {name: float(sr.mean()) for (_, _, name), sr in zip(items, successes)},
             "perturbation": perturbation, "level": level if perturbation else None,
             "exec_noise": float(exec_noise), "expert": expert})
  dataset.write_meta(out, meta)
  logging.info("wrote %d episodes to %s, expert success %.3f", meta.episodes, out, rate)
  if preview:
    write_preview(preview, [name for _, _, name in items], first_frames)
  return meta


def write_preview(path: str, names: list[str], frames) -> None:
  """A contact sheet: one row per task, its first frame from every camera side by side (PNG, atomic)."""
  import numpy as np  # pylint: disable=g-import-not-at-top
  from PIL import Image, ImageDraw  # pylint: disable=g-import-not-at-top

  scale = max(1, 96 // frames[0].shape[1])
  rows = []
  for name, f in zip(names, frames):
    row = np.concatenate(list(f), axis=1).repeat(scale, 0).repeat(scale, 1)
    label = Image.new("RGB", (220, row.shape[0]), "white")
    ImageDraw.Draw(label).text((4, row.shape[0] // 2 - 6), name[:34], fill="black")
    rows.append(np.concatenate([np.asarray(label), row], axis=1))
  sheet = Image.fromarray(np.concatenate(rows, axis=0))
  dataset.atomic_write(path, lambda f: sheet.save(f, format="PNG"))


if __name__ == "__main__":
  app.run(main)
