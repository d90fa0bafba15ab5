r"""Pretrains the frozen vision encoder E and the latent-plan teacher (q, g) on a dataset.

  python -m experiments.pretrain --preset=small --data=runs/data --workdir=runs/pretrain --steps=1000

Stage 1 autoencodes frames to train E; stage 2 freezes E and trains the latent-action encoder q and
the predictor g (g(h_j, q(h_0..h_K)) -> h_{j+1}). Writes P/config.json, P/metrics.jsonl,
P/norm.json and P/checkpoints/; re-running resumes. Then:
  python -m experiments.train ... --pretrained=runs/pretrain
"""

from __future__ import annotations

from sjax import runtime  # sets XLA_FLAGS before jax is imported

from absl import app, flags, logging

from sjax import config as config_lib
from sjax.train import cli
from sjax.train import pretrain

FLAGS = flags.FLAGS
flags.DEFINE_string("preset", "small", f"Model preset, one of {config_lib.PRESET_NAMES}.")
flags.DEFINE_string("data", None, "Dataset directory written by experiments.gen_data.")
flags.DEFINE_string("workdir", None, "Pretraining directory (created, or resumed when it exists).")
flags.DEFINE_integer("steps", 1000, "Total steps over both stages.")
flags.DEFINE_float("encoder_fraction", 0.5, "Share of the steps spent on the encoder (stage 1).")
flags.DEFINE_integer("batch_size", 16, "Windows per batch (stage 1 uses their K+1 frames each).")
flags.DEFINE_float("lr", 1e-3, "Peak learning rate of each stage.")
flags.DEFINE_integer("warmup_steps", 50, "Warm-up steps of each stage.")
flags.DEFINE_integer("seed", 0, "Seed of the initialisation and the batches.")
flags.DEFINE_integer("save_every", 200, "Steps between checkpoints.")
flags.DEFINE_integer("log_every", 20, "Steps between progress lines.")
flags.DEFINE_multi_string("override", [], "ModelConfig override FIELD=VALUE (repeatable).")

flags.mark_flags_as_required(["data", "workdir"])
for _name in ("steps", "batch_size", "save_every", "log_every"):
  flags.register_validator(_name, lambda v: v >= 1, message=f"--{_name} must be >= 1")
flags.register_validator("steps", lambda v: v >= 2, message="--steps must be >= 2 (two stages)")
flags.register_validator("encoder_fraction", lambda v: 0 < v < 1,
                         message="--encoder_fraction must be in (0, 1)")
flags.register_validator("lr", lambda v: v > 0, message="--lr must be > 0")
flags.register_validator("preset", cli.check_preset)


def main(argv):
  del argv
  runtime.enable_compilation_cache()
  cli.quiet_orbax()
  cfg = pretrain.PretrainConfig(
      preset=FLAGS.preset, data=FLAGS.data, workdir=FLAGS.workdir, steps=FLAGS.steps,
      encoder_fraction=FLAGS.encoder_fraction, batch_size=FLAGS.batch_size, lr=FLAGS.lr,
      warmup_steps=FLAGS.warmup_steps, seed=FLAGS.seed, save_every=FLAGS.save_every,
      log_every=FLAGS.log_every, overrides=cli.checked_overrides(FLAGS.preset, FLAGS.override))
  try:
    rows = pretrain.run_pretraining(cfg)
  except ValueError as err:  # DatasetError, CheckpointError, a bad --override: one line
    raise SystemExit(f"pretrain: {err}") from None
  if rows:
    logging.info("final: %s", rows[-1])


if __name__ == "__main__":
  app.run(main)
