"""envs: MJX tabletop manipulation suites with pixels rendered in JAX."""

from sjax import runtime as _runtime  # sets XLA_FLAGS before jax is imported

import contextlib  # noqa: E402
import io  # noqa: E402
import sys  # noqa: E402

# MJX prints "Failed to import warp" / "mujoco_warp" to stdout when its optional Warp backend is not
# installed; we use its JAX backend, so those two lines are noise on every launcher's output.
with contextlib.redirect_stdout(io.StringIO()) as _out:
  from mujoco import mjx as _mjx  # noqa: E402,F401
sys.stdout.write("".join(l for l in _out.getvalue().splitlines(keepends=True)
                         if not l.startswith(("Failed to import warp", "Failed to import mujoco_warp"))))

from envs.core import Env, State, make  # noqa: E402
from envs.tasks import SUITES, TaskSpec  # noqa: E402

del _runtime, _mjx, _out
__all__ = ["Env", "State", "SUITES", "TaskSpec", "make"]
