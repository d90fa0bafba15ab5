#!/usr/bin/env bash
# Tenth session: what costs the staircase its later sub-chunks, the stale backbone context or the
# partly denoised buffer? The staircase checkpoint of eval.sh (seed 2026) under Algorithm 1 with the
# backbone also re-run on o_j at every boundary (--refresh_backbone: e and z from the newest
# observation, the buffer kept), at H_exec 20 and 50, on the same 50 test episodes.
set -e
cd /work/main
PY=.venv/bin/python
R=runs/diag
O=results/sampler_cpu
ev="--episodes_per_task=50 --which=best --nobench"
run() { local out=$O/$1.json; shift; [ -e $out ] || $PY -m experiments.eval $ev "$@" --out=$out; }
for h in 50 20; do
  run staircase/staircase${h}_backbone --workdir=$R/train-staircase --schedule=staircase --h_exec=$h --refresh_backbone
done
echo finished
