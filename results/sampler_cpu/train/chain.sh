#!/usr/bin/env bash
# Tenth session: the one-task study's recipe rebuilt in a fresh checkout (runs/ does not travel):
# 32 demonstrations of spatial/lift_left_cube at 32 px, the small preset's 300-step pretrain, the
# staircase (2000 steps, seed 2026) and vanilla (3000 steps, seed 0), batch 16. Then
# experiments.sampler_probe on both checkpoints (per sub-chunk readout error of each sampler).
set -e
cd /work/main
PY=.venv/bin/python
R=runs/diag
[ -e $R/data/meta.json ] || $PY -m experiments.gen_data --suite=spatial --tasks=lift_left_cube \
  --episodes_per_task=32 --out=$R/data > $R/gen_data.log 2>&1
$PY -m experiments.pretrain --preset=small --steps=300 --data=$R/data --workdir=$R/pretrain > $R/pretrain.log 2>&1
common="--preset=small --data=$R/data --pretrained=$R/pretrain --batch_size=16 --eval_every=100 --save_every=100"
$PY -m experiments.train $common --schedule=staircase --steps=2000 --seed=2026 --workdir=$R/train-staircase > $R/staircase.log 2>&1
$PY -m experiments.train $common --schedule=vanilla --steps=3000 --workdir=$R/train-vanilla > $R/vanilla.log 2>&1
echo finished
