#!/usr/bin/env bash
# A second seed of the e-context ablation (one-task CPU study): the lawam and the flower staircase
# with seed 2027, each from its own first-seed pretrain, scored against the first seed's vanilla.
set -e
cd /work/main
PY=.venv/bin/python
R=runs/seed2
common="--preset=small --data=runs/diag/data --schedule=staircase --steps=2000 --batch_size=16 --seed=2027 --eval_every=100 --save_every=100"
$PY -m experiments.train $common --override=host=flower --pretrained=runs/flower_cpu/pretrain --workdir=$R/flower-staircase > $R/flower-staircase.log 2>&1
$PY -m experiments.sweep --workdir=$R/flower-staircase --groups=staircase --episodes_per_task=50 --which=best --nobench --out=$R/flower > $R/flower-sweep.log 2>&1
$PY -m experiments.train $common --pretrained=runs/diag/pretrain --workdir=$R/lawam-staircase > $R/lawam-staircase.log 2>&1
$PY -m experiments.sweep --workdir=$R/lawam-staircase --groups=staircase --episodes_per_task=50 --which=best --nobench --out=$R/lawam > $R/lawam-sweep.log 2>&1
echo finished
