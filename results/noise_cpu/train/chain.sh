#!/usr/bin/env bash
# The sampling-temperature diagnostic on the one-task CPU recipe (twelfth session): the 2000-step
# staircase / 3000-step vanilla of runs/diag at noise 1 (vanilla at K steps, same code) and at 0.5
# and 0, then the compute-matched pair (staircase-4000, vanilla-13700) at 0.
set -u
PY=${PY:-.venv/bin/python}
common="--groups=vanilla,staircase --vanilla_h_exec=10,50 --staircase_h_exec=10,20 --episodes_per_task=50 --which=best --nobench"
for x in 1 0.5 0; do
  $PY -m experiments.sweep --workdir=runs/diag/train-staircase --vanilla_workdir=runs/diag/train-vanilla \
    $common --noise_scale=$x --out=runs/noise12/recipe
done
$PY -m experiments.sweep --workdir=runs/diag/staircase-4000 --vanilla_workdir=runs/diag/vanilla-13700 \
  $common --noise_scale=0 --out=runs/noise12/budget
$PY -m experiments.sweep --workdir=runs/diag/staircase-4000 --vanilla_workdir=runs/diag/vanilla-13700 $common --noise_scale=0.5 --out=runs/noise12/budget  # added after the noise-0 runs
