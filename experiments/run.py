"""The main job (what `make run` calls): data, pretraining, both objectives, evaluation, report.

  python -m experiments.run [--root=runs/main] [--scale=cpu|gpu] [--stages=...]

Stages, each a subprocess of its own launcher (`sys.executable -m experiments.X`), in order:
  data        gen_data: one suite, a few of its tasks, scripted-expert demos   -> ROOT/data
  pretrain    frozen encoder E, latent-action model, predictor init             -> ROOT/pretrain
  train_vanilla, train_staircase   the two objectives from the same data/init (the staircase arm
              for 0.4x the steps: its step costs ~3x, as the paper budgets it) -> ROOT/train-*
  eval        vanilla(10), vanilla(50), staircase(50) and gated (p80 gate) on held-out test seeds,
              one experiments.sweep launch: settings of one checkpoint share a compiled rollout, so
              the four results cost two compiles                                -> ROOT/results/*.json
  report      tables + plots from ROOT/results                                  -> ROOT/report
A stage is skipped when its completion marker ROOT/.done/STAGE records the same flags (written
atomically after the stage's launcher exited 0; new settings rerun the stage) or, for the
evaluation, when its result files are complete (the sweep then computes only the missing ones); the launchers
resume internally too (gen_data by shard, train by checkpoint), so an interrupted run picks up where
it stopped. --scale=cpu is sized for a 2-core CPU (<= 45 min); --scale=gpu is the same job larger.
"""

from __future__ import annotations

import os
import subprocess
import sys
import time

from absl import app, flags, logging

SCALES = {
    # 2-core CPU: the small preset, a short run; every number is still from a real closed loop.
    "cpu": dict(preset="small", suite="spatial", tasks="lift_left_cube,lift_middle_cube,lift_right_cube",
                data_episodes=24, pretrain_steps=300, train_steps=1500, staircase_fraction=0.4, batch_size=16,
                eval_episodes=10, eval_batch=0, bench_calls=50),
    "gpu": dict(preset="base", suite="spatial", tasks=None, data_episodes=200, pretrain_steps=5000,
                train_steps=30000, staircase_fraction=0.4, batch_size=128, eval_episodes=50, eval_batch=0, bench_calls=200),
}
STAGES = ("data", "pretrain", "train_vanilla", "train_staircase", "eval", "report")
# The evaluation as sweep flags, and the result files they write.
EVAL_SWEEP = dict(groups="vanilla,staircase,gate", vanilla_h_exec="10,50", gate_percentiles="p80", commits="")
EVAL_RESULTS = ("vanilla_h10", "vanilla_h50", "staircase", "gated_p80")

FLAGS = flags.FLAGS
OVERRIDES = (("preset", "preset"), ("suite", "suite"), ("train_steps", "train_steps"),
             ("pretrain_steps", "pretrain_steps"), ("data_episodes", "data_episodes_per_task"),
             ("eval_episodes", "eval_episodes_per_task"))


def define_flags() -> None:
  """Defines the launcher's flags (only when run as a program, so importing defines none)."""
  flags.DEFINE_string("root", "runs/main", "output root of the main job")
  flags.DEFINE_enum("scale", "cpu", list(SCALES), "job size: cpu (2 cores, <= 45 min) or gpu")
  flags.DEFINE_list("stages", list(STAGES), f"stages to run, from {STAGES}")
  flags.DEFINE_string("preset", None, "override the scale's model preset")
  flags.DEFINE_string("suite", None, "override the scale's task suite")
  flags.DEFINE_integer("train_steps", None, "override the scale's training steps")
  flags.DEFINE_integer("pretrain_steps", None, "override the scale's pretraining steps")
  flags.DEFINE_integer("data_episodes_per_task", None, "override demonstrations per task")
  flags.DEFINE_integer("eval_episodes_per_task", None, "override evaluation episodes per task")
  flags.DEFINE_integer("seed", 0, "seed of data, training and evaluation")
  flags.register_validator("stages", lambda v: all(s in STAGES for s in v),
                           f"--stages must be from {STAGES}")
  for name in ("train_steps", "pretrain_steps", "data_episodes_per_task", "eval_episodes_per_task"):
    flags.register_validator(name, lambda v: v is None or v >= 1, f"--{name} must be >= 1")


def _marker(root: str, stage: str) -> str:
  return os.path.join(root, ".done", stage)


def _mark(root: str, stage: str, args: dict) -> None:
  from envs.dataset import write_json  # pylint: disable=g-import-not-at-top
  write_json(_marker(root, stage), {"stage": stage, "args": args, "finished": time.time()})


def _marked(root: str, stage: str, args: dict) -> bool:
  """True when the stage finished before with the same flags (new settings rerun it)."""
  import json  # pylint: disable=g-import-not-at-top
  try:
    with open(_marker(root, stage)) as f:
      return json.load(f).get("args") == json.loads(json.dumps(args))
  except (OSError, ValueError):
    return False


def _launch(stage: str, module: str, args: dict, root: str) -> None:
  """Runs `python -m experiments.MODULE --k=v ...`; a failure stops the job naming the stage."""
  cmd = [sys.executable, "-m", f"experiments.{module}"] + [
      f"--{k}={v}" for k, v in args.items() if v is not None]
  logging.info("stage %s: %s", stage, " ".join(cmd[1:]))
  t0 = time.perf_counter()
  log_path = os.path.join(root, "logs", f"{stage}.log")
  os.makedirs(os.path.dirname(log_path), exist_ok=True)
  with open(log_path, "ab") as log:
    rc = subprocess.call(cmd, stdout=log, stderr=subprocess.STDOUT)
  if rc != 0:
    with open(log_path, "rb") as f:
      tail = f.read()[-1500:].decode(errors="replace")
    raise SystemExit(f"run: stage {stage} failed (exit {rc}); log {log_path}:\n{tail}")
  logging.info("stage %s done in %.0f s", stage, time.perf_counter() - t0)


def plan(root: str, s: dict, seed: int) -> list[tuple[str, str, dict, tuple[str, ...]]]:
  """(stage, launcher module, flags, result paths: empty for marker stages) for every step."""
  data, pre = os.path.join(root, "data"), os.path.join(root, "pretrain")
  from sjax import config as config_lib  # pylint: disable=g-import-not-at-top
  image_size = config_lib.get_preset(s["preset"]).image_size
  steps = [("data", "gen_data", dict(suite=s["suite"], tasks=s["tasks"], episodes_per_task=s["data_episodes"],
                                     out=data, seed=seed, image_size=image_size), ()),
           ("pretrain", "pretrain", dict(preset=s["preset"], data=data, workdir=pre,
                                         steps=s["pretrain_steps"], seed=seed), ())]
  # The streaming step costs several vanilla steps, so as in the paper (10k vs 25k steps on LIBERO)
  # the staircase arm trains a fraction of vanilla's steps and stays the cheaper arm in compute.
  for objective in ("vanilla", "staircase"):
    n = s["train_steps"] if objective == "vanilla" else max(1, round(s["train_steps"] * s["staircase_fraction"]))
    steps.append((f"train_{objective}", "train", dict(
        preset=s["preset"], schedule=objective, data=data, workdir=os.path.join(root, f"train-{objective}"),
        steps=n, batch_size=s["batch_size"], pretrained=pre, seed=seed), ()))
  res = os.path.join(root, "results")
  steps.append(("eval", "sweep", dict(
      workdir=os.path.join(root, "train-staircase"), vanilla_workdir=os.path.join(root, "train-vanilla"),
      out=res, episodes_per_task=s["eval_episodes"], seed=seed, batch_size=s["eval_batch"],
      bench_calls=s["bench_calls"], **EVAL_SWEEP), tuple(os.path.join(res, f"{n}.json") for n in EVAL_RESULTS)))
  steps.append(("report", "report", dict(results=res, out=os.path.join(root, "report")), ()))
  return steps


def run_job(root: str, s: dict, stages, seed: int, launch=None) -> list[str]:
  """Runs the stages not yet complete, in order; returns the names of the stages it launched."""
  from sjax import results  # pylint: disable=g-import-not-at-top
  launch = launch or _launch
  os.makedirs(root, exist_ok=True)
  t0 = time.perf_counter()
  launched = []
  for stage, module, args, outs in plan(root, s, seed):
    if stage not in stages:
      continue
    done = all(map(results.is_complete, outs)) if outs else _marked(root, stage, args)
    if done and stage != "report":  # the report is cheap and reflects every result present
      logging.info("stage %s: complete, skipped", stage)
      continue
    launch(stage, module, args, root)
    launched.append(stage)
    if not outs:
      _mark(root, stage, args)
    logging.info("elapsed %.0f s", time.perf_counter() - t0)
  return launched


def main(argv):
  del argv
  root = FLAGS.root
  s = dict(SCALES[FLAGS.scale])
  for key, flag in OVERRIDES:
    if getattr(FLAGS, flag) is not None:
      s[key] = getattr(FLAGS, flag)
  t0 = time.perf_counter()
  run_job(root, s, FLAGS.stages, FLAGS.seed)
  report_md = os.path.join(root, "report", "report.md")
  if os.path.exists(report_md):
    with open(report_md) as f:
      text = f.read()
    start = text.find("## Main comparison")
    end = text.find("## ", start + 3)
    print(text[start:end if end > 0 else None].strip())
  print(f"main job finished in {time.perf_counter() - t0:.0f} s; report in {os.path.join(root, 'report')}")


if __name__ == "__main__":
  define_flags()
  app.run(main)
