#!/usr/bin/env bash
# Eleventh session: the control for chain.sh. Vanilla with the training FLOPs of the 4000-step
# staircase (4000 x 16.22 / 4.74 GFLOP a step = 13,700 steps; the default training seed, 2026, as
# runs/diag/train-vanilla),
# the cosine stretched to the new length, then H_exec 10 and 50 on the same 50 test episodes.
set -e
cd /work/main
PY=.venv/bin/python
R=runs/diag
O=results/budget_cpu
until grep -q finished runs/finetune.log 2>/dev/null; do sleep 30; done  # one job at a time on 2 cores
common="--preset=small --data=$R/data --pretrained=$R/pretrain --batch_size=16 --eval_every=100 --save_every=100"
grep -q "final:" $R/vanilla-13700.log 2>/dev/null || \
  $PY -m experiments.train $common --schedule=vanilla --steps=13700 --workdir=$R/vanilla-13700 > $R/vanilla-13700.log 2>&1
ev="--episodes_per_task=50 --which=best --nobench --workdir=$R/vanilla-13700 --schedule=vanilla"
run() { local out=$O/$1.json; shift; [ -e $out ] || $PY -m experiments.eval $ev "$@" --out=$out; }
run vanilla-13700/vanilla10 --h_exec=10
run vanilla-13700/vanilla50 --h_exec=50
echo finished
