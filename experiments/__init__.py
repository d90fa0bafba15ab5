"""absl-flag launchers: gen_data, pretrain, train, eval, sweep, bench, export, report, run."""

from sjax import runtime as _runtime  # sets XLA_FLAGS before jax is imported

del _runtime
