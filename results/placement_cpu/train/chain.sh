#!/usr/bin/env bash
# Sixteenth session: the shared-start recipe of results/finetune_cpu on a task longer than the
# chunk. spatial/left_cube_to_bowl (pick and place) takes the expert ~55 steps, so an episode
# spans two chunks and the refresh meets the placement; the lift task of every earlier CPU study
# ends in 26-32 steps, inside the first chunk. At base this task family is where the staircase
# lost most (placements 46.3% against vanilla(50)'s 74.7, eleventh session).
# 32 demonstrations at 32 px, the small preset's 300-step pretrain, vanilla 3000 steps (seed
# 2026), then both objectives from it: the staircase 1000 steps, vanilla 1900 (the streaming
# step's 1.9x FLOPs at equal compute), batch 16. Then the same 50 test episodes for every policy:
# vanilla at H_exec 10 and 50 (5 Euler steps), the staircase at 50, 20 and 10, the held refresh,
# and the expert's ceiling.
# SEED=2027 bash chain.sh: a second training seed on the same data, pretrain and test episodes
# (runs/placement/seed2027, results/placement_cpu/seed2027; the expert's row does not depend on it).
set -e
cd "$(dirname "$0")/../../.."
PY=${PY:-.venv/bin/python}
SEED=${SEED:-2026}
D=runs/placement R=$D O=results/placement_cpu groups=vanilla,staircase,refresh,expert
[ "$SEED" = 2026 ] || { R=$D/seed$SEED O=$O/seed$SEED groups=vanilla,staircase,refresh; }
mkdir -p $R
[ -e $D/data/meta.json ] || $PY -m experiments.gen_data --suite=spatial --tasks=left_cube_to_bowl \
  --episodes_per_task=32 --out=$D/data > $D/gen_data.log 2>&1
[ -e $D/pretrain.done ] || { $PY -m experiments.pretrain --preset=small --steps=300 --data=$D/data \
  --workdir=$D/pretrain > $D/pretrain.log 2>&1 && touch $D/pretrain.done; }
common="--preset=small --data=$D/data --batch_size=16 --eval_every=100 --save_every=100 --seed=$SEED"
train() { grep -q "final:" $R/$1.log 2>/dev/null || $PY -m experiments.train $common "${@:2}" --workdir=$R/$1 > $R/$1.log 2>&1; }
train train-vanilla --pretrained=$D/pretrain --schedule=vanilla --steps=3000
train ft-staircase --init_from=$R/train-vanilla --schedule=staircase --steps=1000
train ft-vanilla --init_from=$R/train-vanilla --schedule=vanilla --steps=1900
$PY -m experiments.sweep --workdir=$R/ft-staircase --vanilla_workdir=$R/ft-vanilla \
  --groups=$groups --vanilla_h_exec=10,50 --staircase_h_exec=10,20 \
  --episodes_per_task=50 --which=best --nobench --out=$O > $R/sweep.log 2>&1
[ "${REPORT:-1}" = 0 ] || $PY -m experiments.report --results=$O --out=$O/report > $R/report.log 2>&1
echo finished
