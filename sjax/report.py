"""Tables (Markdown) and plots (PNG) shaped like the paper's, made only from result files.

Every table and plot is a function of the loaded results (sjax.results.load_dir); one whose inputs are
absent is skipped and the skip is written into the report, so a partial sweep still gives a report.
Numbers are percentages like the paper; act/s and TTFA come from the bench attached to each result.
"""

from __future__ import annotations

import collections
import math
import os
import re
import textwrap
from typing import Any, Mapping

import numpy as np

from envs.dataset import atomic_write
from sjax.latency import parse_latency
from sjax.results import (PROGRESS_FIELDS, euler_steps, latency_spec, mcnemar_z, other_objective, paper_steps,
                          pooled_paired_counts, sampler_diagnostic, training_run, two_proportion_z,
                          wilson_interval)

FAMILY_ORDER = ("background", "robot_init", "camera", "language", "noise", "layout", "light")
EXTRA_FAMILIES = ("displace",)  # ours, after the average of LIBERO-Plus's seven
FAMILY_TITLES = {"background": "Background", "robot_init": "Robot", "camera": "Camera",
                 "language": "Language", "noise": "Noise", "layout": "Layout", "light": "Light",
                 "displace": "Displaced object"}
SUITE_ORDER = ("spatial", "object", "goal", "long")

Results = Mapping[str, Mapping[str, Any]]


def gate_name(config: Mapping[str, Any]) -> str:
  """A gated result's gate: 'commit-3', 'p80', or 'p80, commit>=1' when a percentile gate's
  minimum commit is not the default 4 (the paper's commit-4 of 5)."""
  gate = config.get("gate") or "thr=%.3g" % float(config.get("threshold", 0.0))
  m = config.get("min_commit", 4)
  return f"{gate}, commit>={m}" if not gate.startswith("commit") and m != 4 else gate


def label(result: Mapping[str, Any]) -> str:
  """A row label like the paper's: 'Vanilla, H_exec=10', 'Staircase, H_exec=50', 'Gated p80'.

  Results on other than the test episodes say so (", validation episodes"), and so does a schedule
  run on the other objective's checkpoint (", staircase-trained"), so that a row never pools them
  with the plain runs.
  """
  c = result["config"]
  split = c.get("split")
  where = "" if split in (None, "test") else f", {split} episodes"
  trained = other_objective(c)
  if trained:  # a schedule run on the other objective's checkpoint
    where = f", {trained}-trained" + where
  if c.get("train_exec_noise"):  # trained on DART-style data (gen_data --exec_noise): never pooled with plain
    where = f", DART {float(c['train_exec_noise']):g} data" + where
  if c.get("train_dagger_beta") is not None:  # trained with the policy's own labelled episodes (experiments.dagger)
    where = f", DAgger beta {float(c['train_dagger_beta']):g} data" + where
  if c.get("train_boundary_jitter"):  # trained on jittered boundary frames (train --boundary_jitter)
    where = f", frames jittered +-{int(c['train_boundary_jitter'])}" + where
  if c.get("noise_scale", 1.0) != 1.0:  # the sampling-temperature diagnostic
    where = f", noise x{float(c['noise_scale']):g}" + where
  if c.get("label"):
    return str(c["label"]) + where
  schedule = c.get("schedule", "?")
  if schedule == "vanilla":
    steps = euler_steps(c)
    return f"Vanilla, H_exec={c.get('h_exec')}" + (  # K steps (the paper's) go without saying
        "" if paper_steps(c) else f", {steps} step{'s' if steps != 1 else ''}") + where
  if schedule == "gated":
    return f"Gated {gate_name(c)}" + where
  stale = ("" if c.get("refresh", True) else
           f", refresh held at {held_spec(c['held'])}" if c.get("held") else ", no refresh") + (
      ", backbone refreshed" if c.get("refresh_backbone") else "") + (
      f", refresh {c['refresh_only']} only" if c.get("refresh_only") else "")
  return f"Staircase, H_exec={c.get('h_exec') or c.get('H')} (K={c.get('K')}, G={c.get('G')}){stale}{where}"


def held_spec(held) -> str:
  """Boundaries (1, 3, 4) -> '1+3-4', the sweep's --held_boundaries spelling (samplers.parse_held)."""
  runs: list[list[int]] = []
  for j in sorted(int(x) for x in held):
    if runs and j == runs[-1][-1] + 1:
      runs[-1].append(j)
    else:
      runs.append([j])
  return "+".join(str(r[0]) if len(r) == 1 else f"{r[0]}-{r[-1]}" for r in runs)


def _pct(x: float | None) -> str:
  return "-" if x is None else f"{100.0 * float(x):.1f}"


def _num(x: float | None, fmt: str = "{:.1f}") -> str:
  return "-" if x is None else fmt.format(float(x))


def _md(header: list[str], rows: list[list[str]]) -> str:
  lines = ["| " + " | ".join(header) + " |", "|" + "|".join(["---"] * len(header)) + "|"]
  lines += ["| " + " | ".join(r) + " |" for r in rows]
  return "\n".join(lines) + "\n"


def _clean(r: Mapping[str, Any]) -> bool:
  """Static, unperturbed and synchronous (the world paused while the policy computes)."""
  c = r["config"]
  return not c.get("perturbation") and not c.get("dynamic") and latency_spec(r) == "none"


def _sort_key(r: Mapping[str, Any]):
  c = r["config"]
  order = {"vanilla": 0, "staircase": 1, "gated": 2}
  return (c.get("host") or "", order.get(c.get("schedule"), 3), c.get("h_exec") or 0, label(r),
          str(c.get("workdir")), c.get("checkpoint_step") or 0)  # one run's steps in order


_TAILS = [lambda w, n=n: "/".join(str(w).rstrip("/").split("/")[-n:]) for n in (1, 2)]  # a path's last n parts


def _run_names(rs, key=None) -> dict[int, str]:
  """{id(result): its row name}: the label, plus the run where one (host, label) comes from more
  than one trained checkpoint: ", seed N" where that seed is the run's alone, else the workdir's name
  (its parent's too where two workdirs share a name, and the run id where two trainings share one
  path), and ", step N" where one training was evaluated at several checkpoint steps."""
  key = key or label  # what a row is named by (the SR-vs-H_exec plot: the label without H_exec)
  runs = collections.defaultdict(dict)  # (host, name) -> {((workdir, run id), step): train seed}
  for r in rs:
    c = r["config"]
    runs[c.get("host", "-"), key(r)][training_run(c), c.get("checkpoint_step")] = c.get("train_seed")
  out = {}
  for r in rs:
    c, name = r["config"], key(r)
    group = runs[c.get("host", "-"), name]
    trainings = {run for run, _ in group}
    mine = [k for k in group if k[0] == training_run(c)]
    if len(trainings) > 1:
      seed = c.get("train_seed")
      paths = sorted({str(w) for w, _ in trainings})
      # The shortest path tail (name, then parent/name) that tells the workdirs apart.
      tail = next((t for t in _TAILS if len({t(w) for w in paths}) == len(paths)), str)
      if seed is not None and list(group.values()).count(seed) == len(mine):
        name = f"{name}, seed {seed}"
      else:
        name = f"{name}, {tail(c.get('workdir'))}"
        if len(paths) < len(trainings):  # one path, two trainings (two machines): the run id
          name = f"{name} {c.get('train_run_id') or '(no run id)'}"
    if len(mine) > 1:  # one training at several checkpoint steps
      name = f"{name}, step {c.get('checkpoint_step')}"
    out[id(r)] = name
  return out


def _pool_suites(group: list[Mapping[str, Any]]) -> tuple[dict[str, float], list[Mapping[str, Any]]]:
  """One checkpoint and policy's results -> ({suite: SR}, the results used).

  A suite evaluated twice with one evaluation seed (a rerun) counts its larger evaluation, never
  both. One-suite results of different evaluation seeds (disjoint episodes) are pooled per suite.
  """
  largest: dict[tuple, Mapping[str, Any]] = {}
  for r in sorted(group, key=lambda r: -r["episodes"]):
    largest.setdefault((tuple(sorted(r["per_suite"])), r["config"].get("seed")), r)
  if all(len(r["per_suite"]) == 1 for r in largest.values()):
    counts: dict[str, list[int]] = {}
    for r in largest.values():
      cell = counts.setdefault(next(iter(r["per_suite"])), [0, 0])
      cell[0] += int(r["successes"])
      cell[1] += int(r["episodes"])
    return {k: n / max(d, 1) for k, (n, d) in counts.items()}, list(largest.values())
  per_suite: dict[str, float] = {}
  taken = []
  for r in sorted(group, key=lambda r: -r["episodes"]):
    if set(r["per_suite"]) - set(per_suite):
      taken.append(r)
      for suite, sr in r["per_suite"].items():
        per_suite.setdefault(suite, sr)
  return per_suite, taken


def main_table(results: Results) -> str | None:
  """Main comparison: SR per suite, average, act/s and TTFA for every unperturbed static result.

  Results of one checkpoint and policy on different suites (one file per suite) share a row; its
  average is the mean over the row's suites, as the paper's tables average, with the Wilson interval
  of the pooled episodes.
  """
  groups = _policy_rows(results)
  if not groups:
    return None
  suites = [s for s in SUITE_ORDER if any(s in ps for _, _, ps, _ in groups)]
  suites += sorted({s for _, _, ps, _ in groups for s in ps} - set(suites))
  header = ["Host", "Policy"] + [s.capitalize() for s in suites] + ["Avg. [95% CI]", "Act/s", "TTFA (ms)"]
  rows = []
  for host, name, per_suite, group in groups:
    successes, episodes = sum(r["successes"] for r in group), sum(r["episodes"] for r in group)
    avg = group[0]["mean_sr"] if len(group) == 1 else float(np.mean(list(per_suite.values())))
    lo, hi = group[0]["mean_sr_ci"] if len(group) == 1 else wilson_interval(successes, episodes)
    first = lambda key: next((r[key] for r in group if r[key] is not None), None)
    rows.append([str(host), name] + [_pct(per_suite.get(s)) for s in suites] +
                [f"{_pct(avg)} [{_pct(lo)}, {_pct(hi)}]", _num(first("actions_per_second")),
                 _num(first("ttfa_ms"))])
  return _md(header, rows)


def _policy_rows(results: Results) -> list[tuple[str, str, dict[str, float], list]]:
  """The main table's rows: (host, row name, {suite: SR}, the result files pooled) for every
  checkpoint and policy of the unperturbed static results (see _pool_suites)."""
  rows_in = sorted((r for r in results.values() if _clean(r)), key=_sort_key)
  merged: dict[tuple, list] = {}
  for r in rows_in:
    c = r["config"]
    merged.setdefault((c.get("host", "-"), label(r), training_run(c), c.get("checkpoint_step")), []).append(r)
  names = _run_names(rows_in)
  return [(str(key[0]), names[id(group[0])], *_pool_suites(group)) for key, group in merged.items()]


def _by_task(groups) -> tuple[list[dict[tuple[str, str], dict[str, float]]], list[tuple[str, str]]]:
  """Per main-table row, {(suite, task): pooled counts}: episodes, successes and, where every file of
  the row has them, the per_task_progress counts; and the (suite, task) cells in suite order."""
  cells = []
  for _, _, _, group in groups:
    pooled: dict[tuple[str, str], dict[str, float]] = {}
    for r in group:
      suite = _suite_of(r)
      for t, sr in r["per_task"].items():
        n = r["per_task_episodes"].get(t, 0)  # an edited file without the count: shown as "-"
        cell = pooled.setdefault((suite, t), collections.Counter())
        cell.update({"successes": sr * n, "episodes": n})
        progress = (r.get("per_task_progress") or {}).get(t)  # its own episodes and failures
        cell.update({f"progress_{k}": v for k, v in progress.items()} if progress else {"no_progress": 1})
        if progress and "released" not in progress:  # a file from before the count: shown without it
          cell.update({"no_released": 1})
    cells.append(pooled)
  tasks = sorted({k for c in cells for k in c},
                 key=lambda k: (SUITE_ORDER.index(k[0]) if k[0] in SUITE_ORDER else len(SUITE_ORDER), k))
  return cells, tasks


def _suite_of(r: Mapping[str, Any]) -> str:
  return next(iter(r["per_suite"])) if len(r["per_suite"]) == 1 else str(r["config"].get("suite", "-"))


def _task_header(tasks, lead=("Host", "Policy")) -> list[str]:
  several = len({s for s, _ in tasks}) > 1
  return list(lead) + [f"{s}/{t}" if several else t for s, t in tasks]


def task_table(results: Results) -> str | None:
  """SR per task of every row of the main table (where a suite-level gap comes from: at base the
  refresh's 12.8 points were two of ten tasks). Tasks are named suite/task when there are several
  suites; one evaluation's episodes of a task pool with another seed's. None under two tasks."""
  groups = _policy_rows(results)
  cells, tasks = _by_task(groups)
  if len(tasks) < 2:
    return None
  rows = [[host, name] + [_pct(c[k]["successes"] / c[k]["episodes"]) if k in c and c[k]["episodes"] else "-"
                          for k in tasks] for (host, name, _, _), c in zip(groups, cells)]
  return _md(_task_header(tasks), rows)


def progress_table(results: Results) -> str | None:
  """Where each row's failures stop, per task: "failures (lifted, over the goal, let go there)",
  the failed episodes whose stage-0 object was ever off the table, ever over its target and ever
  let go over it (per_task_progress). A grasp that never happened, a drop on the way, a hover over
  the goal and a release that did not land read apart: 10 (9, 8, 1) is ten failures that carried
  the object to the goal, of which one let it go there. Files from before the released count show
  two numbers; rows or tasks without counts (older files; pushes, drawers and two-stage tasks,
  which have none) show "-"; None when no row has them. One task is enough (unlike task_table):
  the one-task studies read it too."""
  groups = _policy_rows(results)
  cells, tasks = _by_task(groups)
  def cell(c):
    if c is None or c.get("no_progress"):
      return "-"
    released = "" if c.get("no_released") else f", {c['progress_failed_released']:.0f}"
    return (f"{c['progress_failures']:.0f} ({c['progress_failed_lifted']:.0f}, "
            f"{c['progress_failed_over_goal']:.0f}{released})")
  rows = [[host, name] + [cell(c.get(k)) for k in tasks] for (host, name, _, _), c in zip(groups, cells)]
  if all(x == "-" for row in rows for x in row[2:]):
    return None
  return _md(_task_header(tasks), rows)


def _file_task_table(results: Results, add, render) -> str | None:
  """A per-task table of the main table's rows built from per-file fields: add(r, pool) folds result
  file r into pool ({(suite, task): cell}, one per row, created empty), render(cell) gives a cell's
  text ("-" where the row has none); None when no row's files gave a cell."""
  groups = _policy_rows(results)
  _, tasks = _by_task(groups)
  rows, any_cell = [], False
  for host, name, _, group in groups:
    pool: dict[tuple[str, str], Any] = {}
    for r in group:
      add(r, pool)
    any_cell |= bool(pool)
    rows.append([host, name] + [render(pool[k]) if k in pool else "-" for k in tasks])
  return _md(_task_header(tasks), rows) if any_cell else None


def timing_table(results: Results) -> str | None:
  """When each row's successes end, per task: the median control step of a success, with its 10th
  and 90th percentiles, over the row's pooled files (per_task_success_steps). A placement succeeds
  a few steps after its release, so this places the set-down on the chunk grid: at H_exec = E and
  G actions a sub-chunk, a success at step s (s actions executed) came from action s - 1, in
  sub-chunk ((s - 1) mod E) // G of its chunk. Rows or tasks without the field (files written
  before b7ac392) or without a success show "-"; a row's files that lack it add nothing to its
  cells; None when no row has it."""
  def add(r, pool):
    for t, steps in (r.get("per_task_success_steps") or {}).items():
      pool.setdefault((_suite_of(r), t), []).extend(steps)
  def render(steps):
    if not steps:
      return "-"
    p10, p50, p90 = np.percentile(steps, (10, 50, 90))
    return f"{p50:.0f} [{p10:.0f}, {p90:.0f}]"
  return _file_task_table(results, add, render)


def phase_table(results: Results) -> str | None:
  """When each row's episodes reach each phase, per task: the median step at which the object was
  first off the table, over its target, and let go over it (per_task_progress_steps), as "L/G/R"
  over the successes, then "; L/G/R" over the failures, each over the episodes that got there ("-"
  where none did). Where timing_table gives the end of a success, this places every phase of both
  outcomes on the chunk grid: a failure that lifts on time but never reaches the goal reads apart
  from one that reaches it late. One-stage place and lift tasks only (the progress tasks); rows or
  tasks without the field (files written before the thirty-eighth session) show "-"; None when no
  row has it."""
  def add(r, pool):
    outcomes = r.get("per_task_outcomes") or {}
    for t, steps in (r.get("per_task_progress_steps") or {}).items():
      won = [c == "1" for c in outcomes.get(t, "")]
      if len(won) != len(steps[PROGRESS_FIELDS[0]]):
        continue  # a file whose outcomes do not match its steps: nothing to split by
      cell = pool.setdefault((_suite_of(r), t), {True: {}, False: {}})
      for f in PROGRESS_FIELDS:
        for ok, x in zip(won, steps[f]):
          if x >= 0:
            cell[ok].setdefault(f, []).append(x)
  def med(by_flag):
    return "/".join(f"{np.median(by_flag[f]):.0f}" if by_flag.get(f) else "-" for f in PROGRESS_FIELDS)
  return _file_task_table(results, add, lambda cell: f"{med(cell[True])}; {med(cell[False])}")


def refresh_table(results: Results) -> str | None:
  """The refresh per task and execution horizon: the staircase's SR minus the same checkpoint's with
  the refresh held (the sweep's refresh group), in points, pooled over the training runs and seeds
  evaluated both ways at that horizon; the last column is over every task, with the z of the
  pooled episodes. A stale frame costs where a task's release falls in a chunk's late sub-chunk
  (experiments.events), so a task's column should move with the horizon. Results held at some
  boundaries only (the sweep's --held_boundaries) get rows of their own, "H (held S)". Both sides of
  a pair ran the same test episodes, so where every pair of a row records its episodes
  (per_task_outcomes) the last column adds the paired count: "paired +W/-L, z": the episodes only
  the refreshed side solved, those only the held side solved, and McNemar's z, which tells a
  difference of the same episodes apart from episode sampling. None without a pair."""
  pairs: dict[tuple, dict[Any, Mapping[str, Any]]] = {}  # side: True refreshed, () all held, else held
  for r in results.values():
    c = r["config"]
    if not _clean(r) or c.get("schedule") != "staircase" or sampler_diagnostic(c) or c.get("label"):
      continue
    cell = (int(c.get("h_exec") or c.get("H")), training_run(c), c.get("checkpoint_step"), c.get("suite"),
            c.get("seed"), c.get("split", "test"))
    side = True if c.get("refresh", True) is not False else tuple(c.get("held") or ())
    pairs.setdefault(cell, {})[side] = r
  by_row: dict[tuple, tuple[list, list]] = {}  # (h_exec, held) -> the paired refreshed / held results
  for cell, sides in pairs.items():
    for side, r in sides.items():
      if side is not True and True in sides:
        fresh, held = by_row.setdefault((cell[0], side), ([], []))
        fresh.append(sides[True])
        held.append(r)
  if not by_row:
    return None
  keys = sorted(by_row, key=lambda k: (k[0], len(k[1]) > 0, k[1]))
  # _by_task pools each side's results per task; both sides of every row share one task list
  cells, tasks = _by_task([(None, None, None, by_row[k][i]) for k in keys for i in (0, 1)])
  sr = lambda c: c["successes"] / c["episodes"] if c and c["episodes"] else None
  diff = lambda a, b: "-" if a is None or b is None else f"{100 * (a - b):+.1f}"
  rows = []
  for i, (h, held_at) in enumerate(keys):
    fresh, held = cells[2 * i], cells[2 * i + 1]
    total = [sum(c[x] for c in side.values()) for side in (fresh, held) for x in ("successes", "episodes")]
    z = two_proportion_z(*[int(round(x)) for x in total])
    counts = pooled_paired_counts(zip(*by_row[(h, held_at)]))
    paired = "" if counts is None else f"; paired +{counts[0]}/-{counts[1]}, z {mcnemar_z(*counts):.1f}"
    rows.append([str(h) + (f" (held {held_spec(held_at)})" if held_at else "")]
                + [diff(sr(fresh.get(k)), sr(held.get(k))) for k in tasks]
                + [f"{diff(total[0] / total[1], total[2] / total[3])} (z {z:.1f}, n {total[1]:.0f}{paired})"])
  return _md(_task_header(tasks, ["H_exec"]) + ["all tasks"], rows)


def hosts_table(results: Results) -> str | None:
  """Transfer across hosts: the main table, when results come from two or more hosts (the scripted
  expert has none: beside one host it is no transfer)."""
  hosts = {r["config"].get("host") for r in results.values() if _clean(r)} - {None}
  if len(hosts) < 2:
    return None
  return main_table(results)


def perturbation_table(results: Results) -> str | None:
  """LIBERO-Plus-like: one row per policy, one column per perturbation family, and the average."""
  perturbed = [r for r in results.values() if r["per_perturbation"]]
  names = _run_names(perturbed)
  levels = collections.defaultdict(set)
  for r in perturbed:
    levels[names[id(r)]].update(e["level"] for e in r["per_perturbation"].values())
  # One row per policy and level (named with the level where a policy has several); a cell pools the
  # tasks of every suite it was evaluated on, as mean_sr does within one file.
  tasks: dict[str, dict[str, dict[str, float]]] = {}
  for r in perturbed:
    name = names[id(r)]
    for family, entry in r["per_perturbation"].items():
      row = name if len(levels[name]) == 1 else f"{name}, level {entry['level']:g}"
      suite = r["config"].get("suite")
      tasks.setdefault(row, {}).setdefault(family, {}).update(
          {(suite, t): sr for t, sr in r["per_task"].items()})
  cells = {row: {f: float(np.mean(list(v.values()))) for f, v in fam.items()} for row, fam in tasks.items()}
  if not cells:
    return None
  families = [f for f in FAMILY_ORDER if any(f in v for v in cells.values())]
  extra = [f for f in EXTRA_FAMILIES if any(f in v for v in cells.values())]
  header = (["Method"] + [FAMILY_TITLES.get(f, f) for f in families] + (["Avg."] if families else [])
            + [f"{FAMILY_TITLES.get(f, f)} (not LIBERO-Plus)" for f in extra])
  rows = []
  for name in sorted(cells):
    v = cells[name]
    avg = [_pct(np.mean([v[f] for f in families]) if all(f in v for f in families) else None)]
    rows.append([name] + [_pct(v.get(f)) for f in families] + (avg if families else [])
                + [_pct(v.get(f)) for f in extra])
  return _md(header, rows)


def speed_table(results: Results) -> str | None:
  """Speed ladder: act/s, speed-up over vanilla H_exec=10 (when present) and TTFA, per policy."""
  seen: dict[str, Mapping[str, Any]] = {}
  for r in sorted(results.values(), key=_sort_key):
    if r["actions_per_second"] is not None:
      seen.setdefault(label(r), r)
  if not seen:
    return None
  base = next((r["actions_per_second"] for r in seen.values()
               if r["config"].get("schedule") == "vanilla" and r["config"].get("h_exec") == 10), None)
  rows = []
  for name, r in seen.items():
    speedup = "-" if not base else f"{r['actions_per_second'] / base:.2f}x"
    rows.append([name, _num(r["actions_per_second"]), speedup, _num(r["ttfa_ms"]),
                 str(r.get("speed", {}).get("device", "-"))])
  return _md(["Method", "Action/s", "Speedup", "TTFA (ms)", "Device"], rows)


def dynamic_table(results: Results) -> str | None:
  """Dynamic (turntable) tasks: SR per task and the macro-average, per policy."""
  dyn = sorted((r for r in results.values() if r["config"].get("dynamic")), key=_sort_key)
  if not dyn:
    return None
  tasks = sorted({t for r in dyn for t in r["per_task"]})
  names = _run_names(dyn)
  rows = [[names[id(r)]] + [_pct(r["per_task"].get(t)) for t in tasks] + [_pct(r["mean_sr"])] for r in dyn]
  return _md(["Policy"] + tasks + ["Avg."], rows)


def latency_line_name(r: Mapping[str, Any]) -> str:
  """vanilla(10), async_vanilla(H-d), rtc(10), staircase: a policy's name with its call period
  where it has one (async/RTC default to H - d, which moves with the delay: one line for all)."""
  c, lat = r["config"], r.get("latency", {})
  sched, h = c.get("schedule", "?"), c.get("h_exec")
  steps = "" if paper_steps(c) else f" x{euler_steps(c)}"
  if sched == "vanilla" and h is not None:
    return f"vanilla({h}){steps}"
  if sched in ("async_vanilla", "rtc") and h is not None:
    default = c.get("H") is not None and h == c["H"] - int(lat.get("d_plan") or 0)
    return f"{sched}({'H-d' if default else h}){steps}"
  return sched


_LATENCY_ORDER = {"vanilla": 0, "async_vanilla": 1, "rtc": 2, "staircase": 3, "gated": 4}


def _spec_order(spec: str):
  """none, measured, then by plan and refresh milliseconds (100 after 20, 300/60 before 300/100),
  a rounding after the plain setting; a spec --latency would refuse goes last."""
  try:
    kind, ms = parse_latency(spec.split(" ")[0])
  except ValueError:
    kind, ms = "?", (math.inf, math.inf)
  return (kind != "none", kind != "measured", ms or (), spec)


def _steps(d, sub) -> str:
  return f"{d}+{sub}s" if sub else f"{d}"


def latency_table(results: Results) -> str | None:
  """SR per policy (columns: each latency setting) for every scene and turntable speed evaluated
  under a latency model, then the delays each setting meant, in control steps."""
  rows_in = [r for r in results.values() if "latency" in r and not r["config"].get("perturbation")]
  if not rows_in:
    return None
  scene = lambda r: ("dynamic, %g deg/s" % r["latency"].get("turntable_speed_deg_s")
                     if r["config"].get("dynamic") else "static")
  specs = sorted({latency_spec(r) for r in rows_in}, key=_spec_order)
  cells: dict[tuple[str, str], dict[str, Mapping[str, Any]]] = {}
  for r in rows_in:
    cells.setdefault((scene(r), latency_line_name(r)), {})[latency_spec(r)] = r
  order = lambda k: (k[0], _LATENCY_ORDER.get(k[1].split("(")[0], 9), k[1])
  rows, delays = [], []
  for key in sorted(cells, key=order):
    row = [key[0], key[1]]
    for v in specs:
      r = cells[key].get(v)
      row.append("-" if r is None else "%s [%s, %s]" % (_pct(r["mean_sr"]), *map(_pct, r["mean_sr_ci"])))
      if r is not None:
        lat = r["latency"]
        delays.append([key[0], key[1], v, _num(lat.get("plan_ms"), "{:.2f}"),
                       _num(lat.get("refresh_ms"), "{:.2f}"),
                       "/".join(_steps(lat.get(f"d_{k}"), lat.get(f"d_{k}_substeps")) for k in ("plan", "refresh")),
                       _num(lat.get("mean_held_steps")), str(lat.get("execution", "-"))])
    rows.append(row)
  out = _md(["Scene", "Policy"] + [f"SR @ {v}" for v in specs], rows)
  out += ("\nDelays (plan / refresh latency in ms, and in control steps at "
          f"{rows_in[0]['latency'].get('control_hz', '?')} Hz, +Ns: N physics substeps more, which "
          "the step the action lands in runs with the previous command; held: control steps per "
          "episode the robot waited):\n\n")
  out += _md(["Scene", "Policy", "Latency", "Plan ms", "Refresh ms", "Delay steps", "Held steps",
              "During a call"], delays)
  return out


def _plot_latency_axis(results: Results, path: str, xkey: str, xlabel: str, other: str, fmt: str) -> bool:
  """SR against one latency-model quantity, a line per (policy, value of `other`), files at the
  same point pooled, with Wilson 95% intervals."""
  lines: dict[tuple[str, Any], dict[float, tuple[int, int]]] = {}
  for r in results.values():
    x = (r.get("latency") or {}).get(xkey)
    if x is None or r["config"].get("perturbation"):
      continue
    rounding = r["latency"].get("rounding") or "round"  # a line per rounding: never pooled
    name = latency_line_name(r) + ("" if rounding == "round" else f" ({rounding})")
    line = lines.setdefault((name, r["latency"].get(other)), {})
    s, e = line.get(x, (0, 0))
    line[x] = (s + r["successes"], e + r["episodes"])
  if not lines:
    return False
  plt = _plt()
  fig, ax = plt.subplots(figsize=(5, 3.5))
  for (sched, value), pts in sorted(lines.items(), key=lambda kv: (kv[0][0], str(kv[0][1]))):
    xs = sorted(pts)
    sr = [pts[x][0] / pts[x][1] for x in xs]
    ci = [wilson_interval(*pts[x]) for x in xs]
    ax.errorbar(xs, sr, yerr=[[p - c[0] for p, c in zip(sr, ci)], [c[1] - p for p, c in zip(sr, ci)]],
                marker="o", capsize=3,
                label=sched if value is None else f"{sched}, {fmt.format(round(value, 1))}")
  ax.set_xlabel(xlabel)
  ax.set_ylabel("success rate")
  ax.set_ylim(-0.02, 1.02)
  ax.legend(fontsize=8)
  ax.grid(alpha=0.3)
  _save(fig, path)
  return True


def plot_sr_vs_latency(results: Results, path: str) -> bool:
  """SR against the plan latency (ms), a line per policy and turntable speed."""
  return _plot_latency_axis(results, path, "plan_ms", "plan latency (ms)", "turntable_speed_deg_s",
                            "{:g} deg/s")


def plot_sr_vs_turntable_speed(results: Results, path: str) -> bool:
  """SR against the turntable speed (deg/s), a line per policy and plan latency."""
  return _plot_latency_axis(results, path, "turntable_speed_deg_s", "turntable speed (deg/s)",
                            "plan_ms", "{:g} ms")


def _plt():
  import matplotlib  # pylint: disable=g-import-not-at-top
  matplotlib.use("Agg")
  import matplotlib.pyplot as plt  # pylint: disable=g-import-not-at-top
  return plt


def _save(fig, path: str) -> None:
  def write(f):
    fig.savefig(f, format="png", dpi=120, bbox_inches="tight")
  atomic_write(path, write)
  _plt().close(fig)


def plot_sr_vs_speed(results: Results, path: str) -> bool:
  """The teaser: SR against executed actions per second, one point per unperturbed policy."""
  pts = [(r["actions_per_second"], 100 * r["mean_sr"], label(r)) for r in results.values()
         if _clean(r) and r["actions_per_second"] is not None]
  if not pts:
    return False
  plt = _plt()
  fig, ax = plt.subplots(figsize=(5, 3.5))
  for x, y, name in pts:
    ax.scatter([x], [y], marker="*" if "Staircase" in name else "o", s=80)
    ax.annotate(name, (x, y), fontsize=7, xytext=(3, 3), textcoords="offset points")
  ax.set_xlabel("executed actions per second")
  ax.set_ylabel("success rate (%)")
  ax.grid(alpha=0.3)
  _save(fig, path)
  return True


def plot_sr_vs_h_exec(results: Results, path: str) -> bool:
  """SR against the execution horizon: one line per policy (its label without the horizon),
  episodes pooled over the runs of each point (seeds), vanilla and staircase alike."""
  pooled: dict[str, dict[int, list[int]]] = {}
  horizon = lambda c: c.get("h_exec") or (c.get("H") if c.get("schedule") == "staircase" else None)
  rs = [r for r in results.values()
        if _clean(r) and r["config"].get("schedule") in ("vanilla", "staircase") and horizon(r["config"])
        and r["config"].get("split", "test") == "test"]
  family_of = lambda r: re.sub(r"\s*H_exec=\d+,?", "", label(r)).replace(", (", " (").strip(", ")
  # Runs that seeds do not tell apart (two recipes of one seed) keep a line each; seeds pool.
  names = _run_names(rs, key=family_of)
  for r in rs:
    h = horizon(r["config"])
    family = re.sub(r", seed \d+$", "", names[id(r)])
    cell = pooled.setdefault(family, {}).setdefault(int(h), [0, 0])
    cell[0] += int(r["successes"])
    cell[1] += int(r["episodes"])
  if sum(len(v) for v in pooled.values()) < 2:
    return False
  plt = _plt()
  fig, ax = plt.subplots(figsize=(7.5 if len(pooled) > 4 else 4.5, 3.4))
  for family, cells in sorted(pooled.items()):
    hs = sorted(cells)
    style = "s-" if family.startswith("Staircase") else "o-"
    ax.plot(hs, [100.0 * cells[h][0] / cells[h][1] for h in hs], style, ms=4, label=family)
  ax.set_xlabel("H_exec")
  ax.set_ylabel("success rate (%)")
  if len(pooled) > 4:
    ax.legend(fontsize=6, loc="center left", bbox_to_anchor=(1.02, 0.5))
  else:
    ax.legend(fontsize=8)
  ax.grid(alpha=0.3)
  _save(fig, path)
  return True


def gate_points(results: Results) -> tuple[list[tuple[str, float, float, int]], bool]:
  """The gate curve's points [(gate, x, SR %, runs)] and whether x is the bench's act/s.

  One point per gate setting (gate_name): the runs that share it (training seeds of one recipe)
  pool their episodes for SR and average x, so several seeds give one curve, not a zigzag through
  every run's points. Without the bench's act/s (a sweep run with --nobench) x is the closed
  loop's own actions per backbone call, the cost the gate trades against success.
  """
  gated = [r for r in results.values() if r["config"].get("schedule") == "gated" and _clean(r)]
  speed = bool(gated) and all(r["actions_per_second"] is not None for r in gated)
  by_gate = collections.defaultdict(list)
  for r in gated:
    x = r["actions_per_second"] if speed else r["counters"].get("actions_per_backbone_call")
    if x is not None:
      by_gate[gate_name(r["config"])].append((x, r["successes"], r["episodes"]))
  pts = [(g, float(np.mean([x for x, _, _ in v])), 100.0 * sum(k for _, k, _ in v) / max(1, sum(n for _, _, n in v)),
          len(v)) for g, v in by_gate.items()]
  return pts, speed


def plot_gate(results: Results, path: str) -> bool:
  """The gate curve: SR against act/s (or actions per backbone call) for fixed commit-X and
  percentile gates pX, one point per gate (gate_points)."""
  pts, speed = gate_points(results)
  if len(pts) < 2:
    return False
  plt = _plt()
  fig, ax = plt.subplots(figsize=(4.5, 3.2))
  for kind, marker in (("commit", "s-"), ("p", "o-")):
    sel = sorted((x, y, g) for g, x, y, _ in pts if g.startswith(kind))
    if sel:
      ax.plot([s[0] for s in sel], [s[1] for s in sel], marker, label="commit-X" if kind == "commit" else "pX")
      for x, y, g in sel:
        ax.annotate(g, (x, y), fontsize=7, xytext=(3, 3), textcoords="offset points")
  runs = max(n for *_, n in pts)
  ax.set_xlabel("executed actions per second" if speed else "executed actions per backbone call")
  ax.set_ylabel("success rate (%)" + (f", {runs} runs pooled" if runs > 1 else ""))
  ax.legend(fontsize=8)
  ax.grid(alpha=0.3)
  _save(fig, path)
  return True


def _full_chunk_staircase(c: Mapping[str, Any]) -> bool:
  """Algorithm 1 over whole chunks: no shorter H_exec, no held refresh or other diagnostic."""
  return (c.get("schedule") == "staircase" and (c.get("h_exec") or c.get("H")) == c.get("H")
          and c.get("refresh", True) is not False and not sampler_diagnostic(c))


def plot_k_by_g(results: Results, path: str) -> bool:
  """Two panels: SR against K at G=10 and against G at K=5 (H = K x G) for staircase results."""
  st = [r for r in results.values() if _clean(r) and _full_chunk_staircase(r["config"])]
  by_k = sorted((r["config"]["K"], 100 * r["mean_sr"]) for r in st if r["config"].get("G") == 10)
  by_g = sorted((r["config"]["G"], 100 * r["mean_sr"]) for r in st if r["config"].get("K") == 5)
  if len({k for k, _ in by_k}) < 2 and len({g for g, _ in by_g}) < 2:  # a grid needs two settings
    return False
  plt = _plt()
  fig, axes = plt.subplots(1, 2, figsize=(7, 3), sharey=True)
  for ax, pts, name in ((axes[0], by_k, "K (G = 10)"), (axes[1], by_g, "G (K = 5)")):
    if pts:
      ax.plot([p[0] for p in pts], [p[1] for p in pts], "o-")
    ax.set_xlabel(name)
    ax.grid(alpha=0.3)
  axes[0].set_ylabel("success rate (%)")
  _save(fig, path)
  return True


def runs_by_policy(results: Results) -> dict[tuple, list[Mapping[str, Any]]]:
  """Clean results of one policy trained more than once: {(host, preset, tasks, label): [result]}.

  A training run is a workdir and its run id (results.training_run); a run evaluated twice keeps its
  larger evaluation. The key holds the
  task names, so that studies on different task sets never share a row. Policies trained once are
  left out, and so are policies with two workdirs of one training seed (e.g. 2000 and 4000 steps
  of one recipe): they differ in more than the seed.
  """
  groups: dict[tuple, dict[str, Mapping[str, Any]]] = {}
  for r in results.values():
    if not _clean(r):
      continue
    c = r["config"]
    key = (c.get("host", "-"), c.get("preset", "-"), tuple(sorted(r["per_task"])), label(r))
    runs = groups.setdefault(key, {})
    run = training_run(c)
    if run not in runs or r["episodes"] > runs[run]["episodes"]:
      runs[run] = r
  def replicates(runs) -> bool:  # two runs of one training seed are two recipes, not seed noise
    seeds = [r["config"].get("train_seed") for r in runs]
    known = [x for x in seeds if x is not None]
    return len(runs) >= 2 and len(set(known)) == len(known)
  return {k: sorted(v.values(), key=lambda r: str(r["config"].get("workdir")))
          for k, v in sorted(groups.items()) if replicates(list(v.values()))}


def seeds_table(results: Results) -> str | None:
  """Seed variance: per policy, each training run's SR, their mean and spread, and the spread that
  the evaluation episodes alone would give (binomial), to tell training noise from sampling noise."""
  groups = runs_by_policy(results)
  if not groups:
    return None
  header = ["Host", "Preset", "Tasks", "Policy", "Runs (train seed: SR)", "Mean", "SD over runs",
            "SD from episodes", "Pooled [95% CI]"]
  rows = []
  for (host, preset, tasks, name), runs in groups.items():
    srs = np.array([100.0 * r["mean_sr"] for r in runs])
    binom = np.mean([100.0 * np.sqrt(r["mean_sr"] * (1 - r["mean_sr"]) / r["episodes"]) for r in runs])
    s, n = sum(r["successes"] for r in runs), sum(r["episodes"] for r in runs)
    lo, hi = wilson_interval(s, n)
    each = ", ".join(f"{r['config'].get('train_seed', '?')}: {100 * r['mean_sr']:.0f}" for r in runs)
    rows.append([str(host), str(preset), str(len(tasks)), name, each, f"{srs.mean():.1f}",
                 f"{srs.std(ddof=1):.1f}", f"{binom:.1f}", f"{100 * s / n:.1f} [{_pct(lo)}, {_pct(hi)}]"])
  return _md(header, rows)


def plot_sr_by_seed(results: Results, path: str) -> bool:
  """One column per policy trained more than once: each run's SR as a dot, the mean as a bar."""
  groups = runs_by_policy(results)
  if not groups:
    return False
  plt = _plt()
  fig, ax = plt.subplots(figsize=(1.2 + 1.1 * len(groups), 3.6))
  for i, ((host, _, _, name), runs) in enumerate(groups.items()):
    srs = [100.0 * r["mean_sr"] for r in runs]
    # Side by side, so that two runs with the same SR stay two dots.
    ax.scatter(i + 0.08 * (np.arange(len(srs)) - (len(srs) - 1) / 2), srs, color=f"C{i % 10}", zorder=3)
    ax.hlines(np.mean(srs), i - 0.3, i + 0.3, color=f"C{i % 10}")
  ax.set_xticks(range(len(groups)))
  # Long policy names wrap in their column instead of running into the next one.
  ax.set_xticklabels([f"{k[0]}\n" + textwrap.fill(k[3], 16) for k in groups], fontsize=6)
  ax.set_ylabel("success rate (%)")
  ax.set_title("one dot per training seed", fontsize=8)
  ax.grid(alpha=0.3, axis="y")
  _save(fig, path)
  return True


TABLES = (("Main comparison", main_table), ("Per task (the main comparison's rows)", task_table),
          ("Where failures stop (per task: failures (lifted, over the goal, let go there))", progress_table),
          ("When successes end (per task: median control step of a success [p10, p90])", timing_table),
          ("When the phases happen (per task: median step of the first lift / over the goal / let go "
           "there, successes; failures)", phase_table),
          ("The refresh per task and horizon (points: refreshed minus held)", refresh_table),
          ("Hosts", hosts_table),
          ("Perturbations (LIBERO-Plus categories)", perturbation_table),
          ("Speed ladder", speed_table), ("Dynamic tasks", dynamic_table),
          ("Latency (the world moves while the policy computes)", latency_table),
          ("Seed variance (policies trained more than once)", seeds_table))
PLOTS = (("sr_vs_speed.png", plot_sr_vs_speed), ("sr_vs_h_exec.png", plot_sr_vs_h_exec),
         ("gate_curve.png", plot_gate), ("k_by_g.png", plot_k_by_g),
         ("sr_vs_latency.png", plot_sr_vs_latency), ("sr_vs_turntable_speed.png", plot_sr_vs_turntable_speed),
         ("sr_by_seed.png", plot_sr_by_seed))


def write_report(results: Results, out_dir: str) -> dict[str, list[str]]:
  """Writes out_dir/report.md and the PNG plots; returns {"written": [...], "skipped": [...]}."""
  os.makedirs(out_dir, exist_ok=True)
  written, skipped = [], []
  parts = [f"# Results\n\nFrom {len(results)} result file(s). Success rates in %, "
           "95% Wilson intervals on pooled episodes.\n"]
  for title, fn in TABLES:
    table = fn(results)
    if table is None:
      skipped.append(title)
      parts.append(f"## {title}\n\n_Skipped: no result files with the inputs for this table._\n")
    else:
      parts.append(f"## {title}\n\n{table}")
  parts.append("## Plots\n")
  for name, fn in PLOTS:
    if fn(results, os.path.join(out_dir, name)):
      written.append(name)
      parts.append(f"![{name}]({name})\n")
    else:
      skipped.append(name)
      parts.append(f"_Skipped {name}: its inputs are absent._\n")
  md = "\n".join(parts)
  atomic_write(os.path.join(out_dir, "report.md"), lambda f: f.write(md.encode()))
  written.insert(0, "report.md")
  return {"written": written, "skipped": skipped}
