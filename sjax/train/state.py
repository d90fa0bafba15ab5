"""Train state, optimiser (AdamW + cosine, frozen subtrees), EMA, and the data-parallel step.

The optimiser follows the paper's recipe: AdamW betas (0.9, 0.95), eps 1e-8, global-norm clip 1.0,
linear warm-up then cosine decay to a floor. Frozen top-level subtrees (the vision encoder E and the
latent-action teacher q) get exactly zero updates through optax.multi_transform + set_to_zero, and
their gradients are never computed in the first place because the losses stop_gradient their outputs.

The EMA uses a warm-up decay min(decay, (1 + t) / (10 + t)) so early averages are not dominated by
the random initialisation; scores and the best-checkpoint choice use the EMA weights.
"""

from __future__ import annotations

import dataclasses
from typing import Any, Callable

import flax.struct
import jax
import jax.flatten_util
import jax.numpy as jnp
import numpy as np
import optax
from absl import logging
from jax.sharding import Mesh, NamedSharding, PartitionSpec as P

from sjax.train import losses


@dataclasses.dataclass(frozen=True)
class TrainConfig:
  """Training settings recorded in W/config.json (defaults follow the paper's LaWAM recipe)."""
  steps: int = 1000
  batch_size: int = 16
  lr: float = 1e-4
  lr_min: float = 5e-7
  warmup_steps: int = 100
  decay_steps: int | None = None  # cosine horizon; None = steps
  weight_decay: float = 1e-8
  b1: float = 0.9
  b2: float = 0.95
  eps: float = 1e-8
  clip_norm: float = 1.0
  ema_decay: float = 0.999
  seed: int = 2026
  frozen: tuple[str, ...] = ("encoder", "latent")  # E and q
  boundary_jitter: int = 0  # training frames' shift (sjax.train.data); 0: the exact grid
  refresh_only: str | None = None  # streaming objective: refresh one half only (losses.streaming_terms)

  def __post_init__(self):
    if self.steps < 1 or self.batch_size < 1:
      raise ValueError(f"steps ({self.steps}) and batch_size ({self.batch_size}) must be >= 1")
    if not 0.0 <= self.ema_decay < 1.0:
      raise ValueError(f"ema_decay must be in [0, 1), got {self.ema_decay}")
    if self.boundary_jitter < 0:
      raise ValueError(f"boundary_jitter must be >= 0, got {self.boundary_jitter}")
    if self.refresh_only not in (None,) + losses.REFRESH_PARTS:
      raise ValueError(f"--refresh_only={self.refresh_only!r} must be one of {losses.REFRESH_PARTS}")
    if self.lr <= 0 or self.lr_min < 0 or self.lr_min > self.lr:
      raise ValueError(f"need 0 <= lr_min <= lr and lr > 0, got lr={self.lr}, lr_min={self.lr_min}")


@flax.struct.dataclass
class TrainState:
  step: jax.Array  # int32 []
  params: Any
  ema: Any
  opt_state: Any


def lr_schedule(cfg: TrainConfig) -> optax.Schedule:
  decay = max(cfg.decay_steps or cfg.steps, cfg.warmup_steps + 1)
  return optax.warmup_cosine_decay_schedule(
      init_value=0.0, peak_value=cfg.lr, warmup_steps=cfg.warmup_steps, decay_steps=decay,
      end_value=cfg.lr_min)


def param_labels(params: dict[str, Any], frozen: tuple[str, ...]) -> dict[str, Any]:
  """'frozen' for every leaf under a frozen top-level key, 'train' elsewhere."""
  return {k: jax.tree.map(lambda _, k=k: "frozen" if k in frozen else "train", v)
          for k, v in params.items()}


def make_optimizer(cfg: TrainConfig, params: dict[str, Any]) -> optax.GradientTransformation:
  unknown = sorted(set(cfg.frozen) - set(params))
  if unknown:
    raise ValueError(f"frozen subtrees {unknown} are not in the params (keys: {sorted(params)})")
  adamw = optax.chain(
      optax.clip_by_global_norm(cfg.clip_norm),
      optax.adamw(lr_schedule(cfg), b1=cfg.b1, b2=cfg.b2, eps=cfg.eps, weight_decay=cfg.weight_decay))
  return optax.multi_transform({"train": adamw, "frozen": optax.set_to_zero()},
                               param_labels(params, cfg.frozen))


def ema_decay_at(step: jax.Array, decay: float) -> jax.Array:
  t = step.astype(jnp.float32)
  return jnp.minimum(decay, (1.0 + t) / (10.0 + t))


def init_state(params: dict[str, Any], tx: optax.GradientTransformation) -> TrainState:
  return TrainState(step=jnp.zeros((), jnp.int32), params=params,
                    ema=jax.tree.map(jnp.copy, params), opt_state=tx.init(params))


def make_mesh(devices=None) -> Mesh:
  """A 1-D mesh with a 'batch' axis over the given (default: all) devices."""
  devices = np.asarray(devices if devices is not None else jax.devices())
  return Mesh(devices, ("batch",))


def batch_sharding(mesh: Mesh) -> NamedSharding:
  return NamedSharding(mesh, P("batch"))


def replicated(mesh: Mesh) -> NamedSharding:
  return NamedSharding(mesh, P())


def shard_batch(batch: dict[str, np.ndarray], mesh: Mesh) -> dict[str, jax.Array]:
  n = mesh.devices.size
  b = next(iter(batch.values())).shape[0]
  if b % n:
    raise ValueError(f"--batch_size={b} is not divisible by the {n} devices of the mesh")
  return jax.device_put(batch, batch_sharding(mesh))


def data_parallel(fn: Callable, mesh: Mesh) -> Callable:
  """fn(params, batch_shard, key) -> pytree of f32, run per device and averaged over the mesh.

  Each device evaluates fn on its shard of the batch with key fold_in(key, device index) (so shards
  draw different noise) and the results are averaged with ONE all-reduce of the raveled pytree.
  Why one: with jit's automatic partitioning XLA emits several independent all-reduces, and XLA:CPU's
  thunk executor may start them in different orders on different (virtual) devices; on a 2-core
  machine both then block in different rendezvous forever (seen here in about 1 of 3 runs). A single
  collective per step cannot be ordered differently. The average is of per-shard means (as in
  PyTorch DDP), which equals the global-batch mean when the shards' masks hold equal weight.
  """
  def local(params, batch, key):
    key = jax.random.fold_in(key, jax.lax.axis_index("batch"))
    out = fn(params, batch, key)
    flat, unravel = jax.flatten_util.ravel_pytree(out)
    return unravel(jax.lax.pmean(flat, "batch"))

  return jax.shard_map(local, mesh=mesh, in_specs=(P(), P("batch"), P()), out_specs=P())


def make_train_step(host, objective: str, cfg: TrainConfig, tx: optax.GradientTransformation,
                    *, K: int, mesh: Mesh, unroll: bool = False) -> Callable:
  """(state, batch, key) -> (state, metrics), jitted with the batch sharded over mesh's 'batch' axis.

  The key for step t is derived by the caller from (seed, t), so a resumed run is bit-identical.
  Gradients and metrics are per-shard means averaged over devices (`data_parallel`).
  """
  if objective not in losses.OBJECTIVES:
    raise ValueError(f"unknown objective {objective!r}; expected one of {losses.OBJECTIVES}")

  def grads_fn(params, batch, key):
    def loss_fn(p):
      out = losses.objective_loss(objective, host, p, batch, key, K=K, unroll=unroll,
                                  refresh_only=cfg.refresh_only)
      return out.loss, out.metrics
    return jax.grad(loss_fn, has_aux=True)(params)

  grads_and_metrics = data_parallel(grads_fn, mesh)

  def step_fn(state: TrainState, batch, key):
    grads, metrics = grads_and_metrics(state.params, batch, key)
    updates, opt_state = tx.update(grads, state.opt_state, state.params)
    params = optax.apply_updates(state.params, updates)
    d = ema_decay_at(state.step, cfg.ema_decay)
    ema = optax.incremental_update(params, state.ema, step_size=1.0 - d)
    metrics = dict(metrics, grad_norm=optax.tree.norm(grads), lr=lr_schedule(cfg)(state.step))
    return TrainState(step=state.step + 1, params=params, ema=ema, opt_state=opt_state), metrics

  rep, bat = replicated(mesh), batch_sharding(mesh)
  return jax.jit(step_fn, in_shardings=(rep, bat, rep), out_shardings=(rep, rep), donate_argnums=(0,))


def make_eval_step(host, objective: str, *, K: int, mesh: Mesh, refresh_only: str | None = None) -> Callable:
  """(params, batch, key) -> {'val_loss', 'val_readout_mse'}, jitted, batch-sharded, device-averaged."""
  def eval_fn(params, batch, key):
    return losses.validation_metric(objective, host, params, batch, key, K=K, refresh_only=refresh_only)

  rep, bat = replicated(mesh), batch_sharding(mesh)
  return jax.jit(data_parallel(eval_fn, mesh), in_shardings=(rep, bat, rep), out_shardings=rep)


def step_key(seed: int, step: int) -> jax.Array:
  return jax.random.fold_in(jax.random.key(seed), step)


def step_flops(host_factory: Callable, cfg, objective: str, tcfg: TrainConfig,
               tx: optax.GradientTransformation, *, mesh: Mesh, state: TrainState, batch) -> float | None:
  """FLOPs of one train step (forward + backward + update) from HLO cost analysis, or None.

  XLA's cost analysis counts a while-loop body once, so the count comes from lowering (no compile)
  a variant with every scan unrolled: the model's layer stacks and the K streaming boundaries.
  """
  host = host_factory(dataclasses.replace(cfg, scan_unroll=1 << 12))
  step = make_train_step(host, objective, tcfg, tx, K=cfg.K, mesh=mesh, unroll=True)
  return lowered_flops(step.lower(state, batch, step_key(0, 0)))


def cost_dict(cost) -> dict:
  """XLA's cost analysis as one dict: jax returns a dict, a one-element list of one, or None."""
  if isinstance(cost, (list, tuple)):
    cost = cost[0] if cost else None
  return cost or {}


def lowered_flops(lowered) -> float | None:
  """XLA's FLOP count of a lowered (not compiled) program, on any backend; None if unavailable.

  PJRT plugins (the CUDA one) analyse only compiled programs and return nothing here (measured on
  an H100: 0 FLOPs). The count is a property of the HLO, not of the device, so the CPU client's
  cost model counts the same module instead.
  """
  try:
    cost = cost_dict(lowered.cost_analysis())
  except NotImplementedError:  # what jax raises for a lowered program on a PJRT plugin
    cost = {}
  if cost.get("flops"):
    return float(cost["flops"])
  try:
    import jax.extend  # pylint: disable=g-import-not-at-top
    from jax._src.lib import _jax  # pylint: disable=g-import-not-at-top
    module = lowered._lowering.hlo().as_hlo_module()  # pylint: disable=protected-access
    cost = _jax.hlo_module_cost_analysis(jax.extend.backend.get_backend("cpu"), module)
    return float(cost["flops"])
  except Exception as err:  # pylint: disable=broad-except  (private API; a count is optional)
    logging.warning("FLOPs unavailable on %s: %s", jax.default_backend(), err)
    return None
