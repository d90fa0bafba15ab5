#!/usr/bin/env bash
# Fourteenth session, after chain.sh: why K=5, G=3 (H=15) scores 92% where G=10 scores 54. Its
# refresh held (the expert keeps the chunk's first observation), and vanilla trained with the same
# chunk (H=15, G=3; 3000 steps, the one-task recipe's vanilla budget) at H_exec 15 and 3: is it the
# short chunk or the streaming schedule?
set -e
cd /work/main
PY=.venv/bin/python
R=runs/kg
O=results/kg_cpu/K5G3
mkdir -p $O
grep -q "final:" $R/vanilla-K5G3.log 2>/dev/null || $PY -m experiments.train --preset=small \
  --override=G=3 --override=H=15 --data=runs/diag/data --pretrained=runs/diag/pretrain --batch_size=16 \
  --eval_every=500 --save_every=500 --seed=2026 --schedule=vanilla --steps=3000 \
  --workdir=$R/vanilla-K5G3 > $R/vanilla-K5G3.log 2>&1
$PY -m experiments.sweep --workdir=$R/K5G3 --vanilla_workdir=$R/vanilla-K5G3 --groups=refresh,vanilla \
  --vanilla_h_exec=3,15 --episodes_per_task=50 --which=latest --nobench --out=$O
cp results/kg_cpu/staircase_K5G3.json $O/staircase.json
$PY -m experiments.report --results=$O --out=$O/report
echo finished
# Then vanilla with one Euler step on the same checkpoint (the readout that beat five steps at base).
$PY -m experiments.sweep --workdir=$R/vanilla-K5G3 --vanilla_workdir=$R/vanilla-K5G3 --groups=vanilla \
  --vanilla_h_exec=3,15 --n_steps=1 --episodes_per_task=50 --which=latest --nobench --out=$O/one_step
echo finished one_step
