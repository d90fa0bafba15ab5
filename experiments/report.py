"""Markdown tables and PNG plots from a directory of result files.

  python -m experiments.report --results=DIR --out=DIR

Writes OUT/report.md (main comparison, hosts, perturbation categories, speed ladder, dynamic tasks)
and OUT/sr_vs_speed.png, sr_vs_h_exec.png, gate_curve.png, k_by_g.png. Everything is computed from
the result files (sjax/results.py); a table or plot whose inputs are absent is skipped with a note.
With --summary=FILE it also writes the reproduction study's verdicts (sjax/summary.py): each paper
claim with our number, the paper's and whether it holds, and prints them as a table.
"""

from __future__ import annotations

from absl import app, flags, logging

_RESULTS = flags.DEFINE_string("results", None, "directory of result JSON files (searched recursively)")
_OUT = flags.DEFINE_string("out", None, "output directory for report.md and the plots")
_SUMMARY = flags.DEFINE_string("summary", None, "also write the claims summary JSON here")


def main(argv):
  del argv
  if not _RESULTS.value or not _OUT.value:
    raise app.UsageError("--results and --out are required")
  from sjax import report, results  # pylint: disable=g-import-not-at-top
  try:
    loaded = results.load_dir(_RESULTS.value)
  except results.ResultError as err:
    raise SystemExit(f"report: {err}") from None
  out = report.write_report(loaded, _OUT.value)
  logging.info("report from %d results: wrote %s; skipped %s", len(loaded), out["written"], out["skipped"])
  print(f"wrote {', '.join(out['written'])} to {_OUT.value}")
  if _SUMMARY.value:
    from envs.dataset import write_json  # pylint: disable=g-import-not-at-top
    from sjax import summary  # pylint: disable=g-import-not-at-top
    claims = summary.build_summary(loaded)
    write_json(_SUMMARY.value, claims)
    print(summary.summary_table(claims))


if __name__ == "__main__":
  app.run(main)
