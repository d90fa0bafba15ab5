#!/usr/bin/env bash
# Eleventh session: is the staircase's training budget what costs it sub-chunks 1-4 (issue 7's bar
# names the budget as a suspect)? The one-task recipe of results/sampler_cpu (runs/diag's data and
# pretrain, small preset, batch 16, seed 2026) with the staircase trained 4000 steps instead of 2000
# (the cosine schedule stretched to the new length), then the same 50 test episodes at H_exec 10,
# 20 and 50 as sampler_cpu/staircase.
set -e
cd /work/main
PY=.venv/bin/python
R=runs/diag
O=results/budget_cpu
common="--preset=small --data=$R/data --pretrained=$R/pretrain --batch_size=16 --eval_every=100 --save_every=100"
[ -e $R/staircase-4000/best.json ] && grep -q "final:" $R/staircase-4000.log 2>/dev/null || \
  $PY -m experiments.train $common --schedule=staircase --steps=4000 --seed=2026 \
    --workdir=$R/staircase-4000 > $R/staircase-4000.log 2>&1
ev="--episodes_per_task=50 --which=best --nobench --workdir=$R/staircase-4000 --schedule=staircase"
run() { local out=$O/$1.json; shift; [ -e $out ] || $PY -m experiments.eval $ev "$@" --out=$out; }
run staircase-4000/staircase
run staircase-4000/staircase_h10 --h_exec=10
run staircase-4000/staircase_h20 --h_exec=20
echo finished
