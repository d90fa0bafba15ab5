#!/usr/bin/env bash
# Seventeenth session, after chain.sh and `SEED=2027 chain.sh` (and `SEED=2028 chain.sh`): on each
# training seed's fine-tuned staircase the gate (p50-p95 of validation deltas, commit-3/4/5), then
# on seeds 2026 and 2027 the seven perturbation families at level 2 for the staircase, vanilla(10)
# and vanilla(50). Same test episodes throughout.
set -e
cd "$(dirname "$0")/../../.."
PY=${PY:-.venv/bin/python}
D=runs/placement O=results/placement_cpu
sw="--episodes_per_task=50 --which=best --nobench"
for s in 2026 2027 2028; do
  R=$D; [ $s = 2026 ] || R=$D/seed$s
  [ -e $R/ft-staircase.log ] || continue
  [ -e $O/gate_seed$s/gated_commit5.json ] || $PY -m experiments.sweep --workdir=$R/ft-staircase \
    --groups=gate $sw --out=$O/gate_seed$s > $R/gate.log 2>&1
done
echo finished gate
for s in 2026 2027; do
  R=$D; [ $s = 2026 ] || R=$D/seed$s
  $PY -m experiments.sweep --workdir=$R/ft-staircase --vanilla_workdir=$R/ft-vanilla \
    --groups=vanilla,perturbations --vanilla_h_exec=10,50 --level=2 $sw \
    --out=$O/perturbations_seed$s > $R/pert.log 2>&1
  echo finished perturbations $s
done
$PY -m experiments.report --results=$O --out=$O/report > $D/report.log 2>&1
echo finished
