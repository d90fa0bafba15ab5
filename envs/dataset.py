"""The demonstration dataset format: written by experiments.gen_data, read by training.

A dataset is a directory:

  DIR/meta.json          DatasetMeta (format_version, suite, tasks, episodes, expert_success_rate, ...)
  DIR/shard-00000.npz    one shard per generated batch (usually one task), uncompressed arrays:
      images    uint8   (E, T, C, R, R, 3)  camera frames before each action (C = len(meta.cameras))
      proprio   float32 (E, T, P)           proprioception before each action (P = meta.proprio_dim)
      actions   float32 (E, T, A)           the expert's action at each step (A = meta.action_dim)
      states    float32 (E, T, S)           simulator state (qpos) before each action, for replay
      length    int32   (E,)                valid steps; steps >= length are padding (last frame repeated)
      task_id   int32   (E,)                index into meta.tasks
      success   bool    (E,)                whether the expert succeeded

Episodes are padded to the task suite's step limit T so windows are gathered with one fancy index,
with no Python loop per sample. Every file is written to a temporary name and renamed, so an
interrupted gen_data leaves only whole shards and resumes from the first missing one.
"""

from __future__ import annotations

import dataclasses
import json
import os
import shutil
import tempfile
import zipfile
from typing import Any

import numpy as np

FORMAT_VERSION = 1
ARRAY_SPECS = {  # name -> (dtype, number of dimensions)
    "images": (np.uint8, 6),
    "proprio": (np.float32, 3),
    "actions": (np.float32, 3),
    "states": (np.float32, 3),
    "length": (np.int32, 1),
    "task_id": (np.int32, 1),
    "success": (np.bool_, 1),
}


class DatasetError(ValueError):
  """A dataset directory is missing, incomplete or inconsistent; the message names the file."""


@dataclasses.dataclass(frozen=True)
class DatasetMeta:
  """Contents of meta.json."""
  suite: str
  tasks: tuple[dict[str, str], ...]  # ({"name": ..., "instruction": ...}, ...)
  episodes: int
  expert_success_rate: float
  action_dim: int
  proprio_dim: int
  control_hz: float
  image_size: int
  cameras: tuple[str, ...]
  max_steps: int
  shards: int
  dynamic: bool = False
  seed: int = 0
  format_version: int = FORMAT_VERSION
  extra: dict[str, Any] = dataclasses.field(default_factory=dict)

  def to_json(self) -> dict[str, Any]:
    d = dataclasses.asdict(self)
    d["tasks"] = [dict(t) for t in self.tasks]
    d["cameras"] = list(self.cameras)
    return d

  @classmethod
  def from_json(cls, d: dict[str, Any], path: str = "meta.json") -> "DatasetMeta":
    names = {f.name for f in dataclasses.fields(cls)}
    required = {f.name for f in dataclasses.fields(cls)
                if f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING}
    missing = sorted(required - set(d))
    if missing:
      raise DatasetError(f"{path}: missing field(s) {missing}")
    version = d.get("format_version", FORMAT_VERSION)
    if version != FORMAT_VERSION:
      raise DatasetError(f"{path}: format_version {version}, this sjax reads {FORMAT_VERSION}")
    d = {k: v for k, v in d.items() if k in names}
    d["tasks"] = tuple(dict(t) for t in d["tasks"])
    d["cameras"] = tuple(d["cameras"])
    return cls(**d)


@dataclasses.dataclass(frozen=True)
class Dataset:
  """A loaded dataset: meta plus the shards' arrays concatenated along episodes (shapes above)."""
  meta: DatasetMeta
  images: np.ndarray
  proprio: np.ndarray
  actions: np.ndarray
  states: np.ndarray
  length: np.ndarray
  task_id: np.ndarray
  success: np.ndarray

  @property
  def num_episodes(self) -> int:
    return int(self.length.shape[0])


TEMP_PREFIX = ".tmp-"  # atomic_write's temp names; readers skip them

# The process umask, read once at import (os.umask can only be read by setting it).
_UMASK = os.umask(0o022)
os.umask(_UMASK)


def atomic_write(path: str, write_fn) -> None:
  """Calls write_fn(file) on a temp file next to path, fsyncs, then renames it onto path."""
  directory = os.path.dirname(os.path.abspath(path))
  os.makedirs(directory, exist_ok=True)
  fd, tmp = tempfile.mkstemp(dir=directory, prefix=TEMP_PREFIX, suffix=os.path.basename(path))
  try:
    os.fchmod(fd, 0o666 & ~_UMASK)  # mkstemp's 0600 would hide shared datasets and exports
    with os.fdopen(fd, "wb") as f:
      write_fn(f)
      f.flush()
      os.fsync(f.fileno())
    os.replace(tmp, path)
  except BaseException:
    if os.path.exists(tmp):
      os.remove(tmp)
    raise


def remove_stale_temps(directory: str) -> list[str]:
  """Deletes atomic_write's temp files left in directory by a killed writer; returns their names.

  atomic_write removes its temp file on any exception, so one that remains was orphaned by SIGKILL
  or a crash (a half-written shard can be ~100 MB). Call it only where no other writer is running.
  """
  if not os.path.isdir(directory):
    return []
  stale = sorted(n for n in os.listdir(directory) if n.startswith(TEMP_PREFIX))
  for name in stale:
    os.remove(os.path.join(directory, name))
  return stale


def write_json(path: str, obj: Any) -> None:
  """Writes obj as indented JSON, atomically."""
  atomic_write(path, lambda f: f.write(json.dumps(obj, indent=2, sort_keys=True).encode()))


def shard_path(directory: str, index: int) -> str:
  return os.path.join(directory, f"shard-{index:05d}.npz")


def validate_arrays(arrays: dict[str, np.ndarray], where: str) -> None:
  """Checks names, dtypes, ranks and that all arrays agree on (E, T)."""
  missing = sorted(set(ARRAY_SPECS) - set(arrays))
  if missing:
    raise DatasetError(f"{where}: missing array(s) {missing}")
  for name, (dtype, ndim) in ARRAY_SPECS.items():
    a = arrays[name]
    if a.dtype != dtype or a.ndim != ndim:
      raise DatasetError(f"{where}: array '{name}' is {a.dtype}{list(a.shape)}, "
                         f"expected {np.dtype(dtype).name} with {ndim} dims")
  e, t = arrays["actions"].shape[:2]
  for name in ("images", "proprio", "states"):
    if arrays[name].shape[:2] != (e, t):
      raise DatasetError(f"{where}: '{name}' leading shape {arrays[name].shape[:2]} != actions' {(e, t)}")
  for name in ("length", "task_id", "success"):
    if arrays[name].shape != (e,):
      raise DatasetError(f"{where}: '{name}' shape {arrays[name].shape} != ({e},)")
  if np.any(arrays["length"] < 1) or np.any(arrays["length"] > t):
    raise DatasetError(f"{where}: 'length' outside [1, {t}]")


def dagger_beta(meta: DatasetMeta) -> float | None:
  """The beta of a dataset's DAgger-collected shards (experiments.dagger), None if it has none."""
  d = meta.extra.get("dagger")
  return None if d is None else float(d["beta"])


def pack_episodes(traj: dict[str, np.ndarray], success, task_index: int, t_max: int,
                  nq_max: int) -> dict[str, np.ndarray]:
  """One shard's arrays from a batch of recorded episodes (the expert's or envs' rollouts).

  traj: numpy per-step arrays images (E, T, C, R, R, 3), proprio, actions, states (E, T, .) and done
  bool (E, T) (after each action). Each episode's length is its first done step + 1 (T if none);
  steps past it repeat the last valid frame, up to t_max steps, and states are zero-padded to nq_max
  columns (suites of one dataset differ in qpos width).
  """
  done = np.asarray(traj["done"])
  n = done.shape[0]
  length = np.where(done.any(1), done.argmax(1) + 1, done.shape[1]).astype(np.int32)
  arrays = {}
  for k in ("images", "proprio", "actions", "states"):
    src = np.asarray(traj[k])
    width = max(nq_max, src.shape[-1]) if k == "states" else src.shape[-1]
    dst = np.empty((n, t_max) + src.shape[2:-1] + (width,), np.float32 if k == "states" else src.dtype)
    dst[..., src.shape[-1]:] = 0  # states: zero columns up to the widest suite's qpos
    # Slice copies, one episode at a time: a gather (take_along_axis) over a shard's ~370 MB of
    # images took ~6 s and was most of the GPU data stage (forty-ninth session).
    for i, last in enumerate(length):
      dst[i, :last, ..., :src.shape[-1]] = src[i, :last]
      dst[i, last:, ..., :src.shape[-1]] = src[i, last - 1]  # repeat the last valid frame
    arrays[k] = dst
  arrays.update(length=length, task_id=np.full((n,), task_index, np.int32),
                success=np.asarray(success, bool).reshape(n))
  return arrays


def write_shard(directory: str, index: int, arrays: dict[str, np.ndarray]) -> str:
  """Validates and writes one shard atomically; returns its path."""
  arrays = {k: np.asarray(v) for k, v in arrays.items()}
  validate_arrays(arrays, f"shard {index}")
  path = shard_path(directory, index)
  atomic_write(path, lambda f: np.savez(f, **arrays))
  return path


def link_or_copy(src: str, dst: str) -> None:
  """dst <- src atomically (a hard link where the filesystem allows, else a copy)."""
  tmp = os.path.join(os.path.dirname(dst), TEMP_PREFIX + os.path.basename(dst))
  if os.path.exists(tmp):
    os.remove(tmp)
  try:
    os.link(src, tmp)
  except OSError:
    shutil.copyfile(src, tmp)
  os.replace(tmp, dst)


def write_meta(directory: str, meta: DatasetMeta) -> None:
  write_json(os.path.join(directory, "meta.json"), meta.to_json())


def read_json(path: str, error: type[Exception] = DatasetError) -> Any:
  """json.load(path); a corrupt file raises `error` naming the path instead of a decoder trace."""
  try:
    with open(path) as f:
      return json.load(f)
  except (json.JSONDecodeError, UnicodeDecodeError) as err:
    raise error(f"{path} is not valid JSON: {err}") from None


def read_jsonl(path: str) -> list[Any]:
  """The JSON values of a JSON-lines file, in order; a line torn by a kill is skipped."""
  rows = []
  with open(path) as f:
    for line in f:
      try:
        rows.append(json.loads(line))
      except json.JSONDecodeError:
        continue
  return rows


def load_meta(directory: str) -> DatasetMeta:
  """Reads and checks DIR/meta.json."""
  path = os.path.join(directory, "meta.json")
  if not os.path.isdir(directory):
    raise DatasetError(f"dataset directory {directory!r} does not exist (run experiments.gen_data)")
  if not os.path.exists(path):
    raise DatasetError(f"{path} is missing: not a dataset, or gen_data did not finish")
  return DatasetMeta.from_json(read_json(path), path)


# What np.load raises for a damaged .npz.
UNREADABLE = (zipfile.BadZipFile, ValueError, OSError, EOFError)


def read_shard(directory: str, index: int, meta: DatasetMeta) -> dict[str, np.ndarray]:
  """Shard `index` of a dataset, checked against its meta; DatasetError names the file and field."""
  path = shard_path(directory, index)
  if not os.path.exists(path):
    raise DatasetError(f"{path} is missing ({meta.shards} shards in meta.json)")
  try:
    with np.load(path) as z:
      arrays = {k: z[k] for k in z.files}
  except UNREADABLE as err:
    raise DatasetError(f"{path} is corrupt: {err}") from None
  validate_arrays(arrays, path)
  expect = (len(meta.cameras), meta.image_size, meta.image_size, 3)
  if arrays["images"].shape[2:] != expect:
    raise DatasetError(f"{path}: images are (cams, R, R, 3) = {arrays['images'].shape[2:]}, meta says {expect}")
  if arrays["actions"].shape[-1] != meta.action_dim:
    raise DatasetError(f"{path}: actions have dim {arrays['actions'].shape[-1]}, meta says {meta.action_dim}")
  if arrays["proprio"].shape[-1] != meta.proprio_dim:
    raise DatasetError(f"{path}: proprio has dim {arrays['proprio'].shape[-1]}, meta says {meta.proprio_dim}")
  if np.any(arrays["task_id"] < 0) or np.any(arrays["task_id"] >= len(meta.tasks)):
    raise DatasetError(f"{path}: task_id outside [0, {len(meta.tasks)})")
  return arrays


def load(directory: str) -> Dataset:
  """Loads and validates a whole dataset; raises DatasetError naming the bad file or field."""
  meta = load_meta(directory)
  parts = [read_shard(directory, i, meta) for i in range(meta.shards)]
  data = {k: np.concatenate([p[k] for p in parts], axis=0) for k in ARRAY_SPECS}
  n = data["length"].shape[0]
  if n != meta.episodes:
    raise DatasetError(f"{directory}: meta.json says {meta.episodes} episodes, shards hold {n}")
  return Dataset(meta=meta, **data)


def _same_shard(directory: str, index: int, meta: DatasetMeta, length: np.ndarray,
                task_id: np.ndarray) -> bool:
  """Whether shard `index` of `directory` exists, is whole and holds these episodes and tasks."""
  if not os.path.exists(shard_path(directory, index)):
    return False
  try:
    done = read_shard(directory, index, meta)
  except DatasetError:
    return False
  return np.array_equal(done["length"], length) and np.array_equal(done["task_id"], task_id)


# Fields two datasets must share to be one: a window of one must be a window the other could hold.
MERGE_FIELDS = ("suite", "action_dim", "proprio_dim", "control_hz", "image_size", "cameras", "max_steps",
                "dynamic")


def merge(sources: list[str], out: str) -> DatasetMeta:
  """Writes the union of datasets `sources` to `out` (every source's shards, in order); returns its meta.

  The sources must agree on MERGE_FIELDS (the error names the field and both directories). Tasks are
  the union by name in order of first appearance (one name, one instruction); a shard whose task_ids
  keep their index is hard-linked, any other is rewritten with the merged indices. meta.extra holds
  the keys on which every source's extra agrees (so exec_noise survives a merge of like datasets)
  and "merged": each source's directory, episodes, seed and extra. Shards and meta.json are written
  atomically, meta last; rerunning with the same sources completes or keeps `out`, other sources
  are an error.
  """
  if len(sources) < 2:
    raise DatasetError(f"merge needs at least two datasets, got {sources}")
  here = [os.path.abspath(s) for s in sources]
  if len(set(here)) != len(here):
    raise DatasetError(f"merge: a dataset is named twice in {sources}")
  if os.path.abspath(out) in here:
    raise DatasetError(f"merge: --out={out} is one of the sources")
  metas = [load_meta(s) for s in sources]
  first = metas[0]
  for src, m in zip(sources[1:], metas[1:]):
    for field in MERGE_FIELDS:
      a, b = getattr(first, field), getattr(m, field)
      if a != b:
        raise DatasetError(f"merge: {field} is {a!r} in {sources[0]} but {b!r} in {src}")
  tasks: dict[str, str] = {}
  for src, m in zip(sources, metas):
    for t in m.tasks:
      if tasks.setdefault(t["name"], t["instruction"]) != t["instruction"]:
        raise DatasetError(f"merge: task {t['name']!r} has instruction {t['instruction']!r} in {src}, "
                           f"{tasks[t['name']]!r} before")
  names = list(tasks)
  record = [{"source": h, "episodes": m.episodes, "seed": m.seed, "extra": m.extra}
            for h, m in zip(here, metas)]
  meta_path = os.path.join(out, "meta.json")
  if os.path.exists(meta_path):
    done = load_meta(out)
    if done.extra.get("merged") != json.loads(json.dumps(record)):
      raise DatasetError(f"merge: {out} exists and is not the merge of {sources}: use another --out")
    return done
  os.makedirs(out, exist_ok=True)
  merged_tasks = tuple({"name": n, "instruction": tasks[n]} for n in names)
  out_meta = dataclasses.replace(first, tasks=merged_tasks)  # what a written shard is checked against
  index, success = 0, []
  for src, m in zip(sources, metas):
    remap = np.array([names.index(t["name"]) for t in m.tasks], np.int32)
    for i in range(m.shards):
      arrays = read_shard(src, i, m)  # each source shard checked once, here, against its own meta
      new = remap[arrays["task_id"]]
      # absent, or left by another interrupted merge: otherwise whole and of these episodes
      if not _same_shard(out, index, out_meta, arrays["length"], new):
        if np.array_equal(new, arrays["task_id"]):
          link_or_copy(shard_path(src, i), shard_path(out, index))
        else:
          write_shard(out, index, dict(arrays, task_id=new))
      success.append(arrays["success"])
      index += 1
  success = np.concatenate(success)
  shared = {k: v for k, v in first.extra.items() if all(k in m.extra and m.extra[k] == v for m in metas)}
  # every shard was checked on the way, so meta.json holds by construction (no second full read)
  meta = dataclasses.replace(out_meta, episodes=int(success.shape[0]),
                             expert_success_rate=float(success.mean()), shards=index,
                             extra={**shared, "merged": record})
  write_meta(out, meta)
  return meta
