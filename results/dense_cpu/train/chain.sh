#!/usr/bin/env bash
# Ninth session: the refresh with denser boundaries. The one-task recipe (small preset, batch 16,
# runs/diag's data and pretrain, seed 2026, 2000 steps) with H = 25, K = 5, G = 5: a refresh every
# 5 steps, a chunk shorter than the 31-34-step episode. Then the staircase with and without the
# refresh, with and without the mid-approach jump, the same 50 test episodes each.
set -e
cd /work/main
PY=.venv/bin/python
R=runs/dense
O=results/dense_cpu
$PY -m experiments.train --preset=small --override=H=25 --override=G=5 --data=runs/diag/data \
  --pretrained=runs/diag/pretrain --batch_size=16 --eval_every=100 --save_every=100 --seed=2026 \
  --schedule=staircase --steps=2000 --workdir=$R/staircase > $R/staircase.log 2>&1
ev="--episodes_per_task=50 --which=best --nobench --workdir=$R/staircase --schedule=staircase"
for pert in none displace; do
  extra=""; [ $pert = displace ] && extra="--perturbation=displace --level=2"
  mkdir -p $O/$pert
  [ -e $O/$pert/staircase.json ] || $PY -m experiments.eval $ev $extra --out=$O/$pert/staircase.json
  [ -e $O/$pert/staircase_norefresh.json ] || $PY -m experiments.eval $ev $extra --norefresh --out=$O/$pert/staircase_norefresh.json
done
echo finished
