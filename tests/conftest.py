"""Shared test settings: XLA flags before jax loads, a persistent compile cache, small shapes."""

import os

import pytest

from sjax import runtime  # importing it applies the project's XLA defaults (configure_xla_flags)

# The suite is XLA compilation on a 2-core CPU: LLVM's optimisation passes took ~80% of a compile
# (the tiny host's init: 23 s at the default level, 4.6 s at 0), and the shapes here run for
# milliseconds. Subprocesses that the tests start inherit the flag through the environment.
runtime.add_xla_flag("--xla_backend_optimization_level=0")
os.environ.setdefault("SJAX_CACHE", os.path.join(os.path.dirname(__file__), "..", ".cache", "jax"))
runtime.enable_compilation_cache()


# `make test` runs the files on two pytest-xdist workers (--dist loadgroup): each file is one group,
# so a file's module fixtures compile once, on one worker. Files that read one session fixture
# share a group, so that it compiles once too.
_SHARED_GROUP = {"test_alignment": "test_gen_data", "test_dagger": "test_gen_data"}  # read `generated`


def pytest_collection_modifyitems(items):
  for item in items:
    name = item.module.__name__.rpartition(".")[2]
    item.add_marker(pytest.mark.xdist_group(_SHARED_GROUP.get(name, name)))


@pytest.fixture(scope="session")
def generated(tmp_path_factory):
  """gen_data on the goal suite (2 episodes per task, 16 px, 80 steps): (out, meta, rollout cache).

  Session-wide, since the expert rollout's compile is the expensive part and several files read it.
  """
  from experiments import gen_data  # pylint: disable=g-import-not-at-top
  out = str(tmp_path_factory.mktemp("goal_data"))
  cache = {}
  meta = gen_data.generate(suite="goal", episodes_per_task=2, out=out, seed=0, image_size=16, max_steps=80,
                           preview=os.path.join(out, "preview.png"), _cache=cache)
  return out, meta, cache
