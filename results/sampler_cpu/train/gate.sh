#!/usr/bin/env bash
# Tenth session: can the paper's gate (delta_j = MSE(f_hat_{j-1}, h_j)) find the chunks whose
# sub-chunk 1 goes wrong? The staircase checkpoints (seeds 2026-2029) gated with min_commit 1, so
# the gate may end a chunk after sub-chunk 0, at thresholds p50 and p80 of validation deltas. 50
# test episodes each. Argument: the seeds to run.
set -e
cd /work/main
PY=.venv/bin/python
R=runs/diag
O=results/sampler_cpu
ev="--episodes_per_task=50 --which=best --nobench"
run() { local out=$O/$1.json; shift; [ -e $out ] || $PY -m experiments.eval $ev "$@" --out=$out; }
for seed in "$@"; do
  W=$R/staircase-$seed; d=staircase-$seed
  [ $seed = 2026 ] && W=$R/train-staircase && d=staircase
  for p in p50 p80; do
    run $d/gated_${p}_commit1 --workdir=$W --schedule=gated --gate_percentile=$p --min_commit=1
  done
done
echo finished
