#!/usr/bin/env bash
# Ninth session: does the refresh matter when the demonstrations contain what only o_j shows? The
# one-task study's recipe (small preset, batch 16, runs/diag's pretrain) on 32 demonstrations of
# lift_left_cube in which the cube jumps 3.3 cm once during the approach and the expert re-targets
# it (gen_data --perturbation=displace --level=2, same episode keys as runs/diag/data). Then, on
# the same 50 test episodes each, with and without the jump: staircase, staircase with the refresh
# held, vanilla(10), vanilla(50).
set -e
cd /work/main
PY=.venv/bin/python
R=runs/displace
O=results/displace_cpu
[ -e $R/data/meta.json ] || $PY -m experiments.gen_data --suite=spatial --tasks=lift_left_cube \
  --episodes_per_task=32 --perturbation=displace --level=2 --out=$R/data > $R/gen_data.log 2>&1
common="--preset=small --data=$R/data --pretrained=runs/diag/pretrain --batch_size=16 --eval_every=100 --save_every=100 --seed=2026"
$PY -m experiments.train $common --schedule=staircase --steps=2000 --workdir=$R/staircase > $R/staircase.log 2>&1
$PY -m experiments.train $common --schedule=vanilla --steps=3000 --workdir=$R/vanilla > $R/vanilla.log 2>&1
ev="--episodes_per_task=50 --which=best --nobench"
for pert in displace none; do
  d=$O/$pert; mkdir -p $d
  extra=""; [ $pert = displace ] && extra="--perturbation=displace --level=2"
  run() { [ -e $d/$1.json ] || $PY -m experiments.eval $ev $extra "${@:2}" --out=$d/$1.json; }
  run staircase --workdir=$R/staircase --schedule=staircase
  run staircase_norefresh --workdir=$R/staircase --schedule=staircase --norefresh
  run vanilla10 --workdir=$R/vanilla --schedule=vanilla --h_exec=10
  run vanilla50 --workdir=$R/vanilla --schedule=vanilla --h_exec=50
done
echo finished
