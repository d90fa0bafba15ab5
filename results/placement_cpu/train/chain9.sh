#!/usr/bin/env bash
# Twenty-fourth session: a staircase trained to refresh only the predictor (--refresh_only=f_hat:
# f_hat_j = g(h_j, z), the expert kept on h_0), the half whose closed-loop cost looked smallest on
# the first six checkpoints (eighteen later showed the halves equal). The
# same STEPS-step continuation of ft-staircase on the demonstrations as chain6.sh's "more" control
# (Algorithm 1's refresh), scored the same way, with every refresh setting (full, held, each half).
# Needs chain6.sh's ft-staircase for (NOISE, SEED); into results/placement_cpu/dagger/dartN[/seedS]/fonly.
set -e
cd "$(dirname "$0")/../../.."
PY=${PY:-.venv/bin/python}
NOISE=${NOISE:-0.3} SEED=${SEED:-2026} STEPS=${STEPS:-500}
D=runs/placement/dart$NOISE O=results/placement_cpu/dagger/dart$NOISE R=$D
[ "$SEED" = 2026 ] || { R=$D/seed$SEED O=$O/seed$SEED; }
grep -q "final:" $R/ft-staircase.log || { echo "run chain6.sh for NOISE=$NOISE SEED=$SEED first"; exit 1; }
W=$R/ft-staircase-fonly
grep -q "final:" $W.log 2>/dev/null || $PY -m experiments.train --preset=small --batch_size=16 --eval_every=100 \
  --save_every=100 --seed=$SEED --data=$D/data --init_from=$R/ft-staircase --schedule=staircase \
  --refresh_only=f_hat --steps=$STEPS --workdir=$W > $W.log 2>&1
$PY -m experiments.sweep --workdir=$W --groups=staircase,refresh,refresh_parts --staircase_h_exec=10 \
  --episodes_per_task=50 --nobench --which=latest --out=$O/fonly > $W.sweep.log 2>&1
echo finished
