"""envs: MJX tabletop manipulation suites with pixels rendered in JAX."""

from sjax import runtime as _runtime  # sets XLA_FLAGS before jax is imported

from envs.core import Env, State, make  # noqa: E402
from envs.tasks import SUITES, TaskSpec  # noqa: E402

del _runtime
__all__ = ["Env", "State", "SUITES", "TaskSpec", "make"]
