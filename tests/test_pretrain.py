"""Pretraining: E learns to reconstruct, then stays exactly frozen while q and g learn; train loads it."""

import os

import jax
import numpy as np
import pytest

from sjax import config as config_lib
from sjax import models
from sjax.train import checkpoint as ckpt
from sjax.train import loop
from sjax.train import pretrain
from sjax.train import testing

STEPS, N1 = 24, 12


@pytest.fixture(scope="module")
def pretrained(tmp_path_factory):
  data = str(tmp_path_factory.mktemp("ds"))
  testing.write_synthetic_dataset(data, episodes=8, steps=30, image_size=16)
  workdir = str(tmp_path_factory.mktemp("pre"))
  cfg = pretrain.PretrainConfig(preset="tiny", data=data, workdir=workdir, steps=STEPS,
                                encoder_fraction=N1 / STEPS, batch_size=4, lr=3e-3, warmup_steps=2,
                                save_every=1000, log_every=1)
  return workdir, pretrain.run_pretraining(cfg)


def _params_at(workdir, step):
  import orbax.checkpoint as ocp  # pylint: disable=g-import-not-at-top
  m = ckpt.make_manager(workdir, read_only=True)
  return m.restore(step, args=ocp.args.Composite(params=ocp.args.StandardRestore())).params


def test_both_stages_reduce_their_loss(pretrained):
  rows = pretrained[1]
  enc = [r["l_encoder"] for r in rows if r["stage"] == "encoder"]
  lat = [r["l_latent"] for r in rows if r["stage"] == "latent"]
  assert len(enc) == N1 and len(lat) == STEPS - N1
  assert np.mean(enc[-3:]) < 0.7 * np.mean(enc[:3]), enc
  assert np.mean(lat[-3:]) < np.mean(lat[:3]), lat


def test_encoder_is_exactly_frozen_in_the_latent_stage(pretrained):
  workdir, _ = pretrained
  a, b = _params_at(workdir, N1), _params_at(workdir, STEPS)
  for x, y in zip(jax.tree.leaves(a["encoder"]), jax.tree.leaves(b["encoder"])):
    np.testing.assert_array_equal(x, y)
  moved = [float(np.abs(x - y).max()) for x, y in
           zip(jax.tree.leaves(a["predictor"]) + jax.tree.leaves(a["latent"]),
               jax.tree.leaves(b["predictor"]) + jax.tree.leaves(b["latent"]))]
  assert max(moved) > 1e-5


def test_train_initialises_encoder_predictor_and_teacher_from_pretraining(pretrained):
  workdir, _ = pretrained
  cfg = config_lib.get_preset("tiny")
  params = models.make_host(cfg).init(jax.random.key(5))
  loaded = loop.load_pretrained(workdir, cfg, params)
  final = _params_at(workdir, STEPS)
  for k in pretrain.PRETRAINED_KEYS:
    for x, y in zip(jax.tree.leaves(loaded[k]), jax.tree.leaves(final[k])):
      np.testing.assert_array_equal(np.asarray(x), y)
  for k in ("backbone", "expert"):
    assert jax.tree.leaves(loaded[k])[0] is jax.tree.leaves(params[k])[0]
  with pytest.raises(ckpt.CheckpointError, match="differs"):
    loop.load_pretrained(workdir, config_lib.get_preset("small"), params)


def test_pretrain_workdir_is_not_a_training_workdir(pretrained, tmp_path):
  os.makedirs(tmp_path / "w")
  with pytest.raises(ckpt.CheckpointError, match="config.json is missing"):
    pretrain.restore_pretrained(str(tmp_path / "w"), config_lib.get_preset("tiny"))


def test_a_pretraining_workdir_is_refused_as_a_policy(pretrained):
  # eval, export, sweep and train --init_from restore through restore_for_eval
  with pytest.raises(ckpt.CheckpointError, match="pretraining workdir"):
    ckpt.restore_for_eval(pretrained[0])
