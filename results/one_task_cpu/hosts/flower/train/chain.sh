#!/usr/bin/env bash
# The one-task CPU study (runs/diag) repeated with the flower-like host at the small preset.
set -e
cd /work/main
PY=.venv/bin/python
R=runs/flower_cpu
O="--override=host=flower"
$PY -m experiments.pretrain --preset=small $O --data=runs/diag/data --workdir=$R/pretrain --steps=300 --batch_size=16 > $R/pretrain.log 2>&1
$PY -m experiments.train --preset=small $O --data=runs/diag/data --pretrained=$R/pretrain --schedule=vanilla --steps=3000 --batch_size=16 --seed=0 --eval_every=100 --save_every=100 --workdir=$R/train-vanilla > $R/train-vanilla.log 2>&1
$PY -m experiments.train --preset=small $O --data=runs/diag/data --pretrained=$R/pretrain --schedule=staircase --steps=2000 --batch_size=16 --seed=2026 --eval_every=100 --save_every=100 --workdir=$R/train-staircase > $R/train-staircase.log 2>&1
$PY -m experiments.sweep --workdir=$R/train-staircase --vanilla_workdir=$R/train-vanilla --groups=vanilla,staircase --vanilla_h_exec=10,50 --episodes_per_task=50 --which=best --nobench --out=$R/static > $R/sweep.log 2>&1
echo finished
