r"""Measures the training step of both objectives and the window sampler on this machine.

  python -m sjax.train.measure --preset=tiny --batch_size=8 --out=/tmp/measure_tiny.json

For each objective: compile seconds, median step seconds (after warm-up) and XLA's FLOPs of the
compiled step (forward + backward + optimiser). Then the staircase / vanilla FLOPs ratio (the paper
reports 1.869 for LaWAM on LIBERO) and the sampler's windows/s. Uses a synthetic dataset with the
preset's image size unless --data is given. With --flops_only, only the counts (no compile): the
count is a property of the program, so a CPU gives it for a GPU-sized preset
(`--preset=base --batch_size=64 --flops_only`: 2 min on the 2-core CPU).
"""

from __future__ import annotations

from sjax import runtime  # sets XLA_FLAGS before jax is imported

import json
import statistics
import tempfile
import time

from absl import app, flags, logging

from sjax.train import cli

FLAGS = flags.FLAGS
flags.DEFINE_string("preset", "tiny", "Model preset.")
flags.DEFINE_integer("batch_size", 8, "Global batch.", lower_bound=1)
flags.DEFINE_integer("steps", 10, "Timed steps per objective (after 2 warm-up steps).", lower_bound=1)
flags.DEFINE_string("data", None, "Dataset directory (default: a synthetic one).")
flags.DEFINE_string("out", None, "Write the results as JSON here (atomically).")
flags.DEFINE_bool("flops_only", False, "Count FLOPs without compiling or timing (the count does not "
                  "depend on the device, so a CPU gives a GPU-sized model's count in seconds).")
flags.register_validator("preset", cli.check_preset)


def main(argv):
  del argv
  runtime.enable_compilation_cache()
  import jax  # pylint: disable=g-import-not-at-top
  from envs import dataset as dataset_lib  # pylint: disable=g-import-not-at-top
  from sjax import config as config_lib, models  # pylint: disable=g-import-not-at-top
  from sjax.train import data as data_lib, losses, state as state_lib, testing  # pylint: disable=g-import-not-at-top

  cfg = config_lib.get_preset(FLAGS.preset)
  directory = FLAGS.data or tempfile.mkdtemp(prefix="sjax-measure-")
  if not FLAGS.data:
    testing.write_synthetic_dataset(directory, episodes=40, steps=120, image_size=cfg.image_size)
  tok = models.Tokenizer(cfg.vocab_size, cfg.max_tokens)
  data = data_lib.load_data(directory, H=cfg.H, K=cfg.K, batch_size=FLAGS.batch_size, seed=0,
                            tokenize=tok.encode)
  t0 = time.perf_counter()
  n = 50
  for i in range(n):
    data.train.batch(i)
  windows_per_s = n * FLAGS.batch_size / (time.perf_counter() - t0)

  host = models.make_host(cfg)
  mesh = state_lib.make_mesh()
  tcfg = state_lib.TrainConfig(steps=1000, batch_size=FLAGS.batch_size)
  out = {"preset": cfg.name, "batch_size": FLAGS.batch_size, "device": jax.devices()[0].device_kind,
         "device_count": jax.device_count(), "sampler_windows_per_s": windows_per_s}
  for objective in losses.OBJECTIVES:
    params = host.init(jax.random.key(0))
    tx = state_lib.make_optimizer(tcfg, params)
    state = jax.device_put(state_lib.init_state(params, tx), state_lib.replicated(mesh))
    batch = state_lib.shard_batch(data.train.batch(0), mesh)
    flops = state_lib.step_flops(models.make_host, cfg, objective, tcfg, tx, mesh=mesh,
                                 state=state, batch=batch)
    out[objective] = {"flops_per_step": flops,
                      "flops_per_sample": None if flops is None else flops / FLAGS.batch_size}
    if FLAGS.flops_only:
      logging.info("%s: %s", objective, out[objective])
      continue
    t0 = time.perf_counter()
    compiled = state_lib.make_train_step(host, objective, tcfg, tx, K=cfg.K, mesh=mesh).lower(
        state, batch, state_lib.step_key(0, 0)).compile()
    compile_s = time.perf_counter() - t0
    times = []
    for i in range(FLAGS.steps + 2):
      b = state_lib.shard_batch(data.train.batch(i), mesh)
      t0 = time.perf_counter()
      state, m = compiled(state, b, state_lib.step_key(0, i))
      jax.block_until_ready(m["loss"])
      times.append(time.perf_counter() - t0)
    out[objective].update(compile_s=compile_s, step_s_median=statistics.median(times[2:]))
    logging.info("%s: %s", objective, out[objective])
  fs, fv = out["staircase"]["flops_per_step"], out["vanilla"]["flops_per_step"]
  out["flops_ratio_staircase_over_vanilla"] = fs / fv if fs and fv else None
  print(json.dumps(out, indent=2))
  if FLAGS.out:
    dataset_lib.write_json(FLAGS.out, out)


if __name__ == "__main__":
  app.run(main)
