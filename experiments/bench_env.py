"""Environment speed and scripted-expert success.

  python -m experiments.bench_env --suites=spatial --batch_sizes=1,16,64 --out=bench_env.json
  python -m experiments.bench_env --expert_eval --episodes_per_task=50 --out=expert.json [--dynamic]

Speed: control steps/s of a jitted, vmapped env.step (physics only) and of step + observe (pixels),
timed after a warm-up call. Expert eval: the scripted expert on every suite's test-split episodes of
experiments.eval (`evaluate_expert`: one rollout per suite), a per-task success table printed and
written as JSON. (Before the sixteenth session it drew its own keys from --seed.)
"""

from __future__ import annotations

import json
import time

from absl import app, flags, logging

from sjax import runtime

import envs  # noqa: E402
from envs import dataset, tasks as tasks_lib  # noqa: E402

_SUITES = flags.DEFINE_list("suites", list(tasks_lib.SUITES), "Suites to measure.")
_BATCH = flags.DEFINE_list("batch_sizes", ["1", "16", "64"], "Batch sizes for the speed table.")
_STEPS = flags.DEFINE_integer("steps", 20, "Timed control steps per measurement.", lower_bound=1)
_IMAGE_SIZE = flags.DEFINE_integer("image_size", 32, "Rendered image side R.", lower_bound=8)
_EXPERT = flags.DEFINE_bool("expert_eval", False, "Measure expert success per task instead of speed.")
_EPISODES = flags.DEFINE_integer("episodes_per_task", 8, "Expert episodes per task.", lower_bound=1)
_DYNAMIC = flags.DEFINE_bool("dynamic", False, "Targets on the rotating turntable.")
_SEED = flags.DEFINE_integer("seed", 0, "Seed.")
_OUT = flags.DEFINE_string("out", None, "Write the JSON results here.")
flags.register_validator("suites", lambda v: all(s in tasks_lib.SUITES for s in v),
                         f"--suites: each must be one of {tasks_lib.SUITES}")
flags.register_validator("batch_sizes", lambda v: all(b.isdigit() and int(b) > 0 for b in v),
                         "--batch_sizes: positive integers")


def speed(suite: str) -> list[dict]:
  """Control steps/s at each batch size, physics only and with observe, plus contact counts."""
  import jax  # pylint: disable=g-import-not-at-top
  import jax.numpy as jnp  # pylint: disable=g-import-not-at-top

  env = envs.make(suite, dynamic=_DYNAMIC.value, image_size=_IMAGE_SIZE.value)
  rows = []
  for b in map(int, _BATCH.value):
    keys = jax.random.split(jax.random.PRNGKey(_SEED.value), b)
    state = jax.jit(jax.vmap(env.reset))(keys, jnp.zeros(b, jnp.int32))
    action = jnp.zeros((b, 7)).at[:, 2].set(-0.2)
    physics = jax.jit(jax.vmap(env.step))
    pixels = jax.jit(jax.vmap(lambda s, a: (env.step(s, a), env.observe(s))))
    row = {"suite": suite, "batch": b, "ncon": int(state.data._impl.contact.dist.shape[-1])
           if hasattr(state.data, "_impl") else int(state.data.contact.dist.shape[-1])}
    for label, fn in (("physics", physics), ("pixels", pixels)):
      t0 = time.time()
      out = fn(state, action)
      jax.block_until_ready(out)
      row[f"{label}_compile_s"] = round(time.time() - t0, 1)
      s = state
      t0 = time.time()
      for _ in range(_STEPS.value):
        out = fn(s, action)
        s = out[0] if label == "pixels" else out
      jax.block_until_ready(out)
      row[f"{label}_steps_per_s"] = round(b * _STEPS.value / (time.time() - t0), 1)
    logging.info("%s", row)
    rows.append(row)
  return rows


def expert_eval(suite: str) -> dict[str, float]:
  """Per-task expert success on the test-split episodes of experiments.eval (one batched rollout)."""
  from experiments import eval as eval_lib  # pylint: disable=g-import-not-at-top
  t0 = time.time()
  result = eval_lib.evaluate_expert(suite=suite, episodes_per_task=_EPISODES.value,
                                    dynamic=_DYNAMIC.value, seed=_SEED.value)
  logging.info("%s: %d episodes in %.1f s (incl. compile)", suite, result["episodes"], time.time() - t0)
  table = {}
  for task, sr in result["per_task"].items():
    table[f"{suite}/{task}"] = float(sr)
    print(f"{suite:8s} {task:40s} success {sr:.3f}")
  print(f"{suite:8s} unstable episodes {result['counters']['unstable']}")
  return table


def main(argv):
  del argv
  runtime.enable_compilation_cache()
  if _EXPERT.value:
    result = {"episodes_per_task": _EPISODES.value, "dynamic": _DYNAMIC.value, "per_task": {}}
    for s in _SUITES.value:
      result["per_task"].update(expert_eval(s))
    result["min_success"] = min(result["per_task"].values())
  else:
    result = {"dynamic": _DYNAMIC.value, "image_size": _IMAGE_SIZE.value,
              "rows": [r for s in _SUITES.value for r in speed(s)]}
  import jax  # pylint: disable=g-import-not-at-top
  result["device"] = str(jax.devices()[0].device_kind)
  print(json.dumps(result, indent=2))
  if _OUT.value:
    dataset.write_json(_OUT.value, result)


if __name__ == "__main__":
  app.run(main)
