#!/usr/bin/env bash
# More test episodes (evaluation seeds 1, 2; 50 each) for the compute-matched pair at H_exec 50:
# the streaming-trained staircase, the vanilla checkpoint under Algorithm 1, and vanilla(50).
set -u
PY=${PY:-.venv/bin/python}
e="--episodes_per_task=50 --which=best --nobench"
for s in 1 2; do
  $PY -m experiments.sweep --workdir=runs/diag/staircase-4000 --groups=staircase $e --seed=$s --out=runs/noise12/seed$s/staircase-4000
  $PY -m experiments.sweep --workdir=runs/diag/vanilla-13700 --groups=staircase $e --seed=$s --out=runs/noise12/seed$s/vanilla-13700-alg1
  $PY -m experiments.sweep --workdir=runs/diag/vanilla-13700 --groups=vanilla --vanilla_h_exec=50 $e --seed=$s --out=runs/noise12/seed$s/vanilla-13700
done
