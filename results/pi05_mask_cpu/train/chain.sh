#!/usr/bin/env bash
# Forty-sixth session: the pi05 hosts row rebuilt after the pad mask (forty-fifth session: the pi05
# expert no longer attends to the instruction's pad rows). The one-task recipe of
# results/one_task_cpu/hosts/pi05/train/chain.sh and hosts/vanilla5/chain.sh: 32 demonstrations of
# spatial/lift_left_cube, the small preset with host=pi05, its own 300-step pretrain, vanilla 3000
# steps (seed 0) and staircase 2000 steps (seed 2026), batch 16, best checkpoints; vanilla at the
# paper's 5 Euler steps. Then the sweep: vanilla(10), vanilla(50), staircase(50), 50 test episodes.
set -e
cd /work/main
PY=.venv/bin/python
R=runs/pi05mask
O="--override=host=pi05"
[ -e $R/data/meta.json ] || $PY -m experiments.gen_data --suite=spatial --tasks=lift_left_cube \
  --episodes_per_task=32 --out=$R/data > $R/gen_data.log 2>&1
$PY -m experiments.pretrain --preset=small $O --data=$R/data --workdir=$R/pretrain --steps=300 --batch_size=16 > $R/pretrain.log 2>&1
common="--preset=small $O --data=$R/data --pretrained=$R/pretrain --batch_size=16 --eval_every=100 --save_every=100"
$PY -m experiments.train $common --schedule=vanilla --steps=3000 --seed=0 --workdir=$R/train-vanilla > $R/train-vanilla.log 2>&1
$PY -m experiments.train $common --schedule=staircase --steps=2000 --seed=2026 --workdir=$R/train-staircase > $R/train-staircase.log 2>&1
$PY -m experiments.sweep --workdir=$R/train-staircase --vanilla_workdir=$R/train-vanilla --groups=vanilla,staircase \
  --vanilla_h_exec=10,50 --n_steps=5 --episodes_per_task=50 --which=best --nobench --out=$R/static > $R/sweep.log 2>&1
echo finished
