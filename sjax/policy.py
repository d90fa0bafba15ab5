"""A trained model + a schedule as pure closed-loop functions; the scripted expert as a Policy.

A Policy has the schedules' step shape (DESIGN.md section 3) with params as the first argument:

  init(params, obs, tokens, keys, knobs=None) -> carry
      obs = {"images": uint8 (B, C, R, R, 3), "proprio": f32 (B, 7)}, tokens int32 (B, L),
      keys: (B,) PRNG keys, one per episode (so an episode's actions do not depend on the batch);
      knobs: per-episode settings {name: (B,)} from policy.knobs (sjax.schedules.samplers), so one
      compiled program runs several settings side by side; None: the policy's own settings.
  step(params, carry, obs) -> (carry, actions f32 (B, emit, 7), info)
      actions are in the environment's units (un-normalised with the checkpoint's norm stats);
      info = {"did_plan": bool (B,), "expert_calls": int32 (B,), "delta": f32 (B,)}.

Both are batched over episodes: callers must not vmap them (the replan decision is a batch-level
lax.cond, see notes/INTERFACES.md). Instructions are tokenised on the host, once per task, with
`policy.tokenize(list_of_str) -> np.int32 (n, L)`.

Schedules (`make_policy(..., schedule)`):
  vanilla    n_steps (default K) Euler steps from noise, then executes h_exec actions
             (1 <= h_exec <= H) and replans
  staircase  executes the whole chunk H = K x G, G actions per call, replanning once per K calls
             (h_exec, a multiple of G, may end each chunk earlier: fixed commitment)
  gated      staircase that replans early when delta_j > threshold after min_commit sub-chunks;
             threshold=-inf is "commit-X" (always replan after exactly min_commit = X sub-chunks)
"""

from __future__ import annotations

import math
from typing import Any, Callable, NamedTuple, Sequence

import chex
import jax
import jax.numpy as jnp
import numpy as np

SCHEDULES = ("vanilla", "staircase", "gated")


class Policy(NamedTuple):
  """Pure batched closed-loop functions (module docstring) and what evaluation needs to drive them."""
  init: Callable[..., Any]
  step: Callable[..., Any]
  emit: int  # actions per step call
  name: str
  tokenize: Callable[[Sequence[str]], np.ndarray]
  settings: dict[str, Any]  # schedule settings, stored in result files
  needs_state: bool = False  # True for the scripted expert: it reads the env State, not pixels
  init_plans: bool = False  # True when init already runs the backbone once (counted by the rollout)
  has_delta: bool = False  # info["delta"] is the gate signal delta_j (defined on non-planning calls)
  # `step` without its lax.cond, for a controller that knows where the chunk is: start plans and
  # runs the chunk's first call, proceed any other; both add info["next_plans"] bool (B,), whether
  # the next call starts a chunk (so the caller needs nothing but the outputs). None: no split.
  start: Callable[..., Any] | None = None
  proceed: Callable[..., Any] | None = None
  knobs: tuple[str, ...] = ()  # per-episode settings that init accepts (empty: init takes none)


class PolicyError(ValueError):
  """A schedule or checkpoint that does not fit; the message names the flag or field."""


def _did_you_mean(name, choices):
  from sjax.config import did_you_mean  # pylint: disable=g-import-not-at-top
  return did_you_mean(name, choices)


def check_schedule(cfg, schedule: str, *, h_exec: int | None, n_steps: int, threshold: float,
                   min_commit: int) -> int | None:
  """Validates schedule settings against the checkpoint's chunking; returns the h_exec to use.

  Raises PolicyError with a one-line message naming the flag (before anything is traced).
  """
  if schedule not in SCHEDULES:
    raise PolicyError(f"--schedule={schedule!r} is not one of {SCHEDULES}{_did_you_mean(schedule, SCHEDULES)}")
  if n_steps < 1:
    raise PolicyError(f"--n_steps={n_steps} must be >= 1")
  if schedule == "vanilla":
    h_exec = cfg.H if h_exec is None else h_exec
    if not 1 <= h_exec <= cfg.H:
      raise PolicyError(f"--h_exec={h_exec} does not fit the checkpoint's chunk H={cfg.H} "
                        f"(vanilla needs 1 <= h_exec <= H)")
    return h_exec
  h_exec = cfg.H if h_exec is None else h_exec
  if h_exec is not None and (h_exec % cfg.G or not cfg.G <= h_exec <= cfg.H):
    raise PolicyError(f"--h_exec={h_exec} does not fit the checkpoint: the {schedule} schedule executes "
                      f"whole sub-chunks of G={cfg.G} up to H=K*G={cfg.K}*{cfg.G}={cfg.H} "
                      f"(omit --h_exec for the full chunk)")
  if schedule == "gated":
    if not 1 <= min_commit <= cfg.K:
      raise PolicyError(f"--min_commit={min_commit} must be in [1, K={cfg.K}] for this checkpoint")
    if math.isnan(threshold):
      raise PolicyError("--threshold is NaN")
  return h_exec


def check_params(cfg, params) -> None:
  """Checks that params have the shapes cfg's host expects (a checkpoint from another preset fails)."""
  from sjax import models  # pylint: disable=g-import-not-at-top
  expected = jax.eval_shape(models.make_host(cfg).init, jax.random.PRNGKey(0))
  exp_leaves = dict((jax.tree_util.keystr(p), l) for p, l in jax.tree_util.tree_flatten_with_path(expected)[0])
  got_leaves = dict((jax.tree_util.keystr(p), l) for p, l in jax.tree_util.tree_flatten_with_path(params)[0])
  for key in sorted(set(exp_leaves) | set(got_leaves)):
    if key not in got_leaves or key not in exp_leaves:
      raise PolicyError(f"params do not match preset {cfg.name!r}: leaf {key} is "
                        f"{'missing' if key not in got_leaves else 'unexpected'}")
    if tuple(got_leaves[key].shape) != tuple(exp_leaves[key].shape):
      raise PolicyError(f"params do not match preset {cfg.name!r}: {key} has shape "
                        f"{tuple(got_leaves[key].shape)}, expected {tuple(exp_leaves[key].shape)}")


def io_norm(cfg, norm) -> tuple[Callable[[dict], dict], Callable[[jax.Array], jax.Array]]:
  """(obs -> obs with normalised proprio, normalised actions -> env units) from a checkpoint's norm.

  norm = {"mean", "std": f32 (A,)} and optionally {"proprio_mean", "proprio_std": f32 (P,)}; without
  the proprio pair (checkpoints from before it existed) proprio passes through unchanged.
  """
  mean = np.asarray(norm["mean"], np.float32)
  std = np.asarray(norm["std"], np.float32)
  if mean.shape != (cfg.action_dim,) or std.shape != (cfg.action_dim,):
    raise PolicyError(f"norm stats have shapes mean{mean.shape} std{std.shape}, expected "
                      f"({cfg.action_dim},) for the checkpoint's action_dim")
  p_mean, p_std = norm.get("proprio_mean"), norm.get("proprio_std")
  if p_mean is not None:
    p_mean, p_std = np.asarray(p_mean, np.float32), np.asarray(p_std, np.float32)
    if p_mean.shape != (cfg.proprio_dim,) or p_std.shape != (cfg.proprio_dim,):
      raise PolicyError(f"norm proprio stats have shapes {p_mean.shape} {p_std.shape}, expected "
                        f"({cfg.proprio_dim},) for the checkpoint's proprio_dim")

  def prep(obs):
    if p_mean is None:
      return obs
    return dict(obs, proprio=(obs["proprio"] - p_mean) / p_std)

  def unnormalize(actions):
    return actions.astype(jnp.float32) * std + mean

  return prep, unnormalize


def schedule_settings(cfg, schedule: str, n_steps: int, h_exec: int, threshold: float,
                      min_commit: int, refresh: bool = True, refresh_backbone: bool = False,
                      noise_scale: float = 1.0, refresh_only: str | None = None,
                      held=None) -> dict[str, Any]:
  """The schedule settings a result file stores (Policy.settings). held: with refresh off, the
  boundaries a hold_mask knob holds when it holds only some (samplers.hold_mask); None: all."""
  gated = schedule == "gated"
  return {"schedule": schedule, "n_steps": n_steps, "h_exec": h_exec,
          "H": cfg.H, "K": cfg.K, "G": cfg.G, "host": cfg.host, "preset": cfg.name,
          "threshold": float(threshold) if gated else None, "min_commit": min_commit if gated else None,
          "refresh": bool(refresh), "refresh_backbone": bool(refresh_backbone),
          "noise_scale": float(noise_scale), "refresh_only": refresh_only,
          "held": None if held is None else [int(j) for j in held]}


def _as_batched_key(keys):
  """Per-episode keys (B,) typed or (B, 2) uint32 -> typed (B,)."""
  if jnp.issubdtype(keys.dtype, jax.dtypes.prng_key):
    return keys
  return jax.random.wrap_key_data(keys)


def make_policy(source, schedule: str, *, n_steps: int | None = None, h_exec: int | None = None,
                threshold: float = math.inf, min_commit: int = 4, emit: int | None = None,
                prompt_cache: bool = False, refresh: bool = True, refresh_backbone: bool = False,
                noise_scale: float = 1.0, refresh_only: str | None = None) -> Policy:
  """A trained model + a schedule as a Policy.

  Args:
    source: a sjax.train.checkpoint.Restored, or a tuple (cfg: ModelConfig, params, norm) with
      norm = {"mean": f32 (A,), "std": f32 (A,)} (+ optional "proprio_mean", "proprio_std": f32 (P,)).
    schedule: "vanilla" | "staircase" | "gated".
    n_steps: vanilla's Euler steps per chunk (default K, the paper's: samplers.vanilla_steps).
    h_exec: vanilla's executed prefix (default H).
    threshold, min_commit: the gate (gated only).
    emit: vanilla's actions per call (a divisor of h_exec; default: samplers.default_emit), so that
      knob h_exec can take every multiple of it (experiments.eval.evaluate_variants).
    prompt_cache: init runs the instruction through the backbone once (host.prefix) and keeps the
      result in the carry, so that every plan runs only the image tokens (host.plan_cached; the
      same e, z). A deployed controller (sjax.export) wants it: less work at each chunk start.
      Batched evaluation does not: the carry then holds every episode's prefix states.
    refresh: False for the staircase ablation without the per-boundary refresh (make_schedule).
    refresh_backbone: the staircase diagnostic that re-runs the backbone at every boundary too.
    refresh_only: the staircase diagnostic that refreshes one half only, "h" (the expert's) or
      "f_hat" (the predictor's) (make_schedule).
    noise_scale: the diagnostic that scales each chunk's starting noise (make_schedule; 1: the
      flow's prior, 0: deterministic readouts).
  Returns:
    A Policy; the params to pass to its functions are the checkpoint's (`source.params`).
  Raises:
    PolicyError (one line) for a schedule that does not fit the checkpoint or mismatched params.
  """
  from sjax import models, schedules  # pylint: disable=g-import-not-at-top
  from sjax.models import tokenizer as tokenizer_lib  # pylint: disable=g-import-not-at-top

  cfg, params, norm = (source.config, source.params, source.norm) if hasattr(source, "config") else source
  n_steps = schedules.vanilla_steps(cfg, n_steps)
  h_exec = check_schedule(cfg, schedule, h_exec=h_exec, n_steps=n_steps, threshold=threshold,
                          min_commit=min_commit)
  check_params(cfg, params)
  prep, unnormalize = io_norm(cfg, norm)
  host = models.make_host(cfg)
  kw = dict(n_steps=n_steps, h_exec=h_exec)
  if emit is not None:
    if schedule != "vanilla" or emit < 1 or h_exec % emit:
      raise PolicyError(f"emit={emit} needs the vanilla schedule and must divide h_exec={h_exec}")
    kw["emit"] = emit
  if schedule == "gated":
    kw.update(threshold=threshold, min_commit=min_commit)
  if not refresh:
    if schedule == "vanilla":
      raise PolicyError("--norefresh is a staircase / gated ablation; vanilla reads one observation a chunk")
    kw["refresh"] = False
  if refresh_backbone:
    if schedule == "vanilla" or not refresh:
      raise PolicyError("--refresh_backbone is a staircase / gated diagnostic and needs the refresh on")
    kw["refresh_backbone"] = True
  if refresh_only is not None:
    if schedule == "vanilla" or not refresh or refresh_backbone:
      raise PolicyError("--refresh_only is a staircase / gated diagnostic and needs the plain refresh on")
    if refresh_only not in schedules.REFRESH_PARTS:
      raise PolicyError(f"--refresh_only={refresh_only!r} must be one of {schedules.REFRESH_PARTS}")
    kw["refresh_only"] = refresh_only
  if not 0.0 <= noise_scale < math.inf:
    raise PolicyError(f"--noise_scale={noise_scale} must be finite and >= 0")
  if noise_scale != 1.0:
    kw["noise_scale"] = float(noise_scale)
  plan_host = host._replace(plan=host.plan_cached) if prompt_cache else host
  sched = schedules.make_schedule(schedule, plan_host, cfg, **kw)
  tok = tokenizer_lib.Tokenizer(cfg.vocab_size, cfg.max_tokens)
  b_img = (cfg.num_cameras, cfg.image_size, cfg.image_size, 3)

  def init(params, obs, tokens, keys, knobs=None):
    chex.assert_shape(obs["images"], (None,) + b_img)
    chex.assert_shape(obs["proprio"], (None, cfg.proprio_dim))
    chex.assert_shape(tokens, (obs["images"].shape[0], None))
    if knobs:
      chex.assert_shape(list(knobs.values()), (obs["images"].shape[0],))
    if prompt_cache:
      tokens = host.prefix(params, tokens)
    return sched.init(params, prep(obs), tokens, _as_batched_key(keys), knobs)

  def step(params, carry, obs):
    carry, actions, info = sched.step(params, carry, prep(obs))
    return carry, unnormalize(actions), info

  def _split_out(out):
    carry, actions, info = out
    return carry, unnormalize(actions), dict(info, next_plans=sched.chunk_start(carry))

  def start(params, carry, obs):  # every episode at a chunk start (the caller checked next_plans)
    obs = prep(obs)
    return _split_out(sched.begin(params, carry, obs, plan_host.plan(params, obs, carry.tokens)))

  def proceed(params, carry, obs):  # no episode at a chunk start
    return _split_out(sched.proceed(params, carry, prep(obs)))

  return Policy(init=init, step=step, emit=int(sched.emit), name=schedule,
                tokenize=lambda texts: np.asarray(tok.encode(list(texts)), np.int32),
                settings=schedule_settings(cfg, schedule, n_steps, h_exec, threshold, min_commit,
                                           refresh, refresh_backbone, noise_scale, refresh_only),
                has_delta=schedule != "vanilla", start=start, proceed=proceed,
                knobs=sched.knobs)


def expert_policy(env) -> Policy:
  """The env's scripted expert as a Policy (for tests and for checking the rollout itself).

  Its obs is the batched env State (Policy.needs_state), it emits one action per call, and it never
  runs a backbone. tokens are ignored (any int (B, 1) array will do).
  """
  import envs.expert  # pylint: disable=g-import-not-at-top
  ex = envs.expert.make(env)
  return scripted_policy(ex.init, ex.act, action_dim=env.action_dim)


def scripted_policy(init_one: Callable, act_one: Callable, *, action_dim: int = 7) -> Policy:
  """Wraps unbatched init_one(key, state) / act_one(expert_state, state) -> (expert_state, action)."""

  def init(params, state, tokens, keys):
    del params, tokens
    return jax.vmap(init_one)(_as_batched_key(keys), state)

  def step(params, carry, state):
    del params
    carry, action = jax.vmap(act_one)(carry, state)
    chex.assert_shape(action, (None, action_dim))
    b = action.shape[0]
    info = {"did_plan": jnp.zeros((b,), bool), "expert_calls": jnp.zeros((b,), jnp.int32),
            "delta": jnp.full((b,), jnp.nan, jnp.float32)}
    return carry, action[:, None, :].astype(jnp.float32), info

  return Policy(init=init, step=step, emit=1, name="expert",
                tokenize=lambda texts: np.zeros((len(texts), 1), np.int32),
                settings={"schedule": "expert"}, needs_state=True)

