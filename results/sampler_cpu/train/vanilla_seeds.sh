#!/usr/bin/env bash
# Tenth session: the vanilla checkpoint's rows of eval.sh on two more training seeds (2027, 2028;
# same data and pretrain): H_exec 10 and 50 with 10 Euler steps and with 1, H_exec 10 with 5; then
# the staircase checkpoint of eval.sh (seed 2026) sampled the vanilla way with 1 step. 50 test
# episodes each.
set -e
cd /work/main
PY=.venv/bin/python
R=runs/diag
O=results/sampler_cpu
ev="--episodes_per_task=50 --which=best --nobench"
common="--preset=small --data=$R/data --pretrained=$R/pretrain --batch_size=16 --eval_every=100 --save_every=100"
run() { local out=$O/$1.json; shift; [ -e $out ] || $PY -m experiments.eval $ev "$@" --out=$out; }
for h in 10 50; do
  run staircase/vanilla${h}_1step --workdir=$R/train-staircase --schedule=vanilla --h_exec=$h --n_steps=1 --label="vanilla($h) sampler, 1 step"
done
for seed in 2027 2028; do
  W=$R/vanilla-$seed; d=vanilla-$seed; mkdir -p $O/$d
  $PY -m experiments.train $common --schedule=vanilla --steps=3000 --seed=$seed --workdir=$W > $R/vanilla-$seed.log 2>&1
  for h in 10 50; do
    run $d/vanilla$h --workdir=$W --schedule=vanilla --h_exec=$h
    run $d/vanilla${h}_1step --workdir=$W --schedule=vanilla --h_exec=$h --n_steps=1 --label="vanilla($h), 1 step"
  done
  run $d/vanilla10_5step --workdir=$W --schedule=vanilla --h_exec=10 --n_steps=5 --label="vanilla(10), 5 steps"
done
echo finished
