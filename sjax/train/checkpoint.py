"""Checkpoints of a training workdir (orbax) and the restore path used by evaluation.

W/checkpoints/ is one orbax CheckpointManager. Each step directory holds the items
  params, ema, opt_state   (StandardSave pytrees)
  meta                     (JSON: step, objective, norm, and the validation metric when evaluated)
Orbax writes a step to a temporary directory and renames it when complete, so a SIGKILL at any
moment leaves only whole checkpoints. Preservation keeps the newest `keep` steps plus the best one
on the validation metric (lower is better); W/best.json marks the best step (atomic write).
"""

from __future__ import annotations

import os
import sys
from typing import Any, NamedTuple

import jax
import numpy as np
import orbax.checkpoint as ocp

from envs import dataset as dataset_lib
from sjax import config as config_lib
from sjax.train import data as data_lib

VAL_METRIC = "val_readout_mse"


class CheckpointError(ValueError):
  """A workdir or checkpoint is missing, corrupt or incompatible; the message names the path."""


def _quiet_orphaned_reads() -> None:
  """Silences tensorstore's reads orphaned by a failed restore (idempotent; call before restoring).

  When one read of a damaged checkpoint fails, orbax closes its event loop while tensorstore's other
  reads are still in flight; each then reports `RuntimeError('Event loop is closed')` as an
  unraisable exception, a screen of tracebacks around the one-line CheckpointError. Only those are
  silenced; every other unraisable exception still reaches the previous hook.
  """
  previous = sys.unraisablehook
  if getattr(previous, "sjax_orphaned_reads", False):
    return

  def hook(unraisable):
    exc = unraisable.exc_value
    if not (isinstance(exc, RuntimeError) and str(exc) == "Event loop is closed"):
      previous(unraisable)

  hook.sjax_orphaned_reads = True
  sys.unraisablehook = hook


def restore_items(manager: ocp.CheckpointManager, step: int, **items):
  """manager.restore of `items` (name -> ocp.args) at `step`; CheckpointError naming the step's
  directory when orbax fails (it raises many types for a damaged directory)."""
  _quiet_orphaned_reads()
  try:
    return manager.restore(step, args=ocp.args.Composite(**items))
  except Exception as err:  # pylint: disable=broad-except
    first = str(err).splitlines()[0] if str(err) else ""
    path = os.path.join(str(manager.directory), str(step))
    raise CheckpointError(f"checkpoint {path} is corrupt or incompatible: {type(err).__name__}: "
                          f"{first}") from None


def checkpoint_dir(workdir: str) -> str:
  return os.path.join(os.path.abspath(workdir), "checkpoints")


def config_path(workdir: str) -> str:
  return os.path.join(workdir, "config.json")


def best_path(workdir: str) -> str:
  return os.path.join(workdir, "best.json")


def make_manager(workdir: str, *, keep: int = 2, read_only: bool = False) -> ocp.CheckpointManager:
  """The workdir's manager: keeps the newest `keep` steps and the best on VAL_METRIC."""
  policy = ocp.checkpoint_managers.AnyPreservationPolicy([
      ocp.checkpoint_managers.LatestN(n=keep),
      ocp.checkpoint_managers.BestN(get_metric_fn=lambda m: m[VAL_METRIC], reverse=True, n=1,
                                    keep_checkpoints_without_metrics=False),
  ])
  options = ocp.CheckpointManagerOptions(
      preservation_policy=policy, enable_async_checkpointing=False, read_only=read_only,
      save_interval_steps=0 if read_only else 1,
      create=not read_only)
  return ocp.CheckpointManager(checkpoint_dir(workdir), options=options)


def save(manager: ocp.CheckpointManager, workdir: str, step: int, state, meta: dict[str, Any],
         val: float | None = None) -> None:
  """Saves the train state at `step` (blocking); with a validation value, updates best.json."""
  metrics = None if val is None else {VAL_METRIC: float(val)}
  meta = dict(meta, step=int(step), **({} if val is None else {VAL_METRIC: float(val)}))
  manager.save(int(step), args=ocp.args.Composite(
      params=ocp.args.StandardSave(state.params), ema=ocp.args.StandardSave(state.ema),
      opt_state=ocp.args.StandardSave(state.opt_state), meta=ocp.args.JsonSave(meta)),
      metrics=metrics, force=True)
  manager.wait_until_finished()
  if val is not None:
    write_best(manager, workdir)


def write_best(manager: ocp.CheckpointManager, workdir: str) -> None:
  """W/best.json from the checkpoints' own metrics (nothing when none was evaluated)."""
  best = best_step(manager)
  if best is not None:
    dataset_lib.write_json(best_path(workdir), {"step": best[0], "metric": VAL_METRIC,
                                                "value": best[1]})


def read_meta(manager: ocp.CheckpointManager, step: int) -> dict[str, Any]:
  return restore_items(manager, step, meta=ocp.args.JsonRestore()).meta


def best_step(manager: ocp.CheckpointManager) -> tuple[int, float] | None:
  """(step, value) of the kept checkpoint with the lowest VAL_METRIC (latest on ties), or None.

  Read from the checkpoints themselves, so it stays right even if a kill hit between a save and
  the best.json update.
  """
  best = None
  for step in sorted(manager.all_steps()):
    val = read_meta(manager, step).get(VAL_METRIC)
    if val is not None and (best is None or val <= best[1]):
      best = (int(step), float(val))
  return best


def restore_state(manager: ocp.CheckpointManager, step: int, abstract_state) -> tuple[Any, dict]:
  """(state, meta) at `step`, restored into the structure/shardings of abstract_state."""
  out = restore_items(manager, step, params=ocp.args.StandardRestore(abstract_state.params),
                      ema=ocp.args.StandardRestore(abstract_state.ema),
                      opt_state=ocp.args.StandardRestore(abstract_state.opt_state),
                      meta=ocp.args.JsonRestore())
  state = abstract_state.replace(step=np.int32(step), params=out.params, ema=out.ema,
                                 opt_state=out.opt_state)
  return state, out.meta


class Restored(NamedTuple):
  """What evaluation needs from a workdir (INTERFACES.md section 3)."""
  config: config_lib.ModelConfig
  params: Any  # EMA weights, the full host params pytree
  norm: dict[str, np.ndarray]  # mean, std: f32 (A,); proprio_mean, proprio_std: f32 (P,) if saved
  objective: str
  step: int
  train_seed: int | None = None  # the training run's --seed (None: an untrained init:PRESET)
  run_id: str | None = None  # W/config.json's run_id (None: an untrained init or an older workdir)
  data_exec_noise: float | None = None  # the training data's DART noise (None: unrecorded or an init)
  boundary_jitter: int | None = None  # training's --boundary_jitter (None: unrecorded or an init)
  data_dagger_beta: float | None = None  # beta of the training data's DAgger episodes (None: none)
  refresh_only: str | None = None  # training's --refresh_only (None: Algorithm 1's refresh, or unrecorded)


def provenance(restored: Restored | None) -> dict[str, Any]:
  """The result-config fields that say which training a policy came from (sjax/results.py);
  restored None: the scripted expert (no checkpoint)."""
  if restored is None:
    return dict(checkpoint_step=None, objective="scripted", train_seed=None, train_run_id=None,
                train_exec_noise=None, train_boundary_jitter=None, train_dagger_beta=None,
                train_refresh_only=None)
  return dict(checkpoint_step=restored.step, objective=restored.objective, train_seed=restored.train_seed,
              train_run_id=restored.run_id, train_exec_noise=restored.data_exec_noise,
              train_boundary_jitter=restored.boundary_jitter, train_dagger_beta=restored.data_dagger_beta,
              train_refresh_only=restored.refresh_only)


def read_config(workdir: str) -> dict[str, Any]:
  path = config_path(workdir)
  if not os.path.isdir(workdir):
    raise CheckpointError(f"workdir {workdir!r} does not exist")
  if not os.path.exists(path):
    raise CheckpointError(f"{path} is missing: {workdir!r} is not a training workdir")
  return dataset_lib.read_json(path, CheckpointError)


def model_config_from(cfg_json: dict[str, Any]) -> config_lib.ModelConfig:
  model = cfg_json["model"]
  return config_lib.get_preset(model["preset"], **model.get("overrides", {}))


def restore_for_eval(workdir: str, which: str = "best") -> Restored:
  """The EMA params of the best (or latest) checkpoint of a training workdir.

  Args:
    workdir: a directory written by experiments.train.
    which: "best" (the step marked in W/best.json, falling back to latest when no evaluation ran)
      or "latest".
  Raises:
    CheckpointError naming the path when the workdir, its config or its checkpoints are missing
    or corrupt.
  """
  if which not in ("best", "latest"):
    raise ValueError(f"restore_for_eval: which={which!r} must be 'best' or 'latest'")
  cfg_json = read_config(workdir)
  if cfg_json.get("kind") == "pretrain":
    raise CheckpointError(f"{workdir!r} is a pretraining workdir (experiments.pretrain), not a policy: "
                          "pass it as --pretrained to experiments.train")
  if "objective" not in cfg_json:
    raise CheckpointError(f"{config_path(workdir)} names no objective: {workdir!r} is not a "
                          "training workdir of experiments.train")
  cfg = model_config_from(cfg_json)
  if not os.path.isdir(checkpoint_dir(workdir)):
    raise CheckpointError(f"{checkpoint_dir(workdir)} is missing: no checkpoint was saved")
  manager = make_manager(workdir, read_only=True)
  steps = manager.all_steps()
  if not steps:
    raise CheckpointError(f"{checkpoint_dir(workdir)} holds no complete checkpoint")
  step = max(steps)
  if which == "best":
    best = best_step(manager)
    step = best[0] if best is not None else step
  out = restore_items(manager, step, ema=ocp.args.StandardRestore(), meta=ocp.args.JsonRestore())
  norm = data_lib.Norm.from_json(out.meta["norm"])
  # Restored without a target, so any host's pytree comes back as saved (numpy leaves, host-side).
  params = jax.tree.map(np.asarray, out.ema)
  return Restored(config=cfg, params=params, norm=norm.as_arrays(),
                  objective=cfg_json["objective"], step=int(step),
                  train_seed=cfg_json.get("train", {}).get("seed"), run_id=cfg_json.get("run_id"),
                  data_exec_noise=cfg_json.get("data_exec_noise"),
                  boundary_jitter=cfg_json.get("train", {}).get("boundary_jitter"),
                  data_dagger_beta=_dagger_beta(cfg_json),
                  refresh_only=cfg_json.get("train", {}).get("refresh_only"))


def _dagger_beta(cfg_json: dict[str, Any]) -> float | None:
  """config.json's data_dagger_beta; a workdir from before it was recorded reads it off its data's
  meta.json where that still exists (None: demonstrations only, or unknown)."""
  if "data_dagger_beta" in cfg_json:
    return cfg_json["data_dagger_beta"]
  data = cfg_json.get("data")
  if not data or not os.path.exists(os.path.join(data, "meta.json")):
    return None
  return dataset_lib.dagger_beta(dataset_lib.load_meta(data))
