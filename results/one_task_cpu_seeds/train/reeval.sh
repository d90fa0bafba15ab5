#!/usr/bin/env bash
# The earlier seeds of the one-task CPU study evaluated again with the same sweep command as the
# new ones, so that every result records its training seed (config.train_seed, since this session).
set -e
cd /work/main
PY=.venv/bin/python
O=results/one_task_cpu_seeds
ev="--episodes_per_task=50 --which=best --nobench"
$PY -m experiments.sweep --workdir=runs/diag/train-vanilla-fix --vanilla_workdir=runs/diag/train-vanilla-fix --groups=vanilla --vanilla_h_exec=10,50 $ev --out=$O/lawam/vanilla-0
$PY -m experiments.sweep --workdir=runs/diag/train-staircase-fix --groups=staircase $ev --out=$O/lawam/staircase-2026
$PY -m experiments.sweep --workdir=runs/seed2/lawam-staircase --groups=staircase $ev --out=$O/lawam/staircase-2027
$PY -m experiments.sweep --workdir=runs/flower_cpu/train-staircase --groups=staircase $ev --out=$O/flower/staircase-2026
$PY -m experiments.sweep --workdir=runs/seed2/flower-staircase --groups=staircase $ev --out=$O/flower/staircase-2027
echo finished
