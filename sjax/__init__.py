"""sjax: Staircase Policy for World-Action Models in JAX/Flax."""

from sjax import runtime as _runtime  # sets XLA_FLAGS before jax is imported

del _runtime
