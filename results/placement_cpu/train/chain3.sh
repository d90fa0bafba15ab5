#!/usr/bin/env bash
# Seventeenth session: the placement recipe (chain.sh, seed 2026) on DART-style data: the same 32
# demonstrations' keys, but the env executes the expert's action plus N(0, 0.3^2) motion noise
# while the labels stay the expert's own actions (gen_data --exec_noise), so the data shows
# recoveries. Then the same test episodes: vanilla at H_exec 10 and 50, the staircase at 50 and
# 10, and the gate (does a replan now recover?).
# SEED=2027 (twentieth session): another training seed on the same data, pretrain and test
# episodes (runs/placement/dartN/seed2027, results/placement_cpu/dartN/seed2027).
set -e
cd "$(dirname "$0")/../../.."
PY=${PY:-.venv/bin/python}
NOISE=${NOISE:-0.3} SEED=${SEED:-2026}
D=runs/placement/dart$NOISE O=results/placement_cpu/dart$NOISE R=$D
[ "$SEED" = 2026 ] || { R=$D/seed$SEED O=$O/seed$SEED; }
mkdir -p $R
[ -e $D/data/meta.json ] || $PY -m experiments.gen_data --suite=spatial --tasks=left_cube_to_bowl \
  --episodes_per_task=32 --exec_noise=$NOISE --out=$D/data > $D/gen_data.log 2>&1
[ -e $D/pretrain.done ] || { $PY -m experiments.pretrain --preset=small --steps=300 --data=$D/data \
  --workdir=$D/pretrain > $D/pretrain.log 2>&1 && touch $D/pretrain.done; }
common="--preset=small --data=$D/data --batch_size=16 --eval_every=100 --save_every=100 --seed=$SEED"
train() { grep -q "final:" $R/$1.log 2>/dev/null || $PY -m experiments.train $common "${@:2}" --workdir=$R/$1 > $R/$1.log 2>&1; }
train train-vanilla --pretrained=$D/pretrain --schedule=vanilla --steps=3000
train ft-staircase --init_from=$R/train-vanilla --schedule=staircase --steps=1000
train ft-vanilla --init_from=$R/train-vanilla --schedule=vanilla --steps=1900
sw="--episodes_per_task=50 --which=best --nobench"
$PY -m experiments.sweep --workdir=$R/ft-staircase --vanilla_workdir=$R/ft-vanilla \
  --groups=vanilla,staircase --vanilla_h_exec=10,50 --staircase_h_exec=10 $sw --out=$O > $R/sweep.log 2>&1
$PY -m experiments.sweep --workdir=$R/ft-staircase --groups=gate $sw --out=$O/gate > $R/gate.log 2>&1
[ "${REPORT:-1}" = 0 ] || $PY -m experiments.report --results=$O --out=$O/report > $R/report.log 2>&1
echo finished
