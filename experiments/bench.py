"""Speed benchmark after the paper's protocol: batch 1, warm-up, >= 200 timed chunks, p50.

  python -m experiments.bench --preset=lawam-2.3b --schedules=vanilla10,vanilla50,staircase,gated \
      --out=bench.json [--warmup=20 --iters=200 --rungs=eager,fused,cached,split] [--stages] [--profile]
      [--override=attention=cudnn] [--nodonate] [--compiler_variant=NAME:xla_OPTION=VALUE ...]

Writes {preset, params, dtype, device, schedules: {spec: {latency_ms_p50, actions_per_second,
ttfa_ms, device, rungs: {rung: {...}}}}}; the top-level numbers of a schedule are its last rung's.
XLA_FLAGS is recorded in the output as `xla_flags`. To let XLA:GPU capture every kind of op, loops
and conditionals included, into command buffers (CUDA graphs), so that a batch-1 call is one graph
launch, set XLA_FLAGS="--xla_gpu_enable_command_buffer=FUSION,CUBLAS,CUBLASLT,CUDNN,CUSTOM_CALL,\
CONDITIONAL,WHILE --xla_gpu_graph_min_graph_size=1" in the environment (XLA reads it when the backend
starts, which importing this module already does). XLA_FLAGS=--xla_gpu_enable_command_buffer=
(empty) turns command buffers off: every kernel is launched on its own.
"""

import os

from absl import app, flags, logging

from sjax import runtime  # noqa: F401  (XLA flags before jax)
from envs.dataset import write_json
from sjax import bench, config
from sjax.train import cli

FLAGS = flags.FLAGS
flags.DEFINE_enum("preset", "tiny", list(config.PRESET_NAMES), "Model preset to time.")
flags.DEFINE_list("schedules", ["vanilla10", "vanilla50", "staircase", "gated"],
                  "Schedules: vanillaN (N = H_exec, K Euler steps: the paper's), vanillaNxS (S steps), "
                  "staircase, gated.")
flags.DEFINE_list("rungs", list(bench.RUNGS), f"Ladder rungs to time, in order, from {bench.RUNGS}.")
flags.DEFINE_bool("stages", False, "Also time each host function alone (plan, encode, predict, velocity) "
                  "and the split rung's begin and proceed programs, with their kernel counts.")
flags.DEFINE_bool("profile", False, "Also trace each of those stages with jax.profiler: the device's "
                  "busy time a call (vs its wall time: launch-bound or kernel-bound) and its top ops.")
flags.DEFINE_integer("warmup", 20, "Warm-up chunks (not timed).", lower_bound=0)
flags.DEFINE_integer("iters", 200, "Timed chunks per schedule and rung.", lower_bound=1)
flags.DEFINE_integer("seed", 0, "Seed of the random weights and inputs.")
flags.DEFINE_string("out", None, "Output JSON file.", required=True)
flags.DEFINE_bool("donate", True, "Donate the carry to the jitted steps and move each call's actions "
                  "to the host before the next call, as a controller does (--nodonate: fresh buffers "
                  "every call, the protocol before the eighth session).")
flags.DEFINE_multi_string("compiler_variant", [], "NAME:xla_OPTION=VALUE[+xla_OPTION=VALUE...] "
                          "(repeatable): also time every stage compiled with these XLA options, against "
                          "the defaults, in this process (e.g. cublaslt:xla_gpu_enable_cublaslt=true); "
                          "written under stage_variants.")
flags.DEFINE_multi_string("override", [], "ModelConfig override FIELD=VALUE (repeatable), e.g. "
                          "attention=cudnn (fused attention kernels on an NVIDIA GPU).")


def _valid_specs(specs):
  for s in specs:
    bench.parse_schedule(s)
  return True


flags.register_validator("schedules", _valid_specs,
                         "each entry: vanillaN, vanillaNxS (S Euler steps), staircase or gated")
def _valid_variants(specs):
  try:
    names = [bench.parse_compiler_options(s)[0] for s in specs]
  except ValueError as err:
    raise flags.ValidationError(str(err)) from None
  if "defaults" in names or len(set(names)) != len(names):
    raise flags.ValidationError("--compiler_variant names must be unique and not 'defaults'")
  return True


flags.register_validator("compiler_variant", _valid_variants,
                         "each entry: NAME:xla_OPTION=VALUE[+xla_OPTION=VALUE...]")
flags.register_validator("rungs", lambda r: bool(r) and set(r) <= set(bench.RUNGS),
                         f"rungs must be a non-empty subset of {bench.RUNGS}")


def main(argv):
  del argv
  runtime.enable_compilation_cache()
  try:
    cfg = config.get_preset(FLAGS.preset, **cli.parse_overrides(FLAGS.override))
  except ValueError as err:
    raise app.UsageError(f"--override: {err}") from None
  for s in FLAGS.schedules:
    h_exec = bench.parse_schedule(s)[1].get("h_exec", cfg.H)
    if h_exec > cfg.H:
      raise app.UsageError(f"--schedules: {s} executes {h_exec} > H={cfg.H} actions")
  xla_flags = os.environ.get("XLA_FLAGS", "")
  save = lambda r: write_json(FLAGS.out, dict(r, xla_flags=xla_flags))  # atomic; after every rung
  result = bench.run_bench(cfg, FLAGS.schedules, tuple(FLAGS.rungs), FLAGS.warmup, FLAGS.iters,
                           FLAGS.seed, stages=FLAGS.stages, profile=FLAGS.profile, on_update=save,
                           donate=FLAGS.donate,
                           variants=dict(map(bench.parse_compiler_options, FLAGS.compiler_variant)))
  save(result)
  for spec, r in result["schedules"].items():
    logging.info("%s: p50 %.3f ms, %.0f act/s, TTFA %.3f ms (%s)", spec, r["latency_ms_p50"],
                 r["actions_per_second"], r["ttfa_ms"], r["device"])


if __name__ == "__main__":
  app.run(main)
