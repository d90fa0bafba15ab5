"""Results files and the report: Wilson intervals, the schema, tables and PNGs from synthetic files."""

import os

import numpy as np
import pytest

from sjax import report, results, summary


def test_wilson_interval_matches_known_values_and_brackets_estimate():
  lo, hi = results.wilson_interval(45, 50)
  # Reference values of the Wilson score interval for 45/50 at 95%.
  assert lo == pytest.approx(0.7864, abs=1e-3) and hi == pytest.approx(0.9565, abs=1e-3)
  assert results.wilson_interval(0, 10)[0] == 0.0 and results.wilson_interval(10, 10)[1] == 1.0
  for k in range(0, 21):
    lo, hi = results.wilson_interval(k, 20)
    assert 0.0 <= lo <= k / 20 <= hi <= 1.0
  assert results.wilson_interval(0, 0) == (0.0, 1.0)
  with pytest.raises(ValueError, match="successes <= trials"):
    results.wilson_interval(5, 3)


def _result(schedule, sr, *, h_exec=10, K=5, G=10, aps=100.0, host="lawam", gate=None,
            perturbation=None, dynamic=False, n=20, seed=0, suite="spatial"):
  rng = np.random.default_rng(seed)
  task_id = np.repeat(np.arange(2), n // 2)
  success = rng.random(n) < sr
  config = {"schedule": schedule, "h_exec": h_exec, "K": K, "G": G, "H": K * G, "host": host, "n_steps": K,
            "gate": gate, "perturbation": perturbation, "dynamic": dynamic, "suite": suite}
  r = results.summarize(["a", "b"], [suite, suite], task_id, success, np.full(n, 100),
                        np.full(n, 10), np.full(n, 50), np.zeros(n, bool),
                        np.where(rng.random((n, 5)) < 0.5, rng.random((n, 5)), np.nan),
                        config=config, speed={"actions_per_second": aps, "ttfa_ms": 10.0,
                                              "latency_ms_p50": 10.0},
                        throughput={"env_steps_per_second": 1.0},
                        perturbation=(perturbation, 0.5) if perturbation else None)
  return r


def test_summary_has_every_contract_field_and_consistent_rates(tmp_path):
  r = _result("vanilla", 0.5)
  for field in results.REQUIRED_FIELDS:
    assert field in r
  k = r["successes"]
  assert r["episodes"] == 20
  assert r["mean_sr"] == pytest.approx(np.mean(list(r["per_task"].values())))
  assert r["per_suite"]["spatial"] == pytest.approx(r["mean_sr"])
  assert r["mean_sr_ci"][0] <= k / 20 <= r["mean_sr_ci"][1]
  assert r["counters"]["actions_per_backbone_call"] == pytest.approx(10.0)
  assert r["delta"]["p50"] <= r["delta"]["p95"]
  path = str(tmp_path / "r.json")
  results.write(path, r)
  assert results.load(path)["mean_sr"] == r["mean_sr"]
  assert results.is_complete(path)


def test_summary_splits_replans_and_deltas_by_outcome():
  # Two successes that planned twice with small deltas, three failures that planned 3-5 times
  # with large ones (what a gate that fires only in failing episodes leaves behind).
  success = np.array([True, True, False, False, False])
  bb = np.array([2, 2, 3, 4, 5])
  delta = np.array([[0.1, 0.2, np.nan], [0.1, np.nan, np.nan], [0.9, 1.0, 1.1], [0.8, np.nan, 2.0],
                    [1.2, 1.3, np.nan]])
  r = results.summarize(["a"], ["s"], np.zeros(5, int), success, np.array([50, 60, 150, 150, 150]),
                        bb, np.full(5, 10), np.zeros(5, bool), delta, config={})
  assert r["counters"]["by_outcome"] == {"success": {"steps": 55.0, "backbone_calls": 2.0},
                                         "failure": {"steps": 150.0, "backbone_calls": 4.0}}
  assert r["delta"]["by_outcome"]["success"] == {"p50": pytest.approx(0.1), "count": 3}
  assert r["delta"]["by_outcome"]["failure"] == {"p50": pytest.approx(1.1), "count": 7}
  none_failed = results.summarize(["a"], ["s"], np.zeros(2, int), np.ones(2, bool), np.ones(2),
                                  np.ones(2), np.ones(2), np.zeros(2, bool), None, config={})
  assert none_failed["counters"]["by_outcome"]["failure"] is None and none_failed["delta"] == {}


def test_progress_counts_say_where_each_tasks_failures_stopped_and_pool_in_the_table():
  # Task a: two successes, a drop on the way (lifted, never over the goal) and one carried over
  # the goal and still failed without letting go (lifted and over); task b: a success and a miss
  # (never lifted).
  task_id = np.array([0, 0, 0, 0, 1, 1])
  success = np.array([True, True, False, False, False, True])
  lifted = np.array([True, True, True, True, False, True])
  over = np.array([True, True, False, True, False, True])
  released = np.array([True, True, False, False, False, True])
  flags = {"lifted": lifted, "over_goal": over, "released": released}
  args = (["a", "b"], ["s", "s"], task_id, success, np.full(6, 100), np.ones(6), np.ones(6),
          np.zeros(6, bool), None)
  r = results.summarize(*args, config={"schedule": "staircase", "h_exec": 50, "K": 5, "G": 10, "H": 50,
                                       "host": "lawam", "suite": "s"},
                        progress=flags)
  assert r["per_task_progress"] == {
      "a": {"episodes": 4, "failures": 2, "lifted": 4, "failed_lifted": 2, "over_goal": 3, "failed_over_goal": 1,
            "released": 2, "failed_released": 0},
      "b": {"episodes": 2, "failures": 1, "lifted": 1, "failed_lifted": 0, "over_goal": 1, "failed_over_goal": 0,
            "released": 1, "failed_released": 0}}
  assert "per_task_progress" not in results.summarize(*args, config={})  # an env without the flags
  with pytest.raises(ValueError, match="progress 'over_goal' has shape"):
    results.summarize(*args, config={}, progress=dict(flags, over_goal=over[:3]))
  other_seed = results.summarize(*args, config=dict(r["config"], seed=1), progress=flags)
  table = report.progress_table({"x": r, "y": other_seed})  # two evaluation seeds pool
  row = next(line for line in table.splitlines() if "Staircase" in line)
  assert row.endswith("| 4 (4, 2, 0) | 2 (0, 0, 0) |"), row
  # A file from before the released count (thirty-first session) pools without it: two numbers.
  before = results.summarize(*args, config=dict(r["config"], seed=3), progress=flags)
  for counts in before["per_task_progress"].values():
    del counts["released"], counts["failed_released"]
  row = next(line for line in report.progress_table({"x": r, "b": before}).splitlines() if "Staircase" in line)
  assert row.endswith("| 4 (4, 2) | 2 (0, 0) |"), row
  sr_row = next(line for line in report.task_table({"x": r, "y": other_seed}).splitlines()
                if "Staircase" in line)
  assert sr_row.endswith("| 50.0 | 50.0 |"), sr_row  # the progress counts leave the rates alone
  old = _result("staircase", 0.5, h_exec=50)  # a file from before the flags: no table
  assert report.progress_table({"old": old}) is None
  old_b = results.summarize(*args, config=dict(r["config"], seed=2))  # one row, one file without them
  # A partial count would pass for the whole row's: the row has none, so here there is no table.
  assert report.progress_table({"x": r, "o": old_b}) is None
  only_a = results.summarize(*args, config={}, progress=flags,
                             progress_tasks=["a"])  # b is, say, a push: not counted
  assert sorted(only_a["per_task_progress"]) == ["a"]


def test_success_steps_are_kept_per_task_and_their_quantiles_pool_over_a_rows_files():
  # Task a: successes at steps 52 and 41 (stored sorted), a failure at the limit that must not
  # count; task b: no success (an empty list, shown "-"); task c: not evaluated (no key).
  task_id = np.array([0, 0, 0, 1])
  success = np.array([True, True, False, False])
  args = (["a", "b", "c"], ["s", "s", "s"], task_id, success, np.array([52, 41, 150, 150]), np.ones(4),
          np.ones(4), np.zeros(4, bool), None)
  config = {"schedule": "staircase", "h_exec": 50, "K": 5, "G": 10, "H": 50, "host": "lawam", "suite": "s"}
  r = results.summarize(*args, config=config)
  assert r["per_task_success_steps"] == {"a": [41, 52], "b": []}
  assert r["per_task_outcomes"] == {"a": "110", "b": "0"}  # episode order, one character each
  # The same tasks run in the other order are other episodes (episode i's key is fixed by i): no pair.
  swapped = results.summarize(*args[:2], task_id[::-1], success[::-1], *args[4:], config=config)
  assert list(swapped["per_task_outcomes"]) == ["b", "a"]
  assert results.paired_counts(r, swapped) is None and results.paired_counts(r, r) == (0, 0)
  other_seed = results.summarize(["a", "b", "c"], ["s"] * 3, np.array([0]), np.array([True]), np.array([60]),
                                 np.ones(1), np.ones(1), np.zeros(1, bool), None, config=dict(config, seed=1))
  row = next(line for line in report.timing_table({"x": r, "y": other_seed}).splitlines() if "Staircase" in line)
  # Pooled a: 41, 52, 60 -> median 52, p10 43.2, p90 58.4; b has no success.
  assert row.endswith("| 52 [43, 58] | - |"), row
  old = dict(r)
  del old["per_task_success_steps"]  # a file from before the field: no table
  assert report.timing_table({"old": old}) is None


def test_phase_steps_are_kept_per_episode_and_split_by_outcome_in_the_table():
  # Task a (a placement): a success that lifts at 30, is over the goal at 45 and lets go at 50; a
  # failure that lifts at 34 and never gets there; a failure that never lifts. Task b (a lift): one
  # success lifting at 28. Task c is not counted (a push, say): no steps.
  task_id = np.array([0, 0, 0, 1, 2])
  success = np.array([True, False, False, True, True])
  flags = {"lifted": np.array([1, 1, 0, 1, 1], bool), "over_goal": np.array([1, 0, 0, 0, 1], bool),
           "released": np.array([1, 0, 0, 0, 0], bool),
           "lifted_step": np.array([30, 34, -1, 28, 5]), "over_goal_step": np.array([45, -1, -1, -1, 9]),
           "released_step": np.array([50, -1, -1, -1, -1])}
  args = (["a", "b", "c"], ["s"] * 3, task_id, success, np.array([52, 150, 150, 29, 10]), np.ones(5),
          np.ones(5), np.zeros(5, bool), None)
  config = {"schedule": "staircase", "h_exec": 50, "K": 5, "G": 10, "H": 50, "host": "lawam", "suite": "s"}
  r = results.summarize(*args, config=config, progress=flags, progress_tasks=["a", "b"])
  assert r["per_task_progress_steps"] == {  # episode order, as per_task_outcomes
      "a": {"lifted": [30, 34, -1], "over_goal": [45, -1, -1], "released": [50, -1, -1]},
      "b": {"lifted": [28], "over_goal": [-1], "released": [-1]}}
  # Another seed's files pool: a second success of a lifting at 40 -> median lift of a's successes 35.
  other = results.summarize(["a", "b", "c"], ["s"] * 3, np.array([0]), np.array([True]), np.array([60]),
                            np.ones(1), np.ones(1), np.zeros(1, bool), None, config=dict(config, seed=1),
                            progress={**{k: np.ones(1, bool) for k in results.PROGRESS_FIELDS},
                                      **{f"{k}_step": np.array([s]) for k, s in
                                         zip(results.PROGRESS_FIELDS, (40, 55, 58))}},
                            progress_tasks=["a"])
  row = next(line for line in report.phase_table({"x": r, "y": other}).splitlines() if "Staircase" in line)
  assert row.endswith("| 35/50/54; 34/-/- | 28/-/-; -/-/- | - |"), row
  with pytest.raises(ValueError, match="lifted_step.*shape"):
    results.summarize(*args, config=config, progress={**flags, "lifted_step": np.zeros(3)})
  without = results.summarize(*args, config=config, progress={k: flags[k] for k in results.PROGRESS_FIELDS})
  assert "per_task_progress_steps" not in without and "per_task_progress" in without
  assert report.phase_table({"old": without}) is None  # files from before the field: no table


def test_hosts_table_needs_two_hosts_and_the_expert_is_none():
  expert = _result("expert", 1.0)
  del expert["config"]["host"]  # as experiments.eval writes the expert's result
  one = {"v": _result("vanilla", 0.5), "e": expert}
  assert report.hosts_table(one) is None
  two = dict(one, f=_result("vanilla", 0.4, host="flower"))
  assert "flower" in report.hosts_table(two)


def test_incomplete_result_files_are_rejected_naming_the_field(tmp_path):
  r = _result("vanilla", 0.5)
  del r["ttfa_ms"]
  with pytest.raises(results.ResultError, match="ttfa_ms"):
    results.write(str(tmp_path / "bad.json"), r)
  (tmp_path / "partial.json").write_text('{"per_task": ')
  assert not results.is_complete(str(tmp_path / "partial.json"))
  assert results.load_dir(str(tmp_path)) == {}


def test_report_writes_tables_and_pngs_from_synthetic_results(tmp_path):
  rdir = tmp_path / "results"
  rows = {
      "v10": _result("vanilla", 0.8, h_exec=10, aps=80),
      "v30": _result("vanilla", 0.7, h_exec=30, aps=240),
      "v50": _result("vanilla", 0.6, h_exec=50, aps=400),
      "st": _result("staircase", 0.9, h_exec=50, aps=290),
      "k3": _result("staircase", 0.85, K=3, G=10, h_exec=30, aps=250),
      "k7": _result("staircase", 0.8, K=7, G=10, h_exec=70, aps=300),
      "g5": _result("staircase", 0.82, K=5, G=5, h_exec=25, aps=200),
      "c4": _result("gated", 0.8, gate="commit-4", aps=250),
      "c5": _result("gated", 0.85, gate="commit-5", aps=290),
      "p80": _result("gated", 0.9, gate="p80", aps=270),
      "cam": _result("staircase", 0.7, perturbation="camera"),
      "light": _result("staircase", 0.75, perturbation="light"),
      "dyn": _result("staircase", 0.3, dynamic=True),
  }
  for name, r in rows.items():
    results.write(str(rdir / f"{name}.json"), r)
  loaded = results.load_dir(str(rdir))
  assert len(loaded) == len(rows)
  out = report.write_report(loaded, str(tmp_path / "report"))
  for png in ("sr_vs_speed.png", "sr_vs_h_exec.png", "gate_curve.png", "k_by_g.png"):
    path = tmp_path / "report" / png
    assert png in out["written"]
    assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
  md = (tmp_path / "report" / "report.md").read_text()
  assert "Vanilla, H_exec=10" in md and "Camera" in md and "Light" in md
  # The speed ladder is relative to vanilla H_exec=10: 400 act/s over 80 act/s.
  assert "5.00x" in md
  assert "Hosts" in out["skipped"]  # one host only: the transfer table has no inputs


def test_report_skips_everything_with_a_note_when_results_are_absent(tmp_path):
  out = report.write_report({}, str(tmp_path))
  assert out["written"] == ["report.md"]
  assert "Skipped" in (tmp_path / "report.md").read_text()


def test_latency_rows_get_their_own_table_and_plots_never_the_synchronous_main_table(tmp_path):
  def lat(schedule, sr, spec, plan_ms, d, h_exec=10, dynamic=True, seed=0):
    r = _result(schedule, sr, h_exec=h_exec, dynamic=dynamic, seed=seed)
    r["config"]["latency"] = spec
    r["latency"] = {"spec": spec, "plan_ms": plan_ms, "refresh_ms": 0.0, "d_plan": d, "d_refresh": 0,
                    "control_hz": 20.0, "mean_held_steps": 3.0 * d, "execution": "hold",
                    "turntable_speed_deg_s": 22.5 if dynamic else None}
    return r
  files = {"v10_none": lat("vanilla", 0.9, "none", 0.0, 0), "v10_300": lat("vanilla", 0.3, "300/60", 300.0, 6),
           "v20_300": lat("vanilla", 0.2, "300/60", 300.0, 6, h_exec=20, seed=1),
           "st_300": lat("staircase", 0.7, "300/60", 300.0, 6, h_exec=50, seed=2),
           "static_300": lat("vanilla", 0.5, "300/60", 300.0, 6, dynamic=False, seed=3)}
  files["st_ceil"] = lat("staircase", 0.6, "300/60", 300.0, 6, h_exec=50, seed=4)
  files["st_ceil"]["latency"]["rounding"] = "ceil"
  files["st_20"] = lat("staircase", 0.8, "20", 20.0, 0, h_exec=50, seed=5)  # sub-step: 4 substeps late
  files["st_20"]["latency"].update(rounding="substep", d_plan_substeps=4, d_refresh_substeps=4)
  table = report.latency_table(files)
  head = table.splitlines()[0]  # settings by milliseconds, none first
  assert head == "| Scene | Policy | SR @ none | SR @ 20 (substep) | SR @ 300/60 | SR @ 300/60 (ceil) |"
  assert "| 20 (substep) | 20.00 | 0.00 | 0+4s/0+4s |" in table
  none_sub = lat("vanilla", 0.9, "none", 0.0, 0)
  none_sub["latency"]["rounding"] = "substep"
  assert report.latency_spec(none_sub) == "none"  # no latency is the synchronous row however rounded
  rows = [l for l in table.splitlines() if l.startswith("| dynamic") and "[" in l]
  assert [l.split(" | ")[1] for l in rows] == ["vanilla(10)", "vanilla(20)", "staircase"]
  assert rows[1].split(" | ")[2] == "-"  # vanilla(20) was not run synchronously
  assert "| static | vanilla(10) | - |" in table and "| 6/0 | 18.0 | hold |" in table
  # A static result under latency is not a synchronous main-table row.
  assert report.main_table({"static_300": files["static_300"]}) is None
  out = report.write_report(files, str(tmp_path))
  assert {"sr_vs_latency.png", "sr_vs_turntable_speed.png"} <= set(out["written"])


def test_one_policy_evaluated_suite_by_suite_is_one_row_averaged_over_its_suites():
  files = {"spatial/v10.json": _result("vanilla", 1.0, suite="spatial"),
           "goal/v10.json": _result("vanilla", 0.0, suite="goal"),
           "spatial/v50.json": _result("vanilla", 1.0, h_exec=50, suite="spatial")}
  rows = [line for line in report.main_table(files).splitlines() if "H_exec=" in line]
  assert len(rows) == 2  # vanilla(10) on two suites is one row; vanilla(50) another
  # | host | policy | spatial | goal | avg [ci] | ...: the mean over suites of 100 and 0
  assert rows[0].split(" | ")[2:5] == ["100.0", "0.0", "50.0 [35.2, 64.8]"]  # 20 of 40 pooled
  assert rows[1].split(" | ")[2:4] == ["100.0", "-"]


def test_gate_curve_without_bench_speeds_uses_actions_per_backbone_call(tmp_path):
  files = {f"g{i}": _result("gated", 0.5, gate=g) for i, g in enumerate(("p50", "p80", "commit-3"))}
  for r in files.values():
    r["actions_per_second"] = None  # a sweep run with --nobench
  assert not report.plot_sr_vs_speed(files, str(tmp_path / "speed.png"))
  assert report.plot_gate(files, str(tmp_path / "gate.png"))
  assert os.path.getsize(tmp_path / "gate.png") > 0


def test_gate_curve_pools_the_runs_of_each_gate():
  # Two training seeds of the same gates: one point per gate, episodes pooled, x averaged.
  files = {f"s{seed}/{g}": _result("gated", sr, gate=g, seed=seed)
           for seed, sr in ((0, 0.9), (1, 0.1)) for g in ("p50", "commit-4")}
  for i, r in enumerate(files.values()):
    r["actions_per_second"] = None
    r["counters"]["actions_per_backbone_call"] = float(10 + i)
  pts, speed = report.gate_points(files)
  assert not speed and sorted(g for g, *_ in pts) == ["commit-4", "p50"]
  p50 = next(p for p in pts if p[0] == "p50")
  ks = [r["successes"] for k, r in files.items() if k.endswith("p50")]
  assert p50[1] == pytest.approx(11.0) and p50[3] == 2  # runs 0 and 2 of the four: x 10 and 12
  assert p50[2] == pytest.approx(100 * sum(ks) / 40)
  files["s0/p50"]["config"]["min_commit"] = 1  # another gate: it keeps its own point
  assert sorted(g for g, *_ in report.gate_points(files)[0]) == ["commit-4", "p50", "p50, commit>=1"]
  assert report.label(files["s0/p50"]) == "Gated p50, commit>=1"  # the table names it the same way


def test_a_suite_evaluated_twice_counts_once_in_its_row_and_evaluation_seeds_pool():
  files = {"a/st.json": _result("staircase", 1.0, h_exec=50), "b/st.json": _result("staircase", 1.0, h_exec=50)}
  row = [line for line in report.main_table(files).splitlines() if "Staircase" in line]
  assert len(row) == 1 and "100.0 [83.9, 100.0]" in row[0]  # 20 of 20, not 40 of 40
  other_seed = _result("staircase", 0.0, h_exec=50)
  other_seed["config"]["seed"] = 1  # another evaluation seed: disjoint episodes, pooled
  files["c/st_seed1.json"] = other_seed
  row = [line for line in report.main_table(files).splitlines() if "Staircase" in line]
  assert len(row) == 1 and "| 50.0 | 50.0 [" in row[0]  # 20 of 40


def test_seed_table_pools_the_runs_of_a_policy_trained_more_than_once(tmp_path):
  runs = {}
  for seed, sr in ((2026, 0.3), (2027, 0.7)):
    r = _result("staircase", sr, h_exec=50, seed=seed, n=40)
    r["config"].update(workdir=f"/runs/st{seed}", train_seed=seed)
    runs[f"st{seed}"] = r
  rerun = _result("staircase", 0.9, h_exec=50, seed=9, n=20)  # a smaller evaluation of run 2026
  rerun["config"].update(workdir="/runs/st2026", train_seed=2026)
  once = _result("vanilla", 0.5, h_exec=10)
  once["config"]["workdir"] = "/runs/v0"
  other = _result("staircase", 0.5, h_exec=50, seed=3, n=40)  # another task set: never pooled
  other["per_task"] = {"c": 0.5}
  other["config"]["workdir"] = "/runs/st2028"
  loaded = dict(runs, rerun=rerun, once=once, other=other)
  groups = report.runs_by_policy(loaded)
  assert list(groups.values()) == [[runs["st2026"], runs["st2027"]]]  # the larger evaluation kept
  srs = [100 * r["mean_sr"] for r in groups[next(iter(groups))]]
  table = report.seeds_table(loaded)
  row = [line for line in table.splitlines() if "Staircase" in line]
  assert len(row) == 1 and "Vanilla" not in table
  assert f"2026: {srs[0]:.0f}, 2027: {srs[1]:.0f}" in row[0]
  assert f"| {np.mean(srs):.1f} | {np.std(srs, ddof=1):.1f} |" in row[0]
  s = sum(r["successes"] for r in runs.values())
  assert f"{100 * s / 80:.1f} [" in row[0]
  out = report.write_report(loaded, str(tmp_path))
  assert "sr_by_seed.png" in out["written"]
  assert (tmp_path / "sr_by_seed.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
  assert report.seeds_table({"once": once}) is None
  longer = _result("staircase", 0.8, h_exec=50, seed=4, n=40)  # seed 2026 trained for longer
  longer["config"].update(workdir="/runs/st2026-long", train_seed=2026)
  assert report.seeds_table({"a": runs["st2026"], "b": longer}) is None


def test_k_by_g_plot_needs_two_chunkings_not_two_runs_of_one(tmp_path):
  same = {f"s{i}": _result("staircase", 0.5 + 0.1 * i, h_exec=50, seed=i) for i in range(3)}
  assert not report.plot_k_by_g(same, str(tmp_path / "k.png"))
  # another chunking's shorter horizon or held refresh is no point of the grid: whole chunks only
  short = _result("staircase", 0.6, K=3, G=10, h_exec=10, seed=7)
  held = _result("staircase", 0.6, K=3, G=10, h_exec=30, seed=7)
  held["config"]["refresh"] = False
  assert not report.plot_k_by_g(dict(same, short=short, held=held), str(tmp_path / "k.png"))
  two = dict(same, k3=_result("staircase", 0.6, K=3, G=10, h_exec=30, seed=7))
  assert report.plot_k_by_g(two, str(tmp_path / "k.png"))


def test_main_table_names_the_run_of_a_policy_trained_twice():
  a, b = _result("staircase", 0.3, h_exec=50, seed=1), _result("staircase", 0.7, h_exec=50, seed=2)
  a["config"].update(workdir="/runs/st-a", train_seed=2026)
  b["config"]["workdir"] = "/runs/st-b"  # a result from before train_seed was recorded
  table = report.main_table({"a": a, "b": b})
  assert "(K=5, G=10), seed 2026 |" in table and "(K=5, G=10), st-b |" in table
  assert ", seed" not in report.main_table({"a": a})  # one run: the plain label
  c = _result("staircase", 0.5, h_exec=50, seed=3)
  c["config"].update(workdir="/runs/st-c", train_seed=2026)  # a second run of seed 2026
  table = report.main_table({"a": a, "b": b, "c": c})
  assert "(K=5, G=10), st-a |" in table and "(K=5, G=10), st-c |" in table and "seed 2026" not in table


def test_perturbation_and_dynamic_tables_keep_each_run_and_average_only_libero_plus_families():
  rows = {}
  for seed, workdir in ((2026, "/runs/a"), (2027, "/runs/b")):
    for fam in ("camera", "displace"):
      r = _result("staircase", 0.3 if fam == "camera" else 0.9, h_exec=50, perturbation=fam, seed=seed)
      r["config"].update(workdir=workdir, train_seed=seed)
      rows[f"{fam}-{seed}"] = r
    d = _result("staircase", 0.5, h_exec=50, dynamic=True, seed=seed)
    d["config"].update(workdir=workdir, train_seed=seed)
    rows[f"dyn-{seed}"] = d
  pert = report.perturbation_table(rows)
  assert "| Method | Camera | Avg. | Displaced object (not LIBERO-Plus) |" in pert
  for seed in (2026, 2027):  # one row per run, not one overwriting the other
    line = next(ln for ln in pert.splitlines() if f"seed {seed} |" in ln)
    cam, avg, disp = line.split("|")[2:5]
    assert cam.strip() == avg.strip() != disp.strip()  # the average leaves the displace column out
  dyn = report.dynamic_table(rows)
  assert "seed 2026 |" in dyn and "seed 2027 |" in dyn


def test_perturbation_table_gives_each_level_a_row_and_pools_the_suites_of_one_cell():
  def pert(sr, level, suite, seed):
    r = _result("staircase", sr, h_exec=50, perturbation="layout", suite=suite, seed=seed)
    r["per_perturbation"]["layout"]["level"] = float(level)
    return r
  low, high, other = pert(0.9, 1, "spatial", 1), pert(0.1, 3, "spatial", 2), pert(0.5, 3, "goal", 3)
  table = report.perturbation_table({"low": low, "high": high, "other": other})
  cell = lambda row: next(ln for ln in table.splitlines() if f"{row} |" in ln).split("|")[2].strip()
  assert cell("level 1") == f"{100 * low['mean_sr']:.1f}"  # neither level overwrites the other
  # level 3: the macro mean over the four tasks of its two suites
  pooled = np.mean(list(high["per_task"].values()) + list(other["per_task"].values()))
  assert cell("level 3") == f"{100 * pooled:.1f}"
  assert "level" not in report.perturbation_table({"high": high, "other": other})  # one level: plain name


def test_labels_name_sampler_steps_and_refresh_settings_that_differ_from_the_paper_default():
  c = {"schedule": "vanilla", "h_exec": 10, "n_steps": 5, "K": 5}
  assert report.label({"config": c}) == "Vanilla, H_exec=10"  # the paper's K steps
  assert report.label({"config": dict(c, n_steps=1)}) == "Vanilla, H_exec=10, 1 step"
  assert report.label({"config": dict(c, n_steps=10)}) == "Vanilla, H_exec=10, 10 steps"
  assert report.label({"config": dict(c, noise_scale=0.0)}) == "Vanilla, H_exec=10, noise x0"
  st = {"schedule": "staircase", "h_exec": 50, "K": 5, "G": 10, "n_steps": 10}
  assert report.label({"config": dict(st, refresh=False)}).endswith(", no refresh")
  assert report.label({"config": dict(st, refresh=False, held=[1, 3, 4])}).endswith(", refresh held at 1+3-4")
  assert report.label({"config": dict(st, refresh_backbone=True)}).endswith(", backbone refreshed")
  assert report.label({"config": dict(st, refresh_only="f_hat")}).endswith(", refresh f_hat only")
  assert summary._policy({"config": dict(st, refresh_only="h")}) is None  # a diagnostic, not staircase50
  assert summary._policy({"config": st}) == "staircase50"
  assert report.label({"config": dict(c, split="validation")}) == "Vanilla, H_exec=10, validation episodes"
  assert report.label({"config": dict(c, split="test", label="mine")}) == "mine"
  assert report.label({"config": dict(c, objective="staircase")}) == "Vanilla, H_exec=10, staircase-trained"
  assert report.label({"config": dict(c, objective="vanilla")}) == "Vanilla, H_exec=10"
  assert report.label({"config": dict(c, train_exec_noise=0.0)}) == "Vanilla, H_exec=10"
  assert report.label({"config": dict(c, train_exec_noise=0.3)}) == "Vanilla, H_exec=10, DART 0.3 data"
  assert report.label({"config": dict(c, train_exec_noise=0.3, train_boundary_jitter=5)}) == (
      "Vanilla, H_exec=10, frames jittered +-5, DART 0.3 data")
  assert report.label({"config": dict(c, train_exec_noise=0.3, train_dagger_beta=0.5)}) == (
      "Vanilla, H_exec=10, DAgger beta 0.5 data, DART 0.3 data")
  assert report.label({"config": dict(c, train_dagger_beta=None)}) == "Vanilla, H_exec=10"


def test_sr_vs_h_exec_lines_tell_apart_two_recipes_of_one_seed_at_every_horizon():
  """Recipe a at H_exec 10 and 50, recipe b (same seed) at 10 only: two lines, not a split third."""
  rs = []
  for workdir, h in (("/r/a", 10), ("/r/a", 50), ("/r/b", 10)):
    r = _result("vanilla", 0.5, h_exec=h)
    r["config"].update(workdir=workdir, checkpoint_step=1, train_seed=0, n_steps=5)
    rs.append(r)
  family = lambda r: "Vanilla"  # the plot's key: the label without its horizon
  assert sorted(set(report._run_names(rs, key=family).values())) == ["Vanilla, a", "Vanilla, b"]
  assert len(set(report._run_names(rs).values())) == 3  # per label, H_exec=50 has one run only


def test_two_trainings_in_one_path_are_two_rows_and_one_training_stays_one():
  """One pipeline ROOT on two machines: same workdir, seed and step; the run id tells them apart."""
  rows = {}
  for name, run_id, sr in (("a", "r1", 0.8), ("b", "r2", 0.2), ("c", "r2", 0.3)):
    r = _result("vanilla", sr, h_exec=10)
    r["config"].update(workdir="/tmp/p/root/train-vanilla", checkpoint_step=3800, train_seed=2026,
                       train_run_id=run_id, seed={"a": 0, "b": 0, "c": 1}[name])
    rows[name] = r
  table = report.main_table(rows)
  lines = [ln for ln in table.splitlines() if ln.startswith("| lawam | Vanilla")]
  assert len(lines) == 2  # r1, and r2's two evaluation seeds pooled
  r1 = next(ln for ln in lines if "train-vanilla r1 |" in ln)
  r2 = next(ln for ln in lines if "train-vanilla r2 |" in ln)
  assert r1.split("|")[3].strip() == f"{100 * rows['a']['per_suite']['spatial']:.1f}"
  pooled = {k: rows[k]["successes"] for k in "bc"}, {k: rows[k]["episodes"] for k in "bc"}
  assert r2.split("|")[3].strip() == f"{100 * sum(pooled[0].values()) / sum(pooled[1].values()):.1f}"
  assert results.training_run(rows["a"]["config"]) != results.training_run(rows["b"]["config"])
  del rows["a"]  # one training: no run named
  assert [ln for ln in report.main_table(rows).splitlines() if "Vanilla" in ln][0].split("|")[2].strip() \
      == "Vanilla, H_exec=10"


def test_one_training_at_several_steps_and_two_workdirs_of_one_name_are_named_apart():
  rs = []
  for workdir, step in (("/r/x/vanilla-b4", 1000), ("/r/x/vanilla-b4", 2000), ("/r/y/vanilla-b4", 2000)):
    r = _result("vanilla", 0.5, h_exec=10)
    r["config"].update(workdir=workdir, checkpoint_step=step, train_seed=2026, n_steps=5)
    rs.append(r)
  assert [report._run_names(rs)[id(r)] for r in rs] == [
      "Vanilla, H_exec=10, x/vanilla-b4, step 1000", "Vanilla, H_exec=10, x/vanilla-b4, step 2000",
      "Vanilla, H_exec=10, y/vanilla-b4"]
  assert [report._run_names(rs[:2])[id(r)] for r in rs[:2]] == [  # one training: its steps only
      "Vanilla, H_exec=10, step 1000", "Vanilla, H_exec=10, step 2000"]


def test_task_table_pools_evaluation_seeds_per_task_and_names_tasks_by_suite_when_several():
  a = _result("staircase", 0.5, h_exec=50, seed=1, n=20)
  b = _result("staircase", 0.5, h_exec=50, seed=2, n=40)  # another evaluation seed: pooled
  b["config"]["seed"] = 2
  for r in (a, b):
    r["config"]["workdir"] = "/runs/st"
  table = report.task_table({"a": a, "b": b})
  row = [line for line in table.splitlines() if "Staircase" in line]
  assert len(row) == 1  # one checkpoint and policy: one row
  for t in ("a", "b"):
    n = a["per_task_episodes"][t] + b["per_task_episodes"][t]
    pooled = (a["per_task"][t] * a["per_task_episodes"][t] + b["per_task"][t] * b["per_task_episodes"][t]) / n
    assert f" {100 * pooled:.1f} " in row[0]
  assert "| a | b |" in table.splitlines()[0]
  goal = _result("vanilla", 0.5, suite="goal")
  assert "spatial/a" in report.task_table({"a": a, "g": goal}) and "goal/b" in report.task_table({"a": a, "g": goal})
  one = _result("vanilla", 0.5)
  one["per_task"], one["per_task_episodes"] = {"a": 0.5}, {"a": 20}
  assert report.task_table({"one": one}) is None  # one task: the main table says it all


def test_report_cli_pools_a_plus_joined_summary_study_and_names_a_mismatch(tmp_path):
  import json  # pylint: disable=g-import-not-at-top
  import subprocess  # pylint: disable=g-import-not-at-top
  import sys  # pylint: disable=g-import-not-at-top
  for run, step in (("a", 1000), ("b", 1000), ("c", 2000)):
    for name, schedule, h in (("v10", "vanilla", 10), ("v50", "vanilla", 50), ("st", "staircase", 50)):
      r = _result(schedule, 0.6, h_exec=h, seed=len(name))
      r["config"].update(workdir="/tmp/p/root/ft", train_run_id=run, checkpoint_step=step)
      results.write(str(tmp_path / run / f"{name}.json"), r)
  a, b, c = (str(tmp_path / x) for x in "abc")

  def cli(summary_results):
    return subprocess.run([sys.executable, "-m", "experiments.report", f"--results={a}",
                           f"--out={tmp_path / 'out'}", f"--summary={tmp_path / 's.json'}",
                           f"--summary_results={summary_results}"], capture_output=True, text=True,
                          cwd=os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
  proc = cli(f"{a}+{b},{c}")
  assert proc.returncode == 0, proc.stderr[-2000:]
  st = json.load(open(tmp_path / "s.json"))["libero_staircase50"]
  assert st["n"] == 40 and st["runs"] == 2 and st["source"] == [f"{a}/st.json", f"{b}/st.json"]
  proc = cli(f"{a}+{c}")  # another checkpoint step: not a replicate
  assert proc.returncode != 0 and "report: --summary_results: replicates differ in config['checkpoint_step']" in proc.stderr


def test_refresh_table_pairs_each_checkpoint_and_horizon_and_pools_the_runs():
  def stair(a, b, h, refresh, run, held=None):  # a, b: successes of 10 episodes each on tasks a and b
    success = np.array([i < a for i in range(10)] + [i < b for i in range(10)])
    config = {"schedule": "staircase", "h_exec": h, "K": 5, "G": 10, "H": 50, "host": "lawam",
              "suite": "spatial", "workdir": "/runs/st", "train_run_id": run}
    if not refresh:
      config.update(refresh=False, held=held)
    return results.summarize(["a", "b"], ["spatial"] * 2, np.repeat([0, 1], 10), success, np.full(20, 50),
                             np.ones(20), np.ones(20), np.zeros(20, bool), None, config=config)
  rs = {"r1_50": stair(8, 5, 50, True, "r1"), "r1_50_held": stair(2, 5, 50, False, "r1"),
        "r2_50": stair(6, 4, 50, True, "r2"), "r2_50_held": stair(4, 5, 50, False, "r2"),  # a second run pools
        "r1_30": stair(7, 7, 30, True, "r1"), "r1_30_held": stair(7, 3, 30, False, "r1"),
        "r1_20_held": stair(1, 1, 20, False, "r1"),  # no refreshed partner: no row
        # held at some boundaries only: rows of their own beside the full ablation's, after it
        "r1_50_held1": stair(3, 5, 50, False, "r1", [1]), "r1_30_held2": stair(7, 5, 30, False, "r1", [2, 3])}
  lines = report.refresh_table(rs).splitlines()[2:]
  rows = {line.split(" | ")[0].strip("| "): line for line in lines}
  assert [line.split(" | ")[0].strip("| ") for line in lines] == ["30", "30 (held 2-3)", "50", "50 (held 1)"]
  assert rows["50 (held 1)"].startswith("| 50 (held 1) | +50.0 | +0.0 | ")  # against r1's refreshed alone
  assert rows["30 (held 2-3)"].startswith("| 30 (held 2-3) | +0.0 | +20.0 ")
  z = results.two_proportion_z(23, 40, 16, 40)
  # H_exec 50: a (8 + 6) / 20 against (2 + 4) / 20, b 9 / 20 against 10 / 20; all tasks 23 / 40 against 16 / 40.
  # Paired (the first k episodes of a task succeed): r1 +6 on a; r2 +2 on a and -1 on b: +8/-1, z 7/3.
  assert rows["50"] == f"| 50 | +40.0 | -5.0 | +17.5 (z {z:.1f}, n 40; paired +8/-1, z 2.3) |", rows["50"]
  assert results.paired_counts(rs["r2_50"], rs["r2_50_held"]) == (2, 1)
  other = dict(rs["r2_50_held"], config=dict(rs["r2_50_held"]["config"], seed=1))
  assert results.paired_counts(rs["r2_50"], other) is None  # another seed: other episodes
  old = {k: {f: v for f, v in r.items() if f != "per_task_outcomes"} for k, r in rs.items()}
  old_50 = next(line for line in report.refresh_table(old).splitlines() if line.startswith("| 50 |"))
  assert old_50.endswith(f"+17.5 (z {z:.1f}, n 40) |"), old_50  # files before the outcomes: unpaired only
  assert rows["30"].startswith("| 30 | +0.0 | +40.0 | +20.0 ")
  assert report.refresh_table({"only": rs["r1_50"]}) is None


def test_suite_rate_is_the_mean_of_its_task_rates_and_its_ci_pools_the_episodes():
  # Task a: 2 of 2 solved, task b: 0 of 8, one suite: 50 % (macro, as the paper's tables), not 20 %.
  task_id = np.array([0] * 2 + [1] * 8)
  success = task_id == 0
  r = results.summarize(["a", "b"], ["s", "s"], task_id, success, np.full(10, 50), np.ones(10), np.ones(10),
                        np.zeros(10, bool), None, config={})
  assert r["per_task"] == {"a": 1.0, "b": 0.0} and r["per_task_episodes"] == {"a": 2, "b": 8}
  assert r["per_suite"]["s"] == pytest.approx(0.5) and r["mean_sr"] == pytest.approx(0.5)
  assert r["per_suite_ci"]["s"] == pytest.approx(list(results.wilson_interval(2, 10)))
  assert r["mean_sr_ci"] == pytest.approx(list(results.wilson_interval(2, 10)))


def test_results_with_another_episode_count_for_a_task_do_not_pair():
  def one(success):
    success = np.asarray(success, bool)
    return results.summarize(["a"], ["s"], np.zeros(len(success), int), success, np.full(len(success), 50),
                             np.ones(len(success)), np.ones(len(success)), np.zeros(len(success), bool), None,
                             config={"seed": 0, "split": "test"})
  full, part = one([1, 0, 1, 1]), one([0, 0])  # the second stopped after two episodes
  assert results.paired_counts(full, one([0, 0, 1, 0])) == (2, 0)
  assert results.paired_counts(full, part) is None and results.paired_counts(part, full) is None
