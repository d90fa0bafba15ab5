"""Policies from the real model and schedules: un-normalisation, schedule/checkpoint checks, counters."""

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from sjax import config as config_lib
from sjax import models
from sjax import policy as policy_lib
from sjax import rollout as rollout_lib
from test_rollout import _fake_env


# Shared by test_eval.py and test_export.py (they import this module as pytest does, `test_policy`),
# so the tiny model is built and its policy step compiled once per test session.
@functools.cache
def shared_tiny():
  cfg = config_lib.get_preset("tiny")
  params = models.make_host(cfg).init(jax.random.key(0))
  norm = {"mean": np.linspace(-1, 1, 7).astype(np.float32), "std": np.full(7, 0.5, np.float32)}
  return cfg, params, norm


@functools.cache
def shared_staircase():
  """The tiny staircase policy with its jitted init/step."""
  cfg, params, norm = shared_tiny()
  pol = policy_lib.make_policy((cfg, params, norm), "staircase")
  return cfg, params, pol, jax.jit(pol.init), jax.jit(pol.step)


@pytest.fixture(scope="session")
def tiny():
  return shared_tiny()


@pytest.fixture(scope="session")
def staircase_tiny():
  return shared_staircase()


@pytest.fixture(scope="session")
def pixel_env(tiny):
  cfg = tiny[0]
  env = _fake_env(max_steps=100)
  base = env.observe
  env.observe = lambda s, perturb=None: {
      "images": jnp.broadcast_to(base(s)["images"][:1, :1, :1], (cfg.num_cameras, cfg.image_size,
                                                                   cfg.image_size, 3)),
      "proprio": s.proprio}
  env.cameras, env.image_size = ("third", "wrist"), cfg.image_size
  return env


def test_schedule_that_does_not_fit_the_checkpoint_fails_with_one_line_naming_the_flag(tiny):
  cfg = tiny[0]
  for schedule, h_exec in (("vanilla", 60), ("vanilla", 0), ("staircase", 25), ("gated", 60)):
    with pytest.raises(policy_lib.PolicyError, match=f"--h_exec={h_exec}") as err:
      policy_lib.check_schedule(cfg, schedule, h_exec=h_exec, n_steps=10, threshold=1.0, min_commit=4)
    assert "\n" not in str(err.value)
  with pytest.raises(policy_lib.PolicyError, match="--min_commit=9"):
    policy_lib.check_schedule(cfg, "gated", h_exec=None, n_steps=10, threshold=1.0, min_commit=9)
  with pytest.raises(policy_lib.PolicyError, match="did you mean 'staircase'"):
    policy_lib.check_schedule(cfg, "staircse", h_exec=None, n_steps=10, threshold=1.0, min_commit=4)


def test_checkpoint_from_another_preset_fails_with_one_line(tiny):
  cfg, _, norm = tiny
  small = config_lib.get_preset("small")
  other = jax.eval_shape(models.make_host(small).init, jax.random.key(0))  # shapes only: no compute
  with pytest.raises(policy_lib.PolicyError, match="do not match preset 'tiny'") as err:
    policy_lib.make_policy((cfg, other, norm), "staircase")
  assert "\n" not in str(err.value)


def _obs(cfg, b, seed):
  rng = np.random.default_rng(seed)
  return {"images": rng.integers(0, 255, (b, cfg.num_cameras, cfg.image_size, cfg.image_size, 3),
                                 dtype=np.uint8),
          "proprio": rng.normal(size=(b, 7)).astype(np.float32)}


def test_policy_actions_are_unnormalised_with_the_checkpoints_norm_stats(tiny, staircase_tiny):
  cfg, params, norm = tiny
  _, _, pol, init, step = staircase_tiny
  unit = {"mean": np.zeros(7, np.float32), "std": np.ones(7, np.float32)}
  raw = policy_lib.make_policy((cfg, params, unit), "staircase")
  obs, tokens = _obs(cfg, 2, 0), np.ones((2, cfg.max_tokens), np.int32)
  keys = jax.random.split(jax.random.key(1), 2)
  got = np.asarray(step(params, init(params, obs, tokens, keys), obs)[1])
  ref = np.asarray(jax.jit(raw.step)(params, raw.init(params, obs, tokens, keys), obs)[1])
  np.testing.assert_allclose(got, ref * norm["std"] + norm["mean"], rtol=1e-5, atol=1e-5)
  assert got.shape == (2, cfg.G, 7)
  # With proprio stats the model sees (proprio - mean) / std, as the training windows do. Random
  # offsets on every weight, so that the zero-initialised adaLN gates let proprio reach the actions.
  leaves, tree = jax.tree.flatten(params)
  rng = np.random.default_rng(0)
  noisy = jax.tree.unflatten(tree, [a + 0.1 * rng.normal(size=a.shape).astype(a.dtype) for a in leaves])
  p_mean, p_std = np.linspace(0.1, 0.7, 7).astype(np.float32), np.full(7, 0.05, np.float32)
  with_p = policy_lib.make_policy((cfg, params, dict(unit, proprio_mean=p_mean, proprio_std=p_std)),
                                  "staircase")
  raw_step = jax.jit(raw.step)
  act = lambda pol_step, pol, o: np.asarray(pol_step(noisy, pol.init(noisy, o, tokens, keys), o)[1])
  pre = dict(obs, proprio=(obs["proprio"] - p_mean) / p_std)
  got_p, ref_p = act(jax.jit(with_p.step), with_p, obs), act(raw_step, raw, pre)
  np.testing.assert_allclose(got_p, ref_p, rtol=1e-4, atol=1e-4)
  assert not np.allclose(got_p, act(raw_step, raw, obs), atol=1e-3)  # proprio does reach the actions


def _expected_plans(steps, emit, calls_per_chunk):
  calls = -(-steps // emit)
  return -(-calls // calls_per_chunk)


@pytest.mark.parametrize("schedule,h_exec,calls_per_chunk", [("staircase", None, 5), ("vanilla", 10, 1)])
def test_backbone_runs_once_per_chunk_in_the_closed_loop(tiny, pixel_env, schedule, h_exec,
                                                         calls_per_chunk):
  """Staircase: one backbone call per K = 5 boundaries (50 steps); vanilla(10): one per 10 steps,
  with K expert passes each (the default Euler steps)."""
  cfg, params, norm = tiny
  pol = policy_lib.make_policy((cfg, params, norm), schedule, h_exec=h_exec)
  assert pol.emit == cfg.G
  n = 3
  tokens = pol.tokenize(["go right"] * n)
  out = rollout_lib.rollout(pixel_env, pol, params, np.zeros(n, np.int32),
                            jax.random.split(jax.random.key(2), n), tokens=tokens)
  expected = [_expected_plans(int(s), pol.emit, calls_per_chunk) for s in out["steps"]]
  np.testing.assert_array_equal(out["backbone_calls"], expected)
  np.testing.assert_array_equal(out["expert_calls"], -(-out["steps"] // pol.emit) * (
      1 if schedule == "staircase" else 0) + (out["backbone_calls"] * cfg.K if schedule == "vanilla" else 0))
  assert pol.settings["n_steps"] == cfg.K  # vanilla's default: the paper's K denoiser passes a chunk
  if schedule == "staircase":
    full = out["steps"] == pixel_env.max_steps
    assert np.all(out["backbone_calls"][full] == 2)
    assert np.isfinite(out["delta"]).sum() == np.sum(-(-out["steps"] // pol.emit) - out["backbone_calls"])


def test_schedule_settings_on_the_boundaries_are_accepted_and_bad_emit_or_stats_refused(tiny):
  """The edges the checks must let through (h_exec = H or G, min_commit = K, noise_scale 0) and the
  settings they must refuse before anything is traced (an emit that does not divide h_exec, proprio
  stats of the wrong width)."""
  cfg, params, norm = tiny
  check = lambda schedule, **kw: policy_lib.check_schedule(
      cfg, schedule, **dict(dict(h_exec=None, n_steps=10, threshold=1.0, min_commit=4), **kw))
  assert check("vanilla", h_exec=cfg.H) == cfg.H
  assert check("staircase", h_exec=cfg.G) == cfg.G
  assert check("gated", min_commit=cfg.K) == cfg.H
  assert policy_lib.make_policy(tiny, "staircase", noise_scale=0.0).settings["noise_scale"] == 0.0
  with pytest.raises(policy_lib.PolicyError, match="emit=4 needs the vanilla schedule and must divide h_exec=10"):
    policy_lib.make_policy(tiny, "vanilla", h_exec=10, emit=4)
  with pytest.raises(policy_lib.PolicyError, match="norm proprio stats have shapes"):
    policy_lib.make_policy((cfg, params, dict(norm, proprio_mean=np.zeros(3, np.float32),
                                              proprio_std=np.ones(3, np.float32))), "staircase")


def test_the_split_path_normalises_proprio_as_the_step_does(tiny):
  """start and proceed see (proprio - mean) / std like step (with proprio stats in the norm), so
  they emit the step's actions call by call across a chunk (random weights let proprio matter)."""
  cfg, params, norm = tiny
  leaves, tree = jax.tree.flatten(params)
  rng = np.random.default_rng(3)
  noisy = jax.tree.unflatten(tree, [a + 0.1 * rng.normal(size=a.shape).astype(a.dtype) for a in leaves])
  with_p = dict(norm, proprio_mean=np.linspace(0.1, 0.7, 7).astype(np.float32),
                proprio_std=np.full(7, 0.05, np.float32))
  pol = policy_lib.make_policy((cfg, noisy, with_p), "staircase")
  init, step, start, proceed = (jax.jit(f) for f in (pol.init, pol.step, pol.start, pol.proceed))
  tokens = np.ones((2, cfg.max_tokens), np.int32)
  keys = jax.random.split(jax.random.key(4), 2)
  obs = _obs(cfg, 2, 5)
  ref = carry = init(noisy, obs, tokens, keys)
  next_plans = True
  for i in range(cfg.K + 1):
    obs = _obs(cfg, 2, 10 + i)
    ref, a_ref, _ = step(noisy, ref, obs)
    carry, a, info = (start if next_plans else proceed)(noisy, carry, obs)
    np.testing.assert_allclose(np.asarray(a), np.asarray(a_ref), rtol=1e-4, atol=1e-4)
    next_plans = bool(np.all(info["next_plans"]))
