#!/usr/bin/env bash
# Tenth session: the staircase checkpoint of eval.sh (seed 2026) under Algorithm 1 at every
# execution horizon (H_exec = 10 ... 40: the chunk ends after 1 ... 4 sub-chunks and replans), so
# SR vs H_exec of the staircase is measured on the same 50 test episodes.
set -e
cd /work/main
PY=.venv/bin/python
R=runs/diag
O=results/sampler_cpu
ev="--episodes_per_task=50 --which=best --nobench"
run() { local out=$O/$1.json; shift; [ -e $out ] || $PY -m experiments.eval $ev "$@" --out=$out; }
for h in 10 20 30 40; do
  run staircase/staircase$h --workdir=$R/train-staircase --schedule=staircase --h_exec=$h
done
echo finished
