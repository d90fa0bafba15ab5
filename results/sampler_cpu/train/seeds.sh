#!/usr/bin/env bash
# Tenth session: the staircase checkpoint's rows of eval.sh on three more training seeds (2027-2029,
# the same data and pretrain), plus the refresh held: Algorithm 1, its held-refresh ablation, and
# the vanilla sampler at H_exec 10 and 50 with 5 Euler steps (tau = 0, 0.2, ..., 0.8: the flow times
# the streaming objective trains) and with 10. 50 test episodes each.
set -e
cd /work/main
PY=.venv/bin/python
R=runs/diag
O=results/sampler_cpu
ev="--episodes_per_task=50 --which=best --nobench"
common="--preset=small --data=$R/data --pretrained=$R/pretrain --batch_size=16 --eval_every=100 --save_every=100"
until grep -q "final:" $R/vanilla.log 2>/dev/null; do sleep 30; done
run() { local out=$O/$1.json; shift; [ -e $out ] || $PY -m experiments.eval $ev "$@" --out=$out; }
for seed in 2027 2028 2029; do
  W=$R/staircase-$seed; d=staircase-$seed; mkdir -p $O/$d
  $PY -m experiments.train $common --schedule=staircase --steps=2000 --seed=$seed --workdir=$W > $R/staircase-$seed.log 2>&1
  run $d/staircase --workdir=$W --schedule=staircase
  run $d/staircase_norefresh --workdir=$W --schedule=staircase --norefresh
  for h in 10 50; do
    run $d/vanilla${h}_5step --workdir=$W --schedule=vanilla --h_exec=$h --n_steps=5 --label="vanilla($h) sampler, 5 steps"
    run $d/vanilla$h --workdir=$W --schedule=vanilla --h_exec=$h --label="vanilla($h) sampler"
  done
done
echo finished
