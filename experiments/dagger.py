"""DAgger-style data: a trained policy's own episodes, every state labelled by the scripted expert.

  python -m experiments.dagger --workdir=W --data=D --beta=0.5 --episodes_per_task=32 --out=D2

The policy (W's checkpoint under --schedule) drives the env; at each step the env executes the
expert's label with probability --beta and the policy's action otherwise (sjax/dagger.py). The
output is a dataset (envs/dataset.py) that training reads as any other: with --aggregate (the
default, as DAgger trains on the union) D's shards first, then one shard of collected episodes
per task of D. Training reads the episodes whose success flag is set, so that flag marks what it
may use: with --keep=success (the default) where the mixture succeeded and the expert's script
followed it (sjax/dagger.py: where the policy drives, the script can lose track of the state, and
its labels with it); with --keep=all every episode whose physics stayed stable, failures included
(DAgger's own rule: the labels on the states of a failing episode are the corrections it most
needs; trust them only with --labeller=feedback, on grasping tasks, and see BUILD_NOTES: at beta
0 even those contradict what ran and collapse a chunked policy). The others are kept with the
flag False. meta.json's expert_success_rate is the fraction of usable episodes in the whole set and
extra["dagger"] records how it was made (collected_success_rate: the mixture's;
tracked_success_rate: the successes the script followed; kept_rate: the collected episodes training
uses; reached_rate: with --takeover, the episodes still running when the labeller took over, the
others counting as failures; --labeller=feedback re-reads the script's grasp phase off the state, so that
it follows the policy's own grasps at a low --beta, and --labeller=reactive is envs/reactive.py's
state-feedback controller, a function of the state at any --beta (for its own gen_data datasets;
BUILD_NOTES: at beta 0 its per-step labels still collapse a chunked policy); --record=executed
writes the actions that ran instead of the labels: at --beta=0, self-imitation, the control that
tells the labels' effect from the frames'); --takeover=S1,S2,... hands each episode to the
labeller at step S (episode e of a task at the e-th of the list, cyclically) and keeps only the
labeller's part: its own continuation from a state the policy reached, whose every window is a
chunk target (sjax/dagger.py; with --labeller=reactive, whose label is a function of the state).
Shards are written atomically and an existing one is kept, so a rerun resumes (one made with other
settings is an error).

Episode keys fold_in(fold_in(key(seed), DAGGER_TAG), i): disjoint from gen_data's (small shard
indices) and from evaluation's test and validation splits (experiments/eval.py).
"""

from __future__ import annotations

import os
import time

from absl import app, flags, logging

from sjax import runtime

FLAGS = flags.FLAGS
DAGGER_TAG = 0xDA66_E4ED
KEEP = ("success", "all")  # --keep: the successes the script followed, or every stable episode
RECORD = ("labels", "executed")  # --record: the expert's labels, or the actions that ran


def define_flags() -> None:
  """The launcher's flags (only when run as a program, so importing defines none)."""
  flags.DEFINE_string("workdir", None, "training workdir whose policy drives the env", required=True)
  flags.DEFINE_string("data", None, "the dataset the policy was trained on (its tasks, and the "
                      "shards that --aggregate copies)", required=True)
  flags.DEFINE_string("out", None, "output dataset directory", required=True)
  flags.DEFINE_enum("schedule", "staircase", ["vanilla", "staircase", "gated"], "inference schedule")
  flags.DEFINE_integer("h_exec", None, "executed actions per chunk (default H)")
  flags.DEFINE_enum("which", "best", ["best", "latest"], "which checkpoint")
  flags.DEFINE_float("beta", 0.5, "probability that a step executes the expert's label",
                     lower_bound=0.0, upper_bound=1.0)
  flags.DEFINE_integer("episodes_per_task", 32, "collected episodes per task", lower_bound=1)
  flags.DEFINE_integer("seed", 0, "seed of the collected episodes' keys")
  flags.DEFINE_bool("aggregate", True, "copy --data's shards into --out first (DAgger's union)")
  flags.DEFINE_bool("refresh", True, "staircase: the per-boundary refresh (Algorithm 1)")
  from sjax import dagger  # pylint: disable=g-import-not-at-top
  flags.DEFINE_enum("keep", "success", list(KEEP), "the collected episodes training uses: the "
                    "successes the script followed, or every stable one (failures too: DAgger's rule)")
  flags.DEFINE_enum("record", "labels", list(RECORD), "the actions written as targets: the "
                    "expert's labels (DAgger), or what the env executed (at --beta=0 the policy's own "
                    "actions: the self-imitation control, whose successes all count)")
  flags.DEFINE_enum("labeller", "script", list(dagger.LABELLERS), "the labelling expert: the "
                    "demonstrations' script, the script re-reading its grasp phase off the state "
                    "(follows the policy's own grasps: for a low --beta), or the reactive controller "
                    "(a function of the state: for data made by gen_data --expert=reactive)")
  flags.DEFINE_list("takeover", None, "steps at which the labeller takes each episode over (the "
                    "e-th episode of a task at the e-th step of the list, cyclically), keeping only "
                    "its part; default: the beta-mixture over the whole episode")


class DaggerError(ValueError):
  """Bad input for a collection, named in one line."""


def episode_keys(seed: int, n: int):
  from experiments import eval as eval_lib  # pylint: disable=g-import-not-at-top
  return eval_lib.tagged_keys(seed, DAGGER_TAG, n)


def _stats_path(out: str, index: int) -> str:
  return os.path.join(out, f"dagger-{index:05d}.json")


def collect_dataset(*, env, policy, params, data: str, out: str, episodes_per_task: int, beta: float,
                    seed: int = 0, aggregate: bool = True, labeller: str = "script",
                    keep: str = "success", record: str = "labels", takeover=None,
                    provenance: dict | None = None):
  """Writes (or completes) the collected dataset at `out`; returns its DatasetMeta.

  env must be the suite of `data` (its tasks by name, its step limit); policy/params a sjax Policy.
  takeover: None, or the --takeover steps (ints, or their strings as the flag gives them).
  """
  import numpy as np  # pylint: disable=g-import-not-at-top
  from envs import dataset  # pylint: disable=g-import-not-at-top
  from sjax import dagger  # pylint: disable=g-import-not-at-top

  if not 0.0 <= beta <= 1.0:
    raise DaggerError(f"--beta={beta} must be in [0, 1]")
  if labeller not in dagger.LABELLERS:
    raise DaggerError(f"--labeller={labeller!r} is not one of {dagger.LABELLERS}")
  if keep not in KEEP:
    raise DaggerError(f"--keep={keep!r} is not one of {KEEP}")
  if record not in RECORD:
    raise DaggerError(f"--record={record!r} is not one of {RECORD}")
  if takeover is not None:
    try:
      takeover = [int(s) for s in takeover]
    except (TypeError, ValueError):
      raise DaggerError(f"--takeover={takeover!r} must be a list of integer steps") from None
  src = dataset.load_meta(data)
  if takeover is not None and (not takeover or min(takeover) < 0 or max(takeover) >= src.max_steps):
    raise DaggerError(f"--takeover={takeover} must be a non-empty list of steps in [0, {src.max_steps})")
  if src.suite == "all":
    raise DaggerError(f"--data={data} mixes suites (suite 'all'): collect one suite at a time")
  if env.max_steps != src.max_steps:
    raise DaggerError(f"--data={data} has {src.max_steps}-step episodes, the env runs {env.max_steps}")
  if env.image_size != src.image_size or tuple(env.cameras) != tuple(src.cameras):
    raise DaggerError(f"--data={data} has {src.cameras} at {src.image_size}px, the env renders "
                      f"{tuple(env.cameras)} at {env.image_size}px")
  names = [t.name for t in env.tasks]
  missing = [t["name"] for t in src.tasks if t["name"] not in names]
  if missing:
    raise DaggerError(f"--data={data}: tasks {missing} are not in suite {src.suite!r}")
  if os.path.abspath(out) == os.path.abspath(data):
    raise DaggerError("--out must differ from --data")
  os.makedirs(out, exist_ok=True)

  first = src.shards if aggregate else 0
  if aggregate:
    for i in range(src.shards):
      if not os.path.exists(dataset.shard_path(out, i)):
        dataset.link_or_copy(dataset.shard_path(data, i), dataset.shard_path(out, i))
  tokens_all = policy.tokenize([t.instruction for t in env.tasks])
  n = episodes_per_task
  keys = episode_keys(seed, n * len(src.tasks))
  # recorded beside each shard: a resume with other settings would mix two collections
  settings = {"beta": float(beta), "labeller": labeller, "keep": keep, "record": record, "seed": seed,
              "episodes": n, "takeover": takeover}
  starts = None if takeover is None else np.resize(np.asarray(takeover, np.int64), n)
  start = time.time()
  for j, t in enumerate(src.tasks):
    index = first + j
    path = dataset.shard_path(out, index)
    task = names.index(t["name"])
    if os.path.exists(path):
      made = dataset.read_json(_stats_path(out, index))
      was = {k: made.get(k, v) for k, v in settings.items()}  # records before the twenty-third session lack them
      if was != settings:
        raise DaggerError(f"--out={out}: shard {index} was collected with {was}, not {settings}: "
                          "use another --out")
      logging.info("shard %d (%s) exists: skipped", index, t["name"])
      continue
    ids = np.full((n,), task, np.int32)
    success, traj = dagger.collect(env, policy, params, ids, keys[j * n:(j + 1) * n],
                                   tokens=tokens_all[ids], beta=beta,
                                   expert=dagger.labeller(env, labeller), takeover=starts)
    reached = np.ones_like(success)
    if starts is not None:  # the labeller's part only; an episode over before its takeover has none
      traj, reached = dagger.crop(traj, starts)
      success = success & reached
    tracked = success & traj["expert_finished"]  # a success the script followed (sjax/dagger.py)
    if record == "executed":  # what ran is its own target: every success counts
      traj = dict(traj, actions=traj["executed"])
    if keep == "all":
      usable = ~traj["unstable"] & reached
    else:
      usable = success if record == "executed" else tracked
    arrays = dataset.pack_episodes(traj, usable, j, src.max_steps, int(env.model.nq))
    frac = dagger.executed_fraction(traj["label_executed"], arrays["length"], reached)
    lost = int(success.sum() - tracked.sum())
    if lost and keep == "success" and record == "labels":
      logging.warning("shard %d (%s): in %d of %d successes the expert's script lost track of the state "
                      "(its labels are wrong there): dropped; a higher --beta keeps it on track",
                      index, t["name"], lost, int(success.sum()))
    # the shard's own record first: a shard that exists always has its stats beside it
    dataset.write_json(_stats_path(out, index), {"task": t["name"], **settings,
                                                 "success_rate": float(success.mean()),
                                                 "tracked_success_rate": float(tracked.mean()),
                                                 "reached_rate": float(reached.mean()),
                                                 "label_executed_fraction": frac})
    dataset.write_shard(out, index, arrays)
    elapsed = time.time() - start
    logging.info("shard %d (%s): mixture success %.2f, labels executed %.2f, %.1f s, ETA %.0f s",
                 index, t["name"], success.mean(), frac, elapsed,
                 elapsed / (j + 1) * (len(src.tasks) - j - 1))
  shards = first + len(src.tasks)
  per_shard = []
  for i in range(shards):
    with np.load(dataset.shard_path(out, i)) as z:
      per_shard.append(z["success"])
  success, collected = np.concatenate(per_shard), np.concatenate(per_shard[first:])
  stats = [dataset.read_json(_stats_path(out, first + j)) for j in range(len(src.tasks))]
  fractions = [st["label_executed_fraction"] for st in stats]
  extra = dict(src.extra)
  extra["dagger"] = dict(provenance or {}, source=os.path.abspath(data), beta=float(beta), seed=seed,
                         labeller=labeller, keep=keep, record=record, takeover=takeover,
                         episodes_per_task=n, aggregate=bool(aggregate), first_shard=first,
                         collected_success_rate=float(np.mean([st["success_rate"] for st in stats])),
                         tracked_success_rate=float(np.mean([st["tracked_success_rate"] for st in stats])),
                         kept_rate=float(collected.mean()),
                         reached_rate=float(np.mean([st.get("reached_rate", 1.0) for st in stats])),
                         label_executed_fraction=float(np.mean(fractions)))
  meta = dataset.DatasetMeta(
      suite=src.suite, tasks=src.tasks, episodes=int(success.shape[0]),
      expert_success_rate=float(success.mean()), action_dim=src.action_dim,
      proprio_dim=src.proprio_dim, control_hz=src.control_hz, image_size=src.image_size,
      cameras=src.cameras, max_steps=src.max_steps, shards=shards, dynamic=src.dynamic, seed=src.seed,
      extra=extra)
  dataset.write_meta(out, meta)
  dataset.load(out)  # every shard readable and consistent with meta.json
  logging.info("wrote %d episodes (%d collected, mixture success %.2f, kept %.2f) to %s", meta.episodes,
               collected.shape[0], extra["dagger"]["collected_success_rate"], collected.mean(), out)
  return meta


def main(argv):
  del argv
  runtime.enable_compilation_cache()
  from envs import dataset  # pylint: disable=g-import-not-at-top
  from experiments import eval as eval_lib  # pylint: disable=g-import-not-at-top
  try:
    src = dataset.load_meta(FLAGS.data)
    restored = eval_lib.get_restored(FLAGS.workdir, FLAGS.which)
    env = eval_lib.get_env(src.suite, src.dynamic, src.image_size)
    eval_lib.check_inputs(restored.config, env, None, None)
    kw = {} if FLAGS.refresh else {"refresh": False}
    policy = eval_lib.get_policy(FLAGS.workdir, FLAGS.which, FLAGS.schedule, h_exec=FLAGS.h_exec, **kw)
    meta = collect_dataset(env=env, policy=policy, params=restored.params, data=FLAGS.data,
                           out=FLAGS.out, episodes_per_task=FLAGS.episodes_per_task, beta=FLAGS.beta,
                           seed=FLAGS.seed, aggregate=FLAGS.aggregate, labeller=FLAGS.labeller,
                           keep=FLAGS.keep, record=FLAGS.record, takeover=FLAGS.takeover,
                           provenance={"workdir": os.path.abspath(FLAGS.workdir), "which": FLAGS.which,
                                       "step": int(restored.step), "settings": policy.settings})
  except ValueError as err:  # DaggerError, DatasetError, CheckpointError, PolicyError: one line
    raise SystemExit(f"dagger: {err}") from None
  print(f"episodes={meta.episodes} collected_success={meta.extra['dagger']['collected_success_rate']:.3f} "
        f"out={FLAGS.out}")


if __name__ == "__main__":
  define_flags()
  app.run(main)
