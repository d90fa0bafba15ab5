#!/usr/bin/env bash
# Ninth session: the one-task study's checkpoints (trained on still scenes, no displacement) when the
# cube jumps 3.3 cm once during the approach (perturbation family displace, level 2, at a step in [3, 8]): staircase,
# staircase with the refresh held, vanilla(10), vanilla(50), the same 50 test episodes each.
set -e
cd /work/main
PY=.venv/bin/python
O=results/one_task_cpu_seeds/lawam
ev="--episodes_per_task=50 --which=best --nobench --perturbation=displace --level=2"
pairs="2026:runs/diag/train-staircase-fix:runs/diag/train-vanilla-fix 2027:runs/seed2/lawam-staircase:runs/seed3/vanilla-2027 2028:runs/seed3/staircase-2028:runs/seed3/vanilla-2028 2029:runs/seed3/staircase-2029:runs/seed3/vanilla-2029"
for p in $pairs; do
  IFS=: read -r seed s v <<< "$p"
  d=$O/displace-$seed; mkdir -p $d
  run() { [ -e $d/$1.json ] || $PY -m experiments.eval $ev "${@:2}" --out=$d/$1.json; }
  run staircase --workdir=$s --schedule=staircase
  run staircase_norefresh --workdir=$s --schedule=staircase --norefresh
  run vanilla10 --workdir=$v --schedule=vanilla --h_exec=10
  run vanilla50 --workdir=$v --schedule=vanilla --h_exec=50
done
echo finished
