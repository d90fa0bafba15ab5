#!/usr/bin/env bash
# Fifteenth session: the shared start again (chain.sh's recipe: both arms continued from
# runs/diag/train-vanilla), with a second training seed (2027), and vanilla at the paper's K = 5
# Euler steps for both seeds (chain.sh's vanilla rows took 10, the default then).
set -e
cd /work/main
PY=.venv/bin/python
R=runs/diag
O=results/finetune_cpu
common="--preset=small --data=$R/data --init_from=$R/train-vanilla --batch_size=16 --eval_every=100 --save_every=100"
train() { grep -q "final:" $R/$1.log 2>/dev/null || $PY -m experiments.train $common "${@:2}" --workdir=$R/$1 > $R/$1.log 2>&1; }
sw="--episodes_per_task=50 --which=best --nobench"
# seed 2026's vanilla (chain.sh) at 5 steps
$PY -m experiments.sweep --workdir=$R/ft-vanilla --vanilla_workdir=$R/ft-vanilla --groups=vanilla --vanilla_h_exec=10,50 $sw --out=$O/vanilla_steps5 > $R/ft-sweep-2026.log 2>&1
train ft-staircase-2027 --schedule=staircase --steps=1000 --seed=2027
train ft-vanilla-2027 --schedule=vanilla --steps=2500 --seed=2027
$PY -m experiments.sweep --workdir=$R/ft-staircase-2027 --vanilla_workdir=$R/ft-vanilla-2027 --groups=vanilla,staircase --vanilla_h_exec=10,50 --staircase_h_exec=10,20 $sw --out=$O/seed2027 > $R/ft-sweep-2027.log 2>&1
echo finished
# then the gate (p50-p95 and commit-3/4/5) on both seeds' fine-tuned staircases
for s in 2026 2027; do
  w=$R/ft-staircase; [ $s = 2027 ] && w=$R/ft-staircase-2027
  [ -e $O/gate_seed$s/gated_commit5.json ] || $PY -m experiments.sweep --workdir=$w --groups=gate $sw --out=$O/gate_seed$s > $R/ft-gate-$s.log 2>&1
done
echo finished gate
# then the seven perturbation families (level 2) on seed 2026's fine-tuned pair
$PY -m experiments.sweep --workdir=$R/ft-staircase --vanilla_workdir=$R/ft-vanilla --groups=vanilla,perturbations --vanilla_h_exec=10,50 --level=2 $sw --out=$O/perturbations > $R/ft-pert.log 2>&1
echo finished perturbations
$PY -m experiments.sweep --workdir=$R/ft-staircase-2027 --vanilla_workdir=$R/ft-vanilla-2027 --groups=vanilla,perturbations --vanilla_h_exec=10,50 --level=2 $sw --out=$O/perturbations_seed2027 > $R/ft-pert-2027.log 2>&1
echo finished perturbations 2027
# the refresh held, on both seeds' fine-tuned staircases
for s in 2026 2027; do
  w=$R/ft-staircase; [ $s = 2027 ] && w=$R/ft-staircase-2027
  $PY -m experiments.sweep --workdir=$w --groups=refresh $sw --out=$O/norefresh_seed$s > $R/ft-norefresh-$s.log 2>&1
done
echo finished norefresh
