"""Closed-loop evaluation of a trained workdir under one schedule; writes one result JSON.

  python -m experiments.eval --workdir=W --schedule=staircase|vanilla|gated --h_exec=N \
      --episodes_per_task=50 [--suite=S] [--perturbation=NAME --level=L] [--dynamic] [--seed=0] \
      --out=FILE.json

Several settings of one checkpoint that differ only in per-episode knobs (vanilla H_exec; the
staircase/gated H_exec, gate threshold and min commit) run side by side in one compiled rollout,
`evaluate_variants`, which returns one result per setting: the same episodes as its own
`evaluate`, with outcomes equal up to floating point that depends on the batch (XLA tiles kernels
by batch size, so a delta_j within ~1e-6 of the gate threshold can flip; tests/test_eval.py checks
equality where none is that close). experiments.sweep groups its jobs this way, so a sweep
compiles once per program rather than once per result.

The result file follows sjax/results.py (per_task, per_suite, mean_sr with Wilson 95% CIs, counters,
the bench's act/s and TTFA, closed-loop throughput: env steps/s and episodes/s).

Seeds. Episode i of an evaluation uses key fold_in(fold_in(key(seed), SPLIT_TAGS[split]), i). The
split tags are large constants; experiments.gen_data keys shard s's episodes with
split(fold_in(key(seed), s), n) for small shard indices s, so evaluation episodes are disjoint from
the training data's. Two splits:
  validation  for tuning (the gate threshold is the p-th percentile of delta_j on validation
              episodes: --gate_percentile=p80), never reported;
  test        held-out episodes for every reported number (the default).
"""

from __future__ import annotations

import math
import os
import time
from typing import Any

from absl import app, flags, logging

FLAGS = flags.FLAGS

SPLIT_TAGS = {"test": 0x7E57_5EED, "validation": 0x0A11_DA7E}
GATE_PERCENTILES = ("none", "p50", "p70", "p80", "p90", "p95")


def define_flags() -> None:
  """Defines the launcher's flags (only when run as a program, so importing defines none)."""
  flags.DEFINE_string("workdir", None, "training workdir (experiments.train) to evaluate; "
                      "init:PRESET evaluates an untrained PRESET (to measure throughput); "
                      "expert evaluates the scripted expert (privileged state: the ceiling of "
                      "every policy on the same episodes; needs --suite)")
  flags.DEFINE_enum("schedule", "staircase", ["vanilla", "staircase", "gated"],
                    "inference schedule")
  flags.DEFINE_integer("h_exec", None, "vanilla: actions executed per chunk (default H); "
                       "staircase/gated: must equal H or be omitted")
  flags.DEFINE_integer("n_steps", None, "vanilla: Euler steps per chunk (default K, the paper's)")
  flags.DEFINE_float("threshold", math.inf, "gated: replan when delta_j exceeds this "
                     "(-inf: commit-X with X = --min_commit); see --gate_percentile")
  flags.DEFINE_enum("gate_percentile", "none", GATE_PERCENTILES,
                    "gated: threshold = this percentile of validation deltas")
  flags.DEFINE_integer("min_commit", 4, "gated: sub-chunks executed before the gate may fire")
  flags.DEFINE_integer("episodes_per_task", 50, "episodes per task (the paper: 50)")
  flags.DEFINE_string("suite", None, "task suite (default: the suite of the training data)")
  flags.DEFINE_list("tasks", None, "task names to evaluate (default: the training data's tasks)")
  flags.DEFINE_string("perturbation", None, "perturbation family (envs.perturb.FAMILIES)")
  flags.DEFINE_integer("level", 2, "perturbation level, 1..3 (0 is the identity)")
  flags.DEFINE_boolean("dynamic", False, "turntable (dynamic) variants of the tasks")
  flags.DEFINE_integer("seed", 0, "evaluation seed")
  flags.DEFINE_enum("split", "test", list(SPLIT_TAGS), "seed split (see module docstring)")
  flags.DEFINE_integer("batch_size", 0, "episodes per compiled rollout call (0: all at once)")
  flags.DEFINE_integer("max_steps", 0, "episode step limit (0: the task suite's)")
  flags.DEFINE_boolean("bench", True, "attach the bench's act/s and TTFA (speed protocol)")
  flags.DEFINE_integer("bench_calls", 200, "timed calls of the speed protocol")
  flags.DEFINE_string("preset", None, "if set, fail unless the checkpoint is of this preset")
  flags.DEFINE_enum("which", "best", ["best", "latest"], "which checkpoint")
  flags.DEFINE_string("label", None, "row label in the report (default: from the schedule)")
  flags.DEFINE_boolean("refresh", True, "staircase/gated: re-encode the newest observation at every "
                       "boundary (Algorithm 1); --norefresh is the ablation that keeps each chunk's "
                       "first observation")
  flags.DEFINE_boolean("refresh_backbone", False, "staircase/gated diagnostic: also re-run the backbone "
                       "on the newest observation at every boundary (a backbone pass per sub-chunk)")
  flags.DEFINE_string("held", None, "with --norefresh: hold only these boundaries, 'J', 'A-B' or parts "
                      "joined by '+' (e.g. '1' or '2-4'); the others re-encode o_j (default: all held)")
  from sjax.schedules import samplers  # pylint: disable=g-import-not-at-top
  flags.DEFINE_enum("refresh_only", None, list(samplers.REFRESH_PARTS), "staircase/gated diagnostic: refresh only "
                    "the expert's h (f_hat stays g(h_0, z)) or only the predictor's (the expert keeps h_0)")
  flags.DEFINE_float("noise_scale", 1.0, "diagnostic: each chunk starts from noise_scale * N(0, I) "
                     "(1: the flow's prior; 0: deterministic readouts)")
  flags.DEFINE_string("out", None, "result JSON path")

  register_run_validators(min_level=0)


def register_run_validators(min_level: int) -> None:
  """Parse-time checks of the flags that eval and sweep share (sweep's --level starts at 1)."""
  flags.register_validator("episodes_per_task", lambda v: v >= 1, "--episodes_per_task must be >= 1")
  flags.register_validator("noise_scale", lambda v: 0 <= v < math.inf,
                           "--noise_scale must be finite and >= 0")
  flags.register_validator("level", lambda v: min_level <= v <= 3, f"--level must be in {min_level}..3")
  flags.register_validator("batch_size", lambda v: v >= 0, "--batch_size must be >= 0 (0: all at once)")
  flags.register_validator("max_steps", lambda v: v >= 0, "--max_steps must be >= 0 (0: the suite's)")
  flags.register_validator("n_steps", lambda v: v is None or v >= 1, "--n_steps must be >= 1")
  flags.register_validator("bench_calls", lambda v: v >= 1, "--bench_calls must be >= 1")


class EvalError(ValueError):
  """Bad evaluation input, named in one line."""


_ENVS: dict[tuple, Any] = {}
_RESTORED: dict[tuple, Any] = {}
_POLICIES: dict[tuple, Any] = {}


def training_tasks(workdir: str) -> tuple[str, tuple[str, ...]]:
  """(suite, task names) of the dataset the workdir was trained on (W/config.json's data dir)."""
  from envs import dataset  # pylint: disable=g-import-not-at-top
  from sjax.train import checkpoint  # pylint: disable=g-import-not-at-top
  if workdir.startswith("init:"):
    raise EvalError(f"--workdir={workdir} has no training data: pass --suite")
  cfg = checkpoint.read_config(workdir)
  data = cfg.get("data") or cfg.get("train", {}).get("data")
  if not data:
    raise EvalError(f"{workdir}/config.json names no training data: pass --suite")
  meta = dataset.load_meta(data)
  return meta.suite, tuple(t["name"] for t in meta.tasks)


def suite_and_tasks(workdir: str, suite: str | None, tasks):
  """(suite, tasks) with the defaults of both launchers: the training data's suite, and its tasks
  when evaluating that suite (tasks None: every task). An untrained init:PRESET has no data."""
  if not workdir.startswith("init:") and (suite is None or tasks is None):
    train_suite, train_names = training_tasks(workdir)
    if tasks is None and suite in (None, train_suite):
      tasks = train_names
    suite = suite or train_suite
  return suite, tasks


def default_suite(workdir: str) -> str:
  return training_tasks(workdir)[0]


def get_env(suite: str, dynamic: bool, image_size: int):
  import envs  # pylint: disable=g-import-not-at-top
  key = (suite, dynamic, image_size)
  if key not in _ENVS:
    _ENVS[key] = envs.make(suite, dynamic=dynamic, image_size=image_size)
  return _ENVS[key]


def get_restored(workdir: str, which: str = "best"):
  """restore_for_eval, memoised; "init:PRESET" is an untrained PRESET (for throughput only)."""
  from sjax.train import checkpoint  # pylint: disable=g-import-not-at-top
  key = (workdir if workdir.startswith("init:") else os.path.abspath(workdir), which)
  if key not in _RESTORED:
    if workdir.startswith("init:"):
      import jax  # pylint: disable=g-import-not-at-top
      import numpy as np  # pylint: disable=g-import-not-at-top
      from sjax import config as config_lib, models  # pylint: disable=g-import-not-at-top
      cfg = config_lib.get_preset(workdir[len("init:"):])
      params = jax.jit(models.make_host(cfg).init)(jax.random.key(0))
      norm = {"mean": np.zeros(cfg.action_dim, np.float32), "std": np.ones(cfg.action_dim, np.float32)}
      _RESTORED[key] = checkpoint.Restored(config=cfg, params=params, norm=norm, objective="init", step=0)
    else:
      _RESTORED[key] = checkpoint.restore_for_eval(workdir, which)
  return _RESTORED[key]


def get_policy(workdir: str, which: str, schedule: str, **kw):
  """One Policy object per settings, so the rollout's compiled program is reused across calls."""
  from sjax import policy as policy_lib  # pylint: disable=g-import-not-at-top
  key = (os.path.abspath(workdir), which, schedule, tuple(sorted(kw.items())))
  if key not in _POLICIES:
    _POLICIES[key] = policy_lib.make_policy(get_restored(workdir, which), schedule, **kw)
  return _POLICIES[key]


def episode_keys(seed: int, split: str, n: int):
  """Per-episode keys of an evaluation split (module docstring)."""
  return tagged_keys(seed, SPLIT_TAGS[split], n)


def tagged_keys(seed: int, tag: int, n: int):
  """Keys fold_in(fold_in(key(seed), tag), i) for i < n: one stream of episodes per tag."""
  import jax  # pylint: disable=g-import-not-at-top
  import jax.numpy as jnp  # pylint: disable=g-import-not-at-top
  base = jax.random.fold_in(jax.random.key(seed), tag)
  return jax.vmap(lambda i: jax.random.fold_in(base, i))(jnp.arange(n))


def check_inputs(cfg, env, perturbation: str | None, preset: str | None) -> None:
  """One-line errors for a checkpoint that does not fit the env or the flags."""
  import envs.perturb  # pylint: disable=g-import-not-at-top
  from sjax.config import did_you_mean  # pylint: disable=g-import-not-at-top
  if preset and preset != cfg.name:
    raise EvalError(f"--preset={preset!r} but the checkpoint is of preset {cfg.name!r}")
  if perturbation and perturbation not in envs.perturb.FAMILIES:
    raise EvalError(f"--perturbation={perturbation!r} is not one of {tuple(envs.perturb.FAMILIES)}"
                    f"{did_you_mean(perturbation, envs.perturb.FAMILIES)}")
  if env.image_size != cfg.image_size or len(env.cameras) != cfg.num_cameras:
    raise EvalError(f"the checkpoint (preset {cfg.name!r}) sees {cfg.num_cameras} cameras at "
                    f"{cfg.image_size}px, the env renders {len(env.cameras)} at {env.image_size}px")


def task_indices(env, names) -> list[int]:
  """Indices of the named tasks in env (all tasks for None); unknown names fail in one line."""
  from sjax.config import did_you_mean  # pylint: disable=g-import-not-at-top
  all_names = [t.name for t in env.tasks]
  if not names:
    return list(range(len(all_names)))
  for n in names:
    if n not in all_names:
      raise EvalError(f"--tasks: unknown task {n!r} in this suite{did_you_mean(n, all_names)}")
  return [all_names.index(n) for n in names]


def run_episodes(env, policy, params, *, episodes_per_task: int, seed: int, split: str,
                 perturbation: str | None, level: int, batch_size: int, max_steps: int,
                 tasks=None, knobs=None):
  """Runs episodes_per_task episodes of every task (or of the task indices `tasks`).

  knobs: {name: [value per variant]} (policy.knobs): the same episodes run once per variant, variant
  v's as episodes [v * n, (v + 1) * n) of the output (n = tasks x episodes_per_task).
  """
  import numpy as np  # pylint: disable=g-import-not-at-top
  import envs.perturb  # pylint: disable=g-import-not-at-top
  from sjax import rollout as rollout_lib  # pylint: disable=g-import-not-at-top
  ids = np.asarray(task_indices(env, None) if tasks is None else tasks, np.int32)
  task_ids = np.repeat(ids, episodes_per_task)
  n = task_ids.shape[0]
  keys = episode_keys(seed, split, n)
  if perturbation == "language":  # host-side: a paraphrase per episode, tokenised once each
    texts = [envs.perturb.paraphrase(env.tasks[t].instruction, seed * 1_000_003 + i, level)
             for i, t in enumerate(task_ids)]
    tokens = policy.tokenize(texts)
    physical = None
  else:
    tokens = policy.tokenize([t.instruction for t in env.tasks])[task_ids]
    physical = (perturbation, int(level)) if perturbation else None
  per_episode = None
  if knobs:  # the same n episodes (keys, tasks, instructions) for every variant
    v = len(next(iter(knobs.values())))
    task_ids, tokens = np.tile(task_ids, v), np.tile(tokens, (v, 1))
    keys = _cat_keys(keys, 0, repeat=v)
    per_episode = {k: np.repeat(np.asarray(vals), n) for k, vals in knobs.items()}
    n = n * v
  batch = batch_size or n
  parts = []
  for start in range(0, n, batch):  # batches of episodes, not time steps: one compiled program
    sl = slice(start, min(n, start + batch))
    ids, ks, tok = task_ids[sl], keys[sl], tokens[sl]
    kn = None if per_episode is None else {k: a[sl] for k, a in per_episode.items()}
    if ids.shape[0] < batch and start > 0:  # pad the last batch to the compiled shape
      pad = batch - ids.shape[0]
      ids, tok = np.concatenate([ids, ids[:pad]]), np.concatenate([tok, tok[:pad]])
      ks = _cat_keys(ks, pad)
      kn = None if kn is None else {k: np.concatenate([a, a[:pad]]) for k, a in kn.items()}
    out = rollout_lib.rollout(env, policy, params, ids, ks, tokens=tok,
                              max_steps=max_steps or None, perturbation=physical, knobs=kn)
    m = sl.stop - sl.start
    parts.append({k: (v[:m] if isinstance(v, np.ndarray) else v) for k, v in out.items()})
    logging.info("episodes %d/%d: %d successes, %.1f s (compile %.1f s)", sl.stop, n,
                 int(np.sum(parts[-1]["success"])), out["wall_s"], out["compile_s"])
  merged = {k: np.concatenate([p[k] for p in parts]) for k in parts[0] if k not in ("wall_s", "compile_s")}
  merged["wall_s"] = sum(p["wall_s"] for p in parts)
  merged["compile_s"] = sum(p["compile_s"] for p in parts)
  return merged


def summarize_episodes(env, suite: str, out, *, config, throughput, speed=None,
                       perturbation: str | None = None, level: int = 2) -> dict[str, Any]:
  """The result dict (sjax/results.py) of run_episodes' per-episode arrays `out` on env's tasks."""
  from sjax import results  # pylint: disable=g-import-not-at-top
  progress = _progress(out)  # MJX envs only: the fakes of the tests have neither flags nor stages
  return results.summarize(
      [t.name for t in env.tasks], [suite] * len(env.tasks), out["task_id"], out["success"], out["steps"],
      out["backbone_calls"], out["expert_calls"], out["unstable"], out["delta"], config=config,
      speed=speed, throughput=throughput, perturbation=(perturbation, level) if perturbation else None,
      progress=progress, progress_tasks=None if progress is None else [
          t.name for t in env.tasks if _counts_progress(t)])


PROGRESS_KINDS = ("place", "lift")  # where Env.progress's flags tell a miss from a drop from a release


def _counts_progress(task) -> bool:
  """One-stage place and lift tasks: a push's over_goal is its success, a drawer has no object,
  and on a two-stage task a failure past stage 0 would read as stage 0's."""
  return len(task.stages) == 1 and task.stages[0][0] in PROGRESS_KINDS


def _progress(out) -> dict[str, Any] | None:
  """run_episodes' {progress_lifted, progress_over_goal, progress_released} and their first steps
  (progress_lifted_step, ...) as summarize's progress, or None."""
  from sjax import results  # pylint: disable=g-import-not-at-top
  keys = [f"progress_{f}" for f in results.PROGRESS_FIELDS]
  if not all(k in out for k in keys):
    return None
  keys += [f"{k}_step" for k in keys if f"{k}_step" in out]
  return {k[len("progress_"):]: out[k] for k in keys}


def _cat_keys(keys, pad, repeat: int = 1):
  """keys repeated `repeat` times, then its first `pad` keys appended."""
  import jax.numpy as jnp  # pylint: disable=g-import-not-at-top
  keys = jnp.concatenate([keys] * repeat) if repeat > 1 else keys
  return jnp.concatenate([keys, keys[:pad]]) if pad else keys


def calibrate_thresholds(workdir: str, which: str, env, percentiles, *, episodes_per_task: int,
                         seed: int, batch_size: int, max_steps: int, tasks=None) -> dict[str, float]:
  """Gate thresholds {"pX": X-th percentile of delta_j} over validation episodes of the ungated
  staircase (one run for every percentile)."""
  import numpy as np  # pylint: disable=g-import-not-at-top
  restored = get_restored(workdir, which)
  probe = get_policy(workdir, which, "gated", threshold=math.inf, min_commit=4)
  out = run_episodes(env, probe, restored.params, episodes_per_task=episodes_per_task, seed=seed,
                     split="validation", perturbation=None, level=0, batch_size=batch_size,
                     max_steps=max_steps, tasks=tasks)
  deltas = out["delta"][np.isfinite(out["delta"])]
  if deltas.size == 0:
    raise EvalError("gate calibration saw no finite delta_j on the validation episodes")
  return {p: float(np.percentile(deltas, float(p[1:]))) for p in percentiles}


def speed(restored, schedule: str, kw: dict[str, Any], calls: int) -> dict[str, Any]:
  """The bench's speed protocol (sjax.bench: batch 1, warm-up, p50, fused rung) for this policy."""
  import jax  # pylint: disable=g-import-not-at-top
  from sjax import bench, models  # pylint: disable=g-import-not-at-top
  cfg = restored.config
  run = bench.make_chunk_runner("fused", models.make_host(cfg), cfg, schedule, **kw)
  obs, tokens = bench.dummy_inputs(cfg, jax.random.PRNGKey(1))
  h_exec = kw.get("h_exec") or cfg.H
  out = bench.measure(run, restored.params, obs, tokens, jax.random.PRNGKey(2), h_exec,
                      warmup=min(20, calls), iters=calls)
  return dict(out, device=jax.devices()[0].device_kind, rung="fused", iters=calls)


VARIANT_KEYS = ("schedule", "h_exec", "threshold", "gate_percentile", "min_commit", "held", "label")


def evaluate(*, workdir: str, schedule: str, h_exec: int | None = None, n_steps: int | None = None,
             threshold: float = math.inf, gate_percentile: str = "none", min_commit: int = 4,
             held=None, label: str | None = None, **common) -> dict[str, Any]:
  """Evaluates one (workdir, schedule, perturbation) setting; returns the result dict (not written).

  `common` are evaluate_variants' keyword arguments.
  """
  variant = dict(schedule=schedule, h_exec=h_exec, threshold=threshold,
                 gate_percentile=gate_percentile, min_commit=min_commit, held=held, label=label)
  return evaluate_variants([variant], workdir=workdir, n_steps=n_steps, **common)[0]


def _held(cfg, held) -> tuple[int, ...] | None:
  """A variant's held boundaries: a spec ('1', '2-4') or integers -> sorted, or None for all."""
  from sjax.schedules import samplers  # pylint: disable=g-import-not-at-top
  try:
    if isinstance(held, str):
      out = samplers.parse_held(held, cfg.K)  # checks the boundaries against K too
    else:
      raw = list(held)
      if not raw or any(isinstance(j, bool) or not float(j).is_integer() for j in raw):
        raise ValueError(f"held boundaries {held!r} must name one or more integer boundaries")
      out = tuple(sorted({int(j) for j in raw}))
      samplers.hold_mask(cfg.K, out)  # a boundary outside 1..K-1
  except (TypeError, ValueError) as err:
    raise EvalError(f"evaluate_variants: held={held!r}: {err}") from None
  return None if out == tuple(range(1, cfg.K)) else out  # all of them: the plain ablation


def _resolve(cfg, variants, n_steps: int):
  """Checked variants (h_exec resolved, every key present) and the program they share."""
  from sjax import policy as policy_lib  # pylint: disable=g-import-not-at-top
  from sjax.schedules import samplers  # pylint: disable=g-import-not-at-top
  if not variants:
    raise EvalError("evaluate_variants: no variants given")
  out = []
  for v in variants:
    unknown = sorted(set(v) - set(VARIANT_KEYS))
    if unknown:
      raise EvalError(f"evaluate_variants: unknown variant keys {unknown}; use {VARIANT_KEYS}")
    v = dict(dict(h_exec=None, threshold=math.inf, gate_percentile="none", min_commit=4, held=None,
                  label=None), **v)
    v["h_exec"] = policy_lib.check_schedule(cfg, v["schedule"], h_exec=v["h_exec"], n_steps=n_steps,
                                            threshold=v["threshold"], min_commit=v["min_commit"])
    if v["held"] is not None:
      if v["schedule"] == "vanilla":
        raise EvalError(f"evaluate_variants: held={v['held']!r} is a staircase / gated setting")
      v["held"] = _held(cfg, v["held"])
    out.append(v)
  vanilla = {v["schedule"] == "vanilla" for v in out}
  if len(vanilla) > 1:
    raise EvalError("evaluate_variants: vanilla and staircase/gated variants need two programs")
  emit = math.gcd(*[samplers.default_emit(cfg, v["h_exec"]) for v in out]) if vanilla == {True} else cfg.G
  return out, emit


def _schedule_kw(v: dict[str, Any], n_steps: int) -> dict[str, Any]:
  """make_policy's schedule keywords for one resolved variant."""
  kw = {"n_steps": n_steps}
  if v["schedule"] == "vanilla":
    kw["h_exec"] = v["h_exec"]
  if v["schedule"] == "gated":
    kw.update(threshold=v["threshold"], min_commit=v["min_commit"])
  return kw


def evaluate_variants(variants, *, workdir: str, n_steps: int | None = None, episodes_per_task: int = 50,
                      suite: str | None = None, perturbation: str | None = None, level: int = 2,
                      dynamic: bool = False, seed: int = 0, split: str = "test", batch_size: int = 0,
                      max_steps: int = 0, bench: bool = True, bench_calls: int = 200,
                      preset: str | None = None, which: str = "best", tasks=None,
                      refresh: bool = True, refresh_backbone: bool = False,
                      noise_scale: float = 1.0, refresh_only: str | None = None) -> list[dict[str, Any]]:
  """Evaluates several settings of one checkpoint in one compiled rollout; one result dict each.

  Args:
    variants: dicts with keys from VARIANT_KEYS: schedule ("vanilla" for all, or "staircase" /
      "gated" for all), h_exec (default H), threshold, gate_percentile ("none" | "p50".."p95": the
      threshold from validation deltas, calibrated once for all variants), min_commit, held (with
      refresh=False: the boundaries to hold, '1', '2-4' or a sequence; default all; knob
      hold_mask), label.
      Vanilla variants share emit = gcd of their default emits (samplers.default_emit), so a
      variant's episodes are step for step those of its own program.
    workdir ... tasks: as experiments.eval's flags; tasks: task names (default: the training data's
      tasks when evaluating its suite, else every task of the suite).
    refresh: False evaluates the staircase / gated ablation whose expert keeps each chunk's first
      observation (samplers.make_schedule(refresh=False)); result config "refresh" records it.
    refresh_backbone: True evaluates the staircase / gated diagnostic that also re-runs the backbone
      at every boundary (make_schedule(refresh_backbone=True)); config "refresh_backbone".
    noise_scale: the sampling-temperature diagnostic (make_schedule(noise_scale=...)); config
      "noise_scale".
    refresh_only: the diagnostic that refreshes only the expert's h ("h") or only the predictor's
      ("f_hat") (make_schedule(refresh_only=...)); config "refresh_only".
  Returns:
    One result per variant, in order, each as `evaluate` returns it. The episodes and keys are those
    of the variant evaluated alone, and so are the outcomes up to batch-dependent floating point
    (module docstring); throughput is the shared rollout's (config
    "variants_in_rollout" says how many shared it).
  """
  from sjax import policy as policy_lib  # pylint: disable=g-import-not-at-top
  from sjax import rollout as rollout_lib  # pylint: disable=g-import-not-at-top
  from sjax.schedules import samplers  # pylint: disable=g-import-not-at-top
  from sjax.train import checkpoint  # pylint: disable=g-import-not-at-top
  import numpy as np  # pylint: disable=g-import-not-at-top
  restored = get_restored(workdir, which)
  cfg = restored.config
  n_steps = samplers.vanilla_steps(cfg, n_steps)  # None: K, the paper's
  if refresh and any(v.get("held") is not None for v in variants):
    raise EvalError("evaluate_variants: held boundaries need the held ablation (refresh=False, --norefresh)")
  variants, emit = _resolve(cfg, variants, n_steps)
  suite, tasks = suite_and_tasks(workdir, suite, tasks)
  if suite is None:
    raise EvalError("--suite is required with --workdir=init:PRESET")
  env = get_env(suite, dynamic, cfg.image_size)
  check_inputs(cfg, env, perturbation, preset)
  ids = task_indices(env, tasks)
  percentiles = sorted({v["gate_percentile"] for v in variants if v["schedule"] == "gated"} - {"none"})
  calibrated = calibrate_thresholds(
      workdir, which, env, percentiles, episodes_per_task=max(1, episodes_per_task // 2), seed=seed,
      batch_size=batch_size, max_steps=max_steps, tasks=ids) if percentiles else {}
  for v in variants:
    v["gate"] = None
    if v["schedule"] == "gated":
      if v["gate_percentile"] != "none":
        v["threshold"], v["gate"] = calibrated[v["gate_percentile"]], v["gate_percentile"]
      elif v["threshold"] == -math.inf:
        v["gate"] = f"commit-{v['min_commit']}"
    elif v["schedule"] == "staircase":  # the gate that never fires
      v["threshold"], v["min_commit"] = math.inf, cfg.K
  first = variants[0]
  ablation = dict({} if refresh else {"refresh": False},
                  **({"refresh_backbone": True} if refresh_backbone else {}),
                  **({"noise_scale": float(noise_scale)} if noise_scale != 1.0 else {}),
                  **({"refresh_only": refresh_only} if refresh_only else {}))
  kw = dict(_schedule_kw(first, n_steps), **ablation)
  if first["schedule"] == "vanilla" and emit != samplers.default_emit(cfg, first["h_exec"]):
    kw["emit"] = emit
  policy = get_policy(workdir, which, first["schedule"], **kw)
  knobs = {"h_exec": [v["h_exec"] for v in variants]}
  if first["schedule"] != "vanilla":
    knobs.update(threshold=[v["threshold"] for v in variants],
                 min_commit=[v["min_commit"] for v in variants])
  if not refresh:
    knobs["hold_mask"] = [samplers.hold_mask(cfg.K, v["held"]) for v in variants]
  logging.info("evaluating %d setting(s) of %s on %s (%d tasks x %d episodes each): %s",
               len(variants), policy.name, suite, len(ids), episodes_per_task,
               [{k: v[k] for k in ("schedule", "h_exec") + (("threshold", "min_commit") if "threshold" in knobs else ())}
                for v in variants])
  out = run_episodes(env, policy, restored.params, episodes_per_task=episodes_per_task, seed=seed,
                     split=split, perturbation=perturbation, level=level, batch_size=batch_size,
                     max_steps=max_steps, tasks=ids, knobs=knobs)
  n = len(ids) * episodes_per_task
  throughput = rollout_lib.throughput(out)
  reports = []
  for i, v in enumerate(variants):
    part = {k: a[i * n:(i + 1) * n] for k, a in out.items() if isinstance(a, np.ndarray)}
    spd = speed(restored, v["schedule"], dict(_schedule_kw(v, n_steps), **ablation),
                bench_calls) if bench else {}
    if spd:
      logging.info("speed: %.1f act/s, TTFA %.2f ms (%s)", spd["actions_per_second"], spd["ttfa_ms"],
                   spd["device"])
    settings = policy_lib.schedule_settings(cfg, v["schedule"], n_steps, v["h_exec"], v["threshold"],
                                            v["min_commit"], refresh, refresh_backbone, noise_scale,
                                            refresh_only, v["held"])
    config = dict(settings, workdir=workdir if workdir.startswith("init:") else os.path.abspath(workdir),
                  **checkpoint.provenance(restored), suite=suite,
                  dynamic=dynamic, perturbation=perturbation, level=level if perturbation else None,
                  seed=seed, split=split, episodes_per_task=episodes_per_task,
                  max_steps=max_steps or env.max_steps, gate=v["gate"], label=v["label"],
                  threshold=None if v["schedule"] != "gated" else _finite(v["threshold"]),
                  variants_in_rollout=len(variants))
    reports.append(summarize_episodes(env, suite, part, config=config, throughput=throughput, speed=spd,
                                      perturbation=perturbation, level=level))
  return reports


EXPERT = "expert"  # --workdir value of the scripted expert


def evaluate_expert(*, suite: str | None, tasks=None, episodes_per_task: int = 50,
                    perturbation: str | None = None, level: int = 2, dynamic: bool = False,
                    seed: int = 0, split: str = "test", batch_size: int = 0,
                    max_steps: int = 0) -> dict[str, Any]:
  """The scripted expert on the episodes a policy evaluation with the same flags runs.

  The rollout draws (reset, policy) keys and the perturbation the same way for every policy, so the
  expert meets the same starts, layouts and robot inits as the checkpoints it is compared with: its
  SR is their ceiling. It acts on the env State, so the visual families (camera, light, background,
  noise) and language cannot change its outcome; robot_init, layout and displace can.
  """
  import envs.perturb  # pylint: disable=g-import-not-at-top
  from sjax import policy as policy_lib  # pylint: disable=g-import-not-at-top
  from sjax import rollout as rollout_lib  # pylint: disable=g-import-not-at-top
  if suite is None:
    raise EvalError(f"--workdir={EXPERT} needs --suite")
  if perturbation is not None:
    envs.perturb.check_family(perturbation)
  env = get_env(suite, dynamic, 8)  # the expert never renders: the image size only sizes the env
  ids = task_indices(env, tasks)
  policy = policy_lib.expert_policy(env)
  out = run_episodes(env, policy, {}, episodes_per_task=episodes_per_task, seed=seed, split=split,
                     perturbation=perturbation, level=level, batch_size=batch_size,
                     max_steps=max_steps, tasks=ids)
  config = dict(policy.settings, workdir=EXPERT, suite=suite, dynamic=dynamic,
                perturbation=perturbation, level=level if perturbation else None, seed=seed,
                split=split, episodes_per_task=episodes_per_task,
                max_steps=max_steps or env.max_steps, label=EXPERT)
  return summarize_episodes(env, suite, out, config=config, throughput=rollout_lib.throughput(out),
                            perturbation=perturbation, level=level)


def _finite(x: float):
  """JSON has no infinities: store them as strings."""
  return x if math.isfinite(x) else ("inf" if x > 0 else "-inf")


def main(argv):
  del argv
  from sjax import runtime  # pylint: disable=g-import-not-at-top
  runtime.enable_compilation_cache()  # a rerun or the next evaluation skips the MJX compiles
  if not FLAGS.workdir or not FLAGS.out:
    raise app.UsageError("--workdir and --out are required")
  t0 = time.perf_counter()
  try:
    if FLAGS.workdir == EXPERT:
      result = evaluate_expert(suite=FLAGS.suite, tasks=FLAGS.tasks, episodes_per_task=FLAGS.episodes_per_task,
                               perturbation=FLAGS.perturbation, level=FLAGS.level,
                               dynamic=FLAGS.dynamic, seed=FLAGS.seed, split=FLAGS.split,
                               batch_size=FLAGS.batch_size, max_steps=FLAGS.max_steps)
    else:
      result = evaluate(workdir=FLAGS.workdir, schedule=FLAGS.schedule, h_exec=FLAGS.h_exec,
                        n_steps=FLAGS.n_steps, threshold=FLAGS.threshold,
                        gate_percentile=FLAGS.gate_percentile, min_commit=FLAGS.min_commit,
                        held=FLAGS.held, episodes_per_task=FLAGS.episodes_per_task, suite=FLAGS.suite,
                        perturbation=FLAGS.perturbation, level=FLAGS.level, dynamic=FLAGS.dynamic,
                        seed=FLAGS.seed, split=FLAGS.split, batch_size=FLAGS.batch_size,
                        max_steps=FLAGS.max_steps, bench=FLAGS.bench, bench_calls=FLAGS.bench_calls,
                        preset=FLAGS.preset, which=FLAGS.which, label=FLAGS.label,
                        tasks=FLAGS.tasks, refresh=FLAGS.refresh,
                        refresh_backbone=FLAGS.refresh_backbone, noise_scale=FLAGS.noise_scale,
                        refresh_only=FLAGS.refresh_only)
  except ValueError as err:  # EvalError, PolicyError, CheckpointError, unknown suite: one line
    raise SystemExit(f"eval: {err}") from None
  from sjax import results  # pylint: disable=g-import-not-at-top
  results.write(FLAGS.out, result)
  logging.info("mean SR %.3f over %d episodes, %.0f env steps/s, %.1f s in all -> %s",
               result["mean_sr"], result["episodes"], result["throughput"]["env_steps_per_second"],
               time.perf_counter() - t0, FLAGS.out)
  print(f"mean_sr={result['mean_sr']:.4f} episodes={result['episodes']} out={FLAGS.out}")


if __name__ == "__main__":
  define_flags()
  app.run(main)
