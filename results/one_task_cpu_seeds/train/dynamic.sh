#!/usr/bin/env bash
# Ninth session: the one-task study's still-scene checkpoints on the turntable (the target moves
# during the chunk, so a stale observation costs): staircase, vanilla(10), vanilla(50) per seed
# pair, and the staircase with the refresh held (--norefresh), on the same 50 test episodes.
set -e
cd /work/main
PY=.venv/bin/python
O=results/one_task_cpu_seeds/lawam
ev="--episodes_per_task=50 --which=best --nobench"
pairs="2026:runs/diag/train-staircase-fix:runs/diag/train-vanilla-fix 2027:runs/seed2/lawam-staircase:runs/seed3/vanilla-2027 2028:runs/seed3/staircase-2028:runs/seed3/vanilla-2028 2029:runs/seed3/staircase-2029:runs/seed3/vanilla-2029"
for p in $pairs; do
  IFS=: read -r seed s v <<< "$p"
  $PY -m experiments.sweep --workdir=$s --vanilla_workdir=$v --groups=dynamic $ev --out=$O/dynamic-$seed
  [ -e $O/dynamic-$seed/dynamic_staircase_norefresh.json ] || $PY -m experiments.eval --workdir=$s \
    --schedule=staircase --dynamic --norefresh $ev --out=$O/dynamic-$seed/dynamic_staircase_norefresh.json
done
echo finished
