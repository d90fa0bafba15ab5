#!/usr/bin/env bash
# After chain.sh: a fourth seed (2029) of both LaWAM arms, the same recipe.
set -e
cd /work/main
while ! grep -q finished runs/seed3/chain.log; do sleep 20; done
PY=.venv/bin/python
R=runs/seed3
common="--preset=small --data=runs/diag/data --pretrained=runs/diag/pretrain --batch_size=16 --eval_every=100 --save_every=100"
ev="--episodes_per_task=50 --which=best --nobench"
$PY -m experiments.train $common --schedule=vanilla --steps=3000 --seed=2029 --workdir=$R/vanilla-2029 > $R/vanilla-2029.log 2>&1
$PY -m experiments.sweep --workdir=$R/vanilla-2029 --vanilla_workdir=$R/vanilla-2029 --groups=vanilla --vanilla_h_exec=10,50 $ev --out=$R/vanilla-2029-eval > $R/vanilla-2029-sweep.log 2>&1
$PY -m experiments.train $common --schedule=staircase --steps=2000 --seed=2029 --workdir=$R/staircase-2029 > $R/staircase-2029.log 2>&1
$PY -m experiments.sweep --workdir=$R/staircase-2029 --groups=staircase $ev --out=$R/staircase-2029-eval > $R/staircase-2029-sweep.log 2>&1
echo finished
