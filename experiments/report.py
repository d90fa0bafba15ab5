"""Markdown tables and PNG plots from a directory of result files.

  python -m experiments.report --results=DIR --out=DIR

Writes OUT/report.md (main comparison, hosts, perturbation categories, speed ladder, dynamic tasks)
and OUT/sr_vs_speed.png, sr_vs_h_exec.png, gate_curve.png, k_by_g.png. Everything is computed from
the result files (sjax/results.py); a table or plot whose inputs are absent is skipped with a note.
"""

from __future__ import annotations

from absl import app, flags, logging

_RESULTS = flags.DEFINE_string("results", None, "directory of result JSON files (searched recursively)")
_OUT = flags.DEFINE_string("out", None, "output directory for report.md and the plots")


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


if __name__ == "__main__":
  app.run(main)
