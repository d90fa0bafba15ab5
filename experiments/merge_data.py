"""One dataset from several of one suite: the union that training reads as any other dataset.

  python -m experiments.merge_data --data=D1,D2[,...] --out=D

Every source's shards in order (hard links where the task indices carry over); tasks are the union
by name, and meta.extra keeps what the sources agree on plus a "merged" record of each source
(envs/dataset.py merge). A rerun with the same sources keeps or completes --out.
"""

from __future__ import annotations

from absl import app, flags

_DATA = flags.DEFINE_list("data", None, "Dataset directories to merge, in order.", required=True)
_OUT = flags.DEFINE_string("out", None, "Output dataset directory.", required=True)


def main(argv):
  del argv
  from envs import dataset  # pylint: disable=g-import-not-at-top
  try:
    meta = dataset.merge(_DATA.value, _OUT.value)
  except dataset.DatasetError as err:
    raise SystemExit(f"merge_data: {err}") from None
  print(f"episodes={meta.episodes} shards={meta.shards} tasks={len(meta.tasks)} "
        f"usable={meta.expert_success_rate:.3f} out={_OUT.value}")


if __name__ == "__main__":
  app.run(main)
