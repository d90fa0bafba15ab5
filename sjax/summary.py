"""The reproduction study's verdicts: each paper claim, our number, the paper's, and whether it holds.

  summary = build_summary(results)   # {key: {ours, paper, holds, claim, n, ci, source}}
  summary = build_summary(base_study, cpu_study)   # several studies, in order of preference

`results` maps result-file names to loaded result dicts (sjax/results.load_dir). With several
studies, each claim group (libero_*, plus_*, dynamic_*) is answered by one study only: the first
that measured all three of the group's policies (else the first that measured any), so that no
ordering compares two different models. Every "ours" comes from those files; the paper's numbers are the constants below (LaWAM host, paper Tables 1, 2 and the
real-robot dynamic table). Keys (percent success, mean over the suites that all three policies of
the group were evaluated on; one result per suite, the one with the most episodes):

  libero_vanilla10, libero_vanilla50, libero_staircase50   static tasks, no perturbation, no latency
  plus_vanilla10, plus_vanilla50, plus_staircase50         mean over the perturbation families
                                                           that all three were evaluated on
  dynamic_vanilla20, dynamic_vanilla50, dynamic_staircase50  turntable tasks, under measured latency
                                                           when such results exist, else without

These nine are the LaWAM host's claims: results of other hosts (config["host"]) never answer them.
The paper's mechanism claim (Sec. 3.3: the refresh "is what allows the staircase schedule to maintain
action quality over a long execution horizon"; it gives no ablation number) has one key:

  refresh_staircase50   ours = the staircase's SR minus the same checkpoints' SR with the refresh
                        held (make_schedule(refresh=False)), in points, pooled over every static
                        LaWAM checkpoint and suite evaluated both ways in the first study that has
                        such pairs (so with the static claims' study first, the same model); holds
                        when the gain is significant, partly when it is positive but not. Where
                        every pair records its episodes (per_task_outcomes) the entry adds
                        paired {won, lost, z}: the episodes only one side solved, and McNemar's z
                        (the verdict keeps the unpaired test, as for files without them)
The transfer claim (paper Table "hosts") has one key per host, its own study chosen the same way:

  hosts_lawam, hosts_pi05, hosts_flower   ours = the staircase's gain over vanilla(50) on static
                                          tasks, in points (unit "points"), with each policy's
                                          number beside it; holds when the staircase beats
                                          vanilla(50) and matches or beats vanilla(10)

The convergence claim (paper Sec. "Training efficiency": at batch 4 the streaming objective reaches
72.5 after 10k steps against vanilla's 32.2 after 25k; 14.3 points apart at batch 64) has one key
per batch size of an experiments.convergence sr.json (convergence_claims):

  convergence_b4, convergence_b16, ...   ours = the staircase's SR at H_exec = H minus vanilla(50)'s
                                         at the last milestone all three policies reached (equal
                                         steps), in points; holds when it beats vanilla(50) and
                                         vanilla(10) there (significantly: the paper's gap is ~40
                                         points), null when either vanilla horizon is missing

The paper's 40.3 compares unequal steps (10k against 25k), ours equal ones: a stricter test of the
same ordering.

The speed half of the transfer claim (paper Table "hosts": the staircase's act/s over vanilla
H_exec=10's, 2.74x-3.62x, and its TTFA cut, 37.9-40.7%) has one key per host, from
experiments.bench JSON files (speed_claims):

  speed_lawam, speed_pi05, speed_flower   ours = staircase act/s / vanilla(10) act/s (unit "x"), with
                                          ttfa_cut (percent) beside it; both schedules from one file
                                          (one process, one card) and one rung, vanilla at the paper's
                                          K Euler steps; holds when the ratio and the cut both reach
                                          the paper's, partly when both point its way, else false

Replicates: a study wrapped in `Replicates` holds several trainings of one recipe (the same
pipeline run again on other leases: same seed and data, different GPU nondeterminism). Each cell
then pools one result per training run (config train_run_id), so a key's number is the mean over
its suites of the mean over the runs, and its successes and episodes add up over them. Results
pooled in a cell must agree on the recipe (RECIPE_FIELDS), else ValueError names the field. The
runs are evaluated on the same test episodes, so the z-test over the pooled episodes counts the
training noise fully but the episode sampling more than once: it overstates significance somewhat.

A claim is an ordering the paper reports, tested with a two-sided two-proportion z-test at 5% on
the pooled episodes: "holds" is true when every ordering the key's claim makes is significant in
the paper's direction, "partly" when some are (or all point the paper's way without significance),
false when none do, and null when a number it needs was not measured.
"""

from __future__ import annotations

from typing import Any, Mapping

from envs.perturb import LIBERO_PLUS_FAMILIES
from sjax.results import (euler_steps, latency_spec, mcnemar_z, other_objective, paper_steps, pooled_paired_counts,
                          sampler_diagnostic, training_run, two_proportion_z, wilson_interval)

PAPER = {
    "libero_vanilla10": 95.2, "libero_vanilla50": 82.4, "libero_staircase50": 97.7,
    "plus_vanilla10": 87.2, "plus_vanilla50": 70.6, "plus_staircase50": 87.9,
    "dynamic_vanilla20": 10.8, "dynamic_vanilla50": 25.8, "dynamic_staircase50": 44.2,
}
# The staircase's SR gain over vanilla at H_exec=50, points (paper Sec. "Transferability").
PAPER_HOSTS = {"hosts_lawam": 15.25, "hosts_pi05": 30.15, "hosts_flower": 14.05}
# Streaming minus vanilla, points, at the paper's two quoted batch sizes (Sec. "Training efficiency").
PAPER_CONVERGENCE = {"convergence_b4": 40.3, "convergence_b64": 14.3}
# (act/s ratio over vanilla(10), TTFA cut in %) from the paper's Table "hosts" (eager, one card).
PAPER_SPEED = {"speed_lawam": (292.7 / 80.9, 100 * (1 - 73.3 / 123.6)),
               "speed_pi05": (243.2 / 75.7, 100 * (1 - 80.6 / 132.2)),
               "speed_flower": (234.3 / 85.5, 100 * (1 - 72.7 / 117.0))}
_Z95 = 1.959964  # two-sided 5%


def _horizon_claims(prefix: str, where: str) -> dict[str, tuple[list[tuple[str, str]], str]]:
  """The static claims (LIBERO, LIBERO-Plus): vanilla(10) > vanilla(50); the staircase beats
  vanilla(50) and matches or beats vanilla(10)."""
  v10, v50, st = f"{prefix}_vanilla10", f"{prefix}_vanilla50", f"{prefix}_staircase50"
  return {v10: ([(v10, v50)], f"{where}replanning every 10 actions beats executing 50 open loop"),
          v50: ([(v10, v50)], f"{where}executing 50 actions open loop loses against replanning every 10"),
          st: ([(st, v50), (st, v10)],
               f"{where}the staircase at H_exec=50 beats vanilla at 50 and matches or beats vanilla at 10")}


# key -> ([(better, worse), ...], claim): the orderings each key's claim asserts.
CLAIMS = {
    **_horizon_claims("libero", ""),
    **_horizon_claims("plus", "under perturbations, "),
    "dynamic_vanilla20": ([("dynamic_vanilla50", "dynamic_vanilla20")],
                          "in a moving scene under latency, replanning every 20 does worse than every 50"),
    "dynamic_vanilla50": ([("dynamic_staircase50", "dynamic_vanilla50")],
                          "in a moving scene under latency, vanilla at 50 does worse than the staircase"),
    "dynamic_staircase50": ([("dynamic_staircase50", "dynamic_vanilla20"), ("dynamic_staircase50", "dynamic_vanilla50")],
                            "in a moving scene under latency, the staircase beats vanilla at 20 and at 50"),
}
KEYS = tuple(PAPER)
HOST_KEYS = tuple(PAPER_HOSTS)
# "Matches or beats": the comparison with vanilla(10) holds unless the staircase is significantly worse.
_MATCH = {(f"{p}_staircase50", f"{p}_vanilla10") for p in ("libero", "plus")}


class Replicates(dict):
  """A study (result name -> result) of replicate trainings of one recipe: its cells pool one
  result per training run instead of taking one result (module docstring)."""


# What replicate results of one cell must share: they differ only in the training run's noise.
RECIPE_FIELDS = ("host", "preset", "objective", "checkpoint_step", "train_seed", "schedule", "h_exec",
                 "n_steps", "K", "G", "H", "suite", "perturbation", "level", "dynamic", "seed", "split",
                 "max_steps", "episodes_per_task")


def _policy(r: Mapping[str, Any]) -> str | None:
  """vanilla10 / vanilla20 / vanilla50 / staircase50 for the plain schedules, else None (the refresh
  ablation and diagnostic, scaled starting noise, a schedule on the other objective's checkpoint,
  and vanilla with Euler steps other than the paper's K or the 10 that
  this project used until the twelfth session, are no plain schedule)."""
  c = r["config"]
  if c.get("refresh") is False or sampler_diagnostic(c):
    return None
  if other_objective(c):
    return None  # a schedule run on the other objective's checkpoint (e.g. Algorithm 1 on vanilla)
  if (c.get("schedule") == "vanilla" and c.get("h_exec") in (10, 20, 50)
      and (paper_steps(c) or euler_steps(c) == 10)):
    return f"vanilla{c['h_exec']}"
  if c.get("schedule") == "staircase" and (c.get("h_exec") or c.get("H")) == 50:
    return "staircase50"
  return None


def _host(r: Mapping[str, Any]) -> str:
  return r["config"].get("host") or "lawam"  # results from before hosts were recorded are lawam's


def _select(results: Mapping[str, Mapping[str, Any]]) -> dict[str, list[tuple[str, Mapping]]]:
  """Candidate (file name, result) pairs for each key (LaWAM-host results only)."""
  out: dict[str, list] = {k: [] for k in KEYS}
  for name, r in sorted(results.items()):
    policy, c = _policy(r), r["config"]
    if _host(r) != "lawam":
      continue
    if policy is None or not (c.get("dynamic") or c.get("perturbation") or latency_spec(r) == "none"):
      continue  # a static evaluation under latency answers none of the claims
    if c.get("perturbation") and c["perturbation"] not in LIBERO_PLUS_FAMILIES:
      continue  # our own families (displace) answer none of the paper's claims
    prefix = "dynamic" if c.get("dynamic") else ("plus" if c.get("perturbation") else "libero")
    if f"{prefix}_{policy}" in out:  # e.g. libero_vanilla20 is no claim
      out[f"{prefix}_{policy}"].append((name, r))
  return out


def _cell(r: Mapping[str, Any]) -> str:
  """What a key averages over: the perturbation family (plus_*) or the suite (libero_*, dynamic_*)."""
  c = r["config"]
  return str(c.get("perturbation") or c.get("suite"))


def _latency_preferred(cands):
  """Dynamic keys: results under measured latency where they exist, else without latency."""
  measured = [c for c in cands if latency_spec(c[1]) == "measured"]
  return measured or [c for c in cands if latency_spec(c[1]) == "none"] or cands


PROTOCOL_LEVEL = 2  # the perturbation level of our LIBERO-Plus protocol (experiments.eval's default)


def _rank(r):
  c = r["config"]
  at_level = not c.get("perturbation") or c.get("level") == PROTOCOL_LEVEL
  return (at_level, paper_steps(c), r["episodes"])  # the paper's K Euler steps first


def _one_per_cell(cands: list[tuple[str, Mapping]], pool: bool = False) -> list[tuple[str, Mapping]]:
  """One result per suite or family (a perturbation at the protocol's level first, then vanilla with
  the paper's Euler steps, then the one with the most episodes), in cell order. pool (a Replicates
  study): one per cell and training run, the runs' results of the cell's best kind."""
  by_cell: dict[Any, tuple[str, Mapping]] = {}
  for c in cands:
    cell = (_cell(c[1]), training_run(c[1]["config"]) if pool else None)
    if cell not in by_cell or _rank(c[1]) > _rank(by_cell[cell][1]):
      by_cell[cell] = c
  out = [v for k, v in sorted(by_cell.items(), key=lambda kv: (kv[0][0], kv[1][0]))]  # cell, name
  if pool:
    best = {}
    for n, r in out:
      best[_cell(r)] = max(best.get(_cell(r), _rank(r)[:2]), _rank(r)[:2])
    out = [(n, r) for n, r in out if _rank(r)[:2] == best[_cell(r)]]
    _check_recipe(out)
  return out


def _check_recipe(cands: list[tuple[str, Mapping]]) -> None:
  """Replicates pooled in one cell must come from one recipe (RECIPE_FIELDS)."""
  first: dict[str, tuple[str, Mapping]] = {}
  for name, r in cands:
    ref = first.setdefault(_cell(r), (name, r))
    for f in RECIPE_FIELDS:
      a, b = ref[1]["config"].get(f), r["config"].get(f)
      if a != b:
        raise ValueError(f"replicates differ in config[{f!r}]: {a!r} in {ref[0]}, {b!r} in {name}; "
                         "pool only reruns of one recipe")


def _number(key: str, cands: list[tuple[str, Mapping]], by_cell: bool = False) -> dict[str, Any] | None:
  """Our number for a key: the mean over the chosen results of their per-suite SR, with their
  successes and episodes pooled. by_cell (results chosen by _one_per_cell, one per suite or family,
  or one per cell and run in a Replicates study): the mean over cells of the mean over each cell's
  runs, the same as over the results when every cell has one."""
  if not cands:
    return None
  successes = sum(int(c[1]["successes"]) for c in cands)
  episodes = sum(int(c[1]["episodes"]) for c in cands)
  # The mean over suites (then over families) of the per-suite SR, as the paper's tables average;
  # in a cell with several replicate runs, first the mean over them.
  cells: dict[Any, list[float]] = {}
  for i, c in enumerate(cands):
    cells.setdefault(_cell(c[1]) if by_cell else i, []).append(_suite_mean(c[1]))
  ours = 100.0 * sum(sum(v) / len(v) for v in cells.values()) / len(cells)
  lo, hi = wilson_interval(successes, episodes)
  # Which weights answered (a verdict between a 2000-step and a 5000-step model should say so).
  steps = sorted({(c[1]["config"].get("preset"), c[1]["config"].get("objective"),
                   c[1]["config"].get("checkpoint_step")) for c in cands}, key=str)
  runs = max(len(v) for v in cells.values())
  out = {"ours": round(ours, 2), "successes": successes, "n": episodes,
         "ci": [round(100 * lo, 2), round(100 * hi, 2)],
         "latency": latency_spec(cands[0][1]), "source": [c[0] for c in cands],
         "checkpoints": [{"preset": p, "objective": o, "step": st} for p, o, st in steps]}
  if all(c[1]["config"].get("schedule") == "vanilla" for c in cands):
    out["n_steps"] = sorted({euler_steps(c[1]["config"]) for c in cands})  # Euler steps a chunk
  if runs > 1:
    out["runs"] = runs  # replicate trainings pooled per cell
  return out


def _suite_mean(r: Mapping[str, Any]) -> float:
  per_suite = r.get("per_suite") or {"all": r["mean_sr"]}
  return sum(float(v) for v in per_suite.values()) / len(per_suite)


def _verdict(pairs, numbers, match=_MATCH) -> str | bool | None:
  outcomes = []
  for better, worse in pairs:
    a, b = numbers.get(better), numbers.get(worse)
    if a is None or b is None:
      return None
    z = two_proportion_z(a["successes"], a["n"], b["successes"], b["n"])
    if (better, worse) in match:
      outcomes.append("yes" if z > -_Z95 else "no")  # not significantly worse
    else:
      outcomes.append("yes" if z > _Z95 else ("lean" if z > 0 else "no"))
  if all(o == "yes" for o in outcomes):
    return True
  if all(o == "no" for o in outcomes):
    return False
  return "partly"


def _group(key: str) -> str:
  return key.split("_", 1)[0]


def _answer(per_study: list[dict[str, list]], keys, prefer=lambda key, cands: cands,
            pools=None) -> dict[str, list]:
  """The candidates that answer one claim group: from the first study that measured all of its
  keys (else the first that measured any), one result per suite or family (after `prefer`; per
  training run too where pools[i], a Replicates study), and only the suites or families that every
  key of the group was evaluated on."""
  pools = pools or [False] * len(per_study)
  i = next((i for i, sel in enumerate(per_study) if all(sel[k] for k in keys)),
           next((i for i, sel in enumerate(per_study) if any(sel[k] for k in keys)), 0))
  chosen = per_study[i]
  picked = {k: _one_per_cell(prefer(k, chosen[k]), pools[i]) for k in keys}
  cells = [{_cell(r) for _, r in c} for c in picked.values() if c]
  common = set.intersection(*cells) if cells else set()
  return {k: [(n, r) for n, r in c if _cell(r) in common] for k, c in picked.items()}


def build_summary(*studies: Mapping[str, Mapping[str, Any]]) -> dict[str, Any]:
  """{key: {ours, paper, holds, claim, ...}} for every key in KEYS (ours null where unmeasured)."""
  if not studies:
    raise ValueError("build_summary needs at least one study (a mapping of result names to results)")
  per_study = [_select(s) for s in studies]
  pools = [isinstance(s, Replicates) for s in studies]
  prefer = lambda k, c: _latency_preferred(c) if k.startswith("dynamic_") else c
  selected: dict[str, list] = {}
  for group in dict.fromkeys(_group(k) for k in KEYS):
    selected.update(_answer(per_study, [k for k in KEYS if _group(k) == group], prefer, pools))
  numbers = {k: _number(k, c, by_cell=True) for k, c in selected.items()}
  summary = {}
  for key in KEYS:
    pairs, claim = CLAIMS[key]
    n = numbers.get(key)
    entry = {"ours": None if n is None else n["ours"], "paper": PAPER[key],
             "holds": _verdict(pairs, numbers), "claim": claim}
    if n is not None:
      entry.update({k: v for k, v in n.items() if k != "ours"})
    summary[key] = entry
  summary.update(_host_claims(studies))
  summary[REFRESH_KEY] = _refresh_claim(studies)
  return summary


REFRESH_KEY = "refresh_staircase50"


def _refresh_claim(studies) -> dict[str, Any]:
  """The refresh ablation: staircase50 vs the same checkpoint and suite with the refresh held,
  pooled over the pairs of the first study that has any (static, LaWAM host, no latency)."""
  pairs = []
  for results in studies:
    cells: dict[tuple, dict[bool, tuple[str, Mapping]]] = {}
    for name, r in sorted(results.items()):
      c = r["config"]
      if (c.get("schedule") != "staircase" or (c.get("h_exec") or c.get("H")) != 50 or _host(r) != "lawam"
          or c.get("dynamic") or c.get("perturbation") or latency_spec(r) != "none"
          or sampler_diagnostic(c) or c.get("held")):  # held at some boundaries only: no ablation
        continue
      cell = (training_run(c), c.get("checkpoint_step"), c.get("suite"), c.get("seed"), c.get("split"))
      cells.setdefault(cell, {}).setdefault(c.get("refresh", True) is not False, (name, r))
    pairs = [(v[True], v[False]) for v in cells.values() if len(v) == 2]
    if pairs:  # a Replicates study's runs are cells of their own: their pairs pool
      break
  claim = ("the per-boundary refresh is what keeps the staircase's later actions good: the staircase "
           "beats itself with the refresh held (ours: the gain in points)")
  if not pairs:
    return {"ours": None, "paper": None, "unit": "points", "holds": None, "claim": claim}
  numbers = {k: _number(k, [p[i] for p in pairs]) for i, k in enumerate(("refresh", "held"))}
  counts = pooled_paired_counts((a[1], b[1]) for a, b in pairs)  # both sides ran the same test episodes
  paired = {} if counts is None else {"paired": {"won": counts[0], "lost": counts[1],
                                                 "z": round(mcnemar_z(*counts), 2)}}
  return {"ours": round(numbers["refresh"]["ours"] - numbers["held"]["ours"], 2), "paper": None,
          "unit": "points", "holds": _verdict([("refresh", "held")], numbers, match=set()),
          "claim": claim, "pairs": len(pairs),
          **{k: {f: n[f] for f in ("ours", "successes", "n", "ci", "source")} for k, n in numbers.items()},
          **paired}


def _host_claims(studies) -> dict[str, Any]:
  """hosts_* keys: per host, the staircase vs vanilla(50) and vanilla(10) on static tasks."""
  out = {}
  for key in HOST_KEYS:
    host = key.split("_", 1)[1]
    per_study = []
    for results in studies:
      sel: dict[str, list] = {p: [] for p in ("vanilla10", "vanilla50", "staircase50")}
      for name, r in sorted(results.items()):
        c, policy = r["config"], _policy(r)
        if (_host(r) == host and policy in sel and not c.get("dynamic") and not c.get("perturbation")
            and latency_spec(r) == "none"):
          sel[policy].append((name, r))
      per_study.append(sel)
    chosen = _answer(per_study, ("vanilla10", "vanilla50", "staircase50"),
                     pools=[isinstance(s, Replicates) for s in studies])
    numbers = {p: _number(p, c, by_cell=True) for p, c in chosen.items()}
    have = all(numbers.values())
    out[key] = {"ours": round(numbers["staircase50"]["ours"] - numbers["vanilla50"]["ours"], 2) if have else None,
                "paper": PAPER_HOSTS[key], "unit": "points",
                "holds": _verdict([("staircase50", "vanilla50"), ("staircase50", "vanilla10")], numbers,
                                  match={("staircase50", "vanilla10")}),
                "claim": f"on the {host} host, the staircase at H_exec=50 beats vanilla at 50 (ours: the "
                         "gain in points) and matches or beats vanilla at 10",
                **{p: None if n is None else {k: n[k] for k in ("ours", "successes", "n", "ci", "source",
                                                              "checkpoints", "n_steps") if k in n}
                   for p, n in numbers.items()}}
  return out


def convergence_claims(*srs: Mapping[str, Mapping[str, Mapping[str, Mapping[str, Any]]]]) -> dict[str, Any]:
  """convergence_bB keys from experiments.convergence sr.json contents ({batch: {policy file name:
  {step: entry}}}), in order of preference.

  Per batch size, the first sr.json that has it sets the recipe (its cosine horizon); every other
  one with the same horizon and batch size is another training seed of that recipe, and their
  episodes are pooled. The three policies are compared at the last milestone that all of them reached
  in every pooled file.
  """
  names = {"staircase50": "staircase", "vanilla50": "vanilla_h50", "vanilla10": "vanilla_h10"}
  horizon = lambda curves: next((e.get("horizon") for c in curves.values() for e in c.values()), None)
  out = {}
  for b in sorted({b for sr in srs for b in sr}, key=int):
    having = [sr[b] for sr in srs if b in sr]
    pooled = [c for c in having if horizon(c) == horizon(having[0])]
    key = f"convergence_b{b}"
    claim = (f"at batch {b}, the streaming objective reaches a higher success rate than vanilla at equal "
             "training steps (ours: the staircase at H_exec=H minus vanilla(50), points, at the last "
             "milestone; holds when it beats vanilla at 50 and at 10; the paper's number compares "
             "10k streaming steps with 25k vanilla steps)")
    common = set.intersection(*(set(c.get(f, {})) for c in pooled for f in names.values()))
    if not common:
      out[key] = {"ours": None, "paper": PAPER_CONVERGENCE.get(key), "unit": "points", "holds": None,
                  "claim": claim}
      continue
    step = max(common, key=int)
    numbers = {}
    for p, f in names.items():
      entries = [c[f][step] for c in pooled]
      s, n = sum(int(e["successes"]) for e in entries), sum(int(e["episodes"]) for e in entries)
      lo, hi = wilson_interval(s, n)
      numbers[p] = {"ours": round(100.0 * s / n, 2), "successes": s, "n": n,
                    "ci": [round(100 * lo, 2), round(100 * hi, 2)],
                    "source": [e.get("source") for e in entries], "step": int(step),
                    "train_seeds": [e.get("train_seed") for e in entries]}
    out[key] = {"ours": round(numbers["staircase50"]["ours"] - numbers["vanilla50"]["ours"], 2),
                "paper": PAPER_CONVERGENCE.get(key), "unit": "points", "step": int(step),
                "horizon": horizon(having[0]), "runs": len(pooled),
                "holds": _verdict([("staircase50", "vanilla50"), ("staircase50", "vanilla10")], numbers,
                                  match=set()),
                "claim": claim, **numbers}
  return out


# Rungs in order of preference: fused compiles both schedules alike (one jit a step call); the
# paper's numbers are eager, which our eager rung only imitates.
SPEED_RUNGS = ("fused", "split", "cached", "eager")


def _speed_pair(bench: Mapping[str, Any]) -> tuple[str, Mapping, Mapping] | None:
  """(rung, vanilla10 cell, staircase cell) of one bench file, or None when it cannot answer (no
  vanilla at H_exec 10 with the paper's K Euler steps, or no rung that timed both)."""
  scheds = bench["schedules"]
  v, st = scheds.get("vanilla10"), scheds.get("staircase")
  if v is None or st is None or v.get("n_steps") != bench["K"] or v.get("h_exec") != 10:
    return None
  common = [r for r in SPEED_RUNGS if r in v.get("rungs", {}) and r in st.get("rungs", {})]
  if not common:
    return None
  return common[0], v["rungs"][common[0]], st["rungs"][common[0]]


def speed_claims(*benches: tuple[str, Mapping[str, Any]]) -> dict[str, Any]:
  """speed_<host> keys from (file name, experiments.bench JSON) pairs, in order of preference: per
  host the first file that timed vanilla(10) at the paper's Euler steps and the staircase on one
  rung. Raises ValueError naming the file when one is not an experiments.bench output."""
  found: dict[str, tuple[str, Mapping, tuple]] = {}
  for name, bench in benches:
    try:
      host, pair = str(bench["host"]), _speed_pair(bench)
    except (KeyError, TypeError, AttributeError) as err:
      raise ValueError(f"{name}: not an experiments.bench output (missing {err})") from None
    if pair is not None:
      found.setdefault(f"speed_{host}", (name, bench, pair))
  out = {}
  for key, (paper_ratio, paper_cut) in PAPER_SPEED.items():
    claim = (f"on the {key.split('_', 1)[1]} host, the staircase executes more actions per second "
             "than vanilla at H_exec=10 (ours: the ratio) and cuts its TTFA, by the paper's factors")
    entry = {"ours": None, "paper": round(paper_ratio, 2), "paper_ttfa_cut": round(paper_cut, 1),
             "unit": "x", "holds": None, "claim": claim}
    if key in found:
      name, bench, (rung, v, st) = found[key]
      ratio = st["actions_per_second"] / v["actions_per_second"]
      cut = 100 * (1 - st["ttfa_ms"] / v["ttfa_ms"])
      reaches = ratio >= paper_ratio and cut >= paper_cut
      entry.update(ours=round(ratio, 2), ttfa_cut=round(cut, 1),
                   holds=True if reaches else ("partly" if ratio > 1 and cut > 0 else False),
                   rung=rung, device=bench.get("device"), preset=bench.get("preset"),
                   vanilla_n_steps=bench["K"], source=name,
                   **{p: {"actions_per_second": round(c["actions_per_second"], 1),
                          "ttfa_ms": round(c["ttfa_ms"], 2)} for p, c in (("vanilla10", v), ("staircase", st))})
    out[key] = entry
  return out


_HOLDS = {True: "holds", False: "does not hold", "partly": "partly", None: "not measured"}


def summary_table(summary: Mapping[str, Mapping[str, Any]]) -> str:
  """The headline table in Markdown: key, ours (95% CI, n), paper, holds."""
  rows = ["| claim | ours, % (95% CI, episodes) | paper, % | holds |", "|---|---|---|---|"]
  for key, e in summary.items():
    if key == REFRESH_KEY:
      ours = "not measured" if e["ours"] is None else (
          f"{e['ours']:+.1f} points (refresh {e['refresh']['ours']:.1f}, held {e['held']['ours']:.1f}; "
          f"{e['refresh']['n']} episodes each, {e['pairs']} checkpoint(s))")
      holds = _HOLDS[e["holds"]]
      rows.append(f"| {key} | {ours} | no ablation number (Sec. 3.3) | {holds} |")
      continue
    if e.get("unit") == "x":  # a speed ratio and the TTFA cut, with the timings behind them
      ours = "not measured" if e["ours"] is None else (
          f"{e['ours']:.2f}x act/s ({e['staircase']['actions_per_second']:.0f} vs "
          f"{e['vanilla10']['actions_per_second']:.0f}), TTFA -{e['ttfa_cut']:.1f}% "
          f"({e['staircase']['ttfa_ms']:.2f} vs {e['vanilla10']['ttfa_ms']:.2f} ms; {e['rung']}, {e['device']})")
      paper = f"{e['paper']:.2f}x, TTFA -{e['paper_ttfa_cut']:.1f}%"
      rows.append(f"| {key} | {ours} | {paper} | {_HOLDS[e['holds']]} |")
      continue
    if e.get("unit") == "points":  # a host's gain: the three numbers it is made of
      ours = "not measured" if e["ours"] is None else (
          f"{e['ours']:+.1f} points (staircase {e['staircase50']['ours']:.1f}, vanilla(50) "
          f"{e['vanilla50']['ours']:.1f}, vanilla(10) {e['vanilla10']['ours']:.1f}; "
          f"{e['staircase50']['n']} / {e['vanilla50']['n']} / {e['vanilla10']['n']} episodes)")
      holds = _HOLDS[e["holds"]]
      paper = "not quoted" if e["paper"] is None else f"{e['paper']:+.1f} points"
      rows.append(f"| {key} | {ours} | {paper} | {holds} |")
      continue
    ours = "not measured" if e["ours"] is None else f"{e['ours']:.1f} ({e['ci'][0]:.1f}-{e['ci'][1]:.1f}, {e['n']})"
    holds = _HOLDS[e["holds"]]
    rows.append(f"| {key} | {ours} | {e['paper']:.1f} | {holds} |")
  return "\n".join(rows)
