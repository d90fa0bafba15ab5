"""The reproduction verdicts (sjax/summary.py) from synthetic result files: selection and the z-test."""

import numpy as np
import pytest

from sjax import results, summary


def _result(schedule, successes, *, n=100, h_exec=50, dynamic=False, perturbation=None, latency=None,
            suite="spatial", host=None, n_steps=None):
  success = np.arange(n) < successes
  config = {"schedule": schedule, "h_exec": h_exec, "K": 5, "G": 10, "H": 50, "dynamic": dynamic,
            "perturbation": perturbation, "suite": suite}
  if host:
    config["host"] = host
  if n_steps:
    config["n_steps"] = n_steps  # absent: 10, as in results from before n_steps was recorded
  r = results.summarize(["a"], [suite], np.zeros(n, int), success, np.full(n, 100), np.ones(n),
                        np.ones(n), np.zeros(n, bool), None, config=config,
                        perturbation=(perturbation, successes / n) if perturbation else None)
  if latency:
    r["latency"] = {"spec": latency}
  return r


def test_summary_reads_numbers_from_files_and_tests_the_paper_orderings():
  files = {
      "v10.json": _result("vanilla", 90, h_exec=10),
      "v50.json": _result("vanilla", 60),
      "st.json": _result("staircase", 88),  # not significantly below vanilla(10): "matches"
      "dyn_v20.json": _result("vanilla", 10, h_exec=20, dynamic=True, latency="measured"),
      "dyn_v20_sync.json": _result("vanilla", 70, h_exec=20, dynamic=True, latency="none"),
      "dyn_v50.json": _result("vanilla", 30, dynamic=True, latency="measured"),
      "dyn_st.json": _result("staircase", 32, dynamic=True, latency="measured"),
  }
  s = summary.build_summary(files)
  assert set(s) == set(summary.KEYS) | set(summary.HOST_KEYS) | {summary.REFRESH_KEY}
  assert s[summary.REFRESH_KEY]["ours"] is None and "| refresh_staircase50 | not measured |" in summary.summary_table(s)
  assert s["libero_vanilla10"]["ours"] == 90.0 and s["libero_vanilla10"]["paper"] == 95.2
  assert s["libero_vanilla10"]["holds"] is True and s["libero_vanilla50"]["holds"] is True
  assert s["libero_staircase50"]["holds"] is True and s["libero_staircase50"]["n"] == 100
  # Measured latency wins over the synchronous file of the same policy.
  assert s["dynamic_vanilla20"]["ours"] == 10.0 and s["dynamic_vanilla20"]["source"] == ["dyn_v20.json"]
  # 32 vs 10 is significant, 32 vs 30 is not: the staircase claim holds only partly.
  assert s["dynamic_vanilla20"]["holds"] is True
  assert s["dynamic_vanilla50"]["holds"] == "partly"
  assert s["dynamic_staircase50"]["holds"] == "partly"
  # Nothing perturbed was measured: numbers and verdicts are null, never invented.
  assert s["plus_vanilla10"]["ours"] is None and s["plus_staircase50"]["holds"] is None
  table = summary.summary_table(s)
  assert "| libero_vanilla10 | 90.0 (" in table and "| plus_vanilla50 | not measured | 70.6 |" in table


def test_summary_calls_a_reversed_ordering_false_and_averages_perturbation_families():
  files = {"v10": _result("vanilla", 40, h_exec=10), "v50": _result("vanilla", 80),
           "st": _result("staircase", 20)}
  for fam, (a, b, c) in {"camera": (80, 40, 60), "light": (60, 40, 80)}.items():
    files[f"p10_{fam}"] = _result("vanilla", a, h_exec=10, perturbation=fam)
    files[f"p50_{fam}"] = _result("vanilla", b, perturbation=fam)
    files[f"pst_{fam}"] = _result("staircase", c, perturbation=fam)
  files["pst_noise"] = _result("staircase", 0, perturbation="noise")  # a family the others lack
  s = summary.build_summary(files)
  assert s["plus_staircase50"]["source"] == ["pst_camera", "pst_light"]
  assert s["libero_vanilla50"]["holds"] is False and s["libero_staircase50"]["holds"] is False
  assert s["plus_vanilla10"]["ours"] == 70.0 and s["plus_vanilla10"]["n"] == 200
  assert s["plus_staircase50"]["holds"] is True  # 70 vs 40 (significant), 70 vs 70 (matches)


def test_two_proportion_z_is_zero_without_evidence_and_signed():
  assert summary.two_proportion_z(0, 0, 5, 10) == 0.0 and summary.two_proportion_z(10, 10, 10, 10) == 0.0
  assert summary.two_proportion_z(60, 100, 40, 100) > 1.96 > summary.two_proportion_z(52, 100, 48, 100) > 0


def test_each_claim_group_comes_from_one_study_the_first_that_measured_all_its_policies():
  base = {"v10": _result("vanilla", 13, h_exec=10), "v50": _result("vanilla", 12),
          "st": _result("staircase", 33),
          "dyn_v20": _result("vanilla", 13, h_exec=20, dynamic=True, latency="measured")}  # no dyn v50/st
  cpu = {"v10": _result("vanilla", 64, h_exec=10), "v50": _result("vanilla", 38),
         "st": _result("staircase", 36), "p10": _result("vanilla", 20, h_exec=10, perturbation="light"),
         "p50": _result("vanilla", 19, perturbation="light"), "pst": _result("staircase", 18, perturbation="light")}
  s = summary.build_summary(base, cpu)
  assert s["libero_vanilla10"]["ours"] == 13.0 and s["libero_staircase50"]["ours"] == 33.0
  assert s["libero_vanilla10"]["checkpoints"] == [{"preset": None, "objective": None, "step": None}]
  assert s["plus_vanilla10"]["ours"] == 20.0 and s["plus_staircase50"]["source"] == ["pst"]
  # Only the base study has any dynamic result: its vanilla(20) stands alone, never mixed with cpu.
  assert s["dynamic_vanilla20"]["ours"] == 13.0 and s["dynamic_staircase50"]["ours"] is None
  assert s["dynamic_staircase50"]["holds"] is None
  assert summary.build_summary(cpu, base)["libero_vanilla10"]["ours"] == 64.0


def test_summary_averages_over_the_suites_that_all_three_policies_were_evaluated_on():
  files = {}
  for suite, (a, b, c) in {"spatial": (40, 20, 60), "goal": (60, 40, 80)}.items():
    files[f"{suite}/vanilla_h10.json"] = _result("vanilla", a, h_exec=10, suite=suite)
    files[f"{suite}/vanilla_h50.json"] = _result("vanilla", b, suite=suite)
    files[f"{suite}/staircase.json"] = _result("staircase", c, suite=suite)
  files["long/staircase.json"] = _result("staircase", 0, suite="long")  # vanilla never ran there
  files["spatial/staircase_small.json"] = _result("staircase", 0, n=20)  # fewer episodes: not chosen
  s = summary.build_summary(files)
  assert s["libero_staircase50"]["source"] == ["goal/staircase.json", "spatial/staircase.json"]
  assert s["libero_staircase50"]["ours"] == 70.0 and s["libero_staircase50"]["n"] == 200
  assert s["libero_vanilla10"]["ours"] == 50.0 and s["libero_vanilla50"]["ours"] == 30.0


def test_host_claims_come_from_each_hosts_own_results_and_never_answer_the_lawam_keys():
  files = {"v10": _result("vanilla", 60, h_exec=10), "v50": _result("vanilla", 40),
           "st": _result("staircase", 38),
           # pi05: better in every policy; it must not leak into the libero_* keys.
           "pi05/v10": _result("vanilla", 82, h_exec=10, host="pi05"),
           "pi05/v50": _result("vanilla", 58, host="pi05", n_steps=5),
           # 10 Euler steps, seen first (names sort): it must still lose to the paper's K steps.
           "pi05/10steps/v50": _result("vanilla", 20, host="pi05"),
           "pi05/st": _result("staircase", 82, host="pi05"),
           "pi05/st_dyn": _result("staircase", 0, host="pi05", dynamic=True),  # not a static result
           "flower/v50": _result("vanilla", 40, host="flower"),
           "flower/st": _result("staircase", 64, host="flower")}  # no vanilla(10): no verdict
  s = summary.build_summary(files)
  assert s["libero_staircase50"]["ours"] == 38.0 and s["libero_staircase50"]["source"] == ["st"]
  assert s["libero_vanilla10"]["ours"] == 60.0
  pi = s["hosts_pi05"]
  assert pi["ours"] == 24.0 and pi["unit"] == "points" and pi["paper"] == 30.15
  assert pi["staircase50"]["source"] == ["pi05/st"] and pi["vanilla10"]["ours"] == 82.0
  assert pi["holds"] is True  # 82 vs 58 significant, 82 vs 82 matches
  assert pi["vanilla50"]["source"] == ["pi05/v50"] and pi["vanilla50"]["n_steps"] == [5]
  assert "n_steps" not in pi["staircase50"]
  assert s["hosts_lawam"]["ours"] == -2.0 and s["hosts_lawam"]["holds"] is False  # 38 < 40, 38 < 60
  assert s["hosts_flower"]["ours"] is None and s["hosts_flower"]["holds"] is None
  table = summary.summary_table(s)
  assert "| hosts_pi05 | +24.0 points (staircase 82.0, vanilla(50) 58.0, vanilla(10) 82.0;" in table
  assert "| hosts_flower | not measured | +14.1 points | not measured |" in table


def test_refresh_claim_pairs_each_checkpoint_with_its_held_twin_and_never_counts_it_as_staircase():
  def staircase(successes, workdir, refresh=True):
    r = _result("staircase", successes)
    r["config"].update(workdir=workdir, checkpoint_step=2000, refresh=refresh, seed=0, split="test")
    return r
  files = {"a_on.json": staircase(60, "A"), "a_off.json": staircase(40, "A", refresh=False),
           "b_on.json": staircase(50, "B"), "b_off.json": staircase(30, "B", refresh=False),
           "c_on.json": staircase(90, "C")}  # no held twin: not part of the ablation
  files["a_held1.json"] = dict(staircase(0, "A", refresh=False))  # held at one boundary: a diagnostic
  files["a_held1.json"]["config"]["held"] = [1]
  s = summary.build_summary(files)
  e = s[summary.REFRESH_KEY]
  assert e["pairs"] == 2 and e["refresh"]["n"] == e["held"]["n"] == 200
  assert e["ours"] == 20.0 and e["holds"] is True  # 110/200 vs 70/200: z = 4.0
  # The twins ran the same episodes (the first k succeed): 20 + 20 solved only refreshed, none only held.
  assert e["paired"] == {"won": 40, "lost": 0, "z": 6.32}
  # The held runs are not the staircase: libero_staircase50 reads the refreshed ones only.
  assert not {"a_off.json", "b_off.json"} & set(s["libero_staircase50"]["source"])
  files["b_off.json"] = staircase(62, "B", refresh=False)  # now 110 vs 102: no significant gain
  assert summary.build_summary(files)[summary.REFRESH_KEY]["holds"] == "partly"
  assert "| refresh_staircase50 | +" in summary.summary_table(summary.build_summary(files))


def _replicate(schedule, successes, run, *, refresh=True, **kw):
  r = _result(schedule, successes, **kw)
  r["config"].update(workdir=f"/tmp/p/root/ft-{schedule}", train_run_id=run, checkpoint_step=1000,
                     refresh=refresh, seed=0, split="test")
  return r


def test_replicate_runs_of_one_recipe_pool_per_cell_and_a_plain_study_keeps_one():
  files = {}
  for d, run, (a, b, c, held) in (("s28", "r1", (76, 68, 75, 62)), ("s30", "r2", (78, 72, 78, 73)),
                                  ("s31", "r3", (74, 70, 80, 71))):
    files[f"{d}/v10.json"] = _replicate("vanilla", a, run, h_exec=10)
    files[f"{d}/v50.json"] = _replicate("vanilla", b, run)
    files[f"{d}/st.json"] = _replicate("staircase", c, run)
    files[f"{d}/st_held.json"] = _replicate("staircase", held, run, refresh=False)
  s = summary.build_summary(summary.Replicates(files))
  st, v50 = s["libero_staircase50"], s["libero_vanilla50"]
  assert st["n"] == 300 and st["successes"] == 233 and st["runs"] == 3
  assert st["ours"] == pytest.approx(233 / 3, abs=0.01) and v50["ours"] == pytest.approx(210 / 3, abs=0.01)
  assert st["source"] == ["s28/st.json", "s30/st.json", "s31/st.json"]
  # The verdict reads the pooled episodes: 233/300 vs 210/300 is significant (z = 2.1), each run alone is not.
  assert st["holds"] is True and s["hosts_lawam"]["staircase50"]["n"] == 300
  for d in ("s28", "s30", "s31"):
    one = {k: v for k, v in files.items() if k.startswith(d)}
    assert summary.build_summary(summary.Replicates(one))["libero_staircase50"]["holds"] == "partly"
  e = s[summary.REFRESH_KEY]  # every run's pair pools
  assert e["pairs"] == 3 and e["held"]["n"] == 300 and e["ours"] == pytest.approx((233 - 206) / 3, abs=0.01)
  plain = summary.build_summary(files)  # not declared replicates: one result per cell, as before
  assert plain["libero_staircase50"]["n"] == 100 and "runs" not in plain["libero_staircase50"]


def test_replicates_of_different_recipes_name_the_field_that_differs():
  files = {"a/st.json": _replicate("staircase", 80, "r1"), "b/st.json": _replicate("staircase", 70, "r2"),
           "a/v10.json": _replicate("vanilla", 70, "r1", h_exec=10),
           "a/v50.json": _replicate("vanilla", 60, "r1")}
  files["b/st.json"]["config"]["checkpoint_step"] = 2000
  with pytest.raises(ValueError, match=r"config\['checkpoint_step'\]: 1000 in a/st.json, 2000 in b/st.json"):
    summary.build_summary(summary.Replicates(files))
  # A 10-step vanilla beside a run's 5-step one is another kind, not a replicate: never pooled.
  files["b/st.json"]["config"]["checkpoint_step"] = 1000
  files["a/v10x5.json"] = _replicate("vanilla", 90, "r1", h_exec=10, n_steps=5)
  files["b/v10x5.json"] = _replicate("vanilla", 80, "r2", h_exec=10, n_steps=5)
  v10 = summary.build_summary(summary.Replicates(files))["libero_vanilla10"]
  assert v10["source"] == ["a/v10x5.json", "b/v10x5.json"] and v10["ours"] == 85.0 and v10["runs"] == 2


def test_plus_claims_take_the_protocols_level_where_a_family_was_run_at_several():
  files = {"v10": _result("vanilla", 90, h_exec=10, perturbation="camera"),
           "v50": _result("vanilla", 60, perturbation="camera")}
  for name, level, k, n in (("st_l2", 2, 30, 100), ("st_l3", 3, 10, 400)):  # level 3 has more episodes
    files[name] = _result("staircase", k, n=n, perturbation="camera")
    files[name]["config"]["level"] = level
  assert summary.build_summary(files)["plus_staircase50"]["source"] == ["st_l2"]


def test_our_own_perturbation_family_answers_none_of_the_libero_plus_claims():
  files = {f"{p}.json": _result(s, k, h_exec=h, perturbation="displace")
           for p, s, k, h in (("v10", "vanilla", 90, 10), ("v50", "vanilla", 60, 50), ("st", "staircase", 88, 50))}
  s = summary.build_summary(files)
  assert all(s[k]["ours"] is None for k in ("plus_vanilla10", "plus_vanilla50", "plus_staircase50"))


def test_sampler_step_variants_and_the_backbone_diagnostic_answer_no_claim():
  files = {"v10.json": _result("vanilla", 60, h_exec=10), "st.json": _result("staircase", 50)}
  one_step = _result("vanilla", 95, h_exec=10)
  one_step["config"]["n_steps"] = 1
  diag = _result("staircase", 99)
  diag["config"]["refresh_backbone"] = True
  cold = _result("staircase", 98)
  cold["config"]["noise_scale"] = 0.0
  files["st_noise0.json"] = cold  # the temperature diagnostic answers no claim either
  streamed = _result("staircase", 97)
  streamed["config"]["objective"] = "vanilla"  # Algorithm 1 on a vanilla-trained checkpoint
  files["st_on_vanilla.json"] = streamed
  s = summary.build_summary(dict(files, **{"v10_1step.json": one_step, "st_backbone.json": diag}))
  assert s["libero_vanilla10"]["source"] == ["v10.json"] and s["libero_vanilla10"]["ours"] == 60.0
  assert s["libero_staircase50"]["source"] == ["st.json"]


def test_vanilla_with_the_papers_euler_steps_answers_before_ten_steps_and_says_which():
  ten = _result("vanilla", 60, h_exec=10, n=200)  # recorded without n_steps: the old default 10
  paper = _result("vanilla", 70, h_exec=10)
  paper["config"]["n_steps"] = 5  # K
  files = {"v10.json": ten, "st.json": _result("staircase", 50)}
  s = summary.build_summary(files)
  assert s["libero_vanilla10"]["n_steps"] == [10] and "n_steps" not in s["libero_staircase50"]
  s = summary.build_summary(dict(files, **{"v10x5.json": paper}))  # fewer episodes, still first
  assert s["libero_vanilla10"]["source"] == ["v10x5.json"] and s["libero_vanilla10"]["n_steps"] == [5]


def test_convergence_claims_compare_the_three_policies_at_their_last_common_milestone():
  e = lambda s, n=50: {"sr": 100.0 * s / n, "successes": s, "episodes": n, "ci": [0.0, 100.0], "source": "f"}
  sr = {"4": {"staircase": {"1000": e(10), "2000": e(40), "4000": e(45)},  # 4000: staircase only
              "vanilla_h50": {"1000": e(0), "2000": e(5)},
              "vanilla_h10": {"1000": e(20), "2000": e(38)}},
        "16": {"staircase": {"2000": e(20)}, "vanilla_h50": {"2000": e(30)}, "vanilla_h10": {"2000": e(45)}},
        "64": {"staircase": {"2000": e(20)}}}
  c = summary.convergence_claims(sr)
  b4 = c["convergence_b4"]
  assert b4["step"] == 2000 and b4["ours"] == 70.0 and b4["paper"] == 40.3
  assert b4["holds"] == "partly"  # beats vanilla(50) (z ~ 7), level with vanilla(10)
  assert b4["vanilla10"]["successes"] == 38 and b4["staircase50"]["n"] == 50
  assert c["convergence_b16"]["holds"] is False and c["convergence_b16"]["paper"] is None
  assert c["convergence_b64"]["ours"] is None and c["convergence_b64"]["holds"] is None
  table = summary.summary_table(c)
  assert "| convergence_b4 | +70.0 points (staircase 80.0, vanilla(50) 10.0, vanilla(10) 76.0;" in table
  assert "| convergence_b16 |" in table and "not quoted" in table


def test_convergence_pools_seeds_of_one_recipe_and_never_another_horizon():
  e = lambda s, h, seed: {"sr": 2.0 * s, "successes": s, "episodes": 50, "ci": [0.0, 100.0],
                          "source": f"s{seed}", "horizon": h, "train_seed": seed}
  run = lambda h, seed, st, v10, v50, step="6000": {"4": {
      "staircase": {step: e(st, h, seed)}, "vanilla_h10": {step: e(v10, h, seed)},
      "vanilla_h50": {step: e(v50, h, seed)}}}
  a, b = run(6000, 2026, 46, 40, 27), run(6000, 2027, 46, 41, 29)
  other = run(2000, 2026, 0, 23, 0, step="2000")  # another cosine: not a seed of the recipe
  c = summary.convergence_claims(a, other, b)["convergence_b4"]
  assert c["runs"] == 2 and c["horizon"] == 6000 and c["step"] == 6000
  assert c["staircase50"]["n"] == 100 and c["staircase50"]["successes"] == 92
  assert c["vanilla10"]["ours"] == 81.0 and c["vanilla10"]["train_seeds"] == [2026, 2027]
  assert c["holds"] is True  # 92 vs 81 over 100 episodes each: z = 2.3
  alone = summary.convergence_claims(a)["convergence_b4"]
  assert alone["runs"] == 1 and alone["holds"] == "partly"  # 92 vs 80 over 50: z = 1.7
  assert summary.convergence_claims(other, a)["convergence_b4"]["step"] == 2000  # the first sets it


def _bench(host, cells, *, K=5, n_steps=5):
  """An experiments.bench output: cells = {schedule: {rung: (act/s, TTFA ms)}}."""
  scheds = {}
  for name, rungs in cells.items():
    cell = {"h_exec": 10 if name == "vanilla10" else 50,
            "rungs": {r: {"actions_per_second": a, "ttfa_ms": t, "latency_ms_p50": 1.0}
                      for r, (a, t) in rungs.items()}}
    if name.startswith("vanilla"):
      cell["n_steps"] = n_steps
    scheds[name] = cell
  return {"host": host, "preset": f"{host}-x", "K": K, "device": "card", "schedules": scheds}


def test_speed_claims_take_one_file_and_one_rung_and_test_both_paper_factors():
  lawam = _bench("lawam", {"vanilla10": {"fused": (692.3, 14.44), "split": (800.0, 12.0)},
                           "staircase": {"fused": (2624.0, 9.79), "split": (3000.0, 6.0)}})
  flower = _bench("flower", {"vanilla10": {"split": (958.0, 10.44)}, "staircase": {"split": (3581.0, 6.41)}})
  ten_steps = _bench("pi05", {"vanilla10": {"fused": (300.0, 30.0)}, "staircase": {"fused": (2000.0, 10.0)}},
                     n_steps=10)  # vanilla not at the paper's K steps: no answer
  c = summary.speed_claims(("l.json", lawam), ("f.json", flower), ("p.json", ten_steps))
  la = c["speed_lawam"]
  assert la["rung"] == "fused" and la["source"] == "l.json"  # fused preferred over split
  assert la["ours"] == round(2624.0 / 692.3, 2) and la["ttfa_cut"] == round(100 * (1 - 9.79 / 14.44), 1)
  assert la["paper"] == 3.62 and la["paper_ttfa_cut"] == 40.7
  assert la["holds"] == "partly"  # 3.79x beats the paper's 3.62x, the TTFA cut (32%) does not
  assert c["speed_flower"]["holds"] is True and c["speed_flower"]["rung"] == "split"  # 3.74x, -38.6%
  assert c["speed_pi05"]["ours"] is None and c["speed_pi05"]["holds"] is None
  slower = _bench("pi05", {"vanilla10": {"fused": (500.0, 10.0)}, "staircase": {"fused": (400.0, 9.0)}})
  assert summary.speed_claims(("s.json", slower))["speed_pi05"]["holds"] is False
  # The first file that answers a host wins.
  assert summary.speed_claims(("a", flower), ("b", _bench("flower", {
      "vanilla10": {"fused": (1.0, 1.0)}, "staircase": {"fused": (2.0, 0.5)}})))["speed_flower"]["source"] == "a"
  table = summary.summary_table(c)
  assert "| speed_lawam | 3.79x act/s (2624 vs 692), TTFA -32.2% (9.79 vs 14.44 ms; fused, card) | 3.62x, TTFA -40.7% | partly |" in table
  assert "| speed_pi05 | not measured |" in table


def test_speed_claims_name_a_file_that_is_no_bench_output():
  with pytest.raises(ValueError, match=r"sr\.json: not an experiments\.bench output"):
    summary.speed_claims(("sr.json", {"4": {"staircase": {}}}))


def test_two_proportion_z_pools_the_episodes_of_unequal_sides():
  # 9/10 against 50/100: the pooled rate is 59/110, not the mean of the two rates (0.7).
  p = 59 / 110
  want = (0.9 - 0.5) / np.sqrt(p * (1 - p) * (1 / 10 + 1 / 100))
  assert summary.two_proportion_z(9, 10, 50, 100) == pytest.approx(want, rel=1e-9)
  assert summary.two_proportion_z(50, 100, 9, 10) == pytest.approx(-want, rel=1e-9)


def test_a_key_averages_its_suites_even_when_their_episode_counts_differ():
  files = {}
  for suite, n, (a, b, c) in (("spatial", 100, (90, 40, 80)), ("goal", 20, (18, 4, 2))):
    files[f"{suite}/v10.json"] = _result("vanilla", a, n=n, h_exec=10, suite=suite)
    files[f"{suite}/v50.json"] = _result("vanilla", b, n=n, suite=suite)
    files[f"{suite}/st.json"] = _result("staircase", c, n=n, suite=suite)
  st = summary.build_summary(files)["libero_staircase50"]
  assert st["ours"] == 45.0  # (80 % + 10 %) / 2, the paper's mean over suites; pooled would be 68.3
  assert (st["successes"], st["n"]) == (82, 120)  # the CI and the z-test pool the episodes


def test_a_claim_with_one_ordering_met_and_one_reversed_holds_partly():
  # The staircase beats vanilla(50) significantly but is significantly worse than vanilla(10).
  files = {"v10": _result("vanilla", 95, h_exec=10), "v50": _result("vanilla", 40),
           "st": _result("staircase", 65)}
  s = summary.build_summary(files)
  assert s["libero_staircase50"]["holds"] == "partly"
  assert s["hosts_lawam"]["holds"] == "partly"


def test_convergence_compares_at_the_numerically_last_common_milestone():
  e = lambda s: {"sr": 2.0 * s, "successes": s, "episodes": 50, "ci": [0.0, 100.0], "source": "f"}
  sr = {"4": {p: {"2000": e(10), "10000": e(k)}
              for p, k in (("staircase", 45), ("vanilla_h50", 5), ("vanilla_h10", 20))}}
  c = summary.convergence_claims(sr)["convergence_b4"]
  assert c["step"] == 10000 and c["ours"] == 80.0  # 10000 > 2000 although "10000" < "2000" as text
