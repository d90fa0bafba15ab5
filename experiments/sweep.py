"""Many evaluations in one launch, one result JSON each; resumes by skipping results that exist.

  python -m experiments.sweep --workdir=W_STAIRCASE --vanilla_workdir=W_VANILLA --out=DIR \
      [--groups=vanilla,staircase,refresh,refresh_parts,kg,gate,perturbations,dynamic,hosts,expert] \
      [--workdirs=K3G10=Wa,K5G5=Wb,...] [--host_workdirs=pi05=Wc,flower=Wd] [--episodes_per_task=50]
      [--latencies=none,measured,150,300 --turntable_speeds=11.25,22.5,45]

Groups (file names under DIR in brackets):
  vanilla        the vanilla checkpoint at H_exec in --vanilla_h_exec (default {1, 5, 10, 20, 30,
                 50}; those <= its H)                                                   [vanilla_h{N}]
  staircase      the staircase checkpoint, full chunk                                    [staircase]
  refresh        the same without the per-boundary refresh (the expert keeps each chunk's first
                 observation, as vanilla's chunk does): what re-encoding o_j is worth, also at each
                 --staircase_h_exec              [staircase_norefresh, staircase_norefresh_h{N}]
                 and, for each --held_boundaries spec, held at those boundaries only (the others
                 re-encode o_j), full chunk and each --staircase_h_exec [staircase_held{S}, ..._h{N}]
  refresh_parts  the refresh's halves alone: only the expert's h re-encoded (f_hat stays g(h_0, z)),
                 or only the predictor's (the expert keeps h_0)   [staircase_refresh_h, staircase_refresh_f]
  kg             staircase on each --workdirs checkpoint (one per chunking, e.g. K in {3,5,7,10}
                 at G=10 and G in {3,5,10,15,20} at K=5); K and G are read from each checkpoint
                                                                                       [staircase_{name}]
  gate           gated staircase: thresholds at the validation percentiles of --gate_percentiles
                 (default p50..p95; min commit 4) and fixed commit-X for X in --commits (default
                 3, 4, 5)                                                     [gated_p{X}, gated_commit{X}]
  perturbations  the seven families at --level for staircase, vanilla(10), vanilla(50)
                                                                              [pert_{family}_{policy}]
  dynamic        turntable tasks for staircase, vanilla(10), vanilla(50)        [dynamic_{policy}]
  hosts          each --host_workdirs checkpoint with staircase, vanilla(10), vanilla(50)
                                                                                [host_{name}_{policy}]
                 (one checkpoint runs both schedules, so these answer no hosts_* claim of
                 sjax/summary.py, which needs each objective's own checkpoint: run the vanilla and
                 staircase groups on a host's two trainings for that)
  expert         the scripted expert (privileged state) on the same episodes: the ceiling row; with
                 perturbations also under the seven families, with dynamic on the turntable
                                                       [expert, pert_{family}_expert, dynamic_expert]
  latency        dynamic tasks under inference latency (experiments.eval_latency): vanilla(10),
                 vanilla(20), vanilla(50), async vanilla, RTC and staircase at every --latencies x
                 --turntable_speeds point, then the SR-vs-latency and SR-vs-speed plots
                                                                    [lat_{policy}_{latency}_{speed}]
Evaluations of one checkpoint that differ only in schedule knobs (vanilla H_exec; the staircase's
H_exec, the gate's threshold and commit, the held ablation's boundaries) run side by side in one
compiled rollout (experiments.eval.evaluate_variants): the vanilla group is one compile, the
staircase and gate groups together another, each perturbation family two (staircase; vanilla 10
and 50).
"""

from __future__ import annotations

import math
import os
import time

from absl import app, flags, logging

from experiments.eval import EXPERT  # the --workdir of the scripted expert

FLAGS = flags.FLAGS

GROUPS = ("vanilla", "staircase", "refresh", "refresh_parts", "kg", "gate", "perturbations", "dynamic", "hosts",
          "expert", "latency")
VANILLA_H_EXEC = (1, 5, 10, 20, 30, 50)
GATE_PERCENTILES = ("p50", "p70", "p80", "p90", "p95")
COMMITS = (3, 4, 5)
FAMILIES = ("camera", "robot_init", "language", "light", "background", "noise", "layout")


def define_flags() -> None:
  """Defines the launcher's flags (only when run as a program, so importing defines none)."""
  flags.DEFINE_string("workdir", None, "the staircase (streaming-objective) checkpoint")
  flags.DEFINE_string("vanilla_workdir", None,
                      "the vanilla-objective checkpoint (default: --workdir)")
  flags.DEFINE_list("workdirs", [], "NAME=W checkpoints for the K x G group, one per chunking")
  flags.DEFINE_list("host_workdirs", [], "HOST=W checkpoints for the hosts group")
  flags.DEFINE_list("groups", ["vanilla", "staircase", "gate"], f"groups to run, from {GROUPS}")
  flags.DEFINE_list("vanilla_h_exec", [str(h) for h in VANILLA_H_EXEC],
                    "vanilla group: the execution horizons to evaluate")
  flags.DEFINE_list("staircase_h_exec", [],
                    "staircase group: execution horizons below H to evaluate too (staircase_h{N}: "
                    "the first N/G sub-chunks of every chunk, then replan; same compiled rollout)")
  flags.DEFINE_list("held_boundaries", [],
                    "refresh group: boundary sets to hold alone, each 'J', 'A-B' or parts joined by '+' "
                    "(e.g. 1,2-4); one program with the full ablation (knob hold_mask)")
  flags.DEFINE_list("gate_percentiles", list(GATE_PERCENTILES),
                    "gate group: validation percentiles of the gate threshold")
  flags.DEFINE_list("commits", [str(c) for c in COMMITS],
                    "gate group: fixed commit-X rows (sub-chunks per chunk; empty for none)")
  flags.DEFINE_string("out", None, "results directory (one JSON per evaluation)")
  flags.DEFINE_integer("n_steps", None, "the vanilla family's Euler steps per chunk (default K, the paper's)")
  flags.DEFINE_float("noise_scale", 1.0, "diagnostic: chunks start from noise_scale * N(0, I); "
                     "names get _noise{X} (not with the latency group)")
  flags.DEFINE_integer("episodes_per_task", 50, "episodes per task")
  flags.DEFINE_string("suite", None, "task suite (default: the training data's)")
  flags.DEFINE_integer("level", 2, "perturbation level (1..3) for the perturbations group")
  flags.DEFINE_integer("seed", 0, "evaluation seed")
  flags.DEFINE_integer("batch_size", 0, "episodes per compiled rollout call (0: all)")
  flags.DEFINE_integer("max_steps", 0, "episode step limit (0: the suite's)")
  flags.DEFINE_boolean("bench", True, "attach the bench's act/s and TTFA to every result")
  flags.DEFINE_integer("bench_calls", 200, "timed calls of the speed protocol")
  flags.DEFINE_enum("which", "best", ["best", "latest"],
                    "checkpoint of every workdir: best (W/best.json's validation step) or latest")
  flags.DEFINE_list("latencies", ["none", "measured"],
                    "latency group: none | measured | MS | PLAN_MS/REFRESH_MS per point")
  flags.DEFINE_list("turntable_speeds", ["22.5"], "latency group: turntable speeds in deg/s")
  flags.DEFINE_enum("latency_rounding", "round", ["round", "ceil", "substep"],
                    "latency group: ms -> control steps (experiments.eval_latency --latency_rounding)")

  from experiments import eval as eval_lib  # pylint: disable=g-import-not-at-top
  eval_lib.register_run_validators(min_level=1)
  flags.register_validator("groups", lambda v: all(g in GROUPS for g in v), f"--groups must be from {GROUPS}")
  flags.register_validator("workdirs", lambda v: all("=" in x for x in v), "--workdirs entries are NAME=W")
  flags.register_validator("host_workdirs", lambda v: all("=" in x for x in v),
                           "--host_workdirs entries are HOST=W")
  flags.register_validator("vanilla_h_exec", lambda v: bool(v) and all(x.isdigit() and int(x) >= 1 for x in v),
                           "--vanilla_h_exec entries are positive integers")
  flags.register_validator("staircase_h_exec", lambda v: all(x.isdigit() and int(x) >= 1 for x in v),
                           "--staircase_h_exec entries are positive integers")
  from sjax.schedules import samplers  # pylint: disable=g-import-not-at-top
  flags.register_validator("held_boundaries", lambda v: all(samplers.HELD_SPEC.fullmatch(x) for x in v),
                           "--held_boundaries entries are 'J', 'A-B' or such parts joined by '+'")
  flags.register_validator("gate_percentiles", lambda v: all(x in GATE_PERCENTILES for x in v),
                           f"--gate_percentiles entries are from {GATE_PERCENTILES}")
  flags.register_validator("commits", lambda v: all(x.isdigit() and int(x) >= 1 for x in v),
                           "--commits entries are positive integers")
  flags.register_validator("turntable_speeds", lambda v: all(_is_float(x) for x in v),
                           "--turntable_speeds entries are numbers (deg/s)")


def _is_float(text: str) -> bool:
  try:
    float(text)
    return True
  except ValueError:
    return False


def _pairs(entries):
  return [tuple(e.split("=", 1)) for e in entries]


def _slug(text: str) -> str:
  return str(text).replace("/", "-").replace(".", "p")


def plan_jobs(*, workdir: str, vanilla_workdir: str, groups, workdirs=(), host_workdirs=(),
              level: int = 2, h_max: int = 50, latencies=("none",),
              turntable_speeds=(22.5,), vanilla_h_exec=VANILLA_H_EXEC,
              staircase_h_exec=(), held_boundaries=(), gate_percentiles=GATE_PERCENTILES,
              commits=COMMITS, chunking: tuple[int, int] | None = None) -> list[tuple[str, dict]]:
  """The sweep as (result name, evaluate kwargs) pairs, in a stable order.

  chunking: the staircase checkpoint's (K, G). With it held_boundaries are checked against K, and a
  held-at-some job is left out where it holds none or all of the boundaries that run (at H_exec h
  those below h / G): it would be the refreshed staircase or the plain ablation again.

  Latency jobs carry "latency" in their kwargs and run through experiments.eval_latency.
  """
  three = (("staircase", dict(workdir=workdir, schedule="staircase")),
           ("vanilla10", dict(workdir=vanilla_workdir, schedule="vanilla", h_exec=min(10, h_max))),
           ("vanilla50", dict(workdir=vanilla_workdir, schedule="vanilla", h_exec=min(50, h_max))))
  # The ceiling row beside the three, on the tasks the staircase was trained on.
  expert = (("expert", dict(workdir=EXPERT, tasks_of=workdir)),) if "expert" in groups else ()
  jobs = []
  if "vanilla" in groups:
    jobs += [(f"vanilla_h{h}", dict(workdir=vanilla_workdir, schedule="vanilla", h_exec=h))
             for h in map(int, vanilla_h_exec) if h <= h_max]
  if "staircase" in groups:
    jobs.append(("staircase", dict(workdir=workdir, schedule="staircase")))
    jobs += [(f"staircase_h{h}", dict(workdir=workdir, schedule="staircase", h_exec=h))
             for h in map(int, staircase_h_exec) if h < h_max]
  if "refresh" in groups:  # the ablation: is the per-boundary refresh what the staircase gains by?
    jobs.append(("staircase_norefresh", dict(workdir=workdir, schedule="staircase", refresh=False)))
    # and at the staircase group's shorter horizons, where a chunk's late sub-chunks fall elsewhere
    # in the task (experiments.events): one program with the full-chunk ablation
    jobs += [(f"staircase_norefresh_h{h}", dict(workdir=workdir, schedule="staircase", refresh=False, h_exec=h))
             for h in map(int, staircase_h_exec) if h < h_max]
    # which boundaries' refresh carries it: hold some only (the same program, knob hold_mask)
    from sjax.schedules import samplers  # pylint: disable=g-import-not-at-top
    for spec in held_boundaries:
      held = set(samplers.parse_held(spec, chunking[0])) if chunking else None
      for h in [None] + [h for h in map(int, staircase_h_exec) if h < h_max]:
        ran = set(range(1, (h or chunking[0] * chunking[1]) // chunking[1])) if chunking else None
        if ran is not None and (not held & ran or held & ran == ran):
          continue  # none or all of the boundaries that run: the staircase or the ablation again
        kw = dict(workdir=workdir, schedule="staircase", refresh=False, held=spec)
        jobs.append((f"staircase_held{spec}" + (f"_h{h}" if h else ""), dict(kw, h_exec=h) if h else kw))
  if "refresh_parts" in groups:  # which half of the refresh carries its closed-loop effect?
    jobs += [(f"staircase_refresh_{name}", dict(workdir=workdir, schedule="staircase", refresh_only=part))
             for name, part in (("h", "h"), ("f", "f_hat"))]
  if "kg" in groups:
    jobs += [(f"staircase_{name}", dict(workdir=w, schedule="staircase")) for name, w in workdirs]
  if "gate" in groups:
    jobs += [(f"gated_{p}", dict(workdir=workdir, schedule="gated", gate_percentile=p, min_commit=4))
             for p in gate_percentiles]
    jobs += [(f"gated_commit{c}", dict(workdir=workdir, schedule="gated", threshold=-math.inf,
                                       min_commit=c)) for c in map(int, commits)]
  jobs += expert
  if "perturbations" in groups:
    jobs += [(f"pert_{fam}_{name}", dict(kw, perturbation=fam, level=level))
             for fam in FAMILIES for name, kw in three + expert]
  if "dynamic" in groups:
    jobs += [(f"dynamic_{name}", dict(kw, dynamic=True)) for name, kw in three + expert]
  if "hosts" in groups:
    for host, w in host_workdirs:
      jobs += [(f"host_{host}_{name}", dict(kw, workdir=w)) for name, kw in three]
  if "latency" in groups:
    policies = [(f"vanilla{h}", dict(workdir=vanilla_workdir, schedule="vanilla", h_exec=h))
                for h in (10, 20, 50) if h <= h_max]
    policies += [("async_vanilla", dict(workdir=vanilla_workdir, schedule="async_vanilla")),
                 ("rtc", dict(workdir=vanilla_workdir, schedule="rtc")),
                 ("staircase", dict(workdir=workdir, schedule="staircase"))]
    jobs += [(f"lat_{name}_{_slug(lat)}_{_slug(speed)}",
              dict(kw, latency=lat, turntable_speed=float(speed), dynamic=True))
             for lat in latencies for speed in turntable_speeds for name, kw in policies]
  return jobs


def _program(kw: dict) -> tuple:
  """Jobs with equal keys share one compiled rollout (experiments.eval.evaluate_variants)."""
  from experiments import eval as eval_lib  # pylint: disable=g-import-not-at-top
  family = "vanilla" if kw.get("schedule") == "vanilla" else "staircase"
  rest = tuple(sorted((k, repr(v)) for k, v in kw.items() if k not in eval_lib.VARIANT_KEYS))
  return (family,) + rest


def _done(path: str, common: dict) -> bool:
  """A complete result at path that ran this launch's settings; one that ran others (fewer
  episodes, another seed or step limit, or a vanilla-family result from before the default became
  K Euler steps) is rerun and replaced, not skipped."""
  from sjax import results  # pylint: disable=g-import-not-at-top
  if not results.is_complete(path):
    return False
  c = results.load(path)["config"]
  want = {k: common[k] for k in ("episodes_per_task", "seed") if k in common}
  if common.get("max_steps"):  # 0: the suite's limit, which the result records resolved
    want["max_steps"] = common["max_steps"]
  stale = {k: (c.get(k), v) for k, v in want.items() if c.get(k) != v}
  steps = results.euler_steps(c)
  want_steps = int(c.get("K", 5)) if common.get("n_steps") is None else common["n_steps"]
  if steps is not None and steps != want_steps:
    stale["Euler steps"] = (steps, want_steps)
  if stale:
    logging.info("%s ran other settings (%s): rerunning it", os.path.basename(path),
                 ", ".join(f"{k} {was} -> {now}" for k, (was, now) in stale.items()))
  return not stale


def run_sweep(jobs, out_dir: str, **common) -> dict[str, str]:
  """Runs each job not yet complete under out_dir; returns {name: "done" | "skipped" | error}.

  Non-latency jobs that differ only in schedule knobs (vanilla H_exec; staircase/gated H_exec, gate
  threshold, commit) run as one evaluate_variants call: one compile for the lot.
  """
  from experiments import eval as eval_lib  # pylint: disable=g-import-not-at-top
  from experiments import eval_latency  # pylint: disable=g-import-not-at-top
  from sjax import results  # pylint: disable=g-import-not-at-top
  latency_keys = ("episodes_per_task", "suite", "seed", "max_steps", "which", "latency_rounding", "n_steps")
  status = {}
  t0 = time.perf_counter()
  pending = []
  for name, kw in jobs:
    if _done(os.path.join(out_dir, f"{name}.json"), common):
      status[name] = "skipped"
    else:
      pending.append((name, kw))
  groups: dict[tuple, list] = {}  # in order of first appearance
  for name, kw in pending:
    groups.setdefault(("latency", name) if "latency" in kw else _program(kw), []).append((name, kw))
  def evaluate(members):
    kw = members[0][1]
    if "latency" in kw:  # the latency loop takes no perturbation/bench settings
      return [eval_latency.evaluate(**dict({k: common[k] for k in latency_keys if k in common}, **kw))]
    if kw.get("workdir") == EXPERT:  # one program per job: no knobs to share
      suite, tasks = eval_lib.suite_and_tasks(kw["tasks_of"], common.get("suite"), None)
      scene = {k: kw[k] for k in ("perturbation", "level", "dynamic") if k in kw}
      return [eval_lib.evaluate_expert(suite=suite, tasks=tasks, **scene, **{
          k: common[k] for k in ("episodes_per_task", "seed", "batch_size", "max_steps") if k in common})]
    shared = {k: v for k, v in dict(common, **members[0][1]).items()
              if k not in eval_lib.VARIANT_KEYS and k != "latency_rounding"}
    variants = [{k: v for k, v in kw.items() if k in eval_lib.VARIANT_KEYS} for _, kw in members]
    return eval_lib.evaluate_variants(variants, **shared)

  queue = list(groups.values())
  g = 0
  while queue:
    members = queue.pop(0)
    g += 1
    names = [n for n, _ in members]
    logging.info("[%d] %s (%.0f s so far, %d group(s) left)", g, ", ".join(names),
                 time.perf_counter() - t0, len(queue))
    try:
      reports = evaluate(members)
    except ValueError as err:  # one bad setting (e.g. h_exec > H) must not stop the sweep
      if len(members) > 1:  # nor fail the settings it shares a program with: run them one by one
        logging.warning("%s failed together (%s); retrying one by one", ", ".join(names), err)
        queue[:0] = [[m] for m in members]
        continue
      logging.warning("%s failed: %s", names[0], err)
      status[names[0]] = f"error: {err}"
      continue
    for name, r in zip(names, reports):
      results.write(os.path.join(out_dir, f"{name}.json"), r)
      status[name] = "done"
      logging.info("[%d] %s: mean SR %.3f", g, name, r["mean_sr"])
  status = {name: status[name] for name, _ in jobs}  # in the jobs' order
  lat = [n for n, kw in jobs if "latency" in kw and results.is_complete(os.path.join(out_dir, f"{n}.json"))]
  if lat:
    eval_latency.plot([results.load(os.path.join(out_dir, f"{n}.json")) for n in lat], out_dir)
  return status


def main(argv):
  del argv
  from sjax import runtime  # pylint: disable=g-import-not-at-top
  runtime.enable_compilation_cache()  # a rerun or the next evaluation skips the MJX compiles
  if not FLAGS.workdir or not FLAGS.out:
    raise app.UsageError("--workdir and --out are required")
  from experiments import eval as eval_lib  # pylint: disable=g-import-not-at-top
  try:
    h_max = eval_lib.get_restored(FLAGS.vanilla_workdir or FLAGS.workdir).config.H
    st = eval_lib.get_restored(FLAGS.workdir).config if FLAGS.held_boundaries else None
  except ValueError as err:
    raise SystemExit(f"sweep: {err}") from None
  try:
    jobs = plan_jobs(workdir=FLAGS.workdir, vanilla_workdir=FLAGS.vanilla_workdir or FLAGS.workdir,
                     groups=FLAGS.groups, workdirs=_pairs(FLAGS.workdirs),
                     host_workdirs=_pairs(FLAGS.host_workdirs), level=FLAGS.level, h_max=h_max,
                     latencies=FLAGS.latencies, turntable_speeds=FLAGS.turntable_speeds,
                     vanilla_h_exec=FLAGS.vanilla_h_exec, staircase_h_exec=FLAGS.staircase_h_exec,
                     held_boundaries=FLAGS.held_boundaries, gate_percentiles=FLAGS.gate_percentiles,
                     commits=FLAGS.commits, chunking=(st.K, st.G) if st else None)
  except ValueError as err:  # a --held_boundaries spec outside 1..K-1
    raise SystemExit(f"sweep: --held_boundaries: {err}") from None
  extra = {}
  if FLAGS.noise_scale != 1.0:  # the temperature diagnostic: its own file names, never a plain result's
    if any("latency" in kw for _, kw in jobs):
      raise app.UsageError("--noise_scale is not supported with --groups=latency")
    jobs = [(f"{name}_noise{_slug(f'{FLAGS.noise_scale:g}')}", kw) for name, kw in jobs]
    extra["noise_scale"] = FLAGS.noise_scale
  status = run_sweep(jobs, FLAGS.out, episodes_per_task=FLAGS.episodes_per_task, suite=FLAGS.suite,
                     seed=FLAGS.seed, batch_size=FLAGS.batch_size, max_steps=FLAGS.max_steps,
                     bench=FLAGS.bench, bench_calls=FLAGS.bench_calls, which=FLAGS.which,
                     latency_rounding=FLAGS.latency_rounding, n_steps=FLAGS.n_steps, **extra)
  for name, s in status.items():
    print(f"{name}: {s}")
  if any(s.startswith("error") for s in status.values()):
    raise SystemExit(1)


if __name__ == "__main__":
  define_flags()
  app.run(main)
