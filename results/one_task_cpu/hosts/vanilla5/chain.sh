#!/usr/bin/env bash
# The hosts rows' vanilla arm again (fifteenth session): the sixth/seventh sessions' pi05 and flower
# vanilla checkpoints were deleted, and their rows ran vanilla with 10 Euler steps. The same
# pretrain + vanilla recipe as hosts/{pi05,flower}/train/chain.sh, then vanilla at H_exec 10 and 50
# with 10 steps (does the retrained checkpoint reproduce the old rows?) and with the paper's K = 5.
set -e
cd /work/main
PY=.venv/bin/python
for host in pi05 flower; do
  R=runs/hosts5/$host; mkdir -p $R
  O="--override=host=$host"
  [ -e $R/pretrain.done ] || { $PY -m experiments.pretrain --preset=small $O --data=runs/diag/data --workdir=$R/pretrain --steps=300 --batch_size=16 > $R/pretrain.log 2>&1; touch $R/pretrain.done; }
  $PY -m experiments.train --preset=small $O --data=runs/diag/data --pretrained=$R/pretrain --schedule=vanilla --steps=3000 --batch_size=16 --seed=0 --eval_every=100 --save_every=100 --workdir=$R/train-vanilla > $R/train-vanilla.log 2>&1
  for n in 10 5; do
    $PY -m experiments.sweep --workdir=$R/train-vanilla --vanilla_workdir=$R/train-vanilla --groups=vanilla --vanilla_h_exec=10,50 --n_steps=$n --episodes_per_task=50 --which=best --nobench --out=$R/steps$n > $R/sweep$n.log 2>&1
  done
done
echo finished
