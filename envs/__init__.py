"""envs: MJX tabletop manipulation suites with pixels rendered in JAX."""

from sjax import runtime as _runtime  # sets XLA_FLAGS before jax is imported

del _runtime
