"""Evaluation result files: the schema, Wilson intervals, atomic writing and loading.

A result file is one JSON object per evaluation (experiments.eval writes one, a sweep writes many):

  format              "sjax.eval/1"
  per_task            {task name: success rate in [0, 1]}
  per_task_ci         {task name: [lo, hi]}   Wilson 95% interval
  per_task_episodes   {task name: episodes}
  per_suite           {suite: success rate}    (macro-average over the suite's tasks)
  per_suite_ci        {suite: [lo, hi]}        (Wilson on the suite's pooled episodes)
  mean_sr, mean_sr_ci macro-average over all tasks evaluated; Wilson on all episodes pooled
  episodes, successes totals over all tasks
  per_perturbation    {family: {level, sr, ci}}  empty without --perturbation
  actions_per_second, ttfa_ms, latency_ms_p50   the bench's speed protocol (batch 1, p50), or null
  counters            per-episode means: steps, backbone_calls, expert_calls, actions_per_backbone_call,
                      and the number of unstable (NaN physics) episodes; by_outcome {success, failure}:
                      the mean steps and backbone_calls of each (null without such episodes), which
                      says where a gate's extra replans went
  delta               percentiles of the future-prediction error delta_j seen in the rollout, and
                      by_outcome {success, failure}: the p50 of each one's delta_j (is delta a
                      failure signal the gate can use?)
  throughput          closed-loop evaluation speed: env_steps_per_second, episodes_per_second, wall_s
  per_task_progress   {task name: {episodes, lifted, over_goal, released, failures, failed_lifted,
                      failed_over_goal, failed_released}}: counts of episodes whose object was ever
                      off the table / over its target / let go over it (envs.core.Env.progress),
                      over all and over the failures: where failures stop (a miss, a drop on the
                      way, a hover or a release that did not land; files before the thirty-first
                      session lack released).
                      Only one-stage place and lift tasks (experiments.eval.PROGRESS_KINDS: on a
                      push, a drawer or a second stage the flags say nothing); absent from
                      results of envs without it and from older files.
  per_task_success_steps  {task name: sorted [step, ...]}: the control step at which each of the
                      task's successful episodes succeeded (its episode length), e.g. where on the
                      chunk grid a placement's set-down lands; absent from files written before
                      b7ac392 (base_h100_ft_s37's included).
  per_task_outcomes   {task name: "0110..."}: each of the task's episodes, in episode order, 1 for a
                      success, the tasks in the order their episodes ran. Episode i of an evaluation
                      has a key fixed by (seed, split, i), so two results that agree on the task
                      order and PAIRING_FIELDS ran the same episodes and pair episode by episode
                      (paired_counts); absent from files written before 7a6f4ac.
  per_task_progress_steps  {task name: {lifted, over_goal, released: [step, ...]}}: for the tasks of
                      per_task_progress, each episode's step (in episode order, as per_task_outcomes)
                      at which its object first was off the table / over its target / let go over
                      it, -1 if never: where on the chunk grid a policy's phases fall, failures
                      included; absent from files written before the thirty-eighth session.
  config              everything that names the evaluation (workdir, train_run_id, schedule, h_exec,
                      K, G, ...; train_exec_noise: the training data's DART noise, null if unrecorded;
                      train_boundary_jitter: the training's boundary-frame jitter, null if unrecorded;
                      train_dagger_beta: the beta of DAgger episodes in the training data, null if none;
                      train_refresh_only: the streaming training's --refresh_only, null for Algorithm 1's;
                      held: with refresh false, the boundaries held when only some are (the sweep's
                      --held_boundaries), null when all are or the refresh is on)

Success rates are fractions; the report prints percentages like the paper.
"""

from __future__ import annotations

import json
import math
import os
from typing import Any, Mapping, Sequence

import numpy as np

from envs.dataset import TEMP_PREFIX, write_json

FORMAT = "sjax.eval/1"
REQUIRED_FIELDS = ("format", "per_task", "per_task_ci", "per_task_episodes", "per_suite", "per_suite_ci",
                   "mean_sr", "mean_sr_ci", "episodes", "successes", "per_perturbation",
                   "actions_per_second", "ttfa_ms", "latency_ms_p50", "counters", "throughput", "delta",
                   "config")
COUNTER_FIELDS = ("steps", "backbone_calls", "expert_calls", "actions_per_backbone_call", "unstable")
DELTA_PERCENTILES = (50, 70, 80, 90, 95)


class ResultError(ValueError):
  """A result file is missing, unreadable or lacks a field of the contract; the message names it."""


def two_proportion_z(s1: int, n1: int, s2: int, n2: int) -> float:
  """z of p1 - p2 with the pooled standard error; 0 when either side has no episodes or p is 0 or 1."""
  if n1 == 0 or n2 == 0:
    return 0.0
  p = (s1 + s2) / (n1 + n2)
  se = math.sqrt(p * (1 - p) * (1 / n1 + 1 / n2))
  return 0.0 if se == 0 else (s1 / n1 - s2 / n2) / se


PAIRING_FIELDS = ("seed", "split", "episodes_per_task", "suite", "max_steps", "perturbation", "level", "dynamic",
                  "turntable_speed", "latency")


def paired_counts(a: Mapping[str, Any], b: Mapping[str, Any]) -> tuple[int, int] | None:
  """(episodes a won and b lost, episodes b won and a lost) over the two results' tasks, or None when
  they cannot be paired: either lacks per_task_outcomes, or they differ in task list or in a config
  field that picks the episodes (PAIRING_FIELDS; then their episode i is not the same episode)."""
  oa, ob = a.get("per_task_outcomes"), b.get("per_task_outcomes")
  same = lambda k: a["config"].get(k) == b["config"].get(k)
  if oa is None or ob is None or list(oa) != list(ob) or not all(map(same, PAIRING_FIELDS)):
    return None
  won = lost = 0
  for task, xs in oa.items():
    ys = ob[task]
    if len(xs) != len(ys):
      return None
    won += sum(x == "1" and y == "0" for x, y in zip(xs, ys))
    lost += sum(x == "0" and y == "1" for x, y in zip(xs, ys))
  return won, lost


def pooled_paired_counts(pairs) -> tuple[int, int] | None:
  """paired_counts summed over (a, b) result pairs, or None when any pair cannot be paired."""
  counts = [paired_counts(a, b) for a, b in pairs]
  if any(c is None for c in counts):
    return None
  return sum(c[0] for c in counts), sum(c[1] for c in counts)


def mcnemar_z(won: int, lost: int) -> float:
  """z of a paired comparison from its discordant counts (McNemar's test in its normal approximation,
  no continuity correction; rough below ~10 discordant episodes): the episodes only the first side
  solved against those only the second did; 0 without any."""
  return 0.0 if won + lost == 0 else (won - lost) / math.sqrt(won + lost)


def wilson_interval(successes: int, trials: int, z: float = 1.959964) -> tuple[float, float]:
  """Wilson score interval for a binomial proportion (95% by default).

  Args:
    successes: number of successes, 0 <= successes <= trials.
    trials: number of trials; 0 trials gives the uninformative (0, 1).
    z: the normal quantile (1.96 for 95%).
  Returns:
    (lo, hi) with 0 <= lo <= successes / trials <= hi <= 1.
  """
  if trials < 0 or successes < 0 or successes > trials:
    raise ValueError(f"wilson_interval: need 0 <= successes <= trials, got {successes}/{trials}")
  if trials == 0:
    return 0.0, 1.0
  p = successes / trials
  z2 = z * z
  denom = 1.0 + z2 / trials
  centre = (p + z2 / (2 * trials)) / denom
  half = z * math.sqrt(p * (1 - p) / trials + z2 / (4 * trials * trials)) / denom
  # Clamp to [0, 1] and to the point estimate: rounding can leave either bound a hair outside.
  return max(0.0, min(p, centre - half)), min(1.0, max(p, centre + half))


def summarize(task_names: Sequence[str], task_suites: Sequence[str], task_id: np.ndarray,
              success: np.ndarray, steps: np.ndarray, backbone_calls: np.ndarray,
              expert_calls: np.ndarray, unstable: np.ndarray, delta: np.ndarray | None,
              *, config: Mapping[str, Any], speed: Mapping[str, Any] | None = None,
              throughput: Mapping[str, Any] | None = None,
              perturbation: tuple[str, float] | None = None,
              progress: Mapping[str, np.ndarray] | None = None,
              progress_tasks: Sequence[str] | None = None) -> dict[str, Any]:
  """Builds a result dict (the schema above) from per-episode arrays of one evaluation.

  Args:
    task_names, task_suites: (T,) the name and suite of each task id.
    task_id: int (N,) episodes' task ids; success, unstable: bool (N,); steps, backbone_calls,
      expert_calls: int (N,) per-episode counters.
    delta: f32 (N, calls) or None: the delta trace; NaN entries (calls after the episode ended) are
      ignored.
    config: the evaluation's settings, stored verbatim.
    speed: the bench's {actions_per_second, ttfa_ms, latency_ms_p50} or None.
    throughput: {env_steps_per_second, episodes_per_second, wall_s} or None.
    perturbation: (family, level) or None.
    progress: {lifted, over_goal, released}: bool (N,) each, or None (no per_task_progress field);
      with {lifted_step, over_goal_step, released_step}: int (N,) each (the first step each held, -1
      never) also the per_task_progress_steps field.
    progress_tasks: the task names whose progress is counted (default: every task).
  Returns:
    A JSON-serialisable dict with every field of REQUIRED_FIELDS.
  """
  task_id = np.asarray(task_id)
  success = np.asarray(success, bool)
  n = int(task_id.shape[0])
  for name, a in (("success", success), ("steps", steps), ("backbone_calls", backbone_calls),
                  ("expert_calls", expert_calls), ("unstable", unstable)):
    if np.shape(a) != (n,):
      raise ValueError(f"summarize: '{name}' has shape {np.shape(a)}, expected ({n},) like task_id")
  per_task, per_task_ci, per_task_n = {}, {}, {}
  suite_tasks: dict[str, list[str]] = {}
  suite_counts: dict[str, list[int]] = {}
  for t, (name, suite) in enumerate(zip(task_names, task_suites)):
    mask = task_id == t
    k, m = int(success[mask].sum()), int(mask.sum())
    if m == 0:
      continue
    per_task[name] = k / m
    per_task_ci[name] = list(wilson_interval(k, m))
    per_task_n[name] = m
    suite_tasks.setdefault(suite, []).append(name)
    counts = suite_counts.setdefault(suite, [0, 0])
    counts[0] += k
    counts[1] += m
  per_suite = {s: float(np.mean([per_task[t] for t in names])) for s, names in suite_tasks.items()}
  per_suite_ci = {s: list(wilson_interval(*suite_counts[s])) for s in suite_tasks}
  k_all = int(success.sum())
  mean_sr = float(np.mean(list(per_task.values()))) if per_task else 0.0
  bb = np.asarray(backbone_calls, np.float64)
  counters = {
      "steps": float(np.mean(steps)) if n else 0.0,
      "backbone_calls": float(np.mean(bb)) if n else 0.0,
      "expert_calls": float(np.mean(expert_calls)) if n else 0.0,
      "actions_per_backbone_call": float(np.sum(steps) / max(1.0, np.sum(bb))),
      "unstable": int(np.sum(unstable)),
  }
  outcomes = {"success": success, "failure": ~success}
  counters["by_outcome"] = {
      o: ({"steps": float(np.mean(np.asarray(steps)[m])), "backbone_calls": float(np.mean(bb[m]))}
          if m.any() else None) for o, m in outcomes.items()}
  delta_stats: dict[str, Any] = {}
  if delta is not None:
    trace = np.asarray(delta, np.float64)
    finite = trace[np.isfinite(trace)]
    if finite.size:
      delta_stats = {f"p{q}": float(np.percentile(finite, q)) for q in DELTA_PERCENTILES}
      delta_stats["count"] = int(finite.size)
      by = {o: trace[m][np.isfinite(trace[m])] for o, m in outcomes.items()}
      delta_stats["by_outcome"] = {o: {"p50": float(np.median(d)), "count": int(d.size)} if d.size
                                   else None for o, d in by.items()}
  per_perturbation = {}
  if perturbation is not None:
    family, level = perturbation
    per_perturbation[family] = {"level": float(level), "sr": mean_sr,
                                "ci": list(wilson_interval(k_all, n))}
  speed = dict(speed or {})
  # Per task in the order its episodes ran (episode i's key is fixed by i), so that two evaluations
  # of the same tasks in another order do not pass for the same episodes (paired_counts compares it).
  steps = np.asarray(steps)
  order = [(t, task_id == t) for t in dict.fromkeys(task_id.tolist())]  # (task id, its episodes)
  success_steps, outcomes_str = {}, {}
  for t, mask in order:
    success_steps[task_names[t]] = sorted(int(s) for s in steps[mask & success])
    outcomes_str[task_names[t]] = "".join("1" if x else "0" for x in success[mask])
  extra = {}
  if progress is not None:
    counted = task_names if progress_tasks is None else progress_tasks
    extra["per_task_progress"] = _progress_counts(task_names, task_id, success, progress, counted)
    if all(f"{f}_step" in progress for f in PROGRESS_FIELDS):
      extra["per_task_progress_steps"] = _progress_steps(task_names, order, progress, counted, n)
  return {
      "format": FORMAT,
      "per_task": per_task, "per_task_ci": per_task_ci, "per_task_episodes": per_task_n,
      "per_suite": per_suite, "per_suite_ci": per_suite_ci,
      "mean_sr": mean_sr, "mean_sr_ci": list(wilson_interval(k_all, n)),
      "episodes": n, "successes": k_all,
      "per_perturbation": per_perturbation,
      "actions_per_second": speed.get("actions_per_second"),
      "ttfa_ms": speed.get("ttfa_ms"),
      "latency_ms_p50": speed.get("latency_ms_p50"),
      "speed": speed,
      "counters": counters,
      "throughput": dict(throughput or {}),
      "delta": delta_stats,
      "config": dict(config),
      "per_task_success_steps": success_steps,
      "per_task_outcomes": outcomes_str,
      **extra,
  }


PROGRESS_FIELDS = ("lifted", "over_goal", "released")  # envs.core.PROGRESS_FLAGS


def _progress_counts(task_names, task_id, success, progress, counted) -> dict[str, dict[str, int]]:
  """summarize's per_task_progress: per task, episodes and failures, and how many of each got
  their stage-0 object off the table (lifted), over its target (over_goal) and let go there
  (released)."""
  n = task_id.shape[0]
  flags = {}
  for f in PROGRESS_FIELDS:
    if f not in progress:
      raise ValueError(f"summarize: progress lacks '{f}' (has {sorted(progress)})")
    flags[f] = np.asarray(progress[f], bool)
    if flags[f].shape != (n,):
      raise ValueError(f"summarize: progress '{f}' has shape {flags[f].shape}, expected ({n},) like task_id")
  out = {}
  for t, name in enumerate(task_names):
    mask = task_id == t
    if not mask.any() or name not in counted:
      continue
    fail = mask & ~success
    row = {"episodes": int(mask.sum()), "failures": int(fail.sum())}
    for f, a in flags.items():
      row[f], row[f"failed_{f}"] = int((a & mask).sum()), int((a & fail).sum())
    out[name] = row
  return out


def _progress_steps(task_names, order, progress, counted, n) -> dict[str, dict[str, list[int]]]:
  """summarize's per_task_progress_steps: per counted task, in summarize's order (that of
  per_task_outcomes: (task id, episode mask) as the episodes ran), each episode's first step of each
  progress flag (-1: never)."""
  steps = {}
  for f in PROGRESS_FIELDS:
    steps[f] = np.asarray(progress[f"{f}_step"])
    if steps[f].shape != (n,):
      raise ValueError(f"summarize: progress '{f}_step' has shape {steps[f].shape}, expected ({n},) "
                       "like task_id")
  return {task_names[t]: {f: [int(x) for x in a[mask]] for f, a in steps.items()}
          for t, mask in order if task_names[t] in counted}


def latency_spec(result: Mapping[str, Any]) -> str:
  """The latency setting a result ran under: none, measured, 300/60, ...; "measured (ceil)" or
  "measured (substep)" when its milliseconds became delays other than by the default round."""
  lat = result.get("latency") or {}
  spec = str(lat.get("spec") or result["config"].get("latency") or "none")
  rounding = lat.get("rounding") or "round"
  return spec if rounding == "round" or spec == "none" else f"{spec} ({rounding})"


VANILLA_FAMILY = ("vanilla", "async_vanilla", "rtc")  # the schedules with n_steps Euler steps a chunk
_OWN_OBJECTIVE = {"vanilla": "vanilla", "staircase": "staircase", "gated": "staircase"}


def training_run(config: Mapping[str, Any]) -> tuple[Any, Any]:
  """The training a result's checkpoint came from: (workdir, run id). The run id (W/config.json's
  run_id, recorded as train_run_id since the thirteenth session) tells apart two trainings made in
  one path, e.g. the same pipeline ROOT on two leased machines; older results have None, and one
  workdir then stands for one run."""
  return config.get("workdir"), config.get("train_run_id")


def euler_steps(config: Mapping[str, Any]) -> int | None:
  """A vanilla-family result's Euler steps a chunk (10 for results from before n_steps was
  recorded, the default until the twelfth session); None for the staircase and the gate."""
  if config.get("schedule") not in VANILLA_FAMILY:
    return None
  return int(config.get("n_steps", 10))


def paper_steps(config: Mapping[str, Any]) -> bool:
  """True unless a vanilla-family result took other than the paper's K Euler steps a chunk."""
  steps = euler_steps(config)
  return steps is None or steps == int(config.get("K", 5))


def sampler_diagnostic(config: Mapping[str, Any]) -> bool:
  """Run under a sampler diagnostic (backbone re-run, half refresh, scaled starting noise), so
  neither a plain schedule nor the plain refresh ablation."""
  return bool(config.get("refresh_backbone") or config.get("refresh_only")
              or config.get("noise_scale", 1.0) != 1.0)


def other_objective(config: Mapping[str, Any]) -> str | None:
  """The checkpoint's objective where it is not the schedule's own (Algorithm 1 on a vanilla-trained
  checkpoint: "vanilla"), else None."""
  own, objective = _OWN_OBJECTIVE.get(config.get("schedule")), config.get("objective")
  return objective if own and objective in ("vanilla", "staircase") and objective != own else None


def validate(result: Mapping[str, Any], where: str = "result") -> None:
  """Raises ResultError naming the first field of the contract that is missing or malformed."""
  missing = [f for f in REQUIRED_FIELDS if f not in result]
  if missing:
    raise ResultError(f"{where}: missing field(s) {missing}")
  if result["format"] != FORMAT:
    raise ResultError(f"{where}: format {result['format']!r}, this sjax reads {FORMAT!r}")
  if not 0.0 <= float(result["mean_sr"]) <= 1.0:
    raise ResultError(f"{where}: mean_sr {result['mean_sr']} outside [0, 1]")
  missing = [f for f in COUNTER_FIELDS if f not in result["counters"]]
  if missing:
    raise ResultError(f"{where}: counters lack {missing}")


def write(path: str, result: Mapping[str, Any]) -> None:
  """Validates and writes one result file atomically."""
  validate(result, path)
  write_json(path, dict(result))


def load(path: str) -> dict[str, Any]:
  """Reads and validates one result file."""
  try:
    with open(path) as f:
      result = json.load(f)
  except FileNotFoundError:
    raise ResultError(f"{path}: no such result file") from None
  except (json.JSONDecodeError, UnicodeDecodeError) as err:
    raise ResultError(f"{path}: not valid JSON ({err})") from None
  validate(result, path)
  return result


def is_complete(path: str) -> bool:
  """True when path holds a valid result (a sweep skips those on resume)."""
  try:
    load(path)
    return True
  except ResultError:
    return False


def load_dir(directory: str) -> dict[str, dict[str, Any]]:
  """Loads every valid *.json result under directory (recursively), keyed by path relative to it.

  Files that are not results (other JSON, partial writes) are skipped, so a report can point at a
  whole run directory.
  """
  if not os.path.isdir(directory):
    raise ResultError(f"results directory {directory!r} does not exist")
  out = {}
  for root, _, files in os.walk(directory):
    for name in sorted(files):
      if not name.endswith(".json") or name.startswith(TEMP_PREFIX):
        continue
      path = os.path.join(root, name)
      try:
        out[os.path.relpath(path, directory)] = load(path)
      except ResultError:
        continue
  return dict(sorted(out.items()))
