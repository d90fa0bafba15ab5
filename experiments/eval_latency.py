"""Closed-loop evaluation with inference latency (sjax.latency); writes one result JSON, or plots.

  python -m experiments.eval_latency --workdir=W --schedule=vanilla|staircase|gated|async_vanilla|rtc \
      --h_exec=N --latency=none|measured|<ms>|<plan_ms>/<refresh_ms> [--suite=S] [--dynamic] \
      [--turntable_speed=DEG_PER_S] --episodes_per_task=N --out=FILE.json
  python -m experiments.eval_latency --plot=DIR --results=A.json,B.json,...   (or a directory)
  python -m experiments.eval_latency --measure=tiny,small [--schedules=vanilla,staircase,rtc] \
      [--h_exec=10] --latency_iters=50 --out=LAT.json     (per-call latency table, this device)

The result file is experiments.eval's contract (sjax/results.py) plus a "latency" object: the spec,
plan/refresh latency in ms, the step delays d_plan / d_refresh, the execution mode, the per-episode
mean of steps taken while the model computed (delay_steps) and held still (held_steps), and the
turntable speed. `measured` times this checkpoint's calls on the current device with the bench
protocol (sjax.latency.measure_call_ms); the speed fields (act/s, TTFA) come from the same timing.
--workdir=init:PRESET evaluates an untrained PRESET (random weights): for latency plumbing and speed.
--workdir=expert runs the scripted expert synchronously (each action one call of --latency=<ms>,
robot held meanwhile): the physics-only check of what latency does in a moving scene.
"""

from __future__ import annotations

import glob
import math
import os
import time

from absl import app, flags, logging

from sjax import runtime  # XLA flags before jax is imported

# Both launchers score the same held-out episodes (experiments.eval defines flags only as a program).
from experiments.eval import (EXPERT, SPLIT_TAGS, episode_keys, suite_and_tasks,  # noqa: E402
                              summarize_episodes, task_indices)
SCHEDULES = ("vanilla", "staircase", "gated", "async_vanilla", "rtc")
MAX_TURNTABLE_DEG_S = 57.29  # the turntable's velocity actuator is limited to 1 rad/s (envs/scene.py)

def define_flags() -> None:
  """Defines the launcher's flags; called only when run as a program, so that sweeps and tests can
  import evaluate / plot next to experiments.eval, whose flags share these names."""
  flags.DEFINE_string("workdir", None, "training workdir, init:PRESET (untrained) or expert (scripted)")
  flags.DEFINE_enum("schedule", "staircase", list(SCHEDULES), "inference schedule")
  flags.DEFINE_integer("h_exec", None, "vanilla: actions per chunk; staircase/gated: a multiple of "
                       "G; async_vanilla/rtc: steps between inference starts (default H - d_plan)")
  flags.DEFINE_integer("n_steps", None,
                       "vanilla/async_vanilla/rtc: Euler steps per chunk (default K, the paper's)")
  flags.DEFINE_float("threshold", math.inf, "gated: delta_j threshold")
  flags.DEFINE_integer("min_commit", 4, "gated: sub-chunks before the gate may fire")
  flags.DEFINE_float("beta", 5.0, "rtc: maximum guidance weight")
  flags.DEFINE_string("latency", "measured", "none | measured | <ms> | <plan_ms>/<refresh_ms>")
  flags.DEFINE_integer("latency_iters", 50, "measured: timed chunks per call kind")
  flags.DEFINE_enum("latency_rounding", "round", ["round", "ceil", "substep"],
                    "ms -> control steps: round, ceil (a periodic controller: an action late for "
                    "its tick waits for the next) or substep (whole steps, then the rest in physics "
                    "substeps that the step the action lands in runs with the previous command)")
  flags.DEFINE_string("suite", None, "task suite (required with --workdir=init:PRESET)")
  flags.DEFINE_list("tasks", None, "task names to evaluate (default: the training data's tasks)")
  flags.DEFINE_boolean("dynamic", True, "turntable (dynamic) variants of the tasks")
  flags.DEFINE_float("turntable_speed", None, "turntable speed in deg/s (default 22.5; "
                     f"at most {MAX_TURNTABLE_DEG_S}); needs --dynamic")
  flags.DEFINE_integer("episodes_per_task", 50, "episodes per task")
  flags.DEFINE_integer("seed", 0, "evaluation seed")
  flags.DEFINE_enum("split", "test", list(SPLIT_TAGS), "seed split (as experiments.eval)")
  flags.DEFINE_integer("max_steps", 0, "episode step limit, also the env's (0: the suite's)")
  flags.DEFINE_enum("which", "best", ["best", "latest"], "which checkpoint")
  flags.DEFINE_string("label", None, "row label (default: policy(h_exec)@latency)")
  flags.DEFINE_string("out", None, "result JSON path")
  flags.DEFINE_string("plot", None, "plot mode: write sr_vs_latency.png and "
                      "sr_vs_turntable_speed.png into this directory from --results")
  flags.DEFINE_list("results", [], "plot mode: result files, globs or directories")
  flags.DEFINE_list("measure", [], "measure mode: presets whose per-call latencies to time (random "
                    "weights, this device) for --schedules; writes --out")
  flags.DEFINE_list("schedules", ["vanilla", "staircase", "rtc"], "measure mode: schedules")

  flags.register_validator("episodes_per_task", lambda v: v >= 1, "--episodes_per_task must be >= 1")
  flags.register_validator("n_steps", lambda v: v is None or v >= 1, "--n_steps must be >= 1")
  flags.register_validator("latency_iters", lambda v: v >= 1, "--latency_iters must be >= 1")
  flags.register_validator("turntable_speed", lambda v: v is None or 0 <= v <= MAX_TURNTABLE_DEG_S,
                           f"--turntable_speed must be in [0, {MAX_TURNTABLE_DEG_S}] deg/s")
  flags.register_validator("latency", _parses, "--latency: use none, measured, <ms> or "
                           "<plan_ms>/<refresh_ms>")


def _parses(spec):
  from sjax import latency  # pylint: disable=g-import-not-at-top
  try:
    latency.parse_latency(spec)
  except ValueError:
    return False
  return True


class _SpunEnv:
  """An Env whose turntable spins at another speed: reset sets the velocity actuator's command."""

  def __init__(self, env, omega: float, actuator: int):
    self._env, self._omega, self._actuator = env, omega, actuator

  def __getattr__(self, name):
    return getattr(self._env, name)

  def reset(self, key, task_id, perturb=None):
    s = self._env.reset(key, task_id, perturb)
    return s.replace(data=s.data.replace(ctrl=s.data.ctrl.at[self._actuator].set(self._omega)))


def with_turntable_speed(env, deg_per_s: float):
  """env with its turntable at deg_per_s (the envs API has no such override; the actuator does)."""
  import mujoco  # pylint: disable=g-import-not-at-top
  import numpy as np  # pylint: disable=g-import-not-at-top
  if not env.dynamic:
    raise ValueError("--turntable_speed needs --dynamic (the static scene has no turntable)")
  act = mujoco.mj_name2id(env.model, mujoco.mjtObj.mjOBJ_ACTUATOR, "turntable")
  omega = float(np.deg2rad(deg_per_s))
  lo, hi = env.model.actuator_ctrlrange[act]
  if not lo <= omega <= hi:
    raise ValueError(f"--turntable_speed={deg_per_s} deg/s is outside the actuator's "
                     f"[{np.rad2deg(lo):.1f}, {np.rad2deg(hi):.1f}] deg/s")
  return _SpunEnv(env, omega, act)


def restore(workdir: str, which: str):
  """restore_for_eval, or an untrained preset for workdir=init:PRESET."""
  from sjax.train import checkpoint  # pylint: disable=g-import-not-at-top
  if not workdir.startswith("init:"):
    return checkpoint.restore_for_eval(workdir, which)
  import jax  # pylint: disable=g-import-not-at-top
  import numpy as np  # pylint: disable=g-import-not-at-top
  from sjax import config as config_lib, models  # pylint: disable=g-import-not-at-top
  cfg = config_lib.get_preset(workdir[len("init:"):])
  params = jax.jit(models.make_host(cfg).init)(jax.random.key(0))
  norm = {"mean": np.zeros(cfg.action_dim, np.float32), "std": np.ones(cfg.action_dim, np.float32)}
  return checkpoint.Restored(config=cfg, params=params, norm=norm, objective="init", step=0)


def evaluate(*, workdir: str, schedule: str, latency: str = "measured", h_exec: int | None = None,
             n_steps: int | None = None, threshold: float = math.inf, min_commit: int = 4, beta: float = 5.0,
             suite: str | None = None, tasks=None, dynamic: bool = True, turntable_speed: float | None = None,
             episodes_per_task: int = 50, seed: int = 0, split: str = "test", max_steps: int = 0,
             latency_iters: int = 50, latency_rounding: str = "round", which: str = "best",
             label: str | None = None) -> dict:
  """One latency-aware evaluation; returns the result dict (sjax/results.py + "latency")."""
  import jax  # pylint: disable=g-import-not-at-top
  import numpy as np  # pylint: disable=g-import-not-at-top
  import envs  # pylint: disable=g-import-not-at-top
  from sjax import latency as latency_lib, report, results, rollout  # pylint: disable=g-import-not-at-top
  from sjax import policy as policy_lib  # pylint: disable=g-import-not-at-top
  from sjax.train import checkpoint  # pylint: disable=g-import-not-at-top
  kind, ms = latency_lib.parse_latency(latency)
  expert = workdir == EXPERT
  if expert and (suite is None or kind == "measured"):
    raise ValueError("--workdir=expert (the scripted expert, no model) needs --suite and --latency=<ms>")
  restored = None if expert else restore(workdir, which)
  cfg = None if expert else restored.config
  if not expert:
    suite, tasks = suite_and_tasks(workdir, suite, tasks)
  if suite is None:
    raise ValueError(f"--workdir={workdir} has no training data: pass --suite")
  env = envs.make(suite, dynamic=dynamic, image_size=16 if expert else cfg.image_size,
                  **({"max_steps": max_steps} if max_steps else {}))
  if not expert and len(env.cameras) != cfg.num_cameras:
    raise ValueError(f"the checkpoint sees {cfg.num_cameras} cameras, the env renders {len(env.cameras)}")
  if turntable_speed is not None:
    env = with_turntable_speed(env, turntable_speed)
  if expert:  # synchronous: every action is one call that takes d_plan steps, robot held
    plan_ms, refresh_ms = ms
    delays = latency_lib.delays_from_ms(plan_ms, refresh_ms, env.control_hz, latency_rounding, env.substeps)
    lp = latency_lib.LatencyPolicy(policy_lib.expert_policy(env), "hold", delays, 1, delays.plan,
                                   delays.plan_sub)
    speed, params = {}, {}
  else:
    kw = {"n_steps": n_steps, "h_exec": h_exec, "threshold": threshold, "min_commit": min_commit}
    # Timed whatever --latency says: the result's speed fields (TTFA, act/s) are this device's.
    timed = latency_lib.measure_call_ms(cfg, restored.params, schedule, n_steps=n_steps,
                                        h_exec=h_exec if schedule == "vanilla" else None,
                                        warmup=min(20, latency_iters), iters=latency_iters)
    logging.info("measured on %s: plan %.2f ms, refresh %.2f ms", jax.devices()[0].device_kind,
                 timed["plan_ms"], timed["refresh_ms"])
    plan_ms, refresh_ms = (timed["plan_ms"], timed["refresh_ms"]) if kind == "measured" else ms
    delays = latency_lib.delays_from_ms(plan_ms, refresh_ms, env.control_hz, latency_rounding, env.substeps)
    lp = latency_lib.make_latency_policy(restored, schedule, delays, beta=beta, **kw)
    chunk_ms = timed["plan_ms"] + timed["refresh_ms"] * (
        cfg.K - 1 if schedule in ("staircase", "gated") else 0)
    speed = {"ttfa_ms": timed["plan_ms"], "latency_ms_p50": chunk_ms, "actions_per_second":
             1e3 * lp.policy.settings["h_exec"] / chunk_ms if chunk_ms > 0 else None,
             "device": jax.devices()[0].device_kind,
             "protocol": "sjax.latency.measure_call_ms (batch 1, fused, p50 per call kind)"}
    params = restored.params
  logging.info("%s on %s: %s, delays %s steps (%s)", lp.policy.name, suite, latency, tuple(delays),
               lp.execution)
  task_ids = np.repeat(np.asarray(task_indices(env, tasks), np.int32), episodes_per_task)
  keys = episode_keys(seed, split, task_ids.shape[0])
  tokens = lp.policy.tokenize([t.instruction for t in env.tasks])[task_ids]
  out = latency_lib.latency_rollout(env, lp, params, task_ids, keys, tokens=tokens,
                                    max_steps=max_steps or None)
  logging.info("%d episodes in %.1f s (compile %.1f s)", task_ids.shape[0], out["wall_s"], out["compile_s"])
  speed_deg = 22.5 if turntable_speed is None and dynamic else turntable_speed
  lat = {"spec": latency, "kind": kind, "rounding": latency_rounding, "plan_ms": plan_ms, "refresh_ms": refresh_ms,
         "control_hz": env.control_hz, "d_plan": delays.plan, "d_refresh": delays.refresh,
         "d_plan_substeps": delays.plan_sub, "d_refresh_substeps": delays.refresh_sub,
         "physics_substeps": env.substeps, "mean_late_substeps": float(np.mean(out["late_substeps"])),
         "execution": lp.execution, "mean_delay_steps": float(np.mean(out["delay_steps"])),
         "mean_held_steps": float(np.mean(out["held_steps"])), "turntable_speed_deg_s": speed_deg}
  config = dict(lp.policy.settings,
                workdir=workdir if workdir.startswith("init:") or expert else os.path.abspath(workdir),
                **checkpoint.provenance(restored), suite=suite,
                dynamic=dynamic, perturbation=None, level=None, seed=seed, split=split,
                episodes_per_task=episodes_per_task, max_steps=max_steps or env.max_steps,
                latency=latency, turntable_speed=speed_deg)
  # vanilla(10)@measured, not vanilla@measured: the report's rows must tell the horizons apart.
  row = {"config": config, "latency": lat}
  config["label"] = label or f"{report.latency_line_name(row)}@{results.latency_spec(row)}"
  if isinstance(config.get("threshold"), float) and not math.isfinite(config["threshold"]):
    config["threshold"] = "inf" if config["threshold"] > 0 else "-inf"  # JSON has no infinities
  result = summarize_episodes(env, suite, out, config=config, throughput=rollout.throughput(out),
                              speed=speed)
  result["latency"] = lat
  return result


def _result_paths(specs):
  paths = []
  for spec in specs:
    if os.path.isdir(spec):
      paths += sorted(glob.glob(os.path.join(spec, "**", "*.json"), recursive=True))
    else:
      paths += sorted(glob.glob(spec)) or [spec]
  return paths


def plot(results_list, out_dir: str) -> list[str]:
  """The report's latency plots (sjax/report.py) from latency result dicts: SR vs plan latency and
  SR vs turntable speed. Returns the paths."""
  from sjax import report  # pylint: disable=g-import-not-at-top
  rows = {str(i): r for i, r in enumerate(results_list) if "latency" in r}
  if not rows:
    raise ValueError("--results holds no latency result files (experiments.eval_latency --out)")
  os.makedirs(out_dir, exist_ok=True)
  written = []
  for name, fn in (("sr_vs_latency.png", report.plot_sr_vs_latency),
                   ("sr_vs_turntable_speed.png", report.plot_sr_vs_turntable_speed)):
    if fn(rows, os.path.join(out_dir, name)):
      written.append(os.path.join(out_dir, name))
  return written


def measure_presets(presets, schedules, *, h_exec: int | None, n_steps: int | None, iters: int,
                    control_hz: float = 20.0) -> dict:
  """Per-call latency (ms) and step delays of each preset x schedule, random weights, this device."""
  import jax  # pylint: disable=g-import-not-at-top
  from sjax import config as config_lib, latency as latency_lib  # pylint: disable=g-import-not-at-top
  out = {"device": jax.devices()[0].device_kind, "control_hz": control_hz, "iters": iters, "rows": {}}
  for preset in presets:
    restored = restore(f"init:{preset}", "best")
    for schedule in schedules:
      if schedule not in SCHEDULES:
        raise ValueError(f"--schedules: {schedule!r} is not one of {SCHEDULES}")
      ms = latency_lib.measure_call_ms(config_lib.get_preset(preset), restored.params, schedule,
                                       n_steps=n_steps, h_exec=h_exec if schedule == "vanilla" else None,
                                       warmup=min(20, iters), iters=iters)
      d = latency_lib.delays_from_ms(ms["plan_ms"], ms["refresh_ms"], control_hz)
      out["rows"][f"{preset}/{schedule}"] = dict(ms, d_plan=d.plan, d_refresh=d.refresh)
      logging.info("%s %s: plan %.2f ms, refresh %.2f ms -> %s steps", preset, schedule,
                   ms["plan_ms"], ms["refresh_ms"], tuple(d))
  return out


def main(argv):
  del argv
  F = flags.FLAGS  # pylint: disable=invalid-name
  runtime.enable_compilation_cache()
  from sjax import results  # pylint: disable=g-import-not-at-top
  if F.plot:
    try:
      loaded = [results.load(p) for p in _result_paths(F.results)]
      paths = plot(loaded, F.plot)
    except ValueError as err:
      raise SystemExit(f"eval_latency: {err}") from None
    print("\n".join(paths))
    return
  if F.measure:
    if not F.out:
      raise app.UsageError("--measure needs --out")
    try:
      table = measure_presets(F.measure, F.schedules, h_exec=F.h_exec, n_steps=F.n_steps,
                              iters=F.latency_iters)
    except ValueError as err:
      raise SystemExit(f"eval_latency: {err}") from None
    from envs.dataset import write_json  # pylint: disable=g-import-not-at-top
    write_json(F.out, table)
    for name, row in table["rows"].items():
      print(f"{name}: plan {row['plan_ms']:.2f} ms refresh {row['refresh_ms']:.2f} ms "
            f"d_plan={row['d_plan']} d_refresh={row['d_refresh']} ({table['device']})")
    return
  if not F.workdir or not F.out:
    raise app.UsageError("--workdir and --out are required (or --plot with --results)")
  t0 = time.perf_counter()
  try:
    result = evaluate(workdir=F.workdir, schedule=F.schedule, latency=F.latency,
                      h_exec=F.h_exec, n_steps=F.n_steps, threshold=F.threshold,
                      min_commit=F.min_commit, beta=F.beta, suite=F.suite, tasks=F.tasks,
                      dynamic=F.dynamic, turntable_speed=F.turntable_speed,
                      episodes_per_task=F.episodes_per_task, seed=F.seed, split=F.split,
                      max_steps=F.max_steps, latency_iters=F.latency_iters,
                      latency_rounding=F.latency_rounding, which=F.which, label=F.label)
  except ValueError as err:  # PolicyError, CheckpointError, unknown suite, bad speed: one line
    raise SystemExit(f"eval_latency: {err}") from None
  results.write(F.out, result)
  lat = result["latency"]
  logging.info("%.1f s in all", time.perf_counter() - t0)
  print(f"mean_sr={result['mean_sr']:.4f} episodes={result['episodes']} d_plan={lat['d_plan']} "
        f"d_refresh={lat['d_refresh']} held={lat['mean_held_steps']:.1f} out={F.out}")


if __name__ == "__main__":
  define_flags()
  app.run(main)
