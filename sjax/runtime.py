"""Process-wide JAX settings that must be in place before jax is first imported.

XLA's CPU fusion emitters made MJX kinematics exponential in the depth of a joint chain and doubled
MJX compile times on the CPU (DESIGN.md section 7), so they are switched off unless the user already
chose. A persistent compilation cache turns a 30 s MJX compile into a few seconds in the next process.
"""

import os

_FLAG = "--xla_cpu_use_fusion_emitters=false"


def _jaxlib_version() -> tuple[int, ...]:
  try:
    from importlib import metadata  # pylint: disable=g-import-not-at-top
    return tuple(int(p) for p in metadata.version("jaxlib").split(".")[:2])
  except Exception:  # pylint: disable=broad-except
    return (0, 0)


def add_xla_flag(flag: str) -> None:
  """Appends `--name=value` to XLA_FLAGS unless the user set `name` already (before JAX starts)."""
  flags = os.environ.get("XLA_FLAGS", "")
  if flag.lstrip("-").partition("=")[0] not in flags:
    os.environ["XLA_FLAGS"] = (flags + " " + flag).strip()


def configure_xla_flags() -> None:
  """Adds the CPU fusion-emitter flag to XLA_FLAGS unless the user set that flag already.

  The flag exists in the XLA of jaxlib <= 0.10 only: jaxlib 0.11 (the GPU machine's) aborts at
  start-up on an unknown flag, so it is added for those versions alone.
  """
  if _jaxlib_version() < (0, 11):
    add_xla_flag(_FLAG)


def enable_compilation_cache(path: str | None = None) -> str:
  """Turns on JAX's persistent compilation cache (default: $SJAX_CACHE or ~/.cache/sjax/jax)."""
  import jax  # pylint: disable=g-import-not-at-top

  path = path or os.environ.get("SJAX_CACHE") or os.path.expanduser("~/.cache/sjax/jax")
  os.makedirs(path, exist_ok=True)
  jax.config.update("jax_compilation_cache_dir", path)
  jax.config.update("jax_persistent_cache_min_compile_time_secs", 1.0)
  jax.config.update("jax_persistent_cache_min_entry_size_bytes", -1)
  return path


configure_xla_flags()
