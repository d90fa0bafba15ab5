"""experiments.eval end to end on a fake env: the result file's contract and one-line input errors."""

import json
import math
import re
import types

import jax
import numpy as np
import pytest

from experiments import eval as eval_lib
from experiments import sweep as sweep_lib

from sjax import results
from sjax.train import checkpoint
from test_policy import tiny, pixel_env  # noqa: F401  (shared fixtures)


def test_unknown_perturbation_and_wrong_preset_fail_with_one_line(tiny, pixel_env):  # noqa: F811
  cfg = tiny[0]
  with pytest.raises(eval_lib.EvalError, match="did you mean 'camera'") as err:
    eval_lib.check_inputs(cfg, pixel_env, "camra", None)
  assert "\n" not in str(err.value)
  with pytest.raises(eval_lib.EvalError, match="preset 'tiny'"):
    eval_lib.check_inputs(cfg, pixel_env, None, "small")
  small_env = types.SimpleNamespace(image_size=32, cameras=("third", "wrist"))
  with pytest.raises(eval_lib.EvalError, match="32px"):
    eval_lib.check_inputs(cfg, small_env, None, None)


def test_eval_writes_a_result_with_every_contract_field(tiny, pixel_env, tmp_path):  # noqa: F811
  cfg, params, norm = tiny
  eval_lib._RESTORED[("init:tiny", "best")] = checkpoint.Restored(
      config=cfg, params=params, norm=norm, objective="init", step=0, train_seed=7, run_id="r0",
      data_exec_noise=0.1, boundary_jitter=5, data_dagger_beta=0.5, refresh_only="f_hat")
  eval_lib._ENVS[("fake", False, cfg.image_size)] = pixel_env
  r = eval_lib.evaluate(workdir="init:tiny", schedule="staircase", episodes_per_task=2, suite="fake",
                        bench=True, bench_calls=3, max_steps=30)
  path = str(tmp_path / "r.json")
  results.write(path, r)
  loaded = json.load(open(path))
  for field in results.REQUIRED_FIELDS:
    assert field in loaded, field
  assert loaded["episodes"] == 4 and set(loaded["per_task"]) == {"right", "up_left"}
  assert loaded["actions_per_second"] > 0 and loaded["ttfa_ms"] > 0
  assert loaded["throughput"]["env_steps_per_second"] > 0
  assert loaded["config"]["split"] == "test" and loaded["config"]["K"] == cfg.K
  # Which training: its seed, its run (where two share a path), its data's DART noise, its jitter.
  keys = ("train_seed", "train_run_id", "train_exec_noise", "train_boundary_jitter", "train_dagger_beta",
          "train_refresh_only")
  assert {k: loaded["config"][k] for k in keys} == {
      "train_seed": 7, "train_run_id": "r0", "train_exec_noise": 0.1, "train_boundary_jitter": 5,
      "train_dagger_beta": 0.5, "train_refresh_only": "f_hat"}
  # 30 steps at G = 10: 3 calls, one plan; the staircase backbone runs once per episode.
  assert loaded["counters"]["backbone_calls"] == pytest.approx(1.0)
  assert loaded["counters"]["actions_per_backbone_call"] == pytest.approx(30.0)


def test_settings_in_one_rollout_equal_their_own_evaluations(tiny, pixel_env):  # noqa: F811
  """evaluate_variants runs several settings in one program; each result equals its own evaluate."""
  cfg, params, norm = tiny
  eval_lib._RESTORED[("init:tiny", "best")] = checkpoint.Restored(
      config=cfg, params=params, norm=norm, objective="init", step=0)
  eval_lib._ENVS[("fake", False, cfg.image_size)] = pixel_env
  common = dict(workdir="init:tiny", episodes_per_task=2, suite="fake", max_steps=30, bench=False)
  stair = [dict(schedule="staircase"), dict(schedule="gated", threshold=-math.inf, min_commit=1),
           dict(schedule="staircase", h_exec=20)]
  vanilla = [dict(schedule="vanilla", h_exec=5), dict(schedule="vanilla", h_exec=10)]
  shared = eval_lib.evaluate_variants(stair, **common) + eval_lib.evaluate_variants(vanilla, **common)
  # 30 steps: the staircase plans once, commit-1 at each of its 3 calls, h_exec=20 twice;
  # vanilla(5) six times and vanilla(10) three times (shared emit 5, so twice the calls).
  assert [r["counters"]["backbone_calls"] for r in shared] == [1.0, 3.0, 2.0, 6.0, 3.0]
  assert [r["config"]["variants_in_rollout"] for r in shared] == [3, 3, 3, 2, 2]
  assert shared[1]["config"]["gate"] == "commit-1" and shared[2]["config"]["h_exec"] == 20
  for variant, r in ((stair[0], shared[0]), (stair[1], shared[1]), (vanilla[1], shared[4])):
    own = eval_lib.evaluate(**variant, **common)
    assert (r["per_task"], r["counters"], r["mean_sr"]) == (own["per_task"], own["counters"], own["mean_sr"])
    assert dict(r["config"], variants_in_rollout=1) == own["config"]
  with pytest.raises(eval_lib.EvalError, match="need two programs"):
    eval_lib.evaluate_variants(stair + vanilla, **common)
  # The held ablation takes per-boundary holds as a knob: one program, each recorded in its config.
  held = eval_lib.evaluate_variants([dict(schedule="staircase"), dict(schedule="staircase", held="1"),
                                     dict(schedule="staircase", held=range(1, cfg.K))],
                                    refresh=False, **common)
  assert [r["config"]["held"] for r in held] == [None, [1], None]  # all boundaries: the plain ablation
  assert [r["config"]["variants_in_rollout"] for r in held] == [3, 3, 3]
  every = f"1-{cfg.K - 1}"  # holds every boundary: still refused with the refresh on
  for variants, kw, match in (([dict(schedule="staircase", held="1")], {}, "held ablation"),
                              ([dict(schedule="staircase", held=every)], {}, "held ablation"),
                              ([dict(schedule="staircase", held=[])], dict(refresh=False), "one or more"),
                              ([dict(schedule="staircase", held=[1.5])], dict(refresh=False), "integer"),
                              ([dict(schedule="staircase", held=1)], dict(refresh=False), "held"),
                              ([dict(schedule="vanilla", held="1")], dict(refresh=False), "staircase / gated"),
                              ([dict(schedule="staircase", held="0")], dict(refresh=False), "held boundaries")):
    with pytest.raises(eval_lib.EvalError, match=match):
      eval_lib.evaluate_variants(variants, **kw, **common)


def test_evaluation_seeds_are_disjoint_between_splits_and_stable():
  test = np.asarray(jax.random.key_data(eval_lib.episode_keys(0, "test", 50)))
  val = np.asarray(jax.random.key_data(eval_lib.episode_keys(0, "validation", 50)))
  # gen_data's episodes: split(fold_in(key(seed), shard), n) for shards 0, 1, 2, ...
  train_like = np.concatenate([np.asarray(jax.random.key_data(jax.random.split(
      jax.random.fold_in(jax.random.key(0), shard), 50))) for shard in range(4)])
  rows = lambda a: {tuple(r) for r in a}
  assert not rows(test) & rows(val) and not rows(test) & rows(train_like)
  np.testing.assert_array_equal(test, np.asarray(jax.random.key_data(eval_lib.episode_keys(0, "test", 50))))


def test_sweep_plans_every_group_and_skips_infeasible_horizons():
  jobs = dict(sweep_lib.plan_jobs(workdir="S", vanilla_workdir="V", groups=sweep_lib.GROUPS,
                                  workdirs=[("K3G10", "A")], host_workdirs=[("pi05", "P")], h_max=30,
                                  latencies=["none", "300/40"], turntable_speeds=["22.5", "45"],
                                  staircase_h_exec=["10", "20", "30"], held_boundaries=["1", "2-4"]))
  assert [j for j in jobs if j.startswith("vanilla_h")] == ["vanilla_h1", "vanilla_h5", "vanilla_h10",
                                                           "vanilla_h20", "vanilla_h30"]
  # Staircase horizons below h_max share the staircase's program; h_max itself is "staircase".
  assert [j for j in jobs if re.fullmatch(r"staircase_h\d+", j)] == ["staircase_h10", "staircase_h20"]
  assert jobs["staircase_h10"] == dict(workdir="S", schedule="staircase", h_exec=10)
  assert sweep_lib._program(jobs["staircase_h10"]) == sweep_lib._program(jobs["staircase"])
  assert jobs["gated_commit3"]["threshold"] == -math.inf and jobs["gated_commit3"]["min_commit"] == 3
  assert {f"gated_p{p}" for p in (50, 70, 80, 90, 95)} <= set(jobs)
  assert sum(j.startswith("pert_") for j in jobs) == 7 * 4  # staircase, vanilla 10 and 50, the expert
  assert jobs["expert"] == dict(workdir="expert", tasks_of="S")  # on the staircase's training tasks
  assert jobs["pert_layout_expert"]["perturbation"] == "layout" and "host_pi05_expert" not in jobs
  assert jobs["staircase_K3G10"]["workdir"] == "A" and jobs["host_pi05_staircase"]["workdir"] == "P"
  assert jobs["dynamic_vanilla10"]["dynamic"] is True
  # The ablation is its own program (refresh is not a knob) on the staircase checkpoint.
  assert jobs["staircase_norefresh"] == dict(workdir="S", schedule="staircase", refresh=False)
  assert sweep_lib._program(jobs["staircase_norefresh"]) != sweep_lib._program(jobs["staircase"])
  # held at the staircase's shorter horizons too, in the full-chunk ablation's program
  assert [j for j in jobs if j.startswith("staircase_norefresh_")] == ["staircase_norefresh_h10",
                                                                      "staircase_norefresh_h20"]
  assert jobs["staircase_norefresh_h20"] == dict(workdir="S", schedule="staircase", refresh=False, h_exec=20)
  assert sweep_lib._program(jobs["staircase_norefresh_h20"]) == sweep_lib._program(jobs["staircase_norefresh"])
  # some boundaries held only: full chunk and the shorter horizons, again the ablation's program
  assert [j for j in jobs if j.startswith("staircase_held")] == [
      "staircase_held1", "staircase_held1_h10", "staircase_held1_h20",
      "staircase_held2-4", "staircase_held2-4_h10", "staircase_held2-4_h20"]
  assert jobs["staircase_held2-4_h20"] == dict(workdir="S", schedule="staircase", refresh=False, held="2-4",
                                               h_exec=20)
  assert sweep_lib._program(jobs["staircase_held2-4_h20"]) == sweep_lib._program(jobs["staircase_norefresh"])
  # Knowing (K, G), the sweep drops the horizons where a set holds none or all of the boundaries
  # that run (at H_exec 20 only boundary 1 runs), and refuses a boundary outside 1..K-1.
  plan = lambda held, **kw: [j for j, _ in sweep_lib.plan_jobs(
      workdir="S", vanilla_workdir="V", groups=["refresh"], h_max=50, staircase_h_exec=["10", "20", "30", "40"],
      held_boundaries=held, **kw) if j.startswith("staircase_held")]
  assert plan(["1", "2-4"], chunking=(5, 10)) == [
      "staircase_held1", "staircase_held1_h30", "staircase_held1_h40",
      "staircase_held2-4", "staircase_held2-4_h30", "staircase_held2-4_h40"]
  assert plan(["1-4"], chunking=(5, 10)) == []  # every boundary everywhere: the plain ablation
  with pytest.raises(ValueError, match="not in 1..K-1"):
    plan(["2-5"], chunking=(5, 10))
  halves = [jobs["staircase_refresh_h"], jobs["staircase_refresh_f"]]  # each half its own program
  assert [kw["refresh_only"] for kw in halves] == ["h", "f_hat"]
  assert len({sweep_lib._program(kw) for kw in halves + [jobs["staircase"]]}) == 3
  lat = {j: kw for j, kw in jobs.items() if j.startswith("lat_")}
  # vanilla 10/20 (50 > h_max), async vanilla, RTC, staircase at 2 latencies x 2 speeds
  assert len(lat) == 5 * 2 * 2
  assert lat["lat_rtc_300-40_45"] == dict(workdir="V", schedule="rtc", latency="300/40",
                                            turntable_speed=45.0, dynamic=True)
  assert lat["lat_staircase_none_22p5"]["workdir"] == "S"


def test_sweep_resumes_by_skipping_complete_results_and_groups_settings_into_one_program(
    tmp_path, monkeypatch):
  calls = []

  def fake_variants(variants, **kw):
    calls.append([v.get("h_exec", v["schedule"]) for v in variants])
    return [results.summarize(["a"], ["s"], np.zeros(2, np.int32), np.ones(2, bool), np.ones(2),
                              np.ones(2), np.ones(2), np.zeros(2, bool), None,
                              config=dict(kw, **v, K=5, n_steps=kw.get("n_steps") or 5))
            for v in variants]
  monkeypatch.setattr(eval_lib, "evaluate_variants", fake_variants)
  jobs = [("vanilla_h10", dict(workdir="V", schedule="vanilla", h_exec=10)),
          ("staircase", dict(workdir="S", schedule="staircase")),
          ("vanilla_h50", dict(workdir="V", schedule="vanilla", h_exec=50)),
          ("gated_commit3", dict(workdir="S", schedule="gated", threshold=-math.inf, min_commit=3)),
          ("pert_noise_vanilla10", dict(workdir="V", schedule="vanilla", h_exec=10, perturbation="noise"))]
  (tmp_path / "staircase.json").write_text("{truncated")  # a partial file is redone
  done = {n: "done" for n, _ in jobs}
  assert sweep_lib.run_sweep(jobs, str(tmp_path)) == done
  assert calls == [[10, 50], ["staircase", "gated"], [10]]  # three programs for five results
  assert json.load(open(tmp_path / "vanilla_h50.json"))["config"]["h_exec"] == 50
  assert sweep_lib.run_sweep(jobs, str(tmp_path)) == {n: "skipped" for n in done}
  (tmp_path / "vanilla_h50.json").unlink()
  calls.clear()
  sweep_lib.run_sweep(jobs, str(tmp_path))
  assert calls == [[50]]  # only what is missing reruns
  old = results.load(str(tmp_path / "vanilla_h10.json"))
  old["config"]["n_steps"] = 10  # a result from when vanilla's default took 10 Euler steps
  results.write(str(tmp_path / "vanilla_h10.json"), old)
  calls.clear()
  sweep_lib.run_sweep(jobs, str(tmp_path))
  assert calls == [[10]]  # redone at the K steps asked for, not skipped
  assert sweep_lib.run_sweep(jobs, str(tmp_path), n_steps=10)["vanilla_h10"] == "done"
  # A result of other settings is rerun, not kept under this launch's name.
  calls.clear()
  assert sweep_lib.run_sweep(jobs[:1], str(tmp_path), n_steps=10, episodes_per_task=3) == {"vanilla_h10": "done"}
  assert results.load(str(tmp_path / "vanilla_h10.json"))["config"]["episodes_per_task"] == 3
  assert sweep_lib.run_sweep(jobs[:1], str(tmp_path), n_steps=10, episodes_per_task=3) == {
      "vanilla_h10": "skipped"} and calls == [[10]]
  # A bad setting fails alone: its program-mates are retried one by one and still land.
  def picky(variants, **kw):
    if any(v.get("h_exec") == 60 for v in variants):
      raise eval_lib.EvalError("--h_exec=60 does not fit the checkpoint")
    return fake_variants(variants, **kw)
  monkeypatch.setattr(eval_lib, "evaluate_variants", picky)
  bad = [("vanilla_h60", dict(workdir="V", schedule="vanilla", h_exec=60)),
         ("vanilla_h20", dict(workdir="V", schedule="vanilla", h_exec=20))]
  status = sweep_lib.run_sweep(bad, str(tmp_path))
  assert status["vanilla_h20"] == "done" and status["vanilla_h60"].startswith("error: --h_exec=60")


def test_the_expert_is_scored_on_the_episodes_every_policy_is_scored_on(monkeypatch, tmp_path):
  """--workdir=expert: the scripted expert on the test split's episode keys (its SR is the ceiling)."""
  from sjax import policy as policy_lib  # pylint: disable=g-import-not-at-top
  from test_rollout import _expert_act, _expert_init, _expert_reference, _fake_env
  env = _fake_env()
  eval_lib._ENVS[("fake", False, 8)] = env
  monkeypatch.setattr(policy_lib, "expert_policy", lambda e: policy_lib.scripted_policy(_expert_init, _expert_act))
  r = eval_lib.evaluate_expert(suite="fake", episodes_per_task=12, seed=3)
  results.validate(r)
  task_ids = np.repeat(np.arange(2), 12)
  ref_success, ref_t = map(np.asarray, _expert_reference(env, task_ids, eval_lib.episode_keys(3, "test", 24)))
  assert 0 < ref_success.mean() < 1  # a non-trivial rate, so other episodes would show
  assert r["per_task"] == {"right": ref_success[:12].mean(), "up_left": ref_success[12:].mean()}
  assert r["counters"]["steps"] == pytest.approx(ref_t.mean())
  assert r["counters"]["backbone_calls"] == 0
  assert r["config"]["schedule"] == "expert" and r["config"]["split"] == "test"
  # The sweep's expert group writes the same result, and a perturbed one, and then skips both.
  jobs = [j for j in sweep_lib.plan_jobs(workdir="init:tiny", vanilla_workdir="V",
                                         groups=["expert", "perturbations"])
          if j[0] in ("expert", "pert_layout_expert")]
  assert sweep_lib.run_sweep(jobs, str(tmp_path), suite="fake", episodes_per_task=12, seed=3) == {
      "expert": "done", "pert_layout_expert": "done"}
  assert results.load(str(tmp_path / "expert.json"))["per_task"] == r["per_task"]
  assert results.load(str(tmp_path / "pert_layout_expert.json"))["per_perturbation"]["layout"]["level"] == 2
  assert set(sweep_lib.run_sweep(jobs, str(tmp_path), suite="fake", episodes_per_task=12).values()) == {"skipped"}
  with pytest.raises(eval_lib.EvalError, match="--suite"):
    eval_lib.evaluate_expert(suite=None)
  with pytest.raises(ValueError, match="did you mean 'layout'"):
    eval_lib.evaluate_expert(suite="fake", perturbation="layot")


def test_progress_is_counted_on_one_stage_place_and_lift_tasks_only():
  task = lambda name, *stages: types.SimpleNamespace(name=name, stages=stages)
  env = types.SimpleNamespace(tasks=(task("place", ("place", "cube", "bowl")), task("lift", ("lift", "cube", None)),
                                     task("push", ("push", "cube", "marker")),
                                     task("two", ("place", "cube", "bowl"), ("place", "ball", "plate"))))
  n = 8
  out = {"task_id": np.arange(n) % 4, "success": np.zeros(n, bool), "steps": np.ones(n, int),
         "backbone_calls": np.ones(n, int), "expert_calls": np.ones(n, int), "unstable": np.zeros(n, bool),
         "delta": None, "progress_lifted": np.ones(n, bool), "progress_over_goal": np.zeros(n, bool),
         "progress_released": np.zeros(n, bool)}
  r = eval_lib.summarize_episodes(env, "s", out, config={}, throughput={})
  assert sorted(r["per_task_progress"]) == ["lift", "place"]  # a push's over_goal is its success
  assert r["per_task_progress"]["place"] == {"episodes": 2, "failures": 2, "lifted": 2, "failed_lifted": 2,
                                             "over_goal": 0, "failed_over_goal": 0, "released": 0,
                                             "failed_released": 0}
  assert "per_task_progress_steps" not in r  # a rollout without the first steps
  # With the rollout's first steps (progress_{flag}_step), the counted tasks get them per episode.
  steps = {f"progress_{f}_step": np.full(n, s) for f, s in (("lifted", 7), ("over_goal", -1), ("released", -1))}
  timed = eval_lib.summarize_episodes(env, "s", {**out, **steps}, config={}, throughput={})
  assert timed["per_task_progress_steps"] == {
      t: {"lifted": [7, 7], "over_goal": [-1, -1], "released": [-1, -1]} for t in ("place", "lift")}
  del out["progress_lifted"]  # an env without the flags: no field
  assert "per_task_progress" not in eval_lib.summarize_episodes(env, "s", out, config={}, throughput={})
