r"""Convergence of the two objectives: validation readout error against steps and training FLOPs.

  python -m experiments.convergence --data=runs/conv/data --pretrained=runs/conv/pretrain \
      --preset=small --steps=400 --batch_sizes=4,16 --eval_every=25 --root=runs/conv

Trains vanilla and staircase at every batch size, each as a subprocess of experiments.train
(`sys.executable -m experiments.train`, logged to ROOT/logs/NAME.log) into ROOT/NAME with NAME =
OBJECTIVE-bBATCH, from the same data, pretrained init and seed. A run whose completion marker
ROOT/.done/NAME records the same flags is skipped; an interrupted one resumes from its checkpoint
(the train launcher's own resume). Then reads every run's W/metrics.jsonl and W/flops.json and writes

  ROOT/convergence.json   per run: eval steps, val_readout_mse / val_loss curves, FLOPs per step,
                          wall time; plus the errors at matched steps and the FLOPs ratio per batch
  ROOT/convergence.png    val readout MSE against step, and against cumulative training FLOPs

--stages=train,report picks what to do; the report covers every OBJECTIVE-bN run under ROOT, so
batch sizes trained by separate invocations (e.g. with other --steps) land in one report.

Success rate against steps (the paper's batch-size figure) with --sr_steps=M1,M2,...: every run is
trained milestone by milestone (each a resume of the same run: the cosine horizon stays --steps),
and at each milestone both objectives' checkpoints of a batch size are evaluated closed loop in one
experiments.sweep launch (staircase at H_exec = H, vanilla at --sr_vanilla_h_exec) into
ROOT/sr/bB/stepM; the report adds

  ROOT/sr.json            per batch size and milestone: each policy's success rate, its Wilson
                          interval, successes, episodes, cumulative training FLOPs, training
                          seed and cosine horizon; the
                          report's --summary_convergence turns it into summary.json's
                          convergence_bB claims
  ROOT/sr.png             success rate against step, one panel per batch size

  python -m experiments.convergence --data=runs/diag/data --pretrained=runs/diag/pretrain \
      --preset=small --seed=2026 --steps=2000 --batch_sizes=4,16 --eval_every=100 \
      --sr_steps=500,1000,2000 --root=runs/bsweep
Each validation pass reads --val_windows windows (rounded up to whole batches of the run's batch
size), the same windows for both objectives at one batch size, the same noise at every pass.
The readout errors are each objective's own inference (train/losses.py validation_metric):
staircase, the executed sub-chunks along Algorithm 1 (K Euler steps, teacher-forced frames);
vanilla, the whole chunk after K Euler steps (10 before the twelfth session). Both in normalised action units.
"""

from __future__ import annotations

import math
import os
import re
import time
from typing import Any, Callable, Mapping, Sequence

from absl import app, flags, logging

OBJECTIVES = ("vanilla", "staircase")
COLORS = {"vanilla": "C0", "staircase": "C3"}  # sjax.report's convention: staircase in red
SR_COLORS = {"staircase": "C3", "vanilla_h10": "C1", "vanilla_h50": "C2"}  # one colour per policy
LINESTYLES = ("-", "--", ":", "-.")
STAGES = ("train", "report")

FLAGS = flags.FLAGS


def define_flags() -> None:
  """Defines the launcher's flags (only when run as a program, so importing defines none)."""
  flags.DEFINE_string("data", None, "dataset directory written by experiments.gen_data")
  flags.DEFINE_string("pretrained", None, "workdir of experiments.pretrain (encoder, predictor, q)")
  flags.DEFINE_string("preset", "small", "model preset")
  flags.DEFINE_integer("steps", 400, "optimiser steps of every run", lower_bound=1)
  flags.DEFINE_list("batch_sizes", ["4", "16"], "global batch sizes, one run per objective each")
  flags.DEFINE_list("objectives", list(OBJECTIVES), f"objectives, from {OBJECTIVES}")
  flags.DEFINE_integer("eval_every", 25, "steps between validation passes", lower_bound=1)
  flags.DEFINE_integer("val_windows", 64, "validation windows per pass (whole batches)", lower_bound=1)
  flags.DEFINE_integer("seed", 0, "seed of every run (init, batches, noise)")
  flags.DEFINE_string("root", "runs/conv", "output root")
  flags.DEFINE_list("stages", list(STAGES), f"what to do, from {STAGES}")
  flags.DEFINE_list("sr_steps", [], "milestone steps at which both objectives are evaluated closed "
                    "loop (train stage; each <= --steps); empty: no success rates")
  flags.DEFINE_integer("sr_episodes", 50, "test episodes per task at each milestone", lower_bound=1)
  flags.DEFINE_list("sr_vanilla_h_exec", ["10", "50"], "vanilla's execution horizons at each milestone")
  flags.DEFINE_integer("sr_seed", 0, "evaluation seed of the milestone sweeps")
  flags.register_validator("sr_steps", lambda v: all(s.isdigit() and int(s) > 0 for s in v),
                           "--sr_steps must be positive integers")
  flags.register_validator("sr_vanilla_h_exec", lambda v: len(v) > 0 and all(s.isdigit() and int(s) > 0 for s in v),
                           "--sr_vanilla_h_exec must be positive integers")
  flags.register_validator("batch_sizes", lambda v: len(v) > 0 and all(s.isdigit() and int(s) > 0 for s in v),
                           "--batch_sizes must be positive integers")
  flags.register_validator("objectives", lambda v: len(v) > 0 and all(o in OBJECTIVES for o in v),
                           f"--objectives must be from {OBJECTIVES}")
  flags.register_validator("stages", lambda v: all(s in STAGES for s in v), f"--stages must be from {STAGES}")


def run_name(objective: str, batch_size: int) -> str:
  return f"{objective}-b{batch_size}"


def plan(root: str, *, data: str, pretrained: str | None, preset: str, steps: int,
         batch_sizes: Sequence[int], objectives: Sequence[str] = OBJECTIVES, eval_every: int = 25,
         val_windows: int = 64, seed: int = 0,
         decay_steps: int | None = None) -> list[tuple[str, dict[str, Any]]]:
  """(run name, experiments.train flags) for every objective x batch size; decay_steps fixes the
  cosine horizon (default: steps), so that training to a milestone and resuming is one run."""
  runs = []
  for b in batch_sizes:
    for objective in objectives:
      name = run_name(objective, b)
      runs.append((name, dict(preset=preset, schedule=objective, data=data, pretrained=pretrained,
                              workdir=os.path.join(root, name), steps=steps, batch_size=b, seed=seed,
                              eval_every=eval_every, save_every=eval_every,
                              val_batches=max(1, math.ceil(val_windows / b)))))
      if decay_steps is not None:  # absent otherwise, so earlier runs' markers still match
        runs[-1][1]["decay_steps"] = decay_steps
  return runs


def train_all(root: str, runs, launch: Callable | None = None) -> list[str]:
  """Launches the runs whose marker is missing or records other flags; returns their names."""
  from envs.dataset import write_json  # pylint: disable=g-import-not-at-top
  from experiments import run as run_lib  # pylint: disable=g-import-not-at-top
  launch = launch or run_lib._launch  # pylint: disable=protected-access
  launched = []
  for name, args in runs:
    if run_lib._marked(root, name, args):  # pylint: disable=protected-access
      logging.info("run %s: complete, skipped", name)
      continue
    t0 = time.perf_counter()
    launch(name, "train", args, root)
    write_json(run_lib._marker(root, name), {  # pylint: disable=protected-access
        "stage": name, "args": args, "finished": time.time(), "wall_s": time.perf_counter() - t0})
    launched.append(name)
  return launched


def sr_dir(root: str, batch_size: int, step: int) -> str:
  return os.path.join(root, "sr", f"b{batch_size}", f"step{step}")


def latest_checkpoint(workdir: str) -> int | None:
  """The newest complete checkpoint step of a training workdir (None when there is none).

  Read from the directory names (orbax renames a step's folder to its bare number only once it is
  complete), not through orbax: importing sjax.train starts a JAX backend, and on a GPU this
  launcher would then hold most of the memory its training and sweep subprocesses need.
  """
  d = os.path.join(workdir, "checkpoints")
  steps = [int(n) for n in os.listdir(d) if n.isdigit()] if os.path.isdir(d) else []
  return max(steps, default=None)


def check_horizon(workdir: str, decay_steps: int) -> None:
  """Refuses to go on with a run trained on another cosine horizon (its milestones would mix two
  learning-rate schedules in one curve)."""
  from envs.dataset import read_json  # pylint: disable=g-import-not-at-top
  path = os.path.join(workdir, "config.json")
  if not os.path.exists(path):
    return
  train = read_json(path).get("train", {})
  had = train.get("decay_steps") or train.get("steps")
  if had is not None and int(had) != int(decay_steps):
    raise SystemExit(f"convergence: {workdir} was trained on a {had}-step cosine and this launch "
                     f"asks for {decay_steps} (--steps): use another --root, or the same --steps")


def train_and_evaluate(root: str, milestones: Sequence[int], plan_at: Callable[[int], list],
                       batch_sizes: Sequence[int], sweep_args: Mapping[str, Any],
                       launch: Callable | None = None,
                       latest: Callable[[str], int | None] = latest_checkpoint) -> list[str]:
  """For each milestone M, ascending: trains every run of plan_at(M) to M, then evaluates each batch
  size's two checkpoints at step M with one experiments.sweep launch into sr_dir(root, B, M).

  A milestone sweep whose marker records the same flags is skipped; one whose checkpoints are no
  longer at step M (the runs went further before) is skipped with a warning, never run on the wrong
  step. Returns the names of the sweeps launched.
  """
  from experiments import run as run_lib  # pylint: disable=g-import-not-at-top
  launch = launch or run_lib._launch  # pylint: disable=protected-access
  launched = []

  def sweep(b, m):
    st, van = (os.path.join(root, run_name(o, b)) for o in ("staircase", "vanilla"))
    return f"sr-b{b}-step{m}", st, van, dict(
        workdir=st, vanilla_workdir=van, out=sr_dir(root, b, m), which="latest",
        groups="vanilla,staircase", bench=False, **sweep_args)

  for m in sorted(set(int(m) for m in milestones)):
    planned = plan_at(m)
    for _, a in planned:
      check_horizon(a["workdir"], a.get("decay_steps") or a["steps"])
    pending = [sweep(b, m) for b in batch_sizes]
    pending = [p for p in pending if not run_lib._marked(root, p[0], p[3])]  # pylint: disable=protected-access
    for name, _, _, args in pending:
      # A sweep that finished with other settings (episodes, seed, horizons) left files that a new
      # sweep would skip as done, so its marker would then vouch for the old numbers.
      if os.path.exists(run_lib._marker(root, name)):  # pylint: disable=protected-access
        raise SystemExit(f"convergence: {name} was evaluated with other settings (see "
                         f"{run_lib._marker(root, name)}); use another --root, or the same flags")  # pylint: disable=protected-access
    if not pending:
      continue
    # Never "train" a run back to an earlier milestone: it stands past it already.
    train_all(root, [(n, a) for n, a in planned if (latest(a["workdir"]) or 0) <= m], launch)
    for name, st, van, args in pending:
      at = {latest(st), latest(van)}
      if at != {m}:
        logging.warning("%s: checkpoints are at steps %s, not %d; not evaluated", name, sorted(at, key=str), m)
        continue
      launch(name, "sweep", args, root)
      run_lib._mark(root, name, args)  # pylint: disable=protected-access
      launched.append(name)
  return launched


def assemble_sr(root: str, runs: Mapping[str, Mapping[str, Any]]) -> dict[str, Any]:
  """sr.json's content: every milestone sweep's results under ROOT/sr, by batch size and step."""
  from sjax import results  # pylint: disable=g-import-not-at-top
  run_of = {(int(r["batch_size"]), r["objective"]): r for r in runs.values()}
  out: dict[str, dict[str, dict[str, Any]]] = {}
  base = os.path.join(root, "sr")
  for bdir in sorted(os.listdir(base)) if os.path.isdir(base) else []:
    if not re.fullmatch(r"b[0-9]+", bdir):
      continue
    b = int(bdir[1:])
    if not os.path.isdir(os.path.join(base, bdir)):
      continue
    for sdir in os.listdir(os.path.join(base, bdir)):
      if not re.fullmatch(r"step[0-9]+", sdir) or not os.path.isdir(os.path.join(base, bdir, sdir)):
        continue
      step = int(sdir[4:])
      for fname in sorted(os.listdir(os.path.join(base, bdir, sdir))):
        if not fname.endswith(".json") or not fname.startswith(("staircase", "vanilla_h")):
          continue
        try:
          r = results.load(os.path.join(base, bdir, sdir, fname))
        except results.ResultError as err:  # an interrupted or foreign file: left out, said why
          logging.warning("%s", err)
          continue
        cfg = r.get("config", {})
        if cfg.get("checkpoint_step") != step:  # a result of another step under this name
          logging.warning("%s: checkpoint_step %s, not %d; left out", fname, cfg.get("checkpoint_step"), step)
          continue
        policy = fname[:-5]
        run = run_of.get((b, cfg.get("objective")), {})
        fps = run.get("flops_per_step")
        lo, hi = results.wilson_interval(int(r["successes"]), int(r["episodes"]))
        out.setdefault(str(b), {}).setdefault(policy, {})[str(step)] = {
            "sr": 100.0 * r["mean_sr"], "ci": [100.0 * lo, 100.0 * hi], "episodes": r["episodes"],
            "successes": int(r["successes"]), "source": os.path.join(base, bdir, sdir, fname),
            "horizon": run.get("horizon"),
            "train_seed": cfg.get("train_seed"),
            "training_flops": step * fps if fps else None}
  for b in out.values():
    for policy, by_step in b.items():
      b[policy] = dict(sorted(by_step.items(), key=lambda kv: int(kv[0])))
  return out


def _policy_name(policy: str) -> str:
  """A sweep file name as a legend entry: vanilla_h10 -> "vanilla, H_exec=10"."""
  m = re.fullmatch(r"(vanilla|staircase)_h([0-9]+)", policy)
  if m:
    return f"{m.group(1)}, H_exec={m.group(2)}"
  return "staircase, H_exec=H" if policy == "staircase" else policy


def plot_sr(sr: Mapping[str, Any], path: str) -> bool:
  """Success rate against training step, one panel per batch size (Wilson 95% intervals)."""
  from sjax import report  # pylint: disable=g-import-not-at-top
  if not sr:
    return False
  plt = report._plt()  # pylint: disable=protected-access
  sizes = sorted(sr, key=int)
  fig, axes = plt.subplots(1, len(sizes), figsize=(4.2 * len(sizes), 3.4), sharey=True, squeeze=False)
  for ax, b in zip(axes[0], sizes):
    for policy, by_step in sorted(sr[b].items()):
      points = sorted(by_step.items(), key=lambda kv: int(kv[0]))  # JSON keys sort as text
      steps = [int(s) for s, _ in points]
      ys = [v["sr"] for _, v in points]
      err = [[y - v["ci"][0] for y, (_, v) in zip(ys, points)],
             [v["ci"][1] - y for y, (_, v) in zip(ys, points)]]
      color = SR_COLORS.get(policy, "k")
      ax.errorbar(steps, ys, yerr=err, color=color, marker="o", ms=4, capsize=3, label=_policy_name(policy))
    ax.set_title(f"batch {b}")
    ax.set_xlabel("training step")
    ax.grid(alpha=0.3)
  axes[0, 0].set_ylabel("success rate (%)")
  axes[0, 0].set_ylim(-2, 102)
  axes[0, 0].legend(fontsize=7)
  report._save(fig, path)  # pylint: disable=protected-access
  return True


def read_metrics(path: str) -> list[dict[str, Any]]:
  """Rows of a metrics.jsonl, by step (a torn line is dropped, a repeated step keeps the last)."""
  from envs.dataset import read_jsonl  # pylint: disable=g-import-not-at-top
  rows = {int(r["step"]): r for r in read_jsonl(path) if isinstance(r, dict) and "step" in r}
  return [rows[s] for s in sorted(rows)]


def _read_json(path: str) -> dict[str, Any] | None:
  if not os.path.exists(path):
    return None
  from envs.dataset import read_json  # pylint: disable=g-import-not-at-top
  return read_json(path)


def summarize_run(workdir: str, marker: Mapping[str, Any] | None = None) -> dict[str, Any] | None:
  """One run's curves, FLOPs and times from its workdir; None when it has no metrics yet."""
  path = os.path.join(workdir, "metrics.jsonl")
  if not os.path.exists(path):
    return None
  rows = read_metrics(path)
  cfg = _read_json(os.path.join(workdir, "config.json")) or {}
  flops = _read_json(os.path.join(workdir, "flops.json")) or {}
  val = [r for r in rows if "val_readout_mse" in r]
  fps = flops.get("flops_per_step") or None
  # Loop seconds from the logged rates: every row covers the steps since the previous row.
  loop_s, prev = 0.0, 0
  for r in rows:
    if r.get("steps_per_s"):
      loop_s += (r["step"] - prev) / r["steps_per_s"]
    prev = r["step"]
  train = cfg.get("train", {})
  out = {
      "workdir": workdir, "objective": cfg.get("objective") or flops.get("objective"),
      "batch_size": train.get("batch_size") or flops.get("batch_size"),
      "steps_planned": train.get("steps"), "steps_done": rows[-1]["step"] if rows else 0,
      "horizon": train.get("decay_steps") or train.get("steps"),  # the cosine's length
      "seed": train.get("seed"), "lr": train.get("lr"), "val_batches": cfg.get("val_batches"),
      "eval_steps": [r["step"] for r in val],
      "val_readout_mse": [r["val_readout_mse"] for r in val],
      "val_loss": [r.get("val_loss") for r in val],
      "train_steps": [r["step"] for r in rows], "train_loss": [r.get("loss") for r in rows],
      "flops_per_step": fps, "flops_per_sample": flops.get("flops_per_sample"),
      "cumulative_flops": [r["step"] * fps for r in val] if fps else None,
      "compile_s": flops.get("compile_s"), "device": flops.get("device"),
      "loop_s": loop_s, "wall_s": (marker or {}).get("wall_s"),
  }
  return out


def _at(run: Mapping[str, Any], step: int) -> float | None:
  try:
    return run["val_readout_mse"][run["eval_steps"].index(step)]
  except ValueError:
    return None


def _tail_mean(run: Mapping[str, Any], n: int = 3) -> float | None:
  v = run["val_readout_mse"][-n:]
  return sum(v) / len(v) if v else None


def _first_below(run: Mapping[str, Any], threshold: float) -> int | None:
  for s, v in zip(run["eval_steps"], run["val_readout_mse"]):
    if v <= threshold:
      return s
  return None


def compare(runs: Mapping[str, Mapping[str, Any]]) -> dict[str, Any]:
  """Per batch size: both objectives at their common eval steps, the FLOPs ratio, a threshold race."""
  by_b: dict[int, dict[str, Mapping[str, Any]]] = {}
  for r in runs.values():
    by_b.setdefault(int(r["batch_size"]), {})[r["objective"]] = r
  out = {}
  for b, objs in sorted(by_b.items()):
    if not all(o in objs for o in OBJECTIVES):
      continue
    van, st = objs["vanilla"], objs["staircase"]
    common = sorted(set(van["eval_steps"]) & set(st["eval_steps"]))
    entry: dict[str, Any] = {
        "matched_steps": common,
        "vanilla": [_at(van, s) for s in common], "staircase": [_at(st, s) for s in common],
        "final_mean_last3": {"vanilla": _tail_mean(van), "staircase": _tail_mean(st)},
        "best": {"vanilla": min(van["val_readout_mse"], default=None),
                 "staircase": min(st["val_readout_mse"], default=None)},
    }
    entry["staircase_lower_at"] = sum(1 for a, c in zip(entry["vanilla"], entry["staircase"]) if c < a)
    if van["flops_per_step"] and st["flops_per_step"]:
      entry["flops_ratio_staircase_over_vanilla"] = st["flops_per_step"] / van["flops_per_step"]
    # Steps to reach the worse of the two best errors (the level both curves reach).
    bests = [x for x in entry["best"].values() if x is not None]
    if len(bests) == 2:
      level = max(bests)
      entry["steps_to_reach"] = {"level": level, "vanilla": _first_below(van, level),
                                 "staircase": _first_below(st, level)}
      if entry.get("flops_ratio_staircase_over_vanilla"):
        s_v, s_s = entry["steps_to_reach"]["vanilla"], entry["steps_to_reach"]["staircase"]
        entry["steps_to_reach"]["flops"] = {"vanilla": s_v * van["flops_per_step"],
                                            "staircase": s_s * st["flops_per_step"]}
      entry["matched_flops"] = _matched_flops(van, st)
    out[str(b)] = entry
  return out


def _matched_flops(van: Mapping[str, Any], st: Mapping[str, Any]) -> dict[str, list[float]]:
  """Both curves at the vanilla eval points inside the FLOPs range both runs cover (staircase
  linearly interpolated in log FLOPs)."""
  import numpy as np  # pylint: disable=g-import-not-at-top
  fs = np.log(np.asarray(st["cumulative_flops"], float))
  pts = [(f, v) for f, v in zip(van["cumulative_flops"], van["val_readout_mse"])
         if fs.size and fs[0] <= math.log(f) <= fs[-1]]
  return {"flops": [f for f, _ in pts], "vanilla": [v for _, v in pts],
          "staircase": [float(np.interp(math.log(f), fs, st["val_readout_mse"])) for f, _ in pts]}


def assemble(root: str, names: Sequence[str]) -> dict[str, Any]:
  """The convergence.json content from the runs under ROOT (runs without metrics are left out)."""
  runs = {}
  for name in names:
    marker = _read_json(os.path.join(root, ".done", name))
    r = summarize_run(os.path.join(root, name), marker)
    if r is not None:
      r["complete"] = marker is not None and r["steps_done"] == r["steps_planned"]
      runs[name] = r
  return {"runs": runs, "comparison": compare(runs), "written": time.time(),
          "metric": "val_readout_mse: each objective's own inference readout on held-out windows "
                    "(staircase: executed sub-chunks along Algorithm 1; vanilla: chunk after K "
                    "Euler steps), EMA weights, normalised action units"}


def plot(summary: Mapping[str, Any], path: str) -> bool:
  """Val readout MSE against step (left) and against cumulative training FLOPs (right, if known)."""
  from sjax import report  # pylint: disable=g-import-not-at-top
  runs = [r for r in summary["runs"].values() if r["eval_steps"]]
  if not runs:
    return False
  with_flops = [r for r in runs if r["cumulative_flops"]]
  plt = report._plt()  # pylint: disable=protected-access
  fig, axes = plt.subplots(1, 2 if with_flops else 1, figsize=(9 if with_flops else 4.8, 3.4),
                           sharey=True, squeeze=False)
  sizes = sorted({int(r["batch_size"]) for r in runs})
  for r in sorted(runs, key=lambda r: (int(r["batch_size"]), r["objective"])):
    style = dict(color=COLORS.get(r["objective"], "k"), ls=LINESTYLES[sizes.index(int(r["batch_size"])) % 4],
                 marker=".", ms=3, label=f"{r['objective']}, batch {r['batch_size']}")
    axes[0, 0].plot(r["eval_steps"], r["val_readout_mse"], **style)
    if with_flops and r["cumulative_flops"]:
      axes[0, 1].plot(r["cumulative_flops"], r["val_readout_mse"], **style)
  axes[0, 0].set_xlabel("training step")
  axes[0, 0].set_ylabel("val readout MSE (normalised)")
  axes[0, 0].legend(fontsize=7)
  if with_flops:
    axes[0, 1].set_xlabel("cumulative training FLOPs (XLA cost analysis)")
    axes[0, 1].set_xscale("log")
  for ax in axes[0]:
    ax.set_yscale("log")
    ax.grid(alpha=0.3, which="both")
  report._save(fig, path)  # pylint: disable=protected-access
  return True


def discover(root: str) -> list[str]:
  """Run directories under ROOT named OBJECTIVE-bBATCH that hold a metrics.jsonl."""
  pattern = re.compile(r"^(%s)-b[0-9]+$" % "|".join(OBJECTIVES))
  if not os.path.isdir(root):
    return []
  return sorted(n for n in os.listdir(root)
                if pattern.match(n) and os.path.exists(os.path.join(root, n, "metrics.jsonl")))


def write_outputs(root: str, names: Sequence[str] = ()) -> dict[str, Any]:
  """ROOT/convergence.json and .png from the named runs plus every other run found under ROOT."""
  from envs.dataset import write_json  # pylint: disable=g-import-not-at-top
  summary = assemble(root, list(dict.fromkeys(list(names) + discover(root))))
  write_json(os.path.join(root, "convergence.json"), summary)
  plot(summary, os.path.join(root, "convergence.png"))
  sr = assemble_sr(root, summary["runs"])
  if sr:
    write_json(os.path.join(root, "sr.json"), sr)
    plot_sr(sr, os.path.join(root, "sr.png"))
    summary["sr"] = sr
  return summary


def main(argv):
  del argv
  root = FLAGS.root
  milestones = sorted({int(m) for m in FLAGS.sr_steps})
  if milestones and milestones[-1] > FLAGS.steps:
    raise app.UsageError(f"--sr_steps={','.join(FLAGS.sr_steps)}: every milestone must be <= --steps={FLAGS.steps}")
  if milestones and set(FLAGS.objectives) != set(OBJECTIVES):
    raise app.UsageError("--sr_steps evaluates both objectives: leave --objectives at its default")
  batch_sizes = [int(b) for b in FLAGS.batch_sizes]
  plan_at = lambda steps: plan(  # pylint: disable=g-long-lambda
      root, data=FLAGS.data, pretrained=FLAGS.pretrained, preset=FLAGS.preset, steps=steps,
      batch_sizes=batch_sizes, objectives=FLAGS.objectives, eval_every=FLAGS.eval_every,
      val_windows=FLAGS.val_windows, seed=FLAGS.seed,
      decay_steps=FLAGS.steps if milestones else None)
  runs = plan_at(FLAGS.steps)
  if "train" in FLAGS.stages:
    if not FLAGS.data:
      raise app.UsageError("--data is required to train")
    from envs import dataset  # pylint: disable=g-import-not-at-top
    try:  # here, not in every training subprocess
      dataset.load_meta(FLAGS.data)
    except dataset.DatasetError as err:
      raise app.UsageError(f"--data: {err}") from None
    os.makedirs(root, exist_ok=True)
    if milestones:
      train_and_evaluate(root, milestones, plan_at, batch_sizes, dict(
          episodes_per_task=FLAGS.sr_episodes, vanilla_h_exec=",".join(FLAGS.sr_vanilla_h_exec),
          seed=FLAGS.sr_seed))
    train_all(root, runs)
  if "report" in FLAGS.stages:
    summary = write_outputs(root, [n for n, _ in runs])
    for b, c in summary["comparison"].items():
      print(f"batch {b}: FLOPs ratio {c.get('flops_ratio_staircase_over_vanilla', float('nan')):.2f}; "
            f"val readout MSE at matched steps (vanilla / staircase):")
      for s, v, st in zip(c["matched_steps"], c["vanilla"], c["staircase"]):
        print(f"  step {s:6d}  {v:.4f}  {st:.4f}")
      m = c.get("matched_flops") or {}
      for f, v, st in zip(m.get("flops", []), m.get("vanilla", []), m.get("staircase", [])):
        print(f"  at {f:.3g} FLOPs  {v:.4f}  {st:.4f}")
      if c.get("steps_to_reach"):
        r = c["steps_to_reach"]
        print(f"  steps to reach {r['level']:.4f}: vanilla {r['vanilla']}, staircase {r['staircase']}")
    for b, by_policy in summary.get("sr", {}).items():
      print(f"batch {b}: success rate (%) by step")
      for policy, by_step in by_policy.items():
        print(f"  {policy:14s} " + "  ".join(f"{s}: {v['sr']:.1f}" for s, v in by_step.items()))
    print(f"wrote {os.path.join(root, 'convergence.json')} and convergence.png")


if __name__ == "__main__":
  define_flags()
  app.run(main)
