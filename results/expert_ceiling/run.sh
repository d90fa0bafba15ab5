#!/usr/bin/env bash
# The scripted expert on the test-split episodes every policy evaluation runs (experiments.eval
# --workdir=expert): unperturbed, and under the two LIBERO-Plus families that change the physical
# scene (robot_init, layout) at levels 1-3. The visual families and language cannot change the
# expert's outcome (it acts on the env State). 50 episodes per task, every task of every suite.
# Run from the repo root: bash results/expert_ceiling/run.sh [PY]
set -eu
PY=${1:-.venv/bin/python}
out=results/expert_ceiling
for suite in spatial goal object long; do
  [ -e $out/$suite-none.json ] || $PY -m experiments.eval --workdir=expert --suite=$suite \
    --episodes_per_task=50 --out=$out/$suite-none.json
  for family in robot_init layout; do
    for level in 1 2 3; do
      f=$out/$suite-$family-$level.json
      [ -e $f ] || $PY -m experiments.eval --workdir=expert --suite=$suite --episodes_per_task=50 \
        --perturbation=$family --level=$level --out=$f
    done
  done
done
