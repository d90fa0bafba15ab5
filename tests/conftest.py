"""Shared test settings: XLA flags before jax loads, a persistent compile cache, small shapes."""

import os

from sjax import runtime

runtime.configure_xla_flags()
os.environ.setdefault("SJAX_CACHE", os.path.join(os.path.dirname(__file__), "..", ".cache", "jax"))
runtime.enable_compilation_cache()
