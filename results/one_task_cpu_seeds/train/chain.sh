#!/usr/bin/env bash
# Seed variance of the one-task CPU study's LaWAM arms: vanilla had one seed (0), the staircase two
# (2026, 2027). Vanilla with seeds 2027 and 2028 and the staircase with 2028, each from the first
# seeds' pretrain, scored like the seed-2027 staircase (sweep, best checkpoint, 50 episodes).
set -e
cd /work/main
PY=.venv/bin/python
R=runs/seed3
common="--preset=small --data=runs/diag/data --pretrained=runs/diag/pretrain --batch_size=16 --eval_every=100 --save_every=100"
ev="--episodes_per_task=50 --which=best --nobench"
$PY -m experiments.train $common --schedule=vanilla --steps=3000 --seed=2027 --workdir=$R/vanilla-2027 > $R/vanilla-2027.log 2>&1
$PY -m experiments.sweep --workdir=$R/vanilla-2027 --vanilla_workdir=$R/vanilla-2027 --groups=vanilla --vanilla_h_exec=10,50 $ev --out=$R/vanilla-2027-eval > $R/vanilla-2027-sweep.log 2>&1
$PY -m experiments.train $common --schedule=staircase --steps=2000 --seed=2028 --workdir=$R/staircase-2028 > $R/staircase-2028.log 2>&1
$PY -m experiments.sweep --workdir=$R/staircase-2028 --groups=staircase $ev --out=$R/staircase-2028-eval > $R/staircase-2028-sweep.log 2>&1
$PY -m experiments.train $common --schedule=vanilla --steps=3000 --seed=2028 --workdir=$R/vanilla-2028 > $R/vanilla-2028.log 2>&1
$PY -m experiments.sweep --workdir=$R/vanilla-2028 --vanilla_workdir=$R/vanilla-2028 --groups=vanilla --vanilla_h_exec=10,50 $ev --out=$R/vanilla-2028-eval > $R/vanilla-2028-sweep.log 2>&1
echo finished
