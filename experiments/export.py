"""Exports a trained policy's init and step with jax.export; loading needs jax and numpy alone.

  python -m experiments.export --workdir=W --schedule=staircase|vanilla|gated [--h_exec=N]
      [--batch_size=1] [--platforms=cpu,cuda] [--noprompt_cache] [--bench] --out=DIR

Writes DIR/init.jaxexp, DIR/step.jaxexp, DIR/params.npz and DIR/signature.json (see sjax/export.py
for the format and the ~15-line loader), and with --split (default) DIR/start.jaxexp and
DIR/proceed.jaxexp, the step without its lax.cond. Every step includes the un-normalisation of actions.
--bench then times what was written, deserialised, with the speed protocol (act/s, TTFA) on both
paths, and writes DIR/bench.json.
"""

from __future__ import annotations

import math

from absl import app, flags, logging

_WORKDIR = flags.DEFINE_string("workdir", None, "training workdir to export")
_SCHEDULE = flags.DEFINE_enum("schedule", "staircase", ["vanilla", "staircase", "gated"], "schedule")
_H_EXEC = flags.DEFINE_integer("h_exec", None, "vanilla: executed prefix (default H)")
_N_STEPS = flags.DEFINE_integer("n_steps", None, "vanilla: Euler steps per chunk (default K, the paper's)")
_THRESHOLD = flags.DEFINE_float("threshold", math.inf, "gated: delta threshold")
_MIN_COMMIT = flags.DEFINE_integer("min_commit", 4, "gated: minimum sub-chunks per chunk")
_BATCH = flags.DEFINE_integer("batch_size", 1, "batch size the export is specialised to")
_PLATFORMS = flags.DEFINE_list("platforms", None, "lowering platforms (default: this backend)")
_SUITE = flags.DEFINE_string("suite", None, "suite whose instructions are pre-tokenised into "
                             "signature.json (default: the training data's; '' for none)")
_WHICH = flags.DEFINE_enum("which", "best", ["best", "latest"], "which checkpoint")
_SPLIT = flags.DEFINE_boolean("split", True, "also export start/proceed: the step without its "
                              "lax.cond, for a controller that knows where the chunk is (lower TTFA)")
_PARAM_DTYPE = flags.DEFINE_enum("param_dtype", "compute", ["compute", "float32"],
                                 "dtype of the shipped params: the preset's compute dtype (bfloat16 "
                                 "for the GPU presets: half the file and half the weight reads per "
                                 "call) or the checkpoint's float32")
# On by default since it pays on a GPU: at 2.3B on an H200 the cached export's split path gave
# 2787 act/s and TTFA 8.58 ms against 2664 and 9.23 uncached (thirty-ninth session, BUILD_NOTES).
_PROMPT_CACHE = flags.DEFINE_boolean("prompt_cache", True, "init runs the instruction through the "
                                      "backbone once and the carry keeps it, so every plan runs the "
                                      "image tokens only (the same actions; a larger carry)")
_BENCH = flags.DEFINE_boolean("bench", False, "then time the exported functions with the speed "
                               "protocol (sjax.bench.bench_export) and write DIR/bench.json")
_BENCH_ITERS = flags.DEFINE_integer("bench_iters", 200, "timed chunks of --bench (after 20 warm-up)")
_OUT = flags.DEFINE_string("out", None, "output directory")

flags.register_validator("batch_size", lambda v: v >= 1, "--batch_size must be >= 1")
flags.register_validator("bench_iters", lambda v: v >= 1, "--bench_iters must be >= 1")


@flags.validator("platforms")
def _check_platforms(value) -> bool:
  from sjax import export  # pylint: disable=g-import-not-at-top
  if value and not set(value) <= set(export.PLATFORMS):
    raise flags.ValidationError(f"--platforms={','.join(value)}: entries are from {export.PLATFORMS}")
  return True


def export_workdir(workdir: str, schedule: str, out_dir: str, *, batch_size: int = 1,
                   platforms=None, instructions=(), which: str = "best", split: bool = True,
                   param_dtype: str = "compute", prompt_cache: bool = True, **schedule_kw) -> dict:
  """Exports the policy of one workdir; returns the signature (also written to out_dir).

  param_dtype "compute" casts the params to the preset's compute dtype before export (the model
  casts them to it inside every call anyway), "float32" ships the checkpoint's.
  """
  import jax  # pylint: disable=g-import-not-at-top
  import numpy as np  # pylint: disable=g-import-not-at-top
  from experiments import eval as eval_lib  # pylint: disable=g-import-not-at-top
  from sjax import export, policy as policy_lib  # pylint: disable=g-import-not-at-top
  restored = eval_lib.get_restored(workdir, which)  # "init:PRESET" exports an untrained PRESET
  cfg = restored.config
  pol = policy_lib.make_policy(restored, schedule, prompt_cache=prompt_cache, **schedule_kw)
  params = restored.params
  if param_dtype == "compute":
    params = jax.tree.map(lambda a: a.astype(cfg.dtype) if jax.numpy.issubdtype(a.dtype, jax.numpy.floating)
                          else a, params)
  b = batch_size
  images = jax.ShapeDtypeStruct((b, cfg.num_cameras, cfg.image_size, cfg.image_size, 3), np.uint8)
  proprio = jax.ShapeDtypeStruct((b, cfg.proprio_dim), np.float32)
  tokens = jax.ShapeDtypeStruct((b, cfg.max_tokens), np.int32)
  keys = jax.ShapeDtypeStruct((b, 2), np.uint32)  # raw key data: a numpy caller can make these

  def init(params, images, proprio, tokens, keys):
    return pol.init(params, {"images": images, "proprio": proprio}, tokens, keys)

  def as_exported(fn):
    return lambda params, carry, images, proprio: fn(params, carry, {"images": images, "proprio": proprio})

  texts = list(instructions)
  meta = {"batch_size": b, "emit": pol.emit, "settings": pol.settings, "instructions": texts,
          "tokens": {t: row.tolist() for t, row in zip(texts, pol.tokenize(texts))} if texts else {},
          "workdir": workdir, "checkpoint_step": restored.step, "prompt_cache": prompt_cache,
          "keys": "uint32 (B, 2) raw PRNG key data, e.g. np.stack([[0, seed] for each episode])"}
  return export.export_pair(init, as_exported(pol.step), params,
                            {"images": images, "proprio": proprio, "tokens": tokens, "keys": keys},
                            {"images": images, "proprio": proprio}, out_dir, platforms=platforms,
                            meta=meta, extra={"start": as_exported(pol.start),
                                              "proceed": as_exported(pol.proceed)} if split else None)


def main(argv):
  del argv
  from sjax import runtime  # pylint: disable=g-import-not-at-top
  runtime.enable_compilation_cache()  # a rerun or the next evaluation skips the MJX compiles
  if not _WORKDIR.value or not _OUT.value:
    raise app.UsageError("--workdir and --out are required")
  from experiments import eval as eval_lib  # pylint: disable=g-import-not-at-top
  kw = {"n_steps": _N_STEPS.value}
  if _SCHEDULE.value == "vanilla":
    kw["h_exec"] = _H_EXEC.value
  elif _SCHEDULE.value == "gated":
    kw.update(threshold=_THRESHOLD.value, min_commit=_MIN_COMMIT.value)
  try:
    instructions = ()
    suite = _SUITE.value
    if suite is None and not _WORKDIR.value.startswith("init:"):
      suite = eval_lib.default_suite(_WORKDIR.value)
    if suite:
      import envs  # pylint: disable=g-import-not-at-top
      instructions = [t.instruction for t in envs.make(suite).tasks]
    sig = export_workdir(_WORKDIR.value, _SCHEDULE.value, _OUT.value, batch_size=_BATCH.value,
                         platforms=_PLATFORMS.value, instructions=instructions, which=_WHICH.value,
                         split=_SPLIT.value, param_dtype=_PARAM_DTYPE.value,
                         prompt_cache=_PROMPT_CACHE.value, **kw)
  except ValueError as err:
    raise SystemExit(f"export: {err}") from None
  logging.info("exported %d params leaves, emit %d, to %s", len(sig["params"]["order"]),
               sig["meta"]["emit"], _OUT.value)
  print(f"exported to {_OUT.value} ({sig['serialization']})")
  if _BENCH.value:
    import os  # pylint: disable=g-import-not-at-top
    from envs.dataset import write_json  # pylint: disable=g-import-not-at-top
    from sjax import bench  # pylint: disable=g-import-not-at-top
    r = {p: bench.bench_export(_OUT.value, iters=_BENCH_ITERS.value, warmup=min(20, _BENCH_ITERS.value),
                               path=p) for p in (("split", "step") if _SPLIT.value else ("step",))}
    write_json(os.path.join(_OUT.value, "bench.json"), r)
    for p, m in r.items():
      print(f"{p}: {m['actions_per_second']:.1f} act/s, chunk p50 {m['latency_ms_p50']:.2f} ms, "
            f"TTFA {m['ttfa_ms']:.2f} ms ({m['calls_per_chunk']} calls per chunk, {m['device']})")


if __name__ == "__main__":
  app.run(main)
