"""The main job's stage plan and its resumption (launchers replaced by a recorder)."""

import os

from experiments import run as run_lib
from experiments import sweep as sweep_lib
from sjax import results


def _fake_launch(calls):
  def launch(stage, module, args, root):
    calls.append((stage, module))
    if module == "sweep":  # the evaluation leaves its missing result files behind, complete
      import numpy as np
      for name in run_lib.EVAL_RESULTS:
        path = os.path.join(args["out"], f"{name}.json")
        if not results.is_complete(path):
          r = results.summarize(["a"], ["s"], np.zeros(1, np.int32), np.ones(1, bool), np.ones(1),
                                np.ones(1), np.ones(1), np.zeros(1, bool), None, config=dict(args))
          results.write(path, r)
  return launch


def test_main_job_runs_every_stage_in_order_then_resumes_without_redoing_any(tmp_path):
  root = str(tmp_path / "main")
  calls = []
  s = run_lib.SCALES["cpu"]
  launched = run_lib.run_job(root, s, run_lib.STAGES, 0, launch=_fake_launch(calls))
  assert [m for _, m in calls] == ["gen_data", "pretrain", "train", "train", "sweep", "report"]
  assert launched[:4] == ["data", "pretrain", "train_vanilla", "train_staircase"]
  calls.clear()
  run_lib.run_job(root, s, run_lib.STAGES, 0, launch=_fake_launch(calls))
  assert calls == [("report", "report")]  # everything else is complete
  # A lost result is recomputed, and only it.
  os.remove(os.path.join(root, "results", "staircase.json"))
  calls.clear()
  run_lib.run_job(root, s, run_lib.STAGES, 0, launch=_fake_launch(calls))
  assert calls == [("eval", "sweep"), ("report", "report")]
  # New training settings rerun training (the train launcher resumes from its checkpoint).
  calls.clear()
  run_lib.run_job(root, dict(s, train_steps=s["train_steps"] * 2), run_lib.STAGES, 0,
                  launch=_fake_launch(calls))
  assert calls == [("train_vanilla", "train"), ("train_staircase", "train"), ("report", "report")]


def test_main_job_plan_wires_data_pretraining_and_checkpoints_together(tmp_path):
  plan = {stage: (module, args) for stage, module, args, _ in
          run_lib.plan(str(tmp_path), run_lib.SCALES["cpu"], 0)}
  data = plan["data"][1]["out"]
  assert plan["pretrain"][1]["data"] == data and plan["train_staircase"][1]["data"] == data
  assert plan["train_vanilla"][1]["pretrained"] == plan["pretrain"][1]["workdir"]
  ev = plan["eval"][1]
  assert ev["vanilla_workdir"] == plan["train_vanilla"][1]["workdir"]
  assert ev["workdir"] == plan["train_staircase"][1]["workdir"]
  # The sweep flags plan exactly the four results the job reports, with their settings.
  split = lambda v: [x for x in v.split(",") if x]
  jobs = dict(sweep_lib.plan_jobs(
      workdir=ev["workdir"], vanilla_workdir=ev["vanilla_workdir"], groups=split(ev["groups"]),
      vanilla_h_exec=split(ev["vanilla_h_exec"]), gate_percentiles=split(ev["gate_percentiles"]),
      commits=split(ev["commits"])))
  assert tuple(jobs) == run_lib.EVAL_RESULTS
  assert jobs["vanilla_h10"] == dict(workdir=ev["vanilla_workdir"], schedule="vanilla", h_exec=10)
  assert jobs["vanilla_h50"]["h_exec"] == 50 and jobs["staircase"]["workdir"] == ev["workdir"]
  assert jobs["gated_p80"]["gate_percentile"] == "p80" and jobs["gated_p80"]["schedule"] == "gated"
