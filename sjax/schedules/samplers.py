"""Vanilla, staircase and gated schedules over the host protocol, all with one step shape.

  schedule = make_schedule(name, host, cfg, n_steps=None, h_exec=None, threshold=inf, min_commit=4)
  carry = schedule.init(params, obs, tokens, key)            # no model call: the first step plans
  carry, actions (B, emit, A), info = schedule.step(params, carry, obs)

Each step call takes the newest observation and emits `emit` actions:
  vanilla    plans (backbone + n_steps Euler steps over the whole chunk; default K, the paper's
             vanilla: as many denoiser passes as the staircase makes) on the first call of a
             chunk and then serves the executed prefix of h_exec actions, `emit` per call:
             emit = G when G divides h_exec (replanning every h_exec / G calls), else emit =
             h_exec (one call per chunk). Observations of the serving calls are not read.
  staircase  Algorithm 1: the backbone once per chunk; at boundary j re-encode o_j, refresh
             f_hat_j = g(h_j, z) with (e, z) fixed, one expert pass, emit sub-chunk j of the
             readout x + (1 - tau) v, then x += v / K, tau += 1 / K. emit = G. h_exec (a multiple
             of G, default H) ends the chunk after h_exec / G sub-chunks.
  gated      staircase, plus delta_j = MSE(f_hat_{j-1}, h_j) for j >= 1: the chunk ends after
             sub-chunk j when delta_j > threshold and at least min_commit sub-chunks were executed.

The step is batched and must not be vmapped: the replan is a lax.cond on jnp.any(need_plan) whose
branch then selects per episode, so in a compiled loop the backbone runs only on planning calls.
`tokens` is an int32 (B, L) array or a precomputed `Prefix` when the host's plan is swapped for
plan_cached (the prompt-cache rung of sjax.bench). Keys: a single key is folded with the example
index, so example i's noise does not depend on the batch size; a (B, 2) batch of keys is used as is.

A controller that knows where every episode is in its chunk (a robot at batch 1) can skip the
lax.cond (on a GPU a conditional reads its predicate back to the host, and the branch's kernels are
then launched on an idle device) by calling the two halves of `step` itself:
  plan_out = host.plan(params, obs, carry.tokens)       # or plan_cached; shared by all schedules
  carry, actions, info = schedule.begin(params, carry, obs, plan_out)  # when chunk_start(carry) all
  carry, actions, info = schedule.proceed(params, carry, obs)          # when no chunk_start(carry)
which return exactly what `step` returns in those two cases.

Knobs. The settings that change no shape live in the carry, one value per episode, so one compiled
program evaluates several settings side by side (experiments.eval.evaluate_variants):
  carry = schedule.init(params, obs, tokens, key, knobs={"h_exec": int32 (B,), ...})
  vanilla    h_exec          a multiple of emit in [emit, H] (emit is fixed when the schedule is made)
  staircase  h_exec          a multiple of G in [G, H]
  / gated    threshold       f32; +inf never gates (the staircase), -inf is commit-X
             min_commit      int32 in [1, K]
  staircase  hold_mask       int32 bitmask (refresh=False only): bit j set holds boundary j
  / gated                    (1 <= j < K); hold_mask(K, held) builds it; default every boundary
Omitted knobs take the values the schedule was made with, so `schedule.knobs` of the staircase and
of the gated schedule are one program: the staircase is the gate at threshold +inf. Knob values are
traced, hence not checked here; experiments.eval checks them on the host.
"""

from __future__ import annotations

import math
import re
from typing import Any, Callable, NamedTuple

import flax.struct
import jax
import jax.numpy as jnp
import numpy as np

from sjax.config import ModelConfig, did_you_mean
from sjax.models.hosts import Host, check_obs
from sjax.schedules import flow

SCHEDULES = ("vanilla", "staircase", "gated")
REFRESH_PARTS = ("h", "f_hat")  # make_schedule(refresh_only=...): the two halves of the refresh


class Schedule(NamedTuple):
  """init(params, obs, tokens, key) -> carry; step(params, carry, obs) -> (carry, actions, info).

  begin(params, carry, obs, plan_out) and proceed(params, carry, obs) are `step` without its
  lax.cond, for callers that know chunk_start(carry) (bool (B,)) is all True / all False.
  """
  name: str
  init: Callable[..., Any]
  step: Callable[..., Any]
  emit: int             # actions per step call
  calls_per_chunk: int  # step calls between planned chunks (the gate may end a chunk earlier)
  h_exec: int           # actions executed per chunk
  begin: Callable[..., Any]
  proceed: Callable[..., Any]
  chunk_start: Callable[..., Any]
  knobs: tuple[str, ...] = ()  # per-episode settings init accepts (module docstring)


@flax.struct.dataclass
class VanillaCarry:
  """tokens (B, L) or Prefix; key uint32 (B, 2); buffer f32 (B, H, A) the denoised chunk;
  count int32 (B,) calls served from the buffer (0 = plan on the next call); calls int32 (B,) the
  serving calls per chunk (knob h_exec / emit)."""
  tokens: Any
  key: jax.Array
  buffer: jax.Array
  count: jax.Array
  calls: jax.Array


@flax.struct.dataclass
class StaircaseCarry:
  """tokens (B, L) or Prefix; key uint32 (B, 2); e (B, N_e, d_e), z (B, d_z) fixed per chunk;
  x f32 (B, H, A) the buffer at flow time tau (B,); j int32 (B,) the next boundary (0 = plan);
  f_prev (B, N_h, d_h) the previous boundary's f_hat, for delta_j; knobs n_sub int32 (B,)
  (h_exec / G), threshold f32 (B,), min_commit int32 (B,); h_chunk (B, N_h, d_h) the h the last
  boundary conditioned on, when the refresh is off or split (make_schedule(refresh=False |
  refresh_only=...)), else None; hold_mask int32 (B,) the boundaries that keep it (refresh=False
  only, else None)."""
  tokens: Any
  key: jax.Array
  e: jax.Array
  z: jax.Array
  x: jax.Array
  tau: jax.Array
  j: jax.Array
  f_prev: jax.Array
  n_sub: jax.Array
  threshold: jax.Array
  min_commit: jax.Array
  h_chunk: Any = None
  hold_mask: Any = None


def example_keys(key: jax.Array, batch: int) -> jax.Array:
  """A key (raw (2,) or typed scalar) -> raw uint32 (B, 2): fold_in(key, i) for example i."""
  if jnp.issubdtype(key.dtype, jax.dtypes.prng_key):
    key = jax.random.key_data(key)
  key = jnp.asarray(key, jnp.uint32)
  if key.shape == (batch, 2):
    return key
  if key.shape != (2,):
    raise ValueError(f"key must be one PRNG key (2,) or a batch ({batch}, 2), got {key.shape}")
  return jax.vmap(lambda i: jax.random.fold_in(key, i))(jnp.arange(batch))


def chunk_noise(keys: jax.Array, H: int, A: int) -> tuple[jax.Array, jax.Array]:
  """Per-example keys (B, 2) -> (next keys (B, 2), eps f32 (B, H, A))."""
  def one(k):
    k, sub = jax.random.split(k)
    return k, jax.random.normal(sub, (H, A), jnp.float32)
  return jax.vmap(one)(keys)


def _strong(tree):
  """Drops weak types so both lax.cond branches agree on the carry's types."""
  return jax.tree.map(lambda a: jax.lax.convert_element_type(a, jnp.asarray(a).dtype), tree)


def _select(pred: jax.Array, new, old):
  """Per-example select between two carries (pred (B,))."""
  def sel(a, b):
    return jnp.where(jnp.reshape(pred, pred.shape + (1,) * (a.ndim - 1)), a, b)
  return jax.tree.map(sel, new, old)


def _select_carry(pred: jax.Array, new, old):
  """_select over every carry field but tokens (constant; a Prefix has the layer axis first)."""
  merged = _select(pred, new.replace(tokens=None), old.replace(tokens=None))
  return merged.replace(tokens=old.tokens)


def _slice(full: jax.Array, start: jax.Array, size: int) -> jax.Array:
  """full (B, H, A), start int32 (B,) -> (B, size, A)."""
  return jax.vmap(lambda a, s: jax.lax.dynamic_slice_in_dim(a, s, size, 0))(full, start)


def _check_tokens(cfg: ModelConfig, tokens, batch: int) -> None:
  if isinstance(tokens, (jax.Array, np.ndarray)):
    if tokens.ndim != 2 or tokens.shape[0] != batch or tokens.shape[1] > cfg.max_tokens:
      raise ValueError(f"tokens must be int (B={batch}, L<={cfg.max_tokens}), got {tuple(tokens.shape)}")


def _knob(knobs, name: str, default, batch: int, dtype) -> jax.Array:
  """knobs[name] as a (B,) array of dtype, or the schedule's own setting for every episode."""
  value = (knobs or {}).get(name, default)
  return jnp.broadcast_to(jnp.asarray(value, dtype), (batch,))


HELD_SPEC = re.compile(r"\d+(-\d+)?(\+\d+(-\d+)?)*")  # parse_held's spelling: '1', '2-4', '1+3-4'


def hold_mask(K: int, held=None) -> int:
  """The hold_mask knob that holds the refresh at the boundaries in `held` (each in 1..K-1) and
  re-encodes o_j at the others; None holds every boundary (make_schedule(refresh=False) alone)."""
  held = range(1, K) if held is None else held
  bad = sorted({int(j) for j in held} - set(range(1, K)))
  if bad:
    raise ValueError(f"held boundaries {bad} are not in 1..K-1 = 1..{K - 1} (boundary 0 plans the chunk)")
  return sum(1 << int(j) for j in set(held))


def parse_held(spec: str, K: int) -> tuple[int, ...]:
  """'1', '2-4' or '1+3' -> the sorted boundaries (checked against K as hold_mask checks them)."""
  if not HELD_SPEC.fullmatch(str(spec)):
    raise ValueError(f"held boundaries {spec!r}: use 'J', 'A-B' or parts joined by '+', e.g. '1' or '2-4'")
  out = set()
  for part in str(spec).split("+"):
    lo, _, hi = part.partition("-")
    if int(hi or lo) < int(lo):
      raise ValueError(f"held boundaries {spec!r}: the range {part!r} is empty")
    out.update(range(int(lo), int(hi or lo) + 1))
  hold_mask(K, out)
  return tuple(sorted(out))


def _check_knobs(knobs, allowed: tuple[str, ...], who: str) -> None:
  unknown = sorted(set(knobs or {}) - set(allowed))
  if unknown:
    raise ValueError(f"{who}: unknown knobs {unknown}; this schedule takes {allowed}")


def _plan_shapes(host: Host, params, obs, tokens):
  return jax.eval_shape(lambda: (host.plan(params, obs, tokens), host.encode(params, obs)))


def _scaled(eps: jax.Array, noise_scale: float) -> jax.Array:
  return eps if noise_scale == 1.0 else eps * noise_scale  # 1: the same program as before the knob


def _make_vanilla(host: Host, cfg: ModelConfig, n_steps: int, h_exec: int, unroll: bool,
                  emit: int, noise_scale: float = 1.0) -> Schedule:
  calls = h_exec // emit
  grid = flow.tau_grid(n_steps)

  def init(params, obs, tokens, key, knobs=None):
    check_obs(cfg, obs)
    _check_knobs(knobs, ("h_exec",), "vanilla")
    b = obs["proprio"].shape[0]
    _check_tokens(cfg, tokens, b)
    return VanillaCarry(tokens=tokens, key=example_keys(key, b),
                        buffer=jnp.zeros((b, cfg.H, cfg.action_dim), jnp.float32),
                        count=jnp.zeros((b,), jnp.int32),
                        calls=_knob(knobs, "h_exec", h_exec, b, jnp.int32) // emit)

  def fresh(params, c, obs, plan_out):
    """c with a new key and the chunk denoised from new noise under plan_out = (e, z)."""
    e, z = plan_out
    keys, eps = chunk_noise(c.key, cfg.H, cfg.action_dim)
    eps = _scaled(eps, noise_scale)
    h = host.encode(params, obs)
    f_hat = host.predict(params, h, z)
    def body(x, tau):
      v = host.velocity(params, x, jnp.full(x.shape[:1], tau), h, f_hat, e)
      return flow.euler_step(x, v, 1.0 / n_steps), None
    # Unrolled, the n passes are one straight-line program (no per-iteration loop test).
    x = jax.lax.scan(body, eps, grid, unroll=n_steps if unroll else 1)[0]
    return c.replace(key=keys, buffer=x)

  def serve(c, need):
    actions = _slice(c.buffer, c.count * emit, emit)
    info = {"did_plan": need, "expert_calls": jnp.where(need, n_steps, 0).astype(jnp.int32),
            "delta": jnp.zeros(need.shape, jnp.float32)}
    return c.replace(count=(c.count + 1) % c.calls), actions, info

  def step(params, carry, obs):
    carry = _strong(carry)
    need = carry.count == 0
    def replan(c):
      return _select_carry(need, fresh(params, c, obs, host.plan(params, obs, c.tokens)), c)
    return serve(jax.lax.cond(jnp.any(need), replan, lambda c: c, carry), need)

  def begin(params, carry, obs, plan_out):
    carry = _strong(carry)
    return serve(fresh(params, carry, obs, plan_out), jnp.ones_like(carry.count, bool))

  def proceed(params, carry, obs):
    del params, obs  # a serving call reads the buffer only
    carry = _strong(carry)
    return serve(carry, jnp.zeros_like(carry.count, bool))

  return Schedule("vanilla", init, step, emit, calls, h_exec, begin, proceed,
                  lambda c: c.count == 0, ("h_exec",))


def _make_staircase(host: Host, cfg: ModelConfig, h_exec: int, gated: bool, threshold: float,
                    min_commit: int, refresh: bool = True, refresh_backbone: bool = False,
                    noise_scale: float = 1.0, refresh_only: str | None = None) -> Schedule:
  K, G = cfg.K, cfg.G
  hold = not refresh or refresh_only is not None  # the carry keeps the h a boundary used
  masked = not refresh  # the ablation holds the boundaries of knob hold_mask (default: all)
  n_sub = h_exec // G
  knob_names = ("h_exec", "threshold", "min_commit") + (("hold_mask",) if masked else ())
  if not gated:  # the staircase is the gate that never fires
    threshold, min_commit = math.inf, K

  def init(params, obs, tokens, key, knobs=None):
    check_obs(cfg, obs)
    _check_knobs(knobs, knob_names, "staircase/gated")
    b = obs["proprio"].shape[0]
    _check_tokens(cfg, tokens, b)
    (e, z), h = _plan_shapes(host, params, obs, tokens)
    zeros = lambda s: jnp.zeros(s.shape, jnp.float32)
    return StaircaseCarry(tokens=tokens, key=example_keys(key, b), e=zeros(e), z=zeros(z),
                          x=jnp.zeros((b, cfg.H, cfg.action_dim), jnp.float32),
                          tau=jnp.zeros((b,), jnp.float32), j=jnp.zeros((b,), jnp.int32),
                          f_prev=zeros(h),
                          n_sub=_knob(knobs, "h_exec", h_exec, b, jnp.int32) // G,
                          threshold=_knob(knobs, "threshold", threshold, b, jnp.float32),
                          min_commit=_knob(knobs, "min_commit", min_commit, b, jnp.int32),
                          h_chunk=zeros(h) if hold else None,
                          hold_mask=_knob(knobs, "hold_mask", hold_mask(K), b, jnp.int32) if masked else None)

  def fresh(c, plan_out):
    """c at the start of a chunk: (e, z) = plan_out, the buffer new noise at tau = 0."""
    e, z = plan_out
    keys, eps = chunk_noise(c.key, cfg.H, cfg.action_dim)
    return c.replace(key=keys, e=e, z=z, x=_scaled(eps, noise_scale), tau=jnp.zeros_like(c.tau))

  def boundary(params, carry, obs):
    need = carry.j == 0
    if refresh_backbone:  # the diagnostic: (e, z) from o_j too (at j = 0 the same as the chunk's plan)
      e, z = host.plan(params, obs, carry.tokens)
      carry = carry.replace(e=e, z=z)
    h_obs = h = host.encode(params, obs)               # refresh: h_j = E(o_j)
    if hold:  # the ablation: the expert keeps the last boundary's h (and so its f_hat)
      keep = ~need
      if masked:  # at the boundaries of hold_mask; the others re-encode o_j (and hold it on)
        keep &= ((carry.hold_mask >> carry.j) & 1) == 1
      h = jnp.where(keep[:, None, None], carry.h_chunk, h_obs)
    # the diagnostic halves: only the expert's h, or only the predictor's, sees o_j
    h_pred = h_obs if refresh_only == "f_hat" else h
    h_exp = h_obs if refresh_only == "h" else h
    f_hat = host.predict(params, h_pred, carry.z)      # f_hat_j = g(h_j, z), z and e fixed
    v = host.velocity(params, carry.x, carry.tau, h_exp, f_hat, carry.e)  # one expert pass
    actions = _slice(flow.readout(carry.x, v, carry.tau), carry.j * G, G)
    delta = jnp.where(carry.j >= 1, jnp.mean(jnp.square(carry.f_prev - h_obs), axis=(1, 2)), 0.0)
    j_next = carry.j + 1
    end = (j_next >= carry.n_sub) | ((delta > carry.threshold) & (j_next >= carry.min_commit))
    carry = carry.replace(x=flow.euler_step(carry.x, v, 1.0 / K), tau=carry.tau + 1.0 / K,
                          j=jnp.where(end, 0, j_next), f_prev=f_hat,
                          h_chunk=h if hold else None)
    info = {"did_plan": need | refresh_backbone, "expert_calls": jnp.ones(need.shape, jnp.int32),
            "delta": delta}
    return carry, actions, info

  def step(params, carry, obs):
    carry = _strong(carry)
    need = carry.j == 0
    def replan(c):
      return _select_carry(need, fresh(c, host.plan(params, obs, c.tokens)), c)
    return boundary(params, jax.lax.cond(jnp.any(need), replan, lambda c: c, carry), obs)

  def begin(params, carry, obs, plan_out):
    return boundary(params, fresh(_strong(carry), plan_out), obs)

  def proceed(params, carry, obs):
    return boundary(params, _strong(carry), obs)

  return Schedule("gated" if gated else "staircase", init, step, G, n_sub, h_exec, begin, proceed,
                  lambda c: c.j == 0, knob_names)


def vanilla_steps(cfg: ModelConfig, n_steps: int | None) -> int:
  """Vanilla's Euler steps per chunk: n_steps, or K when None. The paper's vanilla makes as many
  denoiser passes a chunk as the staircase (its Sec. 4: five, with K = 5), so that default compares
  the two schedules at equal expert work."""
  return cfg.K if n_steps is None else int(n_steps)


def make_schedule(name: str, host: Host, cfg: ModelConfig, *, n_steps: int | None = None,
                  h_exec: int | None = None, threshold: float = math.inf,
                  min_commit: int = 4, unroll: bool = False, emit: int | None = None,
                  refresh: bool = True, refresh_backbone: bool = False,
                  noise_scale: float = 1.0, refresh_only: str | None = None) -> Schedule:
  """A schedule over `host`; settings are checked here, before anything is traced.

  Args:
    name: "vanilla" | "staircase" | "gated".
    n_steps: vanilla Euler steps per chunk (default K: vanilla_steps).
    h_exec: actions executed per chunk (1..H; default H). Staircase/gated need a multiple of G.
    threshold: gate threshold on delta_j (inf: never ends early; see threshold_from_deltas).
    min_commit: sub-chunks the gate always executes before it may end a chunk (1..K).
    unroll: unroll vanilla's n_steps Euler loop (longer compiles; no loop on the device).
    emit: vanilla's actions per call (a divisor of h_exec; default G where G divides h_exec, else
      h_exec). A smaller emit serves the same actions in more calls: knob h_exec may then take any
      multiple of it. Staircase and gated emit G.
    refresh: staircase / gated re-encode the newest observation at every boundary (Algorithm 1).
      False is an ablation: boundaries j >= 1 still encode o_j (for delta_j) but the expert and the
      predictor keep the chunk's first h, so the chunk is conditioned on o_0 alone, as vanilla's is.
      Its knob hold_mask (hold_mask(K, held)) holds some boundaries only: a boundary outside it
      re-encodes o_j, and the held ones after it keep that h.
    refresh_backbone: staircase / gated also re-run the backbone on o_j at every boundary, so e and
      z come from the newest observation too while the buffer is kept. A diagnostic, not a
      deployment schedule (a backbone pass per sub-chunk). Measured (BUILD_NOTES, tenth session):
      an expert trained under Algorithm 1 reads (e, z) as anchored at the chunk's first step, so
      sub-chunk j then emits the actions jG steps later than its positions (SR 0 in closed loop).
    refresh_only: staircase / gated diagnostic that splits the refresh in its two halves (refresh
      on): "h" refreshes only the expert's h (h_j = E(o_j) in its cross-attention, f_hat stays
      g(h_0, z)); "f_hat" only the predictor's (f_hat_j = g(h_j, z), the expert keeps h_0). Which
      half of Algorithm 1's conditioning carries what the refresh does in closed loop.
    noise_scale: the chunk's starting noise is noise_scale * N(0, I) (1: the flow's prior). A
      diagnostic (sampling temperature), not the paper's method: 0 makes every readout a
      deterministic function of the observations, so what is left of the later sub-chunks' loss
      is not sampling noise.
  """
  if name not in SCHEDULES:
    raise ValueError(f"unknown schedule {name!r}; choose from {SCHEDULES}{did_you_mean(name, SCHEDULES)}")
  if cfg.K * cfg.G != cfg.H:
    raise ValueError(f"schedule {name}: K * G must equal H, got K={cfg.K}, G={cfg.G}, H={cfg.H}")
  h_exec = cfg.H if h_exec is None else int(h_exec)
  if not 1 <= h_exec <= cfg.H:
    raise ValueError(f"h_exec={h_exec} must be in [1, H={cfg.H}]")
  noise_scale = float(noise_scale)
  if not 0.0 <= noise_scale < math.inf:
    raise ValueError(f"noise_scale={noise_scale} must be finite and >= 0")
  if refresh_only not in (None,) + REFRESH_PARTS:
    raise ValueError(f"refresh_only={refresh_only!r} must be None or one of {REFRESH_PARTS}")
  if name == "vanilla":
    if not refresh or refresh_backbone or refresh_only:
      raise ValueError("refresh=False, refresh_backbone=True and refresh_only are staircase / gated "
                       "settings; vanilla reads one observation a chunk")
    n_steps = vanilla_steps(cfg, n_steps)
    if n_steps < 1:
      raise ValueError(f"n_steps={n_steps} must be >= 1")
    emit = default_emit(cfg, h_exec) if emit is None else int(emit)
    if emit < 1 or h_exec % emit:
      raise ValueError(f"vanilla: emit={emit} must divide h_exec={h_exec}")
    return _make_vanilla(host, cfg, n_steps, h_exec, bool(unroll), emit, noise_scale)
  if h_exec % cfg.G:
    raise ValueError(f"{name}: h_exec={h_exec} must be a multiple of G={cfg.G}")
  if name == "gated" and not 1 <= min_commit <= cfg.K:
    raise ValueError(f"min_commit={min_commit} must be in [1, K={cfg.K}]")
  if math.isnan(threshold):
    raise ValueError("threshold must not be NaN")
  if refresh_backbone and not refresh:
    raise ValueError("refresh_backbone=True re-runs the backbone on o_j, which refresh=False holds")
  if refresh_only and (not refresh or refresh_backbone):
    raise ValueError(f"refresh_only={refresh_only!r} splits the refresh: it needs refresh=True and "
                     "refresh_backbone=False")
  return _make_staircase(host, cfg, h_exec, name == "gated", float(threshold), int(min_commit),
                         bool(refresh), bool(refresh_backbone), noise_scale, refresh_only)


def default_emit(cfg: ModelConfig, h_exec: int) -> int:
  """Vanilla's actions per call: G where G divides h_exec (a call per sub-chunk), else h_exec."""
  return cfg.G if h_exec % cfg.G == 0 else h_exec


def run_chunk(schedule: Schedule, params, obs_seq: dict, tokens, key, knobs=None):
  """Open loop over one chunk: calls_per_chunk step calls in one lax.scan.

  obs_seq: {"images": (B, n, C, R, R, 3), "proprio": (B, n, P)} with n = schedule.calls_per_chunk
  (observation i is the one read by call i); knobs: as init's (module docstring). Returns (actions
  (B, n * emit, A), info with each entry (B, n)). For the gated schedule the chunk may replan inside
  these n calls.
  """
  n = schedule.calls_per_chunk
  lead = {k: v.shape[:2] for k, v in obs_seq.items()}
  if any(s[1] != n for s in lead.values()):
    raise ValueError(f"run_chunk: obs_seq needs {n} observations on axis 1 for {schedule.name}, got {lead}")
  carry = schedule.init(params, jax.tree.map(lambda a: a[:, 0], obs_seq), tokens, key, knobs)
  def body(c, o):
    c, a, info = schedule.step(params, c, o)
    return c, (a, info)
  _, (acts, info) = jax.lax.scan(body, carry, jax.tree.map(lambda a: jnp.moveaxis(a, 1, 0), obs_seq))
  b = acts.shape[1]
  return (jnp.moveaxis(acts, 0, 1).reshape(b, n * schedule.emit, -1),
          jax.tree.map(lambda a: jnp.moveaxis(a, 0, 1), info))


def threshold_from_deltas(deltas, percentile: float = 90.0) -> float:
  """Gate threshold = the given percentile of delta_j measured on validation data.

  deltas: any array of delta_j values (j >= 1 only; non-finite entries are dropped).
  """
  d = np.asarray(deltas, np.float64).ravel()
  d = d[np.isfinite(d)]
  if d.size == 0:
    raise ValueError("threshold_from_deltas: no finite deltas given")
  if not 0.0 <= percentile <= 100.0:
    raise ValueError(f"percentile={percentile} must be in [0, 100]")
  return float(np.percentile(d, percentile))
