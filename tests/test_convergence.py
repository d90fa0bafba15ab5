"""experiments.convergence: the plan, the resume markers, and the JSON/plot from synthetic runs."""

import json
import os

import numpy as np
import pytest

from experiments import convergence as conv
from sjax import results


def _fake_run(root, name, objective, batch, flops, curve, torn=False):
  w = os.path.join(root, name)
  os.makedirs(w)
  with open(os.path.join(w, "config.json"), "w") as f:
    json.dump({"objective": objective, "val_batches": 2,
               "train": {"batch_size": batch, "steps": 4 * len(curve), "seed": 0, "lr": 1e-4}}, f)
  with open(os.path.join(w, "flops.json"), "w") as f:
    json.dump({"objective": objective, "flops_per_step": flops, "flops_per_sample": flops / batch,
               "batch_size": batch, "compile_s": 1.0, "device": "cpu"}, f)
  with open(os.path.join(w, "metrics.jsonl"), "w") as f:
    for i, v in enumerate(curve):
      f.write(json.dumps({"step": 4 * i + 2, "loss": 1.0, "steps_per_s": 2.0}) + "\n")
      f.write(json.dumps({"step": 4 * i + 4, "loss": 1.0, "steps_per_s": 2.0,
                          "val_readout_mse": v, "val_loss": 2 * v}) + "\n")
    if torn:
      f.write('{"step": 99, "lo')


def test_plan_launches_each_run_once_and_relaunches_on_new_flags(tmp_path):
  root = str(tmp_path)
  runs = conv.plan(root, data="D", pretrained="P", preset="tiny", steps=8, batch_sizes=[4, 16],
                   eval_every=4, val_windows=32)
  assert [n for n, _ in runs] == ["vanilla-b4", "staircase-b4", "vanilla-b16", "staircase-b16"]
  assert {a["val_batches"] for n, a in runs if n.endswith("b4")} == {8}
  assert runs[0][1]["workdir"] == os.path.join(root, "vanilla-b4") and runs[0][1]["pretrained"] == "P"
  calls = []
  launch = lambda name, module, args, r: calls.append((name, module))
  assert conv.train_all(root, runs, launch) == [n for n, _ in runs]
  assert all(m == "train" for _, m in calls)
  assert conv.train_all(root, runs, launch) == []  # all marked complete
  more = conv.plan(root, data="D", pretrained="P", preset="tiny", steps=16, batch_sizes=[4],
                   eval_every=4, val_windows=32)
  assert conv.train_all(root, more, launch) == ["vanilla-b4", "staircase-b4"]


def test_assemble_matches_steps_reads_flops_and_plots(tmp_path):
  root = str(tmp_path)
  _fake_run(root, "vanilla-b4", "vanilla", 4, 1e9, [1.0, 0.8, 0.6, 0.5], torn=True)
  _fake_run(root, "staircase-b4", "staircase", 4, 3e9, [0.9, 0.5, 0.4])
  summary = conv.write_outputs(root, ["vanilla-b4", "staircase-b4", "vanilla-b16"])  # b16 absent
  with open(os.path.join(root, "convergence.json")) as f:
    assert json.load(f)["comparison"] == json.loads(json.dumps(summary["comparison"]))
  assert set(summary["runs"]) == {"vanilla-b4", "staircase-b4"}
  van = summary["runs"]["vanilla-b4"]
  assert van["eval_steps"] == [4, 8, 12, 16] and van["val_readout_mse"] == [1.0, 0.8, 0.6, 0.5]
  assert van["cumulative_flops"] == [4e9, 8e9, 12e9, 16e9]
  assert abs(van["loop_s"] - 8.0) < 1e-9 and not van["complete"]  # 16 steps at 2 steps/s, no marker
  c = summary["comparison"]["4"]
  assert c["matched_steps"] == [4, 8, 12]
  assert c["vanilla"] == [1.0, 0.8, 0.6] and c["staircase"] == [0.9, 0.5, 0.4]
  assert c["staircase_lower_at"] == 3
  assert abs(c["flops_ratio_staircase_over_vanilla"] - 3.0) < 1e-9
  # Both reach 0.5 (vanilla's best): staircase at step 8, vanilla at 16; in FLOPs 24e9 vs 16e9.
  assert c["steps_to_reach"]["vanilla"] == 16 and c["steps_to_reach"]["staircase"] == 8
  assert c["steps_to_reach"]["flops"] == {"vanilla": 16e9, "staircase": 24e9}
  # Equal FLOPs: staircase covers 12e9..36e9; vanilla's points at 12e9 and 16e9 fall inside.
  m = c["matched_flops"]
  assert m["flops"] == [12e9, 16e9] and m["vanilla"] == [0.6, 0.5]
  assert abs(m["staircase"][0] - 0.9) < 1e-9 and 0.5 < m["staircase"][1] < 0.9
  with open(os.path.join(root, "convergence.png"), "rb") as f:
    assert f.read(8) == b"\x89PNG\r\n\x1a\n"


def test_milestones_train_then_sweep_each_batch_once_at_its_step(tmp_path):
  root = str(tmp_path)
  plan_at = lambda m: conv.plan(root, data="D", pretrained="P", preset="tiny", steps=m,
                                batch_sizes=[4], eval_every=4, decay_steps=8)
  assert all(a["decay_steps"] == 8 and a["steps"] == 4 for _, a in plan_at(4))
  assert "decay_steps" not in conv.plan(root, data="D", pretrained="P", preset="tiny", steps=4,
                                        batch_sizes=[4])[0][1]  # earlier markers still match
  at = {}
  calls = []

  def launch(name, module, args, r):
    calls.append((name, module, args))
    if module == "train":
      at[args["workdir"]] = args["steps"]

  sweep = dict(episodes_per_task=3, vanilla_h_exec="10,50", seed=0)
  got = conv.train_and_evaluate(root, [8, 4], plan_at, [4], sweep, launch, latest=at.get)
  assert got == ["sr-b4-step4", "sr-b4-step8"]
  assert [(n, m) for n, m, _ in calls] == [
      ("vanilla-b4", "train"), ("staircase-b4", "train"), ("sr-b4-step4", "sweep"),
      ("vanilla-b4", "train"), ("staircase-b4", "train"), ("sr-b4-step8", "sweep")]
  args = calls[2][2]
  assert args["workdir"].endswith("staircase-b4") and args["vanilla_workdir"].endswith("vanilla-b4")
  assert args["out"] == conv.sr_dir(root, 4, 4) and args["which"] == "latest" and args["bench"] is False
  calls.clear()
  assert conv.train_and_evaluate(root, [4, 8], plan_at, [4], sweep, launch, latest=at.get) == []
  assert calls == []  # every training and sweep marked complete
  # A new milestone below where the runs stand is not evaluated on the wrong checkpoint.
  assert conv.train_and_evaluate(root, [6], plan_at, [4], sweep, launch, latest=at.get) == []
  assert calls == []


def _fake_result(root, b, step, name, objective, successes, episodes, checkpoint_step=None):
  d = conv.sr_dir(root, b, step)
  os.makedirs(d, exist_ok=True)
  n = episodes
  r = results.summarize(["t"], ["spatial"], np.zeros(n, int), np.arange(n) < successes,
                        np.full(n, 10), np.ones(n), np.ones(n), np.zeros(n, bool), None,
                        config={"objective": objective, "checkpoint_step": checkpoint_step or step})
  results.write(os.path.join(d, name + ".json"), r)


def test_sr_report_reads_each_milestone_with_flops_and_plots(tmp_path):
  root = str(tmp_path)
  _fake_run(root, "vanilla-b4", "vanilla", 4, 1e9, [1.0, 0.8])
  _fake_run(root, "staircase-b4", "staircase", 4, 3e9, [0.9, 0.5])
  _fake_result(root, 4, 4, "staircase", "staircase", 10, 50)
  _fake_result(root, 4, 8, "staircase", "staircase", 40, 50)
  _fake_result(root, 4, 8, "vanilla_h10", "vanilla", 25, 50)
  _fake_result(root, 4, 4, "vanilla_h10", "vanilla", 5, 50, checkpoint_step=8)  # wrong step: out
  summary = conv.write_outputs(root)
  sr = summary["sr"]["4"]
  assert list(sr["staircase"]) == ["4", "8"] and sr["staircase"]["8"]["sr"] == 80.0
  assert sr["staircase"]["4"]["training_flops"] == 12e9 and sr["vanilla_h10"]["8"]["training_flops"] == 8e9
  assert list(sr["vanilla_h10"]) == ["8"]
  lo, hi = sr["vanilla_h10"]["8"]["ci"]
  assert lo < 50.0 < hi
  with open(os.path.join(root, "sr.json")) as f:
    assert json.load(f) == json.loads(json.dumps(summary["sr"]))
  with open(os.path.join(root, "sr.png"), "rb") as f:
    assert f.read(8) == b"\x89PNG\r\n\x1a\n"
  with open(os.path.join(conv.sr_dir(root, 4, 8), "broken.json"), "w") as f:
    f.write('{"mean_sr": 0.')  # an interrupted write is left out, not a crash
  os.rename(os.path.join(conv.sr_dir(root, 4, 8), "broken.json"),
            os.path.join(conv.sr_dir(root, 4, 8), "staircase_h20.json"))
  assert "staircase_h20" not in conv.write_outputs(root)["sr"]["4"]


def test_milestones_refuse_another_cosine_or_other_evaluation_settings(tmp_path):
  root = str(tmp_path)
  plan_at = lambda m, d=8: conv.plan(root, data="D", pretrained="P", preset="tiny", steps=m,
                                     batch_sizes=[4], eval_every=4, decay_steps=d)
  at = {}

  def launch(name, module, args, r):
    if module == "train":
      at[args["workdir"]] = args["steps"]
      os.makedirs(args["workdir"], exist_ok=True)
      with open(os.path.join(args["workdir"], "config.json"), "w") as f:
        json.dump({"train": {"steps": args["steps"], "decay_steps": args["decay_steps"]}}, f)

  sweep = dict(episodes_per_task=3, vanilla_h_exec="10,50", seed=0)
  conv.train_and_evaluate(root, [4], plan_at, [4], sweep, launch, latest=at.get)
  with pytest.raises(SystemExit, match="8-step cosine .* asks for 16"):
    conv.train_and_evaluate(root, [4, 8], lambda m: plan_at(m, 16), [4], sweep, launch, latest=at.get)
  with pytest.raises(SystemExit, match="sr-b4-step4 was evaluated with other settings"):
    conv.train_and_evaluate(root, [4], plan_at, [4], dict(sweep, episodes_per_task=5), launch,
                            latest=at.get)


def test_latest_checkpoint_reads_complete_step_folders_without_a_jax_backend(tmp_path):
  w = tmp_path / "w"
  assert conv.latest_checkpoint(str(w)) is None
  for name in ("100", "200", "300.orbax-checkpoint-tmp-1", "best"):
    os.makedirs(w / "checkpoints" / name)
  assert conv.latest_checkpoint(str(w)) == 200
