"""Export round trip: the exported step, loaded in a process without sjax, matches in-process calls."""

import json
import os
import subprocess
import sys
import textwrap

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from sjax import bench, export
from sjax import policy as policy_lib
from test_policy import staircase_tiny, tiny  # noqa: F401  (shared compiled policy)

LOADER = textwrap.dedent("""
    import json, pickle, sys, jax, numpy as np
    from jax import export
    d, inputs, out = sys.argv[1], sys.argv[2], sys.argv[3]
    sig = json.load(open(f"{d}/signature.json"))
    raw = lambda n: open(f"{d}/{n}.jaxexp", "rb").read()
    load = lambda n: (export.deserialize(bytearray(raw(n))) if sig["serialization"] == "jax.export"
                      else pickle.loads(raw(n)))
    init, step = jax.jit(load("init").call), jax.jit(load("step").call, donate_argnums=1)
    z = np.load(f"{d}/params.npz")
    params = [jax.device_put(z[k].view(s["dtype"]))
              for k, s in zip(sig["params"]["order"], sig["params"]["specs"])]
    x = np.load(inputs)
    carry = init(params, *[x["init_" + k] for k in sig["init"]["order"]])
    actions = []
    for _ in range(3):
      old = carry
      carry, a, info = step(params, carry, *[x["step_" + k] for k in sig["step"]["order"]])
      assert all(c.is_deleted() for c in old), "the step did not take the carry's buffers"
      actions.append(np.asarray(a))
    assert not any(m.startswith(("sjax", "envs")) for m in sys.modules), "loader imported sjax"
    np.save(out, np.stack(actions))
""")


class _Carry:
  """A user pytree class in the carry: the flat-list boundary must hide it from the loader."""

  def __init__(self, x, t):
    self.x, self.t = x, t


jax.tree_util.register_pytree_node(_Carry, lambda c: ((c.x, c.t), None), lambda _, xs: _Carry(*xs))


def _init(params, obs, key):
  noise = jax.random.normal(key, obs.shape)
  return _Carry(obs @ params["w"]["kernel"] + 0.1 * noise, jnp.zeros((), jnp.int32))


def _step(params, carry, obs):
  x = jnp.tanh(carry.x + obs @ params["w"]["kernel"] + params["b"])
  return _Carry(x, carry.t + 1), x[:, None, :] * 2.0, {"t": carry.t}


def run_loader(out_dir, inputs, tmp_path):
  """Runs the README loader in a fresh interpreter that never imports sjax; returns its actions."""
  script = tmp_path / "loader.py"
  script.write_text(LOADER)
  inp = tmp_path / "inputs.npz"
  np.savez(inp, **inputs)
  out = tmp_path / "actions.npy"
  env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
  # The loader shares the tests' persistent compilation cache, so a rerun skips its compiles.
  env.update(JAX_COMPILATION_CACHE_DIR=jax.config.jax_compilation_cache_dir or "",
             JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS="0",
             XLA_FLAGS=os.environ.get("XLA_FLAGS", ""))
  proc = subprocess.run([sys.executable, str(script), str(out_dir), str(inp), str(out)],
                        cwd=str(tmp_path), env=env, capture_output=True, text=True, timeout=300)
  assert proc.returncode == 0, proc.stderr[-2000:]
  return np.load(out)


def test_exported_pure_step_matches_in_process_calls_without_sjax(tmp_path):
  rng = np.random.default_rng(0)
  params = {"w": {"kernel": rng.normal(size=(3, 3)).astype(np.float32)},
            "b": rng.normal(size=(3,)).astype(jnp.bfloat16)}  # a leaf npz cannot store as is
  obs = rng.normal(size=(2, 3)).astype(np.float32)
  key = np.asarray(jax.random.PRNGKey(3))
  sig = export.export_pair(_init, _step, params, {"obs": obs, "key": key}, {"obs": obs},
                           str(tmp_path / "exp"), meta={"name": "toy"})
  assert sig["params"]["order"] == ["['b']", "['w']['kernel']"]
  assert json.load(open(tmp_path / "exp" / "signature.json"))["meta"] == {"name": "toy"}
  carry = _init(params, obs, key)
  expected = []
  for _ in range(3):
    carry, a, _ = _step(params, carry, obs)
    expected.append(np.asarray(a))
  got = run_loader(tmp_path / "exp", {"init_obs": obs, "init_key": key, "step_obs": obs}, tmp_path)
  np.testing.assert_allclose(got, np.stack(expected), rtol=1e-6, atol=1e-6)


def test_load_names_missing_files(tmp_path):
  with pytest.raises(ValueError, match="lacks"):
    export.load(str(tmp_path))


def test_export_refuses_unknown_platforms_and_a_file_as_out_dir(tmp_path):
  # before lowering: an artifact for platform "foo" would fail only when the user calls it
  args = dict(init_fn=lambda p, x: x, step_fn=lambda p, c, x: (c, x), params={"w": np.zeros(2)},
              init_args={"x": np.zeros(2)}, step_args={"x": np.zeros(2)})
  with pytest.raises(ValueError, match=r"platforms \['foo'\] must be from"):
    export.export_pair(**args, out_dir=str(tmp_path / "e"), platforms=["foo"])
  (tmp_path / "f").write_text("")
  with pytest.raises(ValueError, match="exists and is not a directory"):
    export.export_pair(**args, out_dir=str(tmp_path / "f"))


def test_exported_staircase_policy_matches_the_in_process_policy(tmp_path, staircase_tiny):
  """The real tiny policy (staircase, un-normalised) through export and a sjax-free loader."""
  cfg, params, pol, init, step = staircase_tiny
  b = 2
  rng = np.random.default_rng(1)
  images = rng.integers(0, 255, (b, cfg.num_cameras, cfg.image_size, cfg.image_size, 3), dtype=np.uint8)
  proprio = rng.normal(size=(b, 7)).astype(np.float32)
  tokens = pol.tokenize(["pick up the red block"] * b)
  keys = np.asarray(jax.random.key_data(jax.random.split(jax.random.key(5), b)))
  obs = {"images": images, "proprio": proprio}
  export.export_pair(lambda p, i, pr, t, k: pol.init(p, {"images": i, "proprio": pr}, t, k),
                     lambda p, c, i, pr: pol.step(p, c, {"images": i, "proprio": pr}), params,
                     {"images": images, "proprio": proprio, "tokens": tokens, "keys": keys},
                     {"images": images, "proprio": proprio}, str(tmp_path / "exp"))
  carry = init(params, obs, tokens, keys)
  expected = []
  for _ in range(3):  # crosses from the planning call into two refresh calls
    carry, a, _ = step(params, carry, obs)
    expected.append(np.asarray(a))
  got = run_loader(tmp_path / "exp", {"init_images": images, "init_proprio": proprio,
                                      "init_tokens": tokens, "init_keys": keys,
                                      "step_images": images, "step_proprio": proprio}, tmp_path)
  assert got.shape == (3, b, cfg.G, 7)
  np.testing.assert_allclose(got, np.stack(expected), rtol=1e-4, atol=1e-5)


def test_exported_split_path_replays_the_step_and_says_when_to_plan(tmp_path, tiny, staircase_tiny):
  """start / proceed (the step without its lax.cond), driven only by their own info["next_plans"],
  emit the step's actions call by call, across a chunk boundary, with fresh observations. The
  export is prompt-cached (init keeps the instruction's backbone states, experiments.export
  --prompt_cache); the reference is the uncached in-process step."""
  cfg, params, _, init, step = staircase_tiny
  pol = policy_lib.make_policy(tiny, "staircase", prompt_cache=True)
  b, rng = 2, np.random.default_rng(2)
  shape = (b, cfg.num_cameras, cfg.image_size, cfg.image_size, 3)
  frames = [(rng.integers(0, 255, shape, dtype=np.uint8), rng.normal(size=(b, 7)).astype(np.float32))
            for _ in range(cfg.K + 1)]
  tokens = pol.tokenize(["pick up the red block"] * b)
  keys = np.asarray(jax.random.key_data(jax.random.split(jax.random.key(7), b)))
  wrap = lambda fn: (lambda p, c, i, pr: fn(p, c, {"images": i, "proprio": pr}))
  images, proprio = frames[0]
  sig = export.export_pair(lambda p, i, pr, t, k: pol.init(p, {"images": i, "proprio": pr}, t, k),
                           wrap(pol.step), params,
                           {"images": images, "proprio": proprio, "tokens": tokens, "keys": keys},
                           {"images": images, "proprio": proprio}, str(tmp_path / "exp"),
                           meta={"emit": pol.emit, "settings": pol.settings, "batch_size": b},
                           extra={"start": wrap(pol.start), "proceed": wrap(pol.proceed)})
  assert sig["functions"] == ["init", "step", "start", "proceed"]
  assert sig["start"]["outputs"][1]["next_plans"]["dtype"] == "bool"
  _, _, flat, _ = export.load(str(tmp_path / "exp"))
  init_e, start, proceed = (export.compile_function(str(tmp_path / "exp"), n)
                            for n in ("init", "start", "proceed"))
  with pytest.raises(ValueError, match="no function 'stepp'"):
    export.load_function(str(tmp_path / "exp"), "stepp")
  ref = init(params, {"images": images, "proprio": proprio}, tokens, keys)
  assert len(sig["carry"]) > len(jax.tree.leaves(ref))  # the prefix states in place of the tokens
  flat = [jax.device_put(p) for p in flat]
  carry = init_e(flat, images, proprio, tokens, keys)
  plans, next_plans = [], True
  for images, proprio in frames:
    ref, a_ref, info_ref = step(params, ref, {"images": images, "proprio": proprio})
    old = carry
    carry, a, info = (start if next_plans else proceed)(flat, carry, images, proprio)
    assert all(c.is_deleted() for c in old)  # donated: written in place
    assert not any(p.is_deleted() for p in flat)
    np.testing.assert_allclose(np.asarray(a), np.asarray(a_ref), rtol=1e-4, atol=1e-5)
    np.testing.assert_array_equal(np.asarray(info["did_plan"]), np.asarray(info_ref["did_plan"]))
    plans.append(bool(np.all(info["did_plan"])))
    next_plans = bool(np.all(info["next_plans"]))
  assert plans == [True] + [False] * (cfg.K - 1) + [True]
  # The speed protocol on the deserialised artifacts: a chunk is start + K - 1 proceeds, found
  # through next_plans alone; the fused step runs K calls.
  for path in ("split", "step"):
    m = bench.bench_export(str(tmp_path / "exp"), warmup=1, iters=2, path=path)
    assert (m["calls_per_chunk"], m["h_exec"], m["schedule"]) == (cfg.K, cfg.H, "staircase")
    assert 0 < m["ttfa_ms"] <= m["latency_ms_p50"]
    assert m["actions_per_second"] == pytest.approx(cfg.H / (m["latency_ms_p50"] / 1e3))


def test_a_re_export_killed_part_way_leaves_no_signature(tmp_path, monkeypatch):
  args = dict(init_fn=lambda p, x: x, step_fn=lambda p, c, x: (c, x), params={"w": np.zeros(2)},
              init_args={"x": np.zeros(2)}, step_args={"x": np.zeros(2)})
  out = str(tmp_path / "e")
  export.export_pair(**args, out_dir=out)
  export.load(out)
  writes = []

  def dies_on_the_second_file(path, write_fn):
    writes.append(path)
    if len(writes) == 2:
      raise KeyboardInterrupt  # as a kill between two files
    return real(path, write_fn)

  real = export.atomic_write
  monkeypatch.setattr(export, "atomic_write", dies_on_the_second_file)
  with pytest.raises(KeyboardInterrupt):
    export.export_pair(**args, out_dir=out)
  with pytest.raises(ValueError, match="lacks.*signature.json"):
    export.load(out)  # not the new init beside the old signature


def test_load_views_bfloat16_params_back_and_extra_names_may_not_clash(tmp_path):
  params = {"b": np.arange(3).astype(jnp.bfloat16), "w": np.ones((2, 3), np.float32)}
  args = dict(init_fn=lambda p, x: x, step_fn=lambda p, c, x: (c, x), params=params,
              init_args={"x": np.zeros(2)}, step_args={"x": np.zeros(2)})
  export.export_pair(**args, out_dir=str(tmp_path / "e"))
  _, _, flat, sig = export.load(str(tmp_path / "e"))
  assert sig["params"]["order"] == ["['b']", "['w']"]
  assert flat[0].dtype == jnp.bfloat16 and flat[1].dtype == np.float32
  np.testing.assert_array_equal(np.asarray(flat[0], np.float32), [0, 1, 2])
  with pytest.raises(ValueError, match="clash with the signature's keys"):
    export.export_pair(**args, out_dir=str(tmp_path / "f"), extra={"carry": args["step_fn"]})
