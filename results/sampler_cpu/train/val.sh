#!/usr/bin/env bash
# Tenth session: the Euler step count chosen where the issue allows tuning, on validation episodes
# (--split=validation, 50 per checkpoint, disjoint from the test episodes): vanilla(10) of the
# vanilla checkpoint with 1, 2, 5 and 10 steps, and of the staircase checkpoint with 1 and 5.
set -e
cd /work/main
PY=.venv/bin/python
R=runs/diag
O=results/sampler_cpu/validation
ev="--episodes_per_task=50 --which=best --nobench --split=validation"
run() { local out=$O/$1.json; shift; [ -e $out ] || $PY -m experiments.eval $ev "$@" --out=$out; }
mkdir -p $O/vanilla $O/staircase
for n in 1 2 5 10; do
  run vanilla/vanilla10_${n}step --workdir=$R/train-vanilla --schedule=vanilla --h_exec=10 --n_steps=$n
done
for n in 1 5; do
  run staircase/vanilla10_${n}step --workdir=$R/train-staircase --schedule=vanilla --h_exec=10 --n_steps=$n
done
echo finished
