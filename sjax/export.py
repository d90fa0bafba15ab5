"""jax.export of a policy's init and step, loadable and callable with jax and numpy alone.

`export_pair` writes, for one batch size:

  DIR/init.jaxexp     serialized jax.export.Exported of init(params, *init_args) -> carry
  DIR/step.jaxexp     serialized Exported of step(params, carry, *step_args) -> (carry, *outputs)
  DIR/params.npz      the params pytree flattened, keys = tree paths (jax.tree_util.keystr);
                      leaves of dtypes numpy lacks (bfloat16) as the bits, viewed back on load
  DIR/start.jaxexp, DIR/proceed.jaxexp   (policies, optional) the split path: step without its
                      lax.cond, for a controller that reads info["next_plans"] and calls start at
                      a chunk start (backbone + first boundary) and proceed otherwise
  DIR/signature.json  argument names in call order ("order"), shapes and dtypes, the params' flattening order, the carry's
                      shapes, and any extra metadata (for a policy: schedule, emit, pre-tokenised
                      instructions of the training tasks, norm stats already folded into the step)

Params and carry cross the boundary as flat lists of arrays: user pytree classes (flax struct
dataclasses in a schedule's carry) would not deserialize without sjax, flat lists always do.

Serialization: `Exported.serialize()` (flatbuffers) when the `flatbuffers` package is installed;
otherwise the Exported object is pickled (minus its VJP closure, so the export is forward-only).
signature["serialization"] says which ("jax.export" or "pickle"); the loader below handles both.

Loading and calling (jax and numpy only; this is what the README shows):

    import json, pickle, jax, numpy as np
    from jax import export
    d = "DIR"
    sig = json.load(open(f"{d}/signature.json"))
    raw = lambda n: open(f"{d}/{n}.jaxexp", "rb").read()
    load = lambda n: (export.deserialize(bytearray(raw(n))) if sig["serialization"] == "jax.export"
                      else pickle.loads(raw(n)))
    # Call them under jit: a bare Exported.call dispatches eagerly, ~4 ms a call of pure overhead.
    # The step-like functions donate the carry (argument 1): updated in place, same addresses.
    init, step = jax.jit(load("init").call), jax.jit(load("step").call, donate_argnums=1)
    z = np.load(f"{d}/params.npz")   # bfloat16 leaves are stored as their bits: view them back
    params = [jax.device_put(z[k].view(s["dtype"]))   # once: numpy params would be copied every call
              for k, s in zip(sig["params"]["order"], sig["params"]["specs"])]
    b = sig["meta"]["batch_size"]
    images = np.zeros(sig["step"]["args"]["images"]["shape"], np.uint8)   # from the cameras
    proprio = np.zeros(sig["step"]["args"]["proprio"]["shape"], np.float32)
    tokens = np.asarray([sig["meta"]["tokens"][sig["meta"]["instructions"][0]]] * b, np.int32)
    keys = np.zeros(sig["init"]["args"]["keys"]["shape"], np.uint32)
    carry = init(params, images, proprio, tokens, keys)   # the order of sig["init"]["order"]
    carry, actions, info = step(params, carry, images, proprio)   # actions: (B, emit, 7)

    # The split path (lower TTFA: no lax.cond; exported policies have it): start at a chunk start
    start, proceed = (jax.jit(load(n).call, donate_argnums=1) for n in ("start", "proceed"))
    carry = init(params, images, proprio, tokens, keys)
    carry, actions, info = start(params, carry, images, proprio)
    fn = start if np.all(info["next_plans"]) else proceed   # then per call, from the last info
"""

from __future__ import annotations

import dataclasses
import json
import os
import pickle
from typing import Any, Callable, Mapping, Sequence

import jax
import numpy as np

from envs.dataset import atomic_write, write_json

FILES = ("init.jaxexp", "step.jaxexp", "params.npz", "signature.json")


def serialize(exp: jax.export.Exported) -> tuple[bytes, str]:
  """Returns (bytes, method): flatbuffers via Exported.serialize, else a forward-only pickle."""
  try:
    return bytes(exp.serialize()), "jax.export"
  except ImportError:  # jax's serializer needs the optional flatbuffers package
    return pickle.dumps(dataclasses.replace(exp, _get_vjp=None)), "pickle"


def deserialize(blob: bytes, method: str) -> jax.export.Exported:
  """Inverse of serialize."""
  if method == "jax.export":
    return jax.export.deserialize(bytearray(blob))
  if method == "pickle":
    return pickle.loads(blob)
  raise ValueError(f"unknown export serialization {method!r} (expected 'jax.export' or 'pickle')")


def _spec(x) -> dict[str, Any]:
  return {"shape": [int(d) for d in x.shape], "dtype": np.dtype(x.dtype).name}


def _storable(a: np.ndarray) -> np.ndarray:
  """npz keeps numpy's own dtypes only: bfloat16 and the like travel as unsigned ints of their
  width (the loader views them back with the dtype in signature["params"]["specs"])."""
  if a.dtype.kind == "V" or a.dtype.name not in np.sctypeDict:
    return a.view(f"u{a.dtype.itemsize}")
  return a


def flatten_params(params) -> tuple[list[str], list[np.ndarray], Any]:
  """Flattens a params pytree; returns (keys, arrays, treedef) with keys = keystr of each path."""
  leaves, treedef = jax.tree_util.tree_flatten_with_path(params)
  keys = [jax.tree_util.keystr(path) for path, _ in leaves]
  if len(set(keys)) != len(keys):
    raise ValueError("flatten_params: two params leaves share a tree path")
  return keys, [np.asarray(leaf) for _, leaf in leaves], treedef


# The lowering platforms jax.export accepts.
PLATFORMS = ("cpu", "cuda", "rocm", "tpu")


def export_pair(init_fn: Callable, step_fn: Callable, params, init_args: Mapping[str, Any],
                step_args: Mapping[str, Any], out_dir: str, *, platforms: Sequence[str] | None = None,
                meta: Mapping[str, Any] | None = None,
                extra: Mapping[str, Callable] | None = None) -> dict[str, Any]:
  """Exports init and step of a pure (params, ...) policy and writes the four files to out_dir.

  `extra` adds functions of step's signature, each to DIR/NAME.jaxexp and signature[NAME] (a
  policy's split path: start and proceed, `step` without its lax.cond; load_function reads one).

  Args:
    init_fn: init_fn(params, *init_args) -> carry (any pytree of arrays).
    step_fn: step_fn(params, carry, *step_args) -> (carry, *outputs); outputs are arrays or
      dicts/lists/tuples of arrays.
    params: the params pytree (first argument of both).
    init_args, step_args: ordered {name: array or jax.ShapeDtypeStruct} giving the shapes to export for.
    out_dir: created if missing; each file is written atomically.
    platforms: lowering platforms (default: the default backend; ("cpu", "cuda") for both).
    meta: JSON-serialisable extra metadata stored under signature["meta"].
  Returns:
    The signature dict written to signature.json.
  """
  if platforms and not set(platforms) <= set(PLATFORMS):
    raise ValueError(f"export_pair: platforms {list(platforms)} must be from {PLATFORMS}")
  if os.path.exists(out_dir) and not os.path.isdir(out_dir):
    raise ValueError(f"export_pair: out_dir {out_dir!r} exists and is not a directory")
  keys, arrays, treedef = flatten_params(params)
  flat_specs = [jax.ShapeDtypeStruct(a.shape, a.dtype) for a in arrays]
  init_specs = [jax.ShapeDtypeStruct(np.shape(v), v.dtype) for v in init_args.values()]
  step_specs = [jax.ShapeDtypeStruct(np.shape(v), v.dtype) for v in step_args.values()]

  def init_flat(flat_params, *args):
    carry = init_fn(jax.tree_util.tree_unflatten(treedef, flat_params), *args)
    return jax.tree_util.tree_leaves(carry)

  carry_shape = jax.eval_shape(init_fn, jax.tree_util.tree_unflatten(treedef, flat_specs), *init_specs)
  carry_leaves, carry_def = jax.tree_util.tree_flatten(carry_shape)

  def flat_step(fn):
    def step_flat(flat_params, flat_carry, *args):
      carry = jax.tree_util.tree_unflatten(carry_def, flat_carry)
      out = fn(jax.tree_util.tree_unflatten(treedef, flat_params), carry, *args)
      return (jax.tree_util.tree_leaves(out[0]),) + tuple(out[1:])
    return step_flat

  # jax.export names platforms "cpu" / "cuda" / "rocm" / "tpu"; jax.default_backend() says "gpu",
  # and an artifact lowered for "gpu" refuses to run on a CUDA device.
  platforms = tuple(platforms or (jax.export.default_export_platform(),))
  carry_specs = [jax.ShapeDtypeStruct(c.shape, c.dtype) for c in carry_leaves]
  exp_init = jax.export.export(jax.jit(init_flat), platforms=platforms)(flat_specs, *init_specs)
  steps = {"step": step_fn, **dict(extra or {})}
  if set(steps) & {"init", "params", "carry", "meta"}:
    raise ValueError(f"export_pair: extra function names {sorted(extra)} clash with the signature's keys")
  step_sig, blobs = {}, {"init": serialize(exp_init)}
  for name, fn in steps.items():
    flat = flat_step(fn)
    exp = jax.export.export(jax.jit(flat), platforms=platforms)(flat_specs, carry_specs, *step_specs)
    blobs[name] = serialize(exp)
    out_shapes = jax.eval_shape(flat, flat_specs, carry_specs, *step_specs)[1:]
    step_sig[name] = {"order": list(step_args),
                      "args": {k: _spec(v) for k, v in zip(step_args, step_specs)},
                      "outputs": jax.tree_util.tree_map(_spec, list(out_shapes)),
                      "call": f"jax.jit({name}.call, donate_argnums=1)(params_list, carry_list, " +
                              ", ".join(step_args) +
                              ") -> (carry_list, *outputs)"}
  signature = {
      "format": "sjax.export/1",
      "serialization": blobs["init"][1],
      "functions": ["init"] + list(steps),
      "platforms": list(platforms),
      "params": {"order": keys, "specs": [_spec(a) for a in arrays]},
      "init": {"order": list(init_args),
               "args": {k: _spec(v) for k, v in zip(init_args, init_specs)},
               "call": "jax.jit(init.call)(params_list, " + ", ".join(init_args) + ") -> carry_list"},
      **step_sig,
      "carry": [_spec(c) for c in carry_leaves],
      "meta": dict(meta or {}),
  }
  os.makedirs(out_dir, exist_ok=True)
  # signature.json goes first and comes back last: a re-export into an old directory that is
  # killed part-way leaves no signature, which load refuses, instead of new functions under the
  # old signature.
  sig_path = os.path.join(out_dir, "signature.json")
  if os.path.exists(sig_path):
    os.remove(sig_path)
  for name, (blob, _) in blobs.items():
    atomic_write(os.path.join(out_dir, f"{name}.jaxexp"), lambda f, b=blob: f.write(b))
  atomic_write(os.path.join(out_dir, "params.npz"),
                lambda f: np.savez(f, **{k: _storable(a) for k, a in zip(keys, arrays)}))
  write_json(sig_path, signature)
  return signature


def load(out_dir: str):
  """Loads an export directory: returns (init Exported, step Exported, params list, signature)."""
  missing = [f for f in FILES if not os.path.exists(os.path.join(out_dir, f))]
  if missing:
    raise ValueError(f"export directory {out_dir!r} lacks {missing}")
  with open(os.path.join(out_dir, "signature.json")) as f:
    sig = json.load(f)
  exps = [load_function(out_dir, name, sig) for name in ("init", "step")]
  with np.load(os.path.join(out_dir, "params.npz")) as z:
    params = [z[k].view(s["dtype"]) for k, s in zip(sig["params"]["order"], sig["params"]["specs"])]
  return exps[0], exps[1], params, sig


def compile_function(out_dir: str, name: str, signature: Mapping[str, Any] | None = None) -> Callable:
  """load_function under jax.jit, as a controller should call it (what the README's loader does).

  A bare Exported.call dispatches eagerly (~4 ms a call of overhead on the CPU). Every function
  but init donates its carry (argument 1): the new carry is written into the old one's buffers, so
  the old carry must not be read after the call, and a program sees its carry at the same device
  addresses on every call (XLA:GPU re-records a program's CUDA graphs whenever the buffers they
  touch move).
  """
  return jit_call(load_function(out_dir, name, signature), name)


def jit_call(exp: jax.export.Exported, name: str) -> Callable:
  """An exported function named `name` under jit, its carry donated unless it is init."""
  return jax.jit(exp.call, donate_argnums=() if name == "init" else 1)


def load_function(out_dir: str, name: str, signature: Mapping[str, Any] | None = None):
  """One exported function by name (init, step, or an `extra` one such as start / proceed)."""
  if signature is None:
    with open(os.path.join(out_dir, "signature.json")) as f:
      signature = json.load(f)
  names = signature.get("functions", ["init", "step"])
  if name not in names:
    raise ValueError(f"export directory {out_dir!r} has no function {name!r} (it has {names}; "
                     "re-export with experiments.export to get the split start/proceed path)")
  with open(os.path.join(out_dir, f"{name}.jaxexp"), "rb") as f:
    return deserialize(f.read(), signature["serialization"])
