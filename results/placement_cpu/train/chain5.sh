#!/usr/bin/env bash
# Twenty-first session: the copycat test. On every DART checkpoint holding the refresh scored
# higher closed-loop (45.3 against 34.7), while offline the refresh cut the late sub-chunks'
# readout error on every probed checkpoint. Hypothesis: trained on demonstration frames, the
# expert reads the demonstration's progress off o_j, and closed-loop it follows the policy's own
# drift. Test: fine-tune the staircase from the same vanilla checkpoint with boundary frames
# j >= 1 jittered by U{-JITTER..JITTER} steps (experiments.train --boundary_jitter; targets and
# validation unchanged), then the same test episodes with and without the refresh, into
# results/placement_cpu/jitterJ/dartN[/seedS] (results that exist are skipped).
# Needs chain3.sh's checkpoints for (NOISE, SEED) (it rebuilds them if missing).
set -e
cd "$(dirname "$0")/../../.."
PY=${PY:-.venv/bin/python}
NOISE=${NOISE:-0.3} SEED=${SEED:-2026} J=${JITTER:-5}
D=runs/placement/dart$NOISE O=results/placement_cpu/jitter$J/dart$NOISE R=$D
[ "$SEED" = 2026 ] || { R=$D/seed$SEED O=$O/seed$SEED; }
grep -q "final:" $R/train-vanilla.log 2>/dev/null || SEED=$SEED NOISE=$NOISE bash results/placement_cpu/train/chain3.sh
W=$R/ft-staircase-jitter$J
grep -q "final:" $W.log 2>/dev/null || $PY -m experiments.train --preset=small --data=$D/data \
  --batch_size=16 --eval_every=100 --save_every=100 --seed=$SEED --init_from=$R/train-vanilla \
  --schedule=staircase --steps=1000 --boundary_jitter=$J --workdir=$W > $W.log 2>&1
$PY -m experiments.sweep --workdir=$W --groups=staircase,refresh --staircase_h_exec=10 \
  --episodes_per_task=50 --which=best --nobench --out=$O > $W.sweep.log 2>&1
echo finished
