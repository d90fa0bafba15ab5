"""The paper's speed protocol (appendix "Speed-Measurement Protocol") and an optimisation ladder.

Batch 1; 20 warm-up chunks, then >= 200 timed chunks; block_until_ready before and after every
timed call; p50. A chunk is every step call between two plans (calls_per_chunk of them), each
blocking, since the controller needs each call's actions before it can act:
  latency      the sum of a chunk's call times (observation in -> all H_exec actions out)
  act/s        H_exec / p50 latency
  TTFA         the first call of a chunk (staircase: backbone + first refresh + one expert pass +
               readout; vanilla: the whole denoising, its first `emit` actions being ready then)
Ladder rungs (the same actions on every rung; tests check it on the tiny preset):
  eager    every stage (plan, encode, predict, velocity, noise) its own jit, Python loop over
           boundaries / Euler steps: the analogue of an eager PyTorch host
  fused    one jit per step call (sjax.schedules)
  cached   fused, with the instruction prefix of the backbone computed once per instruction
  split    cached, without the step's lax.cond: the host knows where the chunk is, so it calls
           the backbone jit (shared by every schedule) and the schedule's `begin` on a chunk's
           first call and `proceed` on the others; vanilla's Euler loop is unrolled. On a GPU a
           conditional or loop test reads a predicate back to the host and the kernels behind it
           are launched onto an idle device, which at batch 1 costs more than the math.
`stage_times` gives the p50 of each host function alone (where a chunk's time goes), `stage_profiles`
the device's busy time and top ops in each (launch-bound or kernel-bound).
"""

from __future__ import annotations

import functools
import os
import re
import time
from typing import Any, Callable

import jax
import jax.numpy as jnp
import numpy as np
from absl import logging

from sjax.config import ModelConfig, count_params
from sjax.models import Host, Tokenizer, make_host
from sjax.schedules import chunk_noise, example_keys, flow, make_schedule, vanilla_steps

RUNGS = ("eager", "fused", "cached", "split")
_SPEC = re.compile(r"^(vanilla)(\d+)(?:x(\d+))?$|^(staircase|gated)$")


def parse_schedule(spec: str) -> tuple[str, dict]:
  """'vanilla10' -> ('vanilla', {h_exec: 10}): K Euler steps a chunk (the paper's vanilla: as many
  denoiser passes as the staircase, 5); 'vanilla10x10' -> 10 Euler steps; 'staircase' / 'gated' ->
  (name, {})."""
  m = _SPEC.match(spec)
  if not m or (m.group(3) is not None and int(m.group(3)) < 1) or (m.group(2) and int(m.group(2)) < 1):
    raise ValueError(f"bad schedule spec {spec!r}: use vanillaN or vanillaNxS (N = H_exec, S = Euler "
                     f"steps, default K), staircase or gated")
  if m.group(1):
    return "vanilla", {"h_exec": int(m.group(2)), **({"n_steps": int(m.group(3))} if m.group(3) else {})}
  return m.group(4), {}


def dummy_inputs(cfg: ModelConfig, key: jax.Array, batch: int = 1):
  """Random uint8 images, proprio and an instruction's tokens at cfg's shapes."""
  k1, k2 = jax.random.split(key)
  obs = {"images": jax.random.randint(k1, (batch, cfg.num_cameras, cfg.image_size, cfg.image_size, 3),
                                      0, 256).astype(jnp.uint8),
         "proprio": jax.random.normal(k2, (batch, cfg.proprio_dim))}
  tokens = jnp.asarray(Tokenizer(cfg.vocab_size, cfg.max_tokens).encode(
      ["pick up the red block and place it on the plate"] * batch))
  return obs, tokens


def _timed(fn, *args):
  jax.block_until_ready(args)
  t0 = time.perf_counter()
  out = jax.block_until_ready(fn(*args))
  return out, time.perf_counter() - t0


def make_chunk_runner(rung: str, host: Host, cfg: ModelConfig, name: str, donate: bool = True,
                      **kw) -> Callable:
  """A function (params, obs, tokens, key) -> (actions (B, H_exec, A) numpy, per-call seconds list).

  Every call of the chunk reads `obs` (the bench holds the observation fixed). With `donate` the
  jitted steps (fused, cached, split) take the carry as a donated argument, as a controller should
  call them: the new carry reuses the old one's buffers, and each call's actions go to the host
  (as a controller's must) before the next call, so every call sees its buffers at the same device
  addresses. On a GPU that matters: XLA replays a program's CUDA graphs as recorded only while the
  addresses of the buffers they touch are unchanged, and re-records them otherwise (ms for
  hundreds of kernels). `donate=False` is the earlier protocol (fresh buffers every call).
  """
  if rung not in RUNGS:
    raise ValueError(f"unknown rung {rung!r}; choose from {RUNGS}")
  if rung == "eager":
    return _eager_runner(host, cfg, name, **kw)
  if rung in ("cached", "split"):
    prefix_fn = _jit(host.prefix)
    host = host._replace(plan=host.plan_cached)
  if rung == "split":
    kw = dict(kw, unroll=True)
  sched = make_schedule(name, host, cfg, **kw)
  carry_jit = functools.partial(jax.jit, donate_argnums=1 if donate else ())
  init, call = jax.jit(sched.init), carry_jit(sched.step)
  cache = {}
  if rung == "split":
    plan, begin, proceed = _jit(host.plan), carry_jit(sched.begin), carry_jit(sched.proceed)
    chunk_start = jax.jit(sched.chunk_start)

    def call(params, carry, obs):  # pylint: disable=function-redefined
      # The host's decision reads (B,) bools the previous call already produced (cheap after sync).
      if np.all(np.asarray(chunk_start(carry))):
        return begin(params, carry, obs, plan(params, obs, carry.tokens))
      return proceed(params, carry, obs)

  def run(params, obs, tokens, key):
    if rung != "fused":  # the prompt cache: once per instruction, outside the timed region
      if id(tokens) not in cache:
        cache.clear()
        cache[id(tokens)] = jax.block_until_ready(prefix_fn(params, tokens))
      tokens = cache[id(tokens)]
    carry = jax.block_until_ready(_own(init(params, obs, tokens, key), (params, obs, tokens)))
    acts, times = [], []
    for _ in range(sched.calls_per_chunk):
      (carry, a, info), dt = _timed(call, params, carry, obs)
      acts.append(np.asarray(a))  # untimed; frees the device copy before the next call
      del a, info
      times.append(dt)
    return np.concatenate(acts, axis=1), times

  return run


def _own(carry, inputs):
  """The carry with a copy of any leaf that is one of `inputs`' arrays (jit may forward an input
  it returns unchanged, e.g. the tokens or the cached prefix), so that donating the carry never
  deletes what the next chunk needs."""
  held = {id(x) for x in jax.tree.leaves(inputs)}
  return jax.tree.map(lambda x: jnp.copy(x) if id(x) in held else x, carry)


@functools.lru_cache(maxsize=None)
def _jit(fn: Callable) -> Callable:
  """One jit per host function, so every schedule of a bench shares the backbone's executable."""
  return jax.jit(fn)


_NO_KERNEL = frozenset(("parameter", "constant", "get-tuple-element", "tuple", "bitcast",
                        "after-all", "partition-id", "replica-id"))


def kernel_count(compiled_text: str) -> int:
  """Instructions of a compiled HLO module that launch device work (an estimate of kernels).

  Counts every instruction outside fusion bodies except data-free ones (parameters, tuples,
  bitcasts, ...); control flow bodies count once (a loop's launches are that times its trips).
  """
  fused = set(re.findall(r"calls=(%[\w.\-]+)", compiled_text))
  n, inside = 0, False
  for line in compiled_text.splitlines():
    head = re.match(r"^(?:ENTRY )?(%[\w.\-]+) .*\{$", line)
    if head:
      inside = head.group(1) not in fused
      continue
    op = re.match(r"^\s+(?:ROOT )?%\S+ = .*?\s([a-z][\w\-]*)\(", line) if inside else None
    if op and op.group(1) not in _NO_KERNEL:
      n += 1
  return n


def _stage_calls(host: Host, params, obs, tokens, schedule: str = "staircase") -> dict:
  """{name: (jitted fn, args)} for each host function and the split rung's begin / proceed."""
  cfg = host.cfg
  prefix = jax.block_until_ready(_jit(host.prefix)(params, tokens))
  e, z = _jit(host.plan_cached)(params, obs, prefix)
  h = _jit(host.encode)(params, obs)
  f_hat = _jit(host.predict)(params, h, z)
  x = jnp.zeros((h.shape[0], cfg.H, cfg.action_dim), jnp.float32)
  tau = jnp.zeros((h.shape[0],), jnp.float32)
  sched = make_schedule(schedule, host._replace(plan=host.plan_cached), cfg, unroll=True)
  begin, proceed = jax.jit(sched.begin), jax.jit(sched.proceed)
  carry0 = jax.jit(sched.init)(params, obs, prefix, jax.random.PRNGKey(0))
  carry1 = begin(params, carry0, obs, (e, z))[0]  # at boundary 1, as proceed first sees it
  return {"plan_cached": (_jit(host.plan_cached), (params, obs, prefix)),
          "encode": (_jit(host.encode), (params, obs)), "predict": (_jit(host.predict), (params, h, z)),
          "velocity": (_jit(host.velocity), (params, x, tau, h, f_hat, e)),
          "begin": (begin, (params, carry0, obs, (e, z))), "proceed": (proceed, (params, carry1, obs))}


def stage_times(host: Host, params, obs, tokens, iters: int = 50, schedule: str = "staircase",
                calls: dict | None = None, compiler_options: dict | None = None,
                outputs: dict | None = None) -> tuple[dict[str, float], dict[str, int]]:
  """p50 ms and kernel counts of each host function alone, jitted, at the inputs' batch.

  The backbone is timed as plan_cached (the prompt-cached plan the split rung calls). Also the split
  rung's two programs of `schedule` (begin: after the plan, a chunk's first boundary; proceed: a
  later boundary) on fixed inputs, so that a chunk's time can be split into the programs' own cost
  and what calling them in sequence adds. Returns (ms, kernels) keyed alike. `calls`: _stage_calls'
  output to reuse (its begin / proceed are compiled once for this and stage_profiles).
  `compiler_options`: XLA options ({"xla_gpu_enable_cublaslt": True}) for these compiles only, so
  that variants can be compared in one process on one set of weights (XLA_FLAGS is read once, at
  start-up). `outputs`, if given, receives each stage's outputs (to check that a variant computes
  the same thing).
  """
  ms, kernels = {}, {}
  for name, (f, args) in (calls or _stage_calls(host, params, obs, tokens, schedule)).items():
    compiled = f.lower(*args).compile(compiler_options=compiler_options)
    kernels[name] = kernel_count(compiled.as_text())
    fn = f if compiler_options is None else compiled  # None: the jit's own cached executable
    for _ in range(3):
      out = _timed(fn, *args)[0]
    if outputs is not None:
      outputs[name] = out
    ms[name] = 1e3 * float(np.median([_timed(fn, *args)[1] for _ in range(iters)]))
  return ms, kernels


def parse_compiler_options(spec: str) -> tuple[str, dict[str, Any]]:
  """'cublaslt:xla_gpu_enable_cublaslt=true+xla_gpu_triton_gemm_any=true' -> (name, {option: value}).

  Values "true" / "false" become bools and integers ints; anything else stays a string (an empty
  value is the empty string, which turns a list-valued option such as command buffers off).
  """
  name, sep, body = spec.partition(":")
  if not sep or not name or not body:
    raise ValueError(f"bad compiler-options variant {spec!r}: use NAME:OPTION=VALUE[+OPTION=VALUE...]")
  opts = {}
  for item in body.split("+"):
    key, eq, val = item.partition("=")
    if not eq or not key.startswith("xla_"):
      raise ValueError(f"bad option {item!r} in variant {spec!r}: use xla_OPTION=VALUE")
    low = val.lower()
    opts[key] = (low == "true") if low in ("true", "false") else int(val) if re.fullmatch(r"-?\d+", val) else val
  return name, opts


def stage_variants(host: Host, params, obs, tokens, variants: dict[str, dict], iters: int = 50,
                   calls: dict | None = None, on_update: Callable[[dict], None] | None = None) -> dict:
  """stage_times under each set of XLA compiler options, against the defaults, in one process.

  Returns {variant: {stages_ms, stages_kernels, max_abs_diff (per stage, against the defaults'
  outputs), speedup_plan (defaults' plan_cached ms / the variant's)}} with "defaults" first. Every
  variant, the defaults included, is compiled and called the same way (Lowered.compile with its
  options). A variant whose options this XLA does not know records its `error` and the rest go on.
  """
  calls = calls or _stage_calls(host, params, obs, tokens)
  ref_out: dict = {}
  out: dict = {}
  for name, opts in {"defaults": {}, **variants}.items():
    got: dict = {}
    try:
      ms, kernels = stage_times(host, params, obs, tokens, iters, calls=calls, compiler_options=opts,
                                outputs=ref_out if name == "defaults" else got)
    except Exception as err:  # pylint: disable=broad-except  (an unknown option is data, not a crash)
      out[name] = {"options": opts, "error": f"{type(err).__name__}: {str(err)[:300]}"}
      logging.warning("compiler options %s failed: %s", name, out[name]["error"])
    else:
      diff = {k: max((float(jnp.max(jnp.abs(jnp.asarray(a, jnp.float32) - jnp.asarray(b, jnp.float32))))
                      for a, b in zip(jax.tree.leaves(got[k]), jax.tree.leaves(ref_out[k]))), default=0.0)
              for k in got}
      out[name] = {"options": opts, "stages_ms": ms, "stages_kernels": kernels, "max_abs_diff": diff,
                   "speedup_plan": out["defaults"]["stages_ms"]["plan_cached"] / ms["plan_cached"]
                   if name != "defaults" else 1.0}
      logging.info("compiler options %s: %s", name,
                   {k: (round(v, 3), kernels[k]) for k, v in ms.items()})
    if on_update is not None:
      on_update(out)
  return out


# Host-side bookkeeping events of the CPU client's threads, not work.
_NOT_WORK = ("ThreadpoolListener", "SlinkyThreadPool", "ThunkExecutor", "end: ")


def _leaves(events) -> list[tuple[str, float]]:
  """(name, ns) of the events of one trace line that contain no other (a loop's op and the ops in
  its body would otherwise both count)."""
  evs = sorted(events, key=lambda e: (e.start_ns, -e.duration_ns))
  out = []
  for i, e in enumerate(evs):
    nxt = evs[i + 1] if i + 1 < len(evs) else None
    if nxt is None or nxt.start_ns >= e.end_ns:
      out.append((e.name, e.duration_ns))
  return out


def _is_stream_line(name: str) -> bool:
  """Whether a GPU device plane's line holds a stream's kernels and copies: not the "XLA Modules" /
  "XLA Ops" summaries (that would count every kernel twice), nor steps, name scopes or launch stats."""
  return not (name.startswith("XLA") or name in ("Steps", "Framework Name Scope", "Launch Stats"))


def _device_lines(planes):
  """The lines of a trace's device planes (GPU streams and summaries; none on a CPU)."""
  return [line for plane in planes if plane.name.startswith("/device:") and "CUSTOM" not in plane.name
          for line in plane.lines]


def _trace_events(planes) -> list[tuple[str, float]]:
  """(name, duration ns) of every op the device ran, from a trace's planes: on a GPU the device
  planes' kernels (one line per stream; the "XLA Modules" / "XLA Ops" summary lines are left out so
  nothing counts twice), on a CPU the XLA client threads' innermost ops.

  A stream line's kernels never nest but can overlap their successor (on an H200 about 45% of the
  backbone's did, forty-fifth session), so every one counts: `_leaves` there dropped them and read
  434 of 793 kernels and 2.2 ms of a 5.9 ms busy time as "events the trace dropped"."""
  events = []
  for line in _device_lines(planes):
    if _is_stream_line(line.name):
      events += [(e.name, e.duration_ns) for e in line.events]
  if events:
    return events
  for plane in planes:
    if plane.name == "/host:CPU":
      for line in plane.lines:
        if line.name.startswith("tf_XLA"):
          events += _leaves([e for e in line.events
                             if e.duration_ns > 0 and not e.name.startswith(_NOT_WORK)])
  return events


def _device_timeline(planes) -> tuple[list[tuple[str, int, int]], list[tuple[int, int]]]:
  """GPU traces only: every kernel as (name, start ns, end ns) on the stream lines, and every
  executed module as its (start ns, end ns) window on the "XLA Modules" line. Both empty on a CPU,
  whose trace has no device plane."""
  kernels, windows = [], []
  for line in _device_lines(planes):
    if line.name == "XLA Modules":
      windows += [(e.start_ns, e.end_ns) for e in line.events]
    elif _is_stream_line(line.name):
      kernels += [(e.name, e.start_ns, e.end_ns) for e in line.events]
  return kernels, windows


def split_calls(kernels: list[tuple[str, int, int]], n: int) -> list[tuple[int, int]]:
  """`n` call windows (start, end ns) for kernels of n back-to-back blocking calls, cut at the
  n - 1 longest waits: between two timed calls the device idles while the host returns and
  dispatches again. The fallback for GPU traces whose "XLA Modules" line gives no window holding
  a kernel (jax 0.11.2's H200 trace gave none, forty-fourth session); call_timeline's
  kernels_per_call shows a wrong cut, since every call of one program runs the same kernels.
  Fewer than n windows where the trace has fewer than n - 1 waits."""
  ks = sorted(kernels, key=lambda k: k[1])
  if n < 1 or not ks:
    return []
  ends = np.maximum.accumulate(np.array([k[2] for k in ks], dtype=np.int64))
  starts = np.array([k[1] for k in ks], dtype=np.int64)
  waits = starts[1:] - ends[:-1]
  longest = np.argsort(-waits, kind="stable")[:n - 1]
  cuts = np.sort(longest[waits[longest] > 0]) + 1  # a call starts at each cut; never inside an overlap
  bounds = np.concatenate([[0], cuts, [len(ks)]])
  return [(int(starts[a]), int(ends[b - 1])) for a, b in zip(bounds[:-1], bounds[1:]) if b > a]


def call_timeline(kernels: list[tuple[str, int, int]], windows: list[tuple[int, int]],
                  top: int = 5) -> dict | None:
  """Where a call's device time goes between its kernels, from a GPU trace.

  `kernels`: (name, start ns, end ns); `windows`: one (start, end) per executed call (module), the
  kernels of a call being those that start inside its window (its end included). Per call, `span`
  is the first kernel's start to the last one's end, `busy` the union of the kernels' intervals
  (overlapping streams count once) and `idle` = span - busy, the device waiting inside the call;
  p50s in ms over the calls. `top_gaps`: the kernels followed by the most waiting, as {after:
  name, us: mean wait a call, count: a call}; `gaps`: waits a call; `overlaps`: kernels a call
  (p50) that start before the latest end so far (another stream, or a launch that overlaps its
  predecessor on one stream); `kernels_per_call`: [min, max], equal when the windows cut the trace
  into calls of one program correctly. A call whose span is its wall time but whose busy time is
  a third of it is bound by launches or dependencies on the device; a span far below the wall is
  host time before or after the device runs. None when no window holds a kernel.
  """
  ks = sorted(kernels, key=lambda k: k[1])
  starts = np.array([k[1] for k in ks], dtype=np.int64)
  spans, busy, idle, counts, overlaps, n = [], [], [], [], [], 0
  gaps: dict[str, list] = {}
  for w0, w1 in windows:
    # "right": a 0-ns kernel at the window's end belongs to it
    lo, hi = np.searchsorted(starts, w0, "left"), np.searchsorted(starts, w1, "right")
    call = ks[lo:hi]
    if not call:
      continue
    n += 1
    counts.append(len(call))
    covered, end, last = 0, call[0][1], call[0][0]  # `last`: the kernel that ends at `end`
    overlap = 0
    for i, (name, a, b) in enumerate(call):
      if a > end:  # the device waits from the latest end so far to this start
        g = gaps.setdefault(last, [0, 0])
        g[0] += a - end
        g[1] += 1
      overlap += i > 0 and a < end
      covered += max(0, b - max(a, end))
      if b > end:
        end, last = b, name
    span = end - call[0][1]
    spans.append(span)
    overlaps.append(overlap)
    busy.append(covered)
    idle.append(span - covered)
  if not n:
    return None
  ranked = sorted(gaps.items(), key=lambda kv: -kv[1][0])[:top]
  return {"calls": n, "span_ms": float(np.median(spans)) / 1e6, "busy_ms": float(np.median(busy)) / 1e6,
          "idle_ms": float(np.median(idle)) / 1e6, "gaps": sum(c for _, c in gaps.values()) / n,
          "kernels_per_call": [min(counts), max(counts)], "overlaps": float(np.median(overlaps)),
          "top_gaps": [{"after": k[:120], "us": t / 1e3 / n, "count": c / n} for k, (t, c) in ranked]}


def stage_profiles(host: Host, params, obs, tokens, iters: int = 20, top: int = 12,
                   schedule: str = "staircase", calls: dict | None = None) -> dict[str, dict]:
  """Where each stage's time goes on the device, from a jax.profiler trace of `iters` calls.

  Per stage: `wall_ms` (p50 of the traced calls, blocking), `busy_ms` (the device's summed op
  time a call: the compute; wall - busy is launch and idle time; where kernels overlap the sum
  exceeds the timeline's union, which is the device's busy time), `ops` (op events a call) and the
  `top` ops by time as {name, ms a call, count a call}. A stage whose busy time is far below its wall
  time is launch-bound, one whose busy time is its wall time is bound by its kernels. On a GPU also
  `timeline` (see call_timeline): the device's span of a call, its waits between kernels and the
  kernels they follow, which tell host time from device-side waits; its `windows` says how calls
  were found: "modules" (the trace's "XLA Modules" line) or "waits" (split_calls, with the
  device's line names and event counts kept in `device_lines`). `calls`: as stage_times'.
  """
  import tempfile
  out = {}
  for name, (f, args) in (calls or _stage_calls(host, params, obs, tokens, schedule)).items():
    for _ in range(3):
      _timed(f, *args)
    with tempfile.TemporaryDirectory() as d:
      with jax.profiler.trace(d):
        wall = [_timed(f, *args)[1] for _ in range(iters)]
      paths = [os.path.join(r, n) for r, _, ns in os.walk(d) for n in ns if n.endswith(".xplane.pb")]
      if not paths:
        raise RuntimeError(f"jax.profiler.trace wrote no .xplane.pb under {d}")
      planes = list(jax.profiler.ProfileData.from_file(paths[0]).planes)  # read once, for both
      events = _trace_events(planes)
      kernels, windows = _device_timeline(planes)
      timeline = call_timeline(kernels, windows)
      if timeline is not None:
        timeline["windows"] = "modules"
      elif kernels:  # no module window held a kernel (jax 0.11.2 on an H200): cut at the waits
        timeline = call_timeline(kernels, split_calls(kernels, iters))
        if timeline is not None:
          timeline["windows"] = "waits"
          timeline["device_lines"] = {l.name: len(list(l.events)) for l in _device_lines(planes)}
          lo_k, hi_k = timeline["kernels_per_call"]
          if timeline["calls"] != iters or lo_k != hi_k:
            logging.warning("timeline of %s: the trace cut into %d calls of %d-%d kernels, not %d "
                            "equal ones: read its waits with care", name, timeline["calls"], lo_k,
                            hi_k, iters)
    total: dict[str, list] = {}
    for ev, ns in events:
      t = total.setdefault(ev, [0.0, 0])
      t[0] += ns
      t[1] += 1
    ranked = sorted(total.items(), key=lambda kv: -kv[1][0])[:top]
    out[name] = {"wall_ms": 1e3 * float(np.median(wall)),
                 "busy_ms": sum(ns for _, ns in events) / 1e6 / iters,
                 "ops": len(events) / iters,
                 "top": [{"name": n[:120], "ms": t / 1e6 / iters, "count": c / iters}
                         for n, (t, c) in ranked]}
    if timeline is not None:
      out[name]["timeline"] = timeline
  return out


def _eager_runner(host: Host, cfg: ModelConfig, name: str, **kw) -> Callable:
  sched = make_schedule(name, host, cfg, **kw)  # validates the settings
  plan, encode, predict, velocity = (jax.jit(f) for f in (host.plan, host.encode, host.predict,
                                                          host.velocity))
  noise = jax.jit(lambda k: chunk_noise(k, cfg.H, cfg.action_dim)[1])
  keys_of = jax.jit(lambda k, b: example_keys(k, b), static_argnums=1)
  read, euler = jax.jit(flow.readout), jax.jit(flow.euler_step)

  def run(params, obs, tokens, key):
    b = obs["proprio"].shape[0]
    keys = jax.block_until_ready(keys_of(key, b))
    t0 = time.perf_counter()
    x = noise(keys)
    e, z = plan(params, obs, tokens)
    tau = jnp.zeros((b,), jnp.float32)
    acts, times = [], []
    if name == "vanilla":
      n = vanilla_steps(cfg, kw.get("n_steps"))
      h = encode(params, obs)
      f_hat = predict(params, h, z)
      for i in range(n):
        x = euler(x, velocity(params, x, tau + i / n, h, f_hat, e), 1.0 / n)
      for c in range(sched.calls_per_chunk):
        a = jax.block_until_ready(x[:, c * sched.emit:(c + 1) * sched.emit])
        times.append(time.perf_counter() - t0)
        acts.append(a)
        t0 = time.perf_counter()
      return jnp.concatenate(acts, 1), times
    for j in range(sched.calls_per_chunk):
      h = encode(params, obs)
      f_hat = predict(params, h, z)
      v = velocity(params, x, tau, h, f_hat, e)
      a = jax.block_until_ready(read(x, v, tau)[:, j * cfg.G:(j + 1) * cfg.G])
      times.append(time.perf_counter() - t0)
      acts.append(a)
      t0 = time.perf_counter()
      x, tau = euler(x, v, 1.0 / cfg.K), tau + 1.0 / cfg.K
    return jnp.concatenate(acts, 1), times

  return run


def measure(run: Callable, params, obs, tokens, key, h_exec: int, warmup: int = 20,
            iters: int = 200) -> dict[str, float]:
  """The protocol over one chunk runner: p50 chunk latency, act/s, p50 TTFA."""
  for _ in range(warmup):
    run(params, obs, tokens, key)
  lat, first = [], []
  for i in range(iters):
    _, times = run(params, obs, tokens, key)
    lat.append(sum(times))
    first.append(times[0])
    if (i + 1) % max(1, iters // 4) == 0:
      logging.info("  %d/%d timed chunks, p50 so far %.3f ms", i + 1, iters, 1e3 * np.median(lat))
  p50 = float(np.median(lat))
  return {"latency_ms_p50": 1e3 * p50, "actions_per_second": h_exec / p50,
          "ttfa_ms": 1e3 * float(np.median(first))}


def command_buffers_off(xla_flags: str | None = None) -> bool:
  """Whether XLA_FLAGS (or `xla_flags`) turns XLA:GPU's command buffers off: the flag
  `--xla_gpu_enable_command_buffer` given with an empty list, its last occurrence winning."""
  flags = os.environ.get("XLA_FLAGS", "") if xla_flags is None else xla_flags
  values = re.findall(r"--xla_gpu_enable_command_buffer=(\S*)", flags)
  return bool(values) and values[-1] in ("", "''", '""')


def _check_trace_coverage(profiles: dict[str, dict], kernels: dict[str, int] | None,
                          xla_flags: str | None = None) -> None:
  """Adds `traced_fraction` (ops seen in the trace / kernels in the compiled program) to each stage
  and warns when the trace missed most of them. On a GPU, kernels launched inside a command buffer
  (a CUDA graph, XLA's default for fusions and cuBLAS calls) are not traced one by one, so busy_ms
  then counts only the ops outside the graphs (eleventh session: 66 of 1308 for the lawam-2.3b plan,
  0.23 ms busy in a 6.9 ms call), which says nothing about launch- vs kernel-bound. With command
  buffers off an H200 trace of that plan holds 793 kernels in every one of 20 calls (forty-fifth
  session; the 444 and 695 read before came from dropping the kernels that overlap their
  successor, see _trace_events), so `kernel_count` also counts instructions that launch nothing.
  Under half traced with command buffers off, busy_ms may miss kernels, and the warning says
  that instead of naming the flag."""
  if not kernels:
    return
  off = command_buffers_off(xla_flags)
  for name, prof in profiles.items():
    if kernels.get(name):
      prof["traced_fraction"] = prof["ops"] / kernels[name]
      if prof["traced_fraction"] < 0.5:
        if off:
          logging.warning("profile of %s saw %.0f of its %d counted kernels with command buffers off: "
                          "the count includes instructions that launch nothing or the trace dropped "
                          "events, so busy_ms may miss kernels", name, prof["ops"], kernels[name])
        else:
          logging.warning("profile of %s saw %.0f of its %d kernels: command buffers hide their "
                          "kernels from the trace, so busy_ms undercounts; rerun with "
                          "XLA_FLAGS=--xla_gpu_enable_command_buffer= for a fuller trace",
                          name, prof["ops"], kernels[name])


def run_bench(cfg: ModelConfig, specs: list[str], rungs: tuple[str, ...] = RUNGS, warmup: int = 20,
              iters: int = 200, seed: int = 0, params: Any = None, stages: bool = False,
              profile: bool = False, on_update: Callable[[dict], None] | None = None, donate: bool = True,
              variants: dict[str, dict] | None = None) -> dict:
  """Benchmarks each schedule spec on every rung; top-level numbers are from the last rung.

  With `stages`, also `stages_ms` and `stages_kernels`: the p50 and kernel count of each host
  function alone and of the split rung's begin and proceed programs (see stage_times); with
  `profile`, `stages_profile`: their device busy time and top ops (see stage_profiles), traced
  after every rung is timed (a trace slowed the rungs after it). `donate`
  is make_chunk_runner's (the carry donated and each call's actions moved to the host). With
  `variants` ({name: XLA compiler options}), also `stage_variants`: the stages under each (see
  stage_variants), before any rung.
  `on_update(result)` is called after every measured rung (a launcher saves partial results with it,
  since a 2.3B-parameter rung spends minutes compiling and a lease may end in between).

  Params are random (speed does not depend on their values) and cast to the compute dtype, as an
  inference deployment would store them.
  """
  parsed = [(s, *parse_schedule(s)) for s in specs]
  host = make_host(cfg)
  if params is None:
    params = jax.jit(host.init)(jax.random.PRNGKey(seed))
    params = jax.tree.map(lambda a: a.astype(jnp.dtype(cfg.dtype)), params)
  obs, tokens = dummy_inputs(cfg, jax.random.PRNGKey(seed + 1))
  key = jax.random.PRNGKey(seed + 2)
  device = jax.devices()[0].device_kind
  out = {"preset": cfg.name, "host": cfg.host, "params": count_params(cfg), "dtype": cfg.dtype,
         "attention": cfg.attention, "device": device, "warmup": warmup, "iters": iters,
         "donate": donate,
         "H": cfg.H, "K": cfg.K, "G": cfg.G, "schedules": {}}
  calls = _stage_calls(host, params, obs, tokens) if stages or profile or variants else None
  if stages:
    out["stages_ms"], out["stages_kernels"] = stage_times(host, params, obs, tokens, calls=calls)
    logging.info("stages (p50 ms): %s", {k: round(v, 3) for k, v in out["stages_ms"].items()})
    logging.info("stages (kernels): %s", out["stages_kernels"])
    if on_update is not None:
      on_update(out)
  if variants:
    def partial(v):
      out["stage_variants"] = v
      if on_update is not None:
        on_update(out)
    stage_variants(host, params, obs, tokens, variants, calls=calls, on_update=partial)
  for spec, name, kw in parsed:
    h_exec = kw.get("h_exec", cfg.H)
    entry = {"rungs": {}}
    for rung in rungs:
      logging.info("bench %s %s rung=%s", cfg.name, spec, rung)
      run = make_chunk_runner(rung, host, cfg, name, donate=donate, **kw)
      t0 = time.perf_counter()
      r = entry["rungs"][rung] = measure(run, params, obs, tokens, key, h_exec, warmup, iters)
      logging.info("%s %s: p50 %.3f ms, %.0f act/s, TTFA %.3f ms (%.0f s with compile)", spec, rung,
                   r["latency_ms_p50"], r["actions_per_second"], r["ttfa_ms"],
                   time.perf_counter() - t0)
      entry.update(r, device=device, h_exec=h_exec, schedule=name,
                   **({"n_steps": vanilla_steps(cfg, kw.get("n_steps"))} if name == "vanilla" else {}))
      out["schedules"][spec] = entry
      if on_update is not None:
        on_update(out)
  # Last, so no rung is timed after a trace (those ran 14% and 34% slow on an H200, forty-third
  # and forty-fourth sessions; timed first, the forty-fifth's still ran 20% slow, so the trace is
  # not the only cause, but a trace before a rung can only add doubt).
  if profile:
    out["stages_profile"] = stage_profiles(host, params, obs, tokens, calls=calls)
    _check_trace_coverage(out["stages_profile"], out.get("stages_kernels"))
    logging.info("stages (summed kernel ms / wall ms; the timeline's busy is their union): %s", {
        k: (round(v["busy_ms"], 3), round(v["wall_ms"], 3)) for k, v in out["stages_profile"].items()})
    for k, v in out["stages_profile"].items():
      if "timeline" in v:
        t = v["timeline"]
        logging.info("timeline of %s (calls cut by %s, kernels a call %s): span %.3f ms, busy %.3f, "
                     "idle %.3f in %.0f waits; longest after %s", k, t["windows"],
                     t["kernels_per_call"], t["span_ms"], t["busy_ms"], t["idle_ms"], t["gaps"],
                     [(g["after"][:40], round(g["us"], 1)) for g in t["top_gaps"][:3]])
    if on_update is not None:
      on_update(out)
  return out


def bench_export(out_dir: str, *, warmup: int = 20, iters: int = 200, path: str = "split",
                 seed: int = 0) -> dict[str, Any]:
  """The speed protocol on an export directory (sjax.export), as a robot controller runs it.

  The functions are the deserialised artifacts (what `experiments.export` ships), each under one
  jit as the README loads them, with the weights on the device and numpy inputs at the export's
  batch size; every call's actions are copied to the host before the next call, as a controller
  must. path "split" calls start at a chunk start and proceed until its
  info["next_plans"]; path "step" calls the fused step calls_per_chunk times per chunk. Inputs are
  fixed random frames (speed does not depend on their values).
  Returns the protocol's latency_ms_p50 (a chunk), actions_per_second (h_exec / p50), ttfa_ms (a
  chunk's first call), plus calls_per_chunk, h_exec, path and device.
  """
  from sjax import export  # pylint: disable=g-import-not-at-top
  init, step, flat, sig = export.load(out_dir)
  if path not in ("split", "step"):
    raise ValueError(f"bench_export: path must be 'split' or 'step', got {path!r}")
  # Under jit with the carry donated, as the README's loader calls them (export.compile_function):
  # the bare .call dispatches eagerly and cost ~4 ms a call on the CPU (tiny: 24.9 vs 4.3 ms a
  # chunk); on an H100 the bare-call export was 2.6-10 ms a call slower than the in-process rungs
  # (lawam-2.3b, BUILD_NOTES seventh session).
  fns = ({n: export.compile_function(out_dir, n, sig) for n in ("start", "proceed")}
         if path == "split" else {"step": export.jit_call(step, "step")})
  settings, emit = sig["meta"]["settings"], int(sig["meta"]["emit"])
  h_exec = int(settings.get("h_exec") or settings["H"])
  rng = np.random.default_rng(seed)
  args = sig["step"]["args"]
  images = rng.integers(0, 255, args["images"]["shape"], dtype=np.uint8)
  proprio = rng.normal(size=args["proprio"]["shape"]).astype(np.float32)
  init_args = sig["init"]["args"]
  tokens = np.zeros(init_args["tokens"]["shape"], np.int32)
  keys = np.zeros(init_args["keys"]["shape"], np.uint32)
  flat = [jax.device_put(p) for p in flat]  # weights stay on the device, as on the robot
  state = {"carry": export.jit_call(init, "init")(flat, images, proprio, tokens, keys), "calls": None}

  def timed(fn):
    """One call as a controller makes it; returns (next call plans?, seconds)."""
    t0 = time.perf_counter()
    state["carry"], actions, info = fn(flat, state["carry"], images, proprio)
    np.asarray(actions)  # the controller needs the actions on the host
    dt = time.perf_counter() - t0
    return "next_plans" in info and bool(np.all(np.asarray(info["next_plans"]))), dt

  def chunk(*_):
    if path == "step":
      times = [timed(fns["step"])[1] for _ in range(h_exec // emit)]
    else:
      next_plans, dt = timed(fns["start"])
      times = [dt]
      while not next_plans:
        next_plans, dt = timed(fns["proceed"])
        times.append(dt)
    state["calls"] = len(times)
    return None, times

  out = measure(chunk, None, None, None, None, h_exec, warmup=warmup, iters=iters)
  return dict(out, calls_per_chunk=state["calls"], h_exec=h_exec, path=path, warmup=warmup, iters=iters,
              device=jax.devices()[0].device_kind, schedule=settings["schedule"],
              preset=settings.get("preset"))
