"""experiments.refresh_probe on a real tiny host: the identities it reads off, and its per-task rows."""

import numpy as np
import pytest

from experiments import refresh_probe
from sjax.train import loop
from sjax.train import state as state_lib
from sjax.train import testing


@pytest.fixture(scope="module")
def workdir(tmp_path_factory):
  data = str(tmp_path_factory.mktemp("probe_data"))
  testing.write_synthetic_dataset(data, episodes=12, steps=30, image_size=16, tasks=2)
  w = str(tmp_path_factory.mktemp("probe_run"))
  run = loop.RunConfig(preset="tiny", objective="staircase", data=data, workdir=w, eval_every=2,
                       save_every=2, log_every=1)
  loop.run_training(run, state_lib.TrainConfig(steps=2, batch_size=4, lr=1e-3, warmup_steps=1, seed=1))
  return w


def test_probe_rows_agree_on_sub_chunk_zero_and_split_by_task(workdir):
  out = {split: refresh_probe.probe(workdir, batches=2, batch_size=8, which="latest", vanilla_steps=(1,),
                                    split=split) for split in ("val", "train")}
  for r in out.values():
    # Sub-chunk 0 is read out before any refresh, and from one Euler step: the three rows are one.
    assert r["mse_fresh"][0] == r["mse_held"][0] and r["gain"][0] == 0.0
    np.testing.assert_allclose(r["mse_vanilla"]["1"][0], r["mse_fresh"][0], rtol=1e-5)
    assert sum(t["windows"] for t in r["per_task"].values()) == r["windows"] == 16
  # Validation is the dataset's last 1% of episodes (here one): a single task's windows, whose
  # row is then the pooled row; the training windows cover both tasks.
  (only,) = out["val"]["per_task"].values()
  assert only["mse_fresh"] == out["val"]["mse_fresh"] and only["mse_held"] == out["val"]["mse_held"]
  assert len(out["train"]["per_task"]) == 2 and out["train"]["split"] == "train"
