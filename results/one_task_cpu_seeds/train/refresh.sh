#!/usr/bin/env bash
# The refresh ablation (ninth session) on every staircase checkpoint of the one-task CPU study: the
# same 50 test episodes as each seed's staircase row, with the expert held on each chunk's first
# observation (experiments.sweep --groups=refresh -> staircase_norefresh.json).
set -e
cd /work/main
PY=.venv/bin/python
O=results/one_task_cpu_seeds
ev="--episodes_per_task=50 --which=best --nobench --groups=refresh"
$PY -m experiments.sweep --workdir=runs/diag/train-staircase-fix $ev --out=$O/lawam/staircase-2026
$PY -m experiments.sweep --workdir=runs/seed2/lawam-staircase $ev --out=$O/lawam/staircase-2027
$PY -m experiments.sweep --workdir=runs/seed3/staircase-2028 $ev --out=$O/lawam/staircase-2028
$PY -m experiments.sweep --workdir=runs/seed3/staircase-2029 $ev --out=$O/lawam/staircase-2029
$PY -m experiments.sweep --workdir=runs/flower_cpu/train-staircase $ev --out=$O/flower/staircase-2026
$PY -m experiments.sweep --workdir=runs/seed2/flower-staircase $ev --out=$O/flower/staircase-2027
echo finished
