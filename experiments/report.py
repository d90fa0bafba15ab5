"""Markdown tables and PNG plots from a directory of result files.

  python -m experiments.report --results=DIR[,DIR2,...] --out=DIR

Writes OUT/report.md (main comparison, hosts, perturbation categories, speed ladder, dynamic tasks)
and OUT/sr_vs_speed.png, sr_vs_h_exec.png, gate_curve.png, k_by_g.png. Everything is computed from
the result files (sjax/results.py); a table or plot whose inputs are absent is skipped with a note.
With --summary=FILE it also writes the reproduction study's verdicts (sjax/summary.py): each paper
claim with our number, the paper's and whether it holds, and prints them as a table. The claims
come from --summary_results (directories in order of preference, default --results): each claim
group is answered by the first directory that measured all of its policies. The convergence
claims come from --summary_convergence (experiments.convergence's sr.json files), the speed claims
from --summary_speed (experiments.bench JSON files). An entry of --summary_results that joins
directories with "+" (A+B+C) is one study of replicate trainings of one recipe (the same pipeline
rerun on other leases): its cells pool one result per training run (sjax/summary.py, Replicates).
"""

from __future__ import annotations

import os

from absl import app, flags, logging

_RESULTS = flags.DEFINE_list("results", None, "directories of result JSON files (searched recursively; "
                             "several are merged, e.g. the seeds of one study)")
_OUT = flags.DEFINE_string("out", None, "output directory for report.md and the plots")
_SUMMARY = flags.DEFINE_string("summary", None, "also write the claims summary JSON here")
_SUMMARY_CONVERGENCE = flags.DEFINE_list(
    "summary_convergence", [], "sr.json files of experiments.convergence --sr_steps: their batch sizes "
    "answer summary.json's convergence_bB claims (the first file that has a batch size sets its "
    "recipe; later ones of the same cosine horizon are more training seeds, pooled)")
_SUMMARY_SPEED = flags.DEFINE_list(
    "summary_speed", [], "experiments.bench JSON files, preferred first: they answer summary.json's "
    "speed_<host> claims (staircase vs vanilla(10) with the paper's Euler steps, timed in one file)")
_SUMMARY_RESULTS = flags.DEFINE_list("summary_results", None,
                                     "result directories for --summary, preferred first (default: --results); "
                                     "A+B+C: one study of replicate trainings, pooled per cell")


def _read_files(flag: str, paths: list[str]) -> list[tuple[str, object]]:
  """(path, JSON) of each file a --summary_* flag names; a missing or torn one names the flag."""
  from envs.dataset import DatasetError, read_json  # pylint: disable=g-import-not-at-top
  out = []
  for path in paths:
    try:
      out.append((path, read_json(path)))
    except (OSError, DatasetError) as err:
      raise SystemExit(f"report: --{flag}={path}: {err}") from None
  return out


def main(argv):
  del argv
  if not _RESULTS.value or not _OUT.value:
    raise app.UsageError("--results and --out are required")
  from sjax import report, results  # pylint: disable=g-import-not-at-top
  try:
    dirs = {d: results.load_dir(d) for d in _RESULTS.value}
  except results.ResultError as err:
    raise SystemExit(f"report: {err}") from None
  loaded = (next(iter(dirs.values())) if len(dirs) == 1 else
            {os.path.join(d, n): r for d, rs in dirs.items() for n, r in rs.items()})
  out = report.write_report(loaded, _OUT.value)
  logging.info("report from %d results: wrote %s; skipped %s", len(loaded), out["written"], out["skipped"])
  print(f"wrote {', '.join(out['written'])} to {_OUT.value}")
  for name, value in (("summary_convergence", _SUMMARY_CONVERGENCE.value), ("summary_speed", _SUMMARY_SPEED.value)):
    if value and not _SUMMARY.value:
      raise app.UsageError(f"--{name} needs --summary (the file its claims go to)")
  if _SUMMARY.value:
    from envs.dataset import write_json  # pylint: disable=g-import-not-at-top
    from sjax import summary  # pylint: disable=g-import-not-at-top
    studies = []
    for entry in _SUMMARY_RESULTS.value or _RESULTS.value:
      study = {}
      for d in entry.split("+"):
        try:  # names carry their directory, so every "source" says which study answered
          study.update({os.path.join(d, n): r for n, r in (dirs[d] if d in dirs
                                                           else results.load_dir(d)).items()})
        except results.ResultError as err:
          raise SystemExit(f"report: --summary_results: {err}") from None
      studies.append(summary.Replicates(study) if "+" in entry else study)
    try:
      claims = summary.build_summary(*studies)
    except ValueError as err:
      raise SystemExit(f"report: --summary_results: {err}") from None
    srs = [sr for _, sr in _read_files("summary_convergence", _SUMMARY_CONVERGENCE.value)]
    try:
      claims.update(summary.convergence_claims(*srs))
    except (KeyError, TypeError, ValueError, AttributeError) as err:
      raise SystemExit(f"report: --summary_convergence: not an experiments.convergence sr.json "
                       f"({type(err).__name__}: {err})") from None
    benches = _read_files("summary_speed", _SUMMARY_SPEED.value)
    try:
      claims.update(summary.speed_claims(*benches))
    except ValueError as err:
      raise SystemExit(f"report: --summary_speed: {err}") from None
    write_json(_SUMMARY.value, claims)
    print(summary.summary_table(claims))


if __name__ == "__main__":
  app.run(main)
