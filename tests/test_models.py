"""Hosts at the tiny size, presets, tokenizer, prompt-cache exactness and the bench ladder."""

import dataclasses
import functools
import time
from types import SimpleNamespace

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from sjax import bench, config, models, schedules

B = 2


@pytest.fixture(scope="session")
def tiny_inputs():
  cfg = config.get_preset("tiny")
  return bench.dummy_inputs(cfg, jax.random.PRNGKey(0), B)


def _jitter(params, key, scale=0.05):
  """Random weights away from adaLN-zero init, so every input path is live."""
  leaves, tree = jax.tree.flatten(params)
  keys = jax.random.split(key, len(leaves))
  return tree.unflatten([p + scale * jax.random.normal(k, p.shape) for p, k in zip(leaves, keys)])


def _every_host_fn(host, obs, tokens):
  """key -> (params, (e, z, h, f_hat, v, latent target)): every protocol function once, for
  jax.eval_shape (shapes and dtypes without compiling)."""
  cfg = host.cfg

  def run(key):
    p = host.init(key)
    e, z = host.plan(p, obs, tokens)
    h = host.encode(p, obs)
    f_hat = host.predict(p, h, z)
    v = host.velocity(p, jnp.zeros((B, cfg.H, cfg.action_dim)), jnp.zeros((B,)), h, f_hat, e)
    return p, (e, z, h, f_hat, v, host.latent_target(p, jnp.stack([h] * (cfg.K + 1), 1)))
  return run


@pytest.mark.parametrize("host_name", ["lawam", "pi05", "flower"])
def test_every_host_function_has_the_protocol_shapes(host_name, tiny_inputs):
  cfg = config.get_preset("tiny", host=host_name)
  host = models.make_host(cfg)
  obs, tokens = tiny_inputs
  _, (e, z, h, f_hat, v, zt) = jax.eval_shape(_every_host_fn(host, obs, tokens), jax.random.PRNGKey(0))
  assert z.shape == zt.shape == (B, cfg.d_z)
  assert h.shape == f_hat.shape == (B, cfg.num_h_tokens, cfg.enc_width)
  assert v.shape == (B, cfg.H, cfg.action_dim)
  n_e = {"lawam": cfg.n_queries, "flower": cfg.num_vision_tokens + 1 + cfg.n_queries,
         "pi05": cfg.max_tokens + cfg.num_vision_tokens + 1 + cfg.n_queries}[host_name]
  assert e.shape == (B, n_e, cfg.d_model)
  assert host.has_latent_teacher == (host_name != "pi05")


@pytest.fixture(scope="session")
def tiny_lawam(tiny_inputs):
  cfg = config.get_preset("tiny")
  host = models.make_host(cfg)
  params = jax.jit(lambda k: _jitter(host.init(k), jax.random.fold_in(k, 1)))(jax.random.PRNGKey(1))
  return cfg, host, params


def test_cached_prefix_plan_equals_full_plan_and_text_ignores_images(tiny_lawam, tiny_inputs):
  cfg, host, params = tiny_lawam
  obs, tokens = tiny_inputs
  full = jax.jit(host.plan)(params, obs, tokens)
  pre = jax.jit(host.prefix)(params, tokens)
  cached = jax.jit(host.plan_cached)(params, obs, pre)
  for a, b in zip(full, cached):
    np.testing.assert_allclose(a, b, atol=1e-6)
  other = dict(obs, images=255 - obs["images"])
  e2, _ = jax.jit(host.plan)(params, other, tokens)
  assert not np.allclose(e2, full[0])  # the plan does read the images


def test_changing_observation_j_changes_sub_chunks_from_j_on_only(tiny_lawam, tiny_inputs):
  cfg, host, params = tiny_lawam
  obs, tokens = tiny_inputs
  sched = schedules.make_schedule("staircase", host, cfg)
  seq = jax.tree.map(lambda a: jnp.stack([a] * cfg.K, 1), obs)
  run = jax.jit(lambda o: schedules.run_chunk(sched, params, o, tokens, jax.random.PRNGKey(3))[0])
  base = run(seq)
  j = 2
  moved = dict(seq, proprio=seq["proprio"].at[:, j].add(1.0))
  changed = run(moved)
  g = cfg.G
  np.testing.assert_array_equal(base[:, :j * g], changed[:, :j * g])
  for k in range(j, cfg.K):
    assert not np.allclose(base[:, k * g:(k + 1) * g], changed[:, k * g:(k + 1) * g]), k


def _apply_backbone(cfg, params, fn, *args):
  """fn(backbone module, *args) under the backbone's params: reaches its submodules directly."""
  return models.backbone.Backbone(cfg).apply({"params": params["backbone"]}, *args, method=fn)


def test_cached_plan_equals_one_joint_pass_over_text_and_observation(tiny_lawam, tiny_inputs):
  # plan == plan_cached(prefix) holds by construction; the claim worth checking is that the split
  # computes what ONE pass over [text | vision | proprio | queries] with the block mask computes
  # (text causal over non-pad text, the rest over non-pad text and itself), pad tokens included.
  cfg, host, params = tiny_lawam
  obs, _ = tiny_inputs
  tok = models.Tokenizer(cfg.vocab_size, cfg.max_tokens)
  tokens = jnp.asarray(tok.encode(["pick up", "the red block"] * (B // 2)))  # padded

  def joint(m, images, proprio, tokens):
    l, t = tokens.shape[1], cfg.num_vision_tokens + 1 + cfg.n_queries
    keep = tokens != 0
    text = m.embed(tokens) + m.text_pos[None, :l]
    rest = jnp.concatenate([m.vision_tokens(images), m.proprio(proprio)[:, None],
                            jnp.broadcast_to(m.queries[None], (B, cfg.n_queries, cfg.d_model))], 1)
    tt = (jnp.tril(jnp.ones((l, l), bool))[None] & keep[:, None]) | jnp.eye(l, dtype=bool)[None]
    top = jnp.concatenate([tt, jnp.zeros((B, l, t), bool)], 2)
    bottom = jnp.concatenate([jnp.broadcast_to(keep[:, None], (B, t, l)), jnp.ones((B, t, t), bool)], 2)
    x, _ = m.llm(jnp.concatenate([text, rest], 1), jnp.concatenate([top, bottom], 1))
    return m.norm(x[:, :l]), m.norm(x[:, l:])

  run = lambda fn: jax.jit(lambda p, o, k: _apply_backbone(cfg, p, fn, o["images"], o["proprio"], k))(
      params, obs, tokens)
  for a, b in zip(run("full"), run(joint)):
    np.testing.assert_allclose(a, b, atol=1e-5)


def test_text_states_are_causal_and_padding_leaves_the_plan_unchanged(tiny_lawam, tiny_inputs):
  cfg, host, params = tiny_lawam
  obs, _ = tiny_inputs
  tok = models.Tokenizer(cfg.vocab_size, cfg.max_tokens)
  words = ["pick up the red block and place it", "pick up the red block and push it"]
  states = jax.jit(host.prefix)(params, jnp.asarray(tok.encode(words))).states
  j = 7  # the first token that differs ("place" / "push"): earlier text states cannot see it
  np.testing.assert_array_equal(states[0, :j], states[1, :j])
  assert not np.allclose(states[0, j], states[1, j])
  # The same instruction padded to 8 or to max_tokens: pad tokens are invisible to the plan and to
  # the expert. pi05's e has a row per token position, the pads' zero, and its expert masks them,
  # so its actions do not depend on how far the instruction is padded; without the mask they
  # would. (pi05's params are lawam's: the heads have the same shapes; no latent teacher.)
  short = models.Tokenizer(cfg.vocab_size, 8).encode(["pick up the block"] * B)
  long = np.pad(short, ((0, 0), (0, cfg.max_tokens - 8)))
  pi05_cfg = config.get_preset("tiny", host="pi05")
  unmasked = models.make_standard_host(pi05_cfg, models.hosts.TokenHeads(pi05_cfg), False)
  x = jax.random.normal(jax.random.PRNGKey(5), (B, cfg.H, cfg.action_dim))
  tau = jnp.full((B,), 0.4)

  def actions(h, p, tokens):
    e, z = h.plan(p, obs, tokens)
    hh = h.encode(p, obs)
    return e, z, h.velocity(p, x, tau, hh, h.predict(p, hh, z), e)

  for h, p in ((host, params), (models.make_host(pi05_cfg), dict(params, latent={})),
               (unmasked, dict(params, latent={}))):
    run = jax.jit(functools.partial(actions, h))
    (e8, z8, v8), (e12, z12, v12) = run(p, jnp.asarray(short)), run(p, jnp.asarray(long))
    np.testing.assert_allclose(z8, z12, atol=1e-5, err_msg=h.name)
    if h is host:
      np.testing.assert_allclose(e8, e12, atol=1e-5)
    else:  # pi05: one row a token position, exactly the pads' zero
      assert e12.shape[1] == e8.shape[1] + cfg.max_tokens - 8
      nonzero = np.any(np.asarray(e12) != 0, axis=-1)
      np.testing.assert_array_equal(nonzero[:, :cfg.max_tokens], long != 0)
      assert nonzero[:, cfg.max_tokens:].all() and (long == 0).any()
    if h is unmasked:
      assert not np.allclose(v8, v12, atol=1e-4)
    else:
      np.testing.assert_allclose(v8, v12, atol=1e-5, err_msg=h.name)


def test_patch_merging_keeps_each_merged_token_one_square_of_patches():
  # vit_merge = 2 (the GPU presets): merged token k of a camera is the 2 x 2 block of patches at
  # block row k // 2, column k % 2, so a change inside one such block reaches that token only.
  cfg = config.get_preset("tiny", patch_size=4, vit_merge=2)  # a 4 x 4 patch grid -> 2 x 2 tokens
  bb = models.backbone.Backbone(cfg)
  shape = (1, cfg.num_cameras, 16, 16, 3)
  img = jax.random.randint(jax.random.PRNGKey(0), shape, 0, 256).astype(jnp.uint8)
  pro, tok = jnp.zeros((1, cfg.proprio_dim)), jnp.ones((1, cfg.max_tokens), jnp.int32)
  p = jax.jit(lambda k: bb.init(k, img, pro, tok, method="full"))(jax.random.PRNGKey(1))
  vis = jax.jit(lambda i: bb.apply(p, i, method="vision_tokens"))
  base = vis(img)
  assert base.shape == (1, cfg.num_vision_tokens, cfg.d_model) and cfg.num_vision_tokens == 2 * 4
  moved = vis(img.at[0, 1, 8:16, 0:8].set(255 - img[0, 1, 8:16, 0:8]))  # camera 1, block (1, 0)
  changed = np.abs(np.asarray(moved - base)).max(-1)[0] > 1e-6
  assert changed.tolist() == [False] * 4 + [False, False, True, False]


def test_expert_at_init_is_zero_and_its_blocks_are_identities():
  # adaLN-zero (DiT): a fresh expert outputs v = 0, and with every gate, shift and scale at zero its
  # blocks are identities: even with a live output layer, v reads x (through the residual stream)
  # and nothing else (not tau, not the context).
  expert = models.expert.Expert(H=6, width=16, n_layers=2, heads=2)
  ks = jax.random.split(jax.random.PRNGKey(2), 5)
  x, tau = jax.random.normal(ks[0], (B, 6, 3)), jnp.full((B,), 0.3)
  h, e = jax.random.normal(ks[1], (B, 5, 8)), jax.random.normal(ks[2], (B, 4, 12))
  p = jax.jit(expert.init)(ks[3], x, tau, h, h, e)
  vel = jax.jit(expert.apply)
  np.testing.assert_array_equal(vel(p, x, tau, h, h, e), 0.0)
  final = p["params"]["final"]
  kernel = jax.random.normal(ks[4], final["kernel"].shape)
  live = {"params": dict(p["params"], final=dict(final, kernel=kernel))}
  v = vel(live, x, tau, h, h, e)
  assert not np.allclose(v, vel(live, 0.5 * x, tau, h, h, e))
  for other in (vel(live, x, tau + 0.5, h, h, e), vel(live, x, tau, 2 * h, -h, 2 * e)):
    np.testing.assert_allclose(other, v, atol=1e-5)


def _reference_expert(p, x, tau, h, f_hat, e, heads):
  """The DiT expert of sjax/models/expert.py's docstring in plain numpy, one layer after another:
  adaLN (shift, scale, gate) for self-attention, cross-attention to (h, f_hat, e) and the MLP."""
  gelu = lambda u: 0.5 * u * (1 + np.tanh(np.sqrt(2 / np.pi) * (u + 0.044715 * u ** 3)))  # noqa: E731
  norm = lambda u: (u - u.mean(-1, keepdims=True)) / np.sqrt(u.var(-1, keepdims=True) + 1e-6)  # noqa: E731
  dense = lambda u, q: u @ q["kernel"] + q["bias"]  # noqa: E731

  def attend(q, k, v):  # (B, T, d), (B, S, d) x 2 -> (B, T, d), per head
    b, t, d = q.shape
    split = lambda u: u.reshape(b, u.shape[1], heads, d // heads).transpose(0, 2, 1, 3)  # noqa: E731
    w = split(q) @ split(k).transpose(0, 1, 3, 2) / np.sqrt(d // heads)
    w = np.exp(w - w.max(-1, keepdims=True))
    return ((w / w.sum(-1, keepdims=True)) @ split(v)).transpose(0, 2, 1, 3).reshape(b, t, d)

  p = jax.tree.map(lambda a: np.asarray(a, np.float64), p)
  n, d = p["qkv"].shape[0], p["qkv"].shape[1]
  cond = dense(gelu(dense(np.asarray(models.layers.sinusoidal(tau, 256), np.float64), p["time"]["up"])),
               p["time"]["down"])
  mod = dense(cond * (1 / (1 + np.exp(-cond))), p["adaln"]).reshape(-1, n, 9, 1, d)
  ctx = np.concatenate([dense(h, p["ctx_h"]) + p["ctx_type"][0], dense(f_hat, p["ctx_f"]) + p["ctx_type"][1],
                        dense(e, p["ctx_e"]) + p["ctx_type"][2]], 1)
  ctx = norm(ctx) * p["ctx_norm"]["scale"] + p["ctx_norm"]["bias"]
  y = dense(x, p["embed"]) + p["pos"][None, :x.shape[1]]
  for i in range(n):
    md = mod[:, i].transpose(1, 0, 2, 3)  # (9, B, 1, d)
    z = norm(y) * (1 + md[1]) + md[0]
    q, k, v = np.split(z @ p["qkv"][i], 3, -1)
    y = y + md[2] * (attend(q, k, v) @ p["out"][i])
    z = norm(y) * (1 + md[4]) + md[3]
    ck, cv = np.split(ctx @ p["cross_kv"][i], 2, -1)
    y = y + md[5] * (attend(z @ p["cross_q"][i], ck, cv) @ p["cross_out"][i])
    z = norm(y) * (1 + md[7]) + md[6]
    y = y + md[8] * (gelu(z @ p["up"][i] + p["up_bias"][i]) @ p["down"][i])
  fmod = dense(cond * (1 / (1 + np.exp(-cond))), p["final_adaln"])[:, None]
  return dense(norm(y) * (1 + fmod[..., d:]) + fmod[..., :d], p["final"])


def test_expert_equals_a_plain_reference_dit_with_every_parameter_live():
  # Every zero-initialised weight (adaLN, final layer, biases) made random, so that no term of the
  # block (a scale written as s for 1 + s, a gate or shift from the wrong slot, q/k/v from the
  # wrong split) can hide behind a zero. Two layers, the scan's layer order included.
  expert = models.expert.Expert(H=6, width=16, n_layers=2, heads=2)
  ks = jax.random.split(jax.random.PRNGKey(3), 6)
  x, tau = jax.random.normal(ks[0], (B, 6, 3)), jnp.array([0.1, 0.7])
  h, f_hat = jax.random.normal(ks[1], (B, 5, 8)), jax.random.normal(ks[2], (B, 5, 8))
  e = jax.random.normal(ks[3], (B, 4, 12))
  params = jax.jit(expert.init)(ks[4], x, tau, h, f_hat, e)["params"]
  leaves, tree = jax.tree.flatten(params)
  keys = jax.random.split(ks[5], len(leaves))
  params = tree.unflatten([0.3 * jax.random.normal(k, a.shape) for a, k in zip(leaves, keys)])
  v = jax.jit(expert.apply)({"params": params}, x, tau, h, f_hat, e)
  ref = _reference_expert(params, *(np.asarray(a, np.float64) for a in (x, tau, h, f_hat, e)), heads=2)
  np.testing.assert_allclose(v, ref, rtol=1e-4, atol=1e-4)


def test_trained_expert_reads_tau_each_context_part_and_the_action_positions(tiny_lawam, tiny_inputs):
  cfg, host, params = tiny_lawam
  obs, tokens = tiny_inputs
  e, z = jax.jit(host.plan)(params, obs, tokens)
  h = jax.jit(host.encode)(params, obs)
  f_hat = jax.jit(host.predict)(params, h, z)
  x, tau = jnp.zeros((B, cfg.H, cfg.action_dim)), jnp.full((B,), 0.3)
  vel = jax.jit(host.velocity)
  v = vel(params, x, tau, h, f_hat, e)
  for name, other in (("tau", vel(params, x, tau + 0.1, h, f_hat, e)),
                      ("h", vel(params, x, tau, h + 1.0, f_hat, e)),
                      ("f_hat", vel(params, x, tau, h, f_hat + 1.0, e)),
                      ("e", vel(params, x, tau, h, f_hat, e + 1.0))):
    assert not np.allclose(other, v, atol=1e-4), name
  # With the same x at every step, only the position embedding tells the H actions apart.
  assert np.abs(np.asarray(v - v[:, :1])).max() > 1e-4


def test_tau_embedding_resolves_a_hundred_step_euler_grid():
  # tau in [0, 1] is scaled to DiT's [0, 1000] before the frequencies: otherwise neighbouring
  # Euler taus share an embedding almost exactly and the expert cannot tell the steps apart.
  emb = models.layers.sinusoidal(jnp.linspace(0.0, 1.0, 101), 256)
  gaps = np.linalg.norm(np.asarray(emb[1:] - emb[:-1]), axis=-1)
  assert gaps.min() > 1.0, gaps.min()


def test_images_are_scaled_to_unit_range_and_normalised_per_rgb_channel():
  img = np.zeros((1, 1, 2, 2, 3), np.uint8)
  img[..., 0, 0, :] = 255  # white pixel; the rest black
  img[..., 1, 1, 0] = 255  # a pure red pixel
  out = np.asarray(models.preprocess_images(jnp.asarray(img)))
  mean, std = np.array([0.485, 0.456, 0.406]), np.array([0.229, 0.224, 0.225])  # ImageNet, RGB
  np.testing.assert_allclose(out[0, 0, 0, 0], (1 - mean) / std, rtol=1e-5)
  np.testing.assert_allclose(out[0, 0, 0, 1], -mean / std, rtol=1e-5)
  np.testing.assert_allclose(out[0, 0, 1, 1], (np.array([1, 0, 0]) - mean) / std, rtol=1e-5)
  # float frames are in [0, 1] already: the same picture either way
  np.testing.assert_allclose(models.preprocess_images(jnp.asarray(img / 255, jnp.float32)), out, atol=1e-6)


def test_patchify_patches_are_row_major_squares():
  img = np.random.RandomState(0).rand(1, 2, 8, 8, 3).astype(np.float32)
  out = np.asarray(models.layers.patchify(jnp.asarray(img), 4))
  assert out.shape == (1, 2, 4, 48)
  for k in range(4):
    r, c = divmod(k, 2)
    np.testing.assert_array_equal(out[0, 1, k], img[0, 1, 4 * r:4 * r + 4, 4 * c:4 * c + 4].reshape(-1))


def test_layer_norm_rows_have_zero_mean_and_unit_variance():
  x = 3.0 + 2.0 * jax.random.normal(jax.random.PRNGKey(0), (4, 32))
  y = np.asarray(models.layers.layer_norm(x, jnp.ones(32), jnp.zeros(32)))
  np.testing.assert_allclose(y.mean(-1), 0.0, atol=1e-5)
  np.testing.assert_allclose(y.var(-1), 1.0, atol=1e-4)


def test_transformer_blocks_are_residual():
  # With the attention and MLP output projections at zero every block passes x through unchanged.
  stack = models.layers.TransformerStack(2, 2, 64)
  x = jax.random.normal(jax.random.PRNGKey(0), (1, 5, 16))
  p = stack.init(jax.random.PRNGKey(1), x, None)["params"]
  p = {k: jnp.zeros_like(v) if k.startswith(("out", "down")) else v for k, v in p.items()}
  np.testing.assert_allclose(stack.apply({"params": p}, x, None)[0], x, atol=1e-6)


def test_encoder_tells_cameras_and_patch_positions_apart(tiny_lawam, tiny_inputs):
  # Attention is permutation-equivariant: without camera and position embeddings, swapping the
  # cameras or two patches would only permute h's tokens, leaving its token mean unchanged.
  cfg, host, params = tiny_lawam
  obs, _ = tiny_inputs
  img = obs["images"]
  enc = jax.jit(lambda i: host.encode(params, dict(obs, images=i)).mean(1))
  base = enc(img)
  p = cfg.enc_patch
  patches = img.at[:, 0, :p, :p].set(img[:, 0, :p, p:2 * p]).at[:, 0, :p, p:2 * p].set(img[:, 0, :p, :p])
  for name, other in (("cameras", img[:, ::-1]), ("patches", patches)):
    assert not np.allclose(enc(other), base, atol=1e-4), name


def test_predictor_reads_z_and_is_a_residual_update_of_h(tiny_lawam, tiny_inputs):
  cfg, host, params = tiny_lawam
  obs, tokens = tiny_inputs
  h = jax.jit(host.encode)(params, obs)
  _, z = jax.jit(host.plan)(params, obs, tokens)
  pred = jax.jit(host.predict)
  assert not np.allclose(pred(params, h, z), pred(params, h, z + 1.0), atol=1e-4)
  out = params["predictor"]["out"]
  zero = dict(params, predictor=dict(params["predictor"], out=jax.tree.map(jnp.zeros_like, out)))
  np.testing.assert_allclose(pred(zero, h, z), h, atol=1e-6)  # g starts from h, not from scratch


def test_latent_target_reads_what_changed_over_the_window(tiny_lawam, tiny_inputs):
  cfg, host, params = tiny_lawam
  obs, _ = tiny_inputs
  h = jax.jit(host.encode)(params, obs)
  seq = h[:, None] + 0.5 * jax.random.normal(jax.random.PRNGKey(5), (B, cfg.K + 1) + h.shape[1:])
  target = jax.jit(host.latent_target)
  base = target(params, seq)
  for name, other in (("last frame", seq.at[:, -1].add(1.0)), ("order", seq[:, ::-1])):
    assert not np.allclose(target(params, other), base, atol=1e-4), name


def test_query_heads_read_z_from_the_plan_queries_only():
  cfg = config.get_preset("tiny")
  n, t = cfg.n_queries, cfg.num_vision_tokens + 1 + cfg.n_queries
  ks = jax.random.split(jax.random.PRNGKey(0), 2)
  text, rest = jnp.zeros((B, cfg.max_tokens, cfg.d_model)), jax.random.normal(ks[0], (B, t, cfg.d_model))
  mask = jnp.ones((B, cfg.max_tokens), bool)
  other = rest.at[:, :-n].add(jax.random.normal(ks[1], (B, t - n, cfg.d_model)))  # not the queries
  for e_from in ("queries", "rest"):
    heads = models.hosts.QueryHeads(cfg, e_from)
    p = heads.init(jax.random.PRNGKey(1), text, rest, mask)
    (e, z), (e2, z2) = heads.apply(p, text, rest, mask), heads.apply(p, text, other, mask)
    np.testing.assert_array_equal(z, z2)
    assert np.array_equal(e, e2) == (e_from == "queries")


def test_bf16_hosts_keep_float32_params_and_outputs():
  # DESIGN.md: bf16 compute with f32 params on the GPU presets; what leaves a host is float32.
  for host_name in ("lawam", "pi05"):
    cfg = config.get_preset("tiny", host=host_name, dtype="bfloat16")
    host = models.make_host(cfg)
    obs, tokens = bench.dummy_inputs(cfg, jax.random.PRNGKey(0), B)
    p, outs = jax.eval_shape(_every_host_fn(host, obs, tokens), jax.random.PRNGKey(0))
    assert {a.dtype for a in jax.tree.leaves(p)} == {jnp.dtype("float32")}
    assert [a.dtype for a in outs] == [jnp.dtype("float32")] * 6, host_name


def test_schedule_specs_name_the_horizon_and_the_euler_steps():
  assert bench.parse_schedule("vanilla10") == ("vanilla", {"h_exec": 10})  # K steps: make_schedule's default
  assert bench.parse_schedule("vanilla10x10") == ("vanilla", {"h_exec": 10, "n_steps": 10})
  assert bench.parse_schedule("vanilla50x5") == ("vanilla", {"h_exec": 50, "n_steps": 5})
  assert bench.parse_schedule("gated") == ("gated", {})
  for bad in ("vanilla", "vanilla0", "vanilla10x0", "vanilla10x", "stair"):
    with pytest.raises(ValueError, match="vanillaNxS"):
      bench.parse_schedule(bad)


@pytest.mark.parametrize("spec", ["staircase", "vanilla10", "vanilla50"])
def test_every_ladder_rung_gives_the_same_actions(spec, tiny_lawam, tiny_inputs):
  cfg, host, params = tiny_lawam
  obs, tokens = tiny_inputs
  name, kw = bench.parse_schedule(spec)
  key = jax.random.PRNGKey(4)
  runners = [bench.make_chunk_runner(r, host, cfg, name, **kw) for r in bench.RUNGS]
  if spec == "staircase":  # the carry donated (default) or not: the same program's actions
    runners.append(bench.make_chunk_runner("split", host, cfg, name, donate=False, **kw))
  outs = [run(params, obs, tokens, key) for run in runners]
  # A second chunk: donating a chunk's carry must not consume what the next chunk reads (the
  # tokens, the cached prefix, the params).
  for run, (acts, _) in zip(runners, outs):
    np.testing.assert_array_equal(run(params, obs, tokens, key)[0], acts)
  for acts, times in outs[1:]:
    assert len(times) == len(outs[0][1])
    np.testing.assert_allclose(acts, outs[0][0], atol=1e-5)


def test_kernel_count_sees_work_and_ignores_data_free_programs():
  count = lambda f, *a, **kw: bench.kernel_count(jax.jit(f, **kw).lower(*a).compile().as_text())
  x = jnp.ones((4, 4))
  assert count(lambda a: a, x, donate_argnums=0) == 0  # a donated passthrough launches nothing
  assert count(lambda a: (a, a), x) == 2  # an undonated one copies its input to each output
  one = count(lambda a: jnp.sin(a) * 2.0 + 1.0, x)  # one fused elementwise kernel
  assert one == 1
  assert count(lambda a: jnp.sin(jnp.sin(a) @ a) @ a, x) > one  # two matmuls cannot fuse into one


def test_stage_times_cover_every_host_function_and_the_split_programs(tiny_lawam):
  cfg, host, params = tiny_lawam
  obs, tokens = bench.dummy_inputs(cfg, jax.random.PRNGKey(0), 1)  # the bench's batch 1
  ms, kernels = bench.stage_times(host, params, obs, tokens, iters=3)
  names = {"plan_cached", "encode", "predict", "velocity", "begin", "proceed"}
  assert set(ms) == set(kernels) == names
  assert all(v > 0 for v in ms.values()) and all(kernels[n] >= 1 for n in names)
  # proceed runs encode, predict and one expert pass; begin also draws the chunk's noise.
  assert kernels["proceed"] >= kernels["velocity"] and kernels["begin"] >= kernels["velocity"]


def test_parse_compiler_options_types_values_and_names_bad_specs():
  assert bench.parse_compiler_options("lt:xla_gpu_enable_cublaslt=true+xla_gpu_autotune_level=0") == (
      "lt", {"xla_gpu_enable_cublaslt": True, "xla_gpu_autotune_level": 0})
  assert bench.parse_compiler_options("nocb:xla_gpu_enable_command_buffer=") == (
      "nocb", {"xla_gpu_enable_command_buffer": ""})
  for bad in ("novalue", "x:", "x:gpu_enable=1", "x:xla_flag"):
    with pytest.raises(ValueError, match="variant|option"):
      bench.parse_compiler_options(bad)


def test_stage_variants_apply_their_options_and_record_unknown_ones(tiny_lawam):
  cfg, host, params = tiny_lawam
  obs, tokens = bench.dummy_inputs(cfg, jax.random.PRNGKey(0), 1)
  calls = bench._stage_calls(host, params, obs, tokens)  # pylint: disable=protected-access
  calls = {k: calls[k] for k in ("plan_cached", "predict")}  # two stages keep the compiles few
  out = bench.stage_variants(host, params, obs, tokens, {
      "noalgsimp": {"xla_disable_hlo_passes": "algsimp"}, "bogus": {"xla_no_such_option": 1}},
      iters=2, calls=calls)
  assert list(out) == ["defaults", "noalgsimp", "bogus"]
  assert "No such compile option" in out["bogus"]["error"]
  ref, var = out["defaults"], out["noalgsimp"]
  # The options reach the compiler: without algebraic simplification the stages launch more
  # kernels, and compute the same thing (the diff is what exposes an option that miscompiles:
  # xla_disable_hlo_passes=fusion changes XLA:CPU's results here).
  assert sum(var["stages_kernels"].values()) > sum(ref["stages_kernels"].values())
  assert set(var["max_abs_diff"]) == set(calls) and all(d < 1e-4 for d in var["max_abs_diff"].values())
  assert var["speedup_plan"] > 0 and ref["speedup_plan"] == 1.0


def test_stage_profiles_see_each_stage_ops_in_the_trace(tiny_lawam):
  cfg, host, params = tiny_lawam
  obs, tokens = bench.dummy_inputs(cfg, jax.random.PRNGKey(0), 1)
  prof = bench.stage_profiles(host, params, obs, tokens, iters=2, top=64)
  assert set(prof) == {"plan_cached", "encode", "predict", "velocity", "begin", "proceed"}
  for name, p in prof.items():
    assert p["wall_ms"] > 0 and p["busy_ms"] > 0 and p["ops"] >= 1, name
    ms = [t["ms"] for t in p["top"]]
    assert ms == sorted(ms, reverse=True) and sum(ms) <= p["busy_ms"] + 1e-9, name
  # The expert's attention and MLP are matmuls: the trace must name them, not just a wrapper (among
  # all its ops: at the suite's LLVM level 0 elementwise fusions can outrank the small dots).
  assert any("dot" in t["name"] for t in prof["velocity"]["top"]), prof["velocity"]["top"]


def test_trace_coverage_flags_a_trace_that_missed_the_graphs_kernels(caplog):
  # A CUDA-graph trace sees only the ops outside the graphs: the bench must say so, not report a
  # busy time of a few percent as "launch-bound".
  prof = {"plan_cached": {"ops": 66.0}, "velocity": {"ops": 650.0}}
  bench._check_trace_coverage(prof, None)
  assert "traced_fraction" not in prof["plan_cached"]
  with caplog.at_level("WARNING"):
    bench._check_trace_coverage(prof, {"plan_cached": 1308, "velocity": 655}, xla_flags="")
  assert prof["plan_cached"]["traced_fraction"] == 66.0 / 1308
  assert abs(prof["velocity"]["traced_fraction"] - 650 / 655) < 1e-12
  warned = [r.getMessage() for r in caplog.records if r.levelname == "WARNING"]
  assert len(warned) == 1 and "plan_cached" in warned[0] and "command_buffer" in warned[0]
  # With command buffers already off, the advice to turn them off would be wrong: the warning must
  # say busy_ms may miss kernels instead.
  caplog.clear()
  with caplog.at_level("WARNING"):
    bench._check_trace_coverage(prof, {"plan_cached": 1308},
                                xla_flags="--xla_foo=1 --xla_gpu_enable_command_buffer=")
  warned = [r.getMessage() for r in caplog.records if r.levelname == "WARNING"]
  assert len(warned) == 1 and "may miss kernels" in warned[0] and "rerun" not in warned[0]


def test_call_timeline_splits_a_call_into_kernels_and_waits():
  # Two calls of three kernels (ns). Call 1: a [0,100), b [150,250) on one stream and c [200,400)
  # on another, overlapping b: span 400, busy = union 350, one wait of 50 after a. Call 2: a
  # [1000,1100), b [1300,1400), c [1400,1500): span 500, busy 300, one wait of 200 after a. A
  # kernel outside every window (a stray launch) and a window with no kernel must not count.
  kernels = [("b", 150, 250), ("a", 0, 100), ("c", 200, 400), ("a", 1000, 1100), ("b", 1300, 1400),
             ("c", 1400, 1500), ("stray", 5000, 5100)]
  windows = [(0, 400), (1000, 1500), (9000, 9100)]
  t = bench.call_timeline(kernels, windows)
  assert t["calls"] == 2 and t["gaps"] == 1.0
  assert t["span_ms"] == 450e-6 and t["busy_ms"] == 325e-6 and t["idle_ms"] == 125e-6
  assert t["top_gaps"] == [{"after": "a", "us": (50 + 200) / 1e3 / 2, "count": 1.0}]
  assert t["overlaps"] == 0.5  # c starts inside b in call 1, nothing overlaps in call 2
  # A wait is charged to the kernel that ended last, not to the one launched last: c ends at 400
  # after d starts at 300 and ends at 350, so the wait to e is after c.
  t = bench.call_timeline([("c", 0, 400), ("d", 300, 350), ("e", 450, 500)], [(0, 500)])
  assert t["top_gaps"] == [{"after": "c", "us": 0.05, "count": 1.0}] and t["idle_ms"] == 50e-6
  assert t["kernels_per_call"] == [3, 3] and t["overlaps"] == 1.0


def test_trace_events_count_every_kernel_of_a_stream_line():
  # On an H200 about 45% of the backbone's kernels start before their predecessor on the same
  # stream ends (forty-fifth session). Each is a kernel of its own: dropping the overlapped ones
  # (the CPU's rule for nested ops) read 434 of 793 kernels a call. The summary lines must not
  # count, and a CPU trace still keeps only its innermost ops.
  ev = lambda n, a, b: SimpleNamespace(name=n, start_ns=a, end_ns=b, duration_ns=b - a)
  stream = SimpleNamespace(name="Stream #14(Compute)", events=[ev("a", 0, 100), ev("b", 90, 200),
                                                                ev("c", 150, 300)])
  summary = SimpleNamespace(name="XLA Ops", events=[ev("op", 0, 300)])
  gpu = [SimpleNamespace(name="/device:GPU:0", lines=[summary, stream])]
  assert bench._trace_events(gpu) == [("a", 100), ("b", 110), ("c", 150)]
  cpu = [SimpleNamespace(name="/host:CPU", lines=[SimpleNamespace(
      name="tf_XLAEigen", events=[ev("while", 0, 300), ev("dot", 10, 100), ev("add", 120, 200)])])]
  assert bench._trace_events(cpu) == [("dot", 90), ("add", 80)]


def test_split_calls_cuts_a_trace_at_the_waits_between_calls():
  # Three calls of one program: a wait of 300 inside each call, 2000 or more between calls; the
  # overlapping kernel (a stream running beside another) must not open a false wait.
  call = [("a", 0, 100), ("b", 50, 400), ("c", 120, 200), ("d", 700, 800)]
  kernels = [(n, a + off, b + off) for off in (0, 3000, 7000) for n, a, b in call]
  windows = bench.split_calls(kernels[::-1], 3)
  assert windows == [(0, 800), (3000, 3800), (7000, 7800)]
  t = bench.call_timeline(kernels, windows)
  assert t["calls"] == 3 and t["kernels_per_call"] == [4, 4]
  assert t["top_gaps"] == [{"after": "b", "us": 0.3, "count": 1.0}]
  assert bench.split_calls(kernels, 1) == [(0, 7800)] and bench.split_calls([], 3) == []
  # never cut inside an overlap (no wait there), and a 0-ns kernel at a call's end stays in it
  assert bench.split_calls([("a", 0, 100), ("b", 50, 60)], 2) == [(0, 100)]
  t = bench.call_timeline([("a", 0, 100), ("m", 100, 100)], bench.split_calls([("a", 0, 100), ("m", 100, 100)], 1))
  assert t["kernels_per_call"] == [2, 2]
  assert bench.call_timeline(kernels, [(9000, 9100)]) is None


def test_command_buffers_off_reads_the_last_flag():
  assert bench.command_buffers_off("--xla_gpu_enable_command_buffer=")
  assert bench.command_buffers_off("--a=1 --xla_gpu_enable_command_buffer='' --b=2")
  assert not bench.command_buffers_off("")
  assert not bench.command_buffers_off("--xla_gpu_enable_command_buffer=FUSION,CUBLAS")
  assert not bench.command_buffers_off(
      "--xla_gpu_enable_command_buffer= --xla_gpu_enable_command_buffer=FUSION")


def test_preset_parameter_counts_are_within_ten_percent_of_nominal():
  for p in config.PRESETS:
    if p.nominal_params:
      n = config.count_params(p)
      assert abs(n - p.nominal_params) <= 0.1 * p.nominal_params, (p.name, n)
  assert config.count_params(config.get_preset("tiny")) < 1e6


def test_presets_default_to_paper_chunking_and_validate_K_times_G():
  for p in config.PRESETS:
    assert (p.H, p.K, p.G) == (50, 5, 10)
  long = dataclasses.replace(config.get_preset("small"), H=75, K=5, G=15)
  assert long.G == 15
  with pytest.raises(ValueError, match="K \\* G must equal H"):
    dataclasses.replace(config.get_preset("tiny"), H=75)


def test_unknown_names_suggest_the_closest():
  with pytest.raises(ValueError, match="did you mean 'lawam-2.3b'"):
    config.get_preset("lawam-2.3")
  with pytest.raises(ValueError, match="did you mean 'pi05'"):
    config.get_preset("tiny", host="pi5")
  with pytest.raises(ValueError, match="unknown ModelConfig field"):
    config.get_preset("tiny", widht=3)


def test_fused_attention_is_checked_before_it_can_fail_deep_in_xla():
  with pytest.raises(ValueError, match="ModelConfig.attention='flash' is not one of"):
    config.get_preset("tiny", attention="flash")
  with pytest.raises(ValueError, match="needs a 16-bit dtype"):
    config.get_preset("tiny", attention="cudnn")  # tiny computes in float32
  cfg = config.get_preset("tiny", attention="cudnn", dtype="bfloat16")
  if jax.default_backend() != "gpu":  # CI: a clear error naming the setting, at trace time
    with pytest.raises(ValueError, match="attention implementation 'cudnn' needs an NVIDIA GPU"):
      jax.eval_shape(models.make_host(cfg).init, jax.random.PRNGKey(0))


def test_config_rejects_bad_sizes_naming_the_field():
  for bad, match in ((dict(expert_width=30, expert_heads=4), "expert_width/expert_heads"),
                     (dict(vit_merge=3), "patch_size\\*vit_merge=24"),
                     (dict(n_layers=0), "n_layers=0 must be >= 1"),
                     (dict(max_tokens=1), "max_tokens=1 must be >= 2")):
    with pytest.raises(ValueError, match=match):
      config.get_preset("tiny", **bad)
  assert config.get_preset("tiny", vit_layers=0).vit_layers == 0  # no ViT is allowed


def test_count_params_by_component_covers_every_params_key():
  cfg = config.get_preset("tiny")
  shapes = jax.eval_shape(models.make_host(cfg).init, jax.random.PRNGKey(0))
  counts = config.count_params(cfg, by_component=True)
  assert set(counts) == set(shapes) and all(counts[k] > 0 for k in ("encoder", "backbone", "expert"))
  assert sum(counts.values()) == config.count_params(cfg) == sum(a.size for a in jax.tree.leaves(shapes))


def test_a_registered_host_is_accepted_by_the_config():
  name = "lawam_copy_for_test"
  models.register_host(name, lambda cfg: models.make_standard_host(
      cfg, models.hosts.QueryHeads(cfg, "queries"), True))
  try:
    cfg = config.get_preset("tiny", host=name)
    assert models.make_host(cfg).name == name
  finally:
    models.hosts._REGISTRY.pop(name)  # pylint: disable=protected-access
    config.HOSTS.remove(name)


def test_tokenizer_is_deterministic_padded_and_bos_first():
  tok = models.Tokenizer(256, 8)
  a = tok.encode(["Pick up the red block", "pick up the red block", "??", ""])
  assert a.dtype == np.int32 and a.shape == (4, 8)
  np.testing.assert_array_equal(a[0], a[1])  # case-insensitive, stable across calls
  assert (a[:, 0] == 1).all() and a[0, 6:].tolist() == [0, 0]
  assert a[2, 1] == 2 and a[3, 1:].sum() == 0  # unknown token; empty instruction is all pad
  assert tok.encode(["a b c d e f g h i j"]).shape == (1, 8)  # truncated
  assert ((a >= 0) & (a < 256)).all()


def test_tokenizer_ids_are_pinned_words_never_special_and_long_text_fills_every_slot():
  tok = models.Tokenizer(256, 8)
  # Pinned ids: a checkpoint trained on these ids must read the same instruction the same way in any
  # process (a salted hash() would not).
  assert tok.encode(["pick up the red block", "put block 2 on 3"]).tolist() == [
      [1, 107, 175, 18, 211, 222, 0, 0], [1, 42, 222, 169, 183, 104, 0, 0]]
  # Digits are words ("block 2" is not "block 3"), not the unknown token.
  assert tok.word_id("2") not in (tok.word_id("3"), 2)
  # A word never takes pad, BOS or the unknown id, whatever it hashes to.
  assert min(tok.word_id(f"w{i}") for i in range(2000)) >= 3
  assert (tok.encode(["a b c d e f g h i j"]) != 0).all()  # truncated, not padded


def test_bad_observation_raises_a_one_line_error_naming_the_field(tiny_lawam, tiny_inputs):
  cfg, host, params = tiny_lawam
  obs, _ = tiny_inputs
  with pytest.raises(ValueError, match=r"obs\['images'\] must have shape"):
    host.encode(params, dict(obs, images=obs["images"][:, :1]))
  with pytest.raises(ValueError, match=r"obs\['proprio'\]"):
    host.encode(params, dict(obs, proprio=obs["proprio"][:, :3]))
  with pytest.raises(ValueError, match=r"obs\['proprio'\] must have shape \(2, 7\)"):
    host.encode(params, dict(obs, proprio=obs["proprio"][:1]))  # batch differs from the images'


def _scripted_runner(warm, timed):
  """A chunk runner whose per-call seconds are scripted: `warm` lists for the warm-up chunks, then
  `timed` ones; it records how often it was called."""
  chunks, calls = iter(list(warm) + list(timed)), []

  def run(params, obs, tokens, key):
    calls.append(1)
    return None, list(next(chunks))
  return run, calls


def test_measure_is_the_p50_of_the_timed_chunks_and_ttfa_their_first_calls():
  # Warm-up chunks are slow (compiles) and must not count; a chunk's latency is the sum of its
  # calls, TTFA its first call, both the median over the timed chunks (not the mean, not p90).
  timed = [(0.001, 0.010), (0.002, 0.020), (0.003, 0.030), (0.004, 0.040), (0.050, 0.950)]
  run, calls = _scripted_runner([(9.0, 9.0)] * 3, timed)
  m = bench.measure(run, None, None, None, None, h_exec=10, warmup=3, iters=len(timed))
  assert len(calls) == 3 + len(timed)  # every warm-up and timed chunk ran, once
  assert m["latency_ms_p50"] == pytest.approx(33.0)  # median of 11, 22, 33, 44, 1000 ms
  assert m["actions_per_second"] == pytest.approx(10 / 0.033)  # H_exec / p50 latency
  assert m["ttfa_ms"] == pytest.approx(3.0)  # median of the first calls 1, 2, 3, 4, 50 ms


class _Pending:
  """A stand-in for an array still being computed: block_until_ready waits `seconds`."""

  def __init__(self, seconds):
    self.seconds = seconds

  def block_until_ready(self):
    time.sleep(self.seconds)
    return self


def test_a_timed_call_waits_for_its_inputs_before_and_its_outputs_inside_the_clock():
  # Asynchronous dispatch returns before the device is done: the time of a call is only its
  # compute if the clock stops after its outputs are ready and starts after its inputs are.
  _, dt = bench._timed(lambda x: _Pending(0.2), 0)  # pylint: disable=protected-access
  assert dt >= 0.2
  _, dt = bench._timed(lambda x: 0, _Pending(0.3))  # pylint: disable=protected-access
  assert dt < 0.15  # the input's wait is not the call's


def test_run_bench_divides_each_schedules_own_h_exec_by_its_chunk_latency(tiny_lawam, monkeypatch):
  cfg, _, params = tiny_lawam
  # The trace comes after every rung is timed: rungs timed after one ran up to 34% slower (H200).
  traced, seen = [], []
  monkeypatch.setattr(bench, "stage_profiles", lambda *a, **k: traced.append(1) or {})
  out = bench.run_bench(cfg, ["vanilla10", "staircase"], rungs=("fused",), warmup=1, iters=2, params=params,
                        profile=True, on_update=lambda r: seen.append((len(r["schedules"]), "stages_profile" in r)))
  assert traced == [1] and seen == [(1, False), (2, False), (2, True)]
  for spec, h_exec in (("vanilla10", 10), ("staircase", cfg.H)):
    e = out["schedules"][spec]
    assert e["h_exec"] == h_exec and set(e["rungs"]) == {"fused"}
    assert e["actions_per_second"] == pytest.approx(h_exec / (e["latency_ms_p50"] / 1e3))
    assert 0 < e["ttfa_ms"] <= e["latency_ms_p50"]
