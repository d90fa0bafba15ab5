#!/usr/bin/env bash
# Forty-sixth session: a second training seed of results/pi05_mask_cpu (vanilla seed 1, staircase
# seed 2027) on its data and its pretrain, so the hosts_pi05 row pools 100 episodes an arm.
set -e
cd /work/main
PY=.venv/bin/python
R=runs/pi05mask
O="--override=host=pi05"
common="--preset=small $O --data=$R/data --pretrained=$R/pretrain --batch_size=16 --eval_every=100 --save_every=100"
$PY -m experiments.train $common --schedule=vanilla --steps=3000 --seed=1 --workdir=$R/train-vanilla-s1 > $R/train-vanilla-s1.log 2>&1
$PY -m experiments.train $common --schedule=staircase --steps=2000 --seed=2027 --workdir=$R/train-staircase-s2027 > $R/train-staircase-s2027.log 2>&1
$PY -m experiments.sweep --workdir=$R/train-staircase-s2027 --vanilla_workdir=$R/train-vanilla-s1 --groups=vanilla,staircase \
  --vanilla_h_exec=10,50 --n_steps=5 --episodes_per_task=50 --which=best --nobench --out=$R/static-s2 > $R/sweep-s2.log 2>&1
echo finished
